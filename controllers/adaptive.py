"""The adaptive controller: each cycle's strokes from a controller library, in milliseconds,
in water it senses for itself (the paper's future work, MODEL.md section 8).

Every cycle, per agent:

1. **believe** (:mod:`controllers.belief`: one object per ``estimator``, each answering
   ``believe(obs)``): with ``estimator: filter`` (the default), fuse the observed state with what the
   model predicts for the cycle just swum, and estimate the current, a force scale and the
   lift's own factor with their covariances (:mod:`controllers.estimator`; the first cycle
   believes still water and the observation); ``estimator: force-scale`` is the same filter
   with the lift factor held at 1; with ``estimator: last-cycle``, sense the current alone
   from the previous cycle's observed start and end, taken as exact (:mod:`controllers.sensing`).
   ``know_current`` reads the current the swim tells instead (the filter still estimates the
   state, the force scale and the lift factor);
2. compute the **context** of the believed state in the believed water
   (:func:`controllers.context.context`) and find the ``k`` nearest library entries, symmetric
   images included (:mod:`controllers.lookup`; the index, like the library's spread that
   escalation measures against, is made once per library and settings and kept with it:
   ``Library.tables``);
3. **propose** the blend of their strokes (``blend``: ``idw`` or ``nearest``) and **verify**:
   simulate the proposal, the k neighbours' strokes and the nearest entry's runners-up
   (``runners_up``) as one small batch in the believed water, and keep the one with the lowest
   penalty (strokes from different local optima do not average well, so the blend alone is not
   trusted). The penalty is eq. (13) plus ``spin_weight`` times the squared spin (rad per cycle)
   the cycle leaves the body with: the library holds bodies that turn slowly, and a choice that
   sets the body tumbling takes it where no entry helps. With ``robust: m > 0`` (and the
   filter) every candidate is simulated from ``1 + 2m`` draws of the belief (the mean and ``m``
   antithetic pairs of start state, current, force scale and lift factor) and scored by the
   mean penalty;
4. **escalate** where the library does not cover the situation (``fallback`` > 0, the
   default): five ratios (:mod:`controllers.confidence`: the lookup distance, the verified
   penalty, the distance to the path, the spin and the current's speed, each against the
   library's own spread) give a shortfall, and a shortfall gives a warm-started CMA-ES from the
   believed mean (its mean at the verified choice, step ``fallback_sigma``, ``POPULATION``
   candidates a generation) of up to ``fallback`` rollouts, more the larger the shortfall, plus
   one that scores the verified choice at the believed mean; its best replaces the choice where
   it is better (:meth:`AdaptiveController._escalate`). With ``fallback_tail`` T >= 1 (the
   default 1) a candidate is scored by its cycle and the T cycles the lookups would swim after
   it (the nearest key of each predicted end): a choice that is good for its own cycle but
   leaves the body where the library's strokes do badly loses to one that sets the next lookup
   up (:meth:`AdaptiveController._tail_evaluator`); a candidate costs 1 + T rollouts, and the
   choice's own cycle is scored once more. ``fallback: 0`` is the controller without
   escalation, bit for bit;
5. optionally **refine**: a short CMA-ES search with its mean at the choice and a small step,
   ``refine`` rollouts in all (from the believed mean).

With ``horizon: H >= 2`` every choice is a sequence of H cycles (:meth:`AdaptiveController._choose_sequence`,
:mod:`controllers.sequences`): the candidates of step 3 followed by chained lookups, the k
neighbours followed by their stored continuations (the library's successors, through the same
symmetry), and the sequence chosen a cycle before, shifted by one (reset on a new swim, as the
belief is), are verified over the H cycles by the sequence score (each cycle's eq. (13) plus the
terminal term, ``planner.terminal_weights``) plus the spin cost of the first cycle's end;
escalation and refine search the whole sequence. The first cycle is swum. ``horizon: 1`` is
the one-cycle controller, bit for bit. A candidate of H cycles counts H rollouts.

``Choice.record`` holds per cycle ``current_estimate [3]`` (m/s, world: what it believed when it
chose), ``current_change`` (a sudden change: the filter's innovation test, or the estimate jumped
by more than ``change_threshold``), ``rollouts`` and ``controller_ms`` (this agent's share of
the time ``choose`` took for its batch, sensing included: the call's time divided by the number
of agents); with the filter also ``current_std [3]``, ``force_scale_estimate``,
``force_scale_std``, ``lift_factor_estimate`` and ``lift_factor_std`` (the lift's own factor on
top of the force scale; not with ``estimator: force-scale``), ``innovation_nis`` and the
believed state (``believed_position [3]``,
``believed_orientation [4]``, ``believed_velocity [3]``, ``believed_spin [3]``, world axes);
with escalation (``fallback`` > 0) ``coverage_ratio [5]`` (the five ratios, ``SIGNALS`` order:
above 1 is short), ``escalated`` (1 where it searched) and ``escalation_rollouts``; over a
horizon ``sequence [H, K, 2]`` (the chosen sequence, its first cycle swum), and the run file the
constant ``horizon`` (:attr:`AdaptiveController.run_constants`).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from torchagent.config import MAX_HORIZON, CMAESConfig, ConfigError, OptimizerConfig
from torchagent.rollout import Current, State, rollout, step_for
from torchagent.scene import World

from .belief import ESTIMATORS, Believed, new_swim
from .confidence import (MAX_LOOKAHEAD, SIGNALS, ConfidenceConfig, Reference, budget, entry_reference,
                         lookahead_ratio, ratios, shortfall)
from .context import block_slices, body_spin, context
from .cycle import penalty_of, problem_rows, shifted_problem
from .estimator import N as BELIEF_SIZE, BeliefConfig
from .library import Library, load_library
from .lookup import BLENDS, LibraryIndex
from .search import cycle_evaluator, make_optimizer
from .sequences import (chained_prediction, fill_by_lookup, sequence_scores, stored_sequences, warm_start,
                        with_tail_missing)
from .swim import Choice, Observation, check_together, observation_rows

FALLBACK = 1000  # the default cap on an escalated cycle's rollouts
POPULATION = 20  # candidates per generation of the escalated search (as re-optimisation's CMA-ES, half)
REFINE_POPULATION = 10  # and of the refine search, at most
MIN_GENERATION = 4  # candidates a generation of a warm-started search, at least


@dataclass(frozen=True)
class AdaptiveConfig:
    k: int = 5  # neighbours looked up (and verified)
    runners_up: bool = True  # verify the nearest entry's runners-up too
    spin_weight: float = 1.0  # verify (and refine) by eq. (13) plus this times the squared spin left (rad/cycle)
    blend: str = "idw"  # BLENDS
    verify: bool = True
    refine: int = 0  # rollouts of a warm-started CMA-ES after the choice (0: none)
    refine_sigma: float = 0.05  # its first step, in the unit box
    sensing_iterations: int = 2
    change_threshold: float = 0.01  # m/s: a larger jump of the estimate counts as a sudden change
    symmetries: bool = True  # fold the library out by the agent's symmetries
    know_current: bool = False  # read the true current (Observation.told) instead of sensing it
    estimator: str = "filter"  # ESTIMATORS: the belief, the same with one force scale, or the last cycle alone
    robust: int = 1  # antithetic pairs of belief draws each candidate is verified from (0: the mean alone)
    belief: BeliefConfig = BeliefConfig()
    fallback: int = FALLBACK  # rollouts an escalated cycle's search may spend at most (0: never escalate)
    fallback_sigma: float = 0.3  # the escalated search's first step, in the unit box (re-optimisation's)
    confidence: ConfidenceConfig = ConfidenceConfig()
    horizon: int = 1  # cycles each choice looks ahead (1 .. MAX_HORIZON); the first is swum (1: one cycle alone)
    # at one cycle, the cycles the lookups would swim after an escalated candidate's own, scored with it
    # (0 .. MAX_LOOKAHEAD; 0: its own cycle alone)
    fallback_tail: int = 1

    def check(self) -> None:
        """Raise ConfigError naming the first setting out of range, by its field's name (``blend``,
        ``fallback``, ``confidence.quantile``, ...)."""
        choices = {"blend": tuple(BLENDS), "estimator": tuple(ESTIMATORS)}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(name, "", f"must be one of {', '.join(allowed)}, got {getattr(self, name)!r}")
        for name, lowest in (("k", 1), ("refine", 0), ("robust", 0), ("spin_weight", 0)):
            if not getattr(self, name) >= lowest:
                raise ConfigError(name, "", f"must be >= {lowest}, got {getattr(self, name)}")
        if not 1 <= self.horizon <= MAX_HORIZON:
            raise ConfigError("horizon", "", f"must be 1 to {MAX_HORIZON} cycles, got {self.horizon}")
        if not (isinstance(self.fallback_tail, int) and 0 <= self.fallback_tail <= MAX_LOOKAHEAD):
            raise ConfigError("fallback_tail", "", f"must be a whole number of cycles in [0, {MAX_LOOKAHEAD}], "
                              f"got {self.fallback_tail}")
        if problem := fallback_problem(self.fallback):
            raise ConfigError("fallback", "", problem)
        per = self.horizon + (self.fallback_tail if self.horizon == 1 else 0)  # rollouts an escalated candidate
        if self.fallback and self.fallback < MIN_GENERATION * per:
            raise ConfigError("fallback", "", f"must be 0 or at least {MIN_GENERATION * per} rollouts: a generation of "
                              f"{MIN_GENERATION} candidates of {per} rollouts each (the horizon and the tail), "
                              f"got {self.fallback}")
        for name in ("refine_sigma", "fallback_sigma"):
            if not getattr(self, name) > 0:
                raise ConfigError(name, "", f"must be > 0, got {getattr(self, name)}")
        self.confidence.check()


def fallback_problem(fallback: int) -> str:
    """What is wrong with an escalation cap of ``fallback`` rollouts, "" where nothing is: it is 0
    (never escalate) or at least one generation of the escalated search (:data:`POPULATION`)."""
    if fallback == 0 or fallback >= POPULATION:
        return ""
    return (f"must be 0 (never escalate) or at least {POPULATION} rollouts (one generation of the search), "
            f"got {fallback}")


# adapt's and evaluate's options
VERIFY_OPTIONS = ("runners_up", "spin_weight", "estimator", "robust", "fallback", "fallback_tail")


def config_of(options, **kw) -> AdaptiveConfig:
    """The AdaptiveConfig of ``options`` (anything holding the :data:`VERIFY_OPTIONS` as
    attributes, e.g. parsed command-line options) and the fields ``kw``."""
    return AdaptiveConfig(**{name: getattr(options, name) for name in VERIFY_OPTIONS}, **kw)


class AdaptiveController:
    """See the module docstring. ``library``: a :class:`Library` or its path (str or Path)."""

    def __init__(self, worlds: list[World] | World, library: Library | str, *, config: AdaptiveConfig = AdaptiveConfig(),
                 backend: str | None = None, seed: int | None = None):
        worlds = [worlds] if isinstance(worlds, World) else list(worlds)
        check_together(worlds)
        self.lib = library if isinstance(library, Library) else load_library(library)
        for w in worlds:
            self.lib.check_world(w)
        config.check()
        w0 = worlds[0]
        self.cfg, self.model, self.water, self.sim = config, w0.model, w0.water, w0.sim
        self.planner, self.bounds = w0.scene.planner, w0.scene.optimizer
        self.cycle_time = self.sim.dt * self.sim.steps_per_cycle
        tables = dict(symmetries=config.symmetries, dtype=self.model.dtype, device=self.model.device)
        self.index = LibraryIndex.of(self.lib, **tables)
        self.reference = Reference.kept(self.lib, config.confidence.quantile, **tables) if config.fallback else None
        self.entry_penalty = torch.as_tensor(self.lib["penalty"], dtype=torch.float64, device=self.model.device)
        self.generators = [torch.Generator().manual_seed(w.scene.seed if seed is None else seed) for w in worlds]
        n = len(worlds)
        backend = backend or w0.scene.sim.backend
        step = lambda batch: step_for(self.model, self.water, self.sim, backend, batch)  # noqa: E731
        runners = config.runners_up * self.lib["runners_up"].shape[1]
        # over a horizon: the k neighbours' stored sequences and the warm start besides (_sequence_candidates)
        self.candidates = 1 + config.k + runners + (config.k + 1 if config.horizon > 1 else 0)
        K = self.model.n_groups
        # each agent's last chosen sequence [n, H, K, 2] and whether it holds one of this swim (the warm start)
        self.sequence = torch.full((n, config.horizon, K, 2), float("nan"), dtype=self.model.dtype,
                                   device=self.model.device)
        self.warm = torch.zeros(n, dtype=torch.bool)
        self.estimator = ESTIMATORS[config.estimator](worlds, config, step)
        self.draws = self.estimator.draws(config.robust)
        self.verify_step = step(n * self.candidates * self.draws)

    @property
    def build(self) -> dict:
        """What makes this controller's choices: its step's build (:attr:`~torchagent.backends.Step.build`)."""
        return self.verify_step.build

    @property
    def run_constants(self) -> dict:
        """The settings a run file records beside the build: the horizon, where it is over one cycle."""
        return {"horizon": self.cfg.horizon} if self.cfg.horizon > 1 else {}

    def choose(self, obs: Observation) -> Choice:
        t_start = time.perf_counter()
        cfg, B = self.cfg, len(obs.rows)
        believed = self.estimator.believe(obs)
        obs, water, spent, record = believed.obs, believed.water, believed.spent, dict(believed.record)
        ctx = context(self.model, obs.state, obs.path, obs.problem.u0, water, cycle_time=self.cycle_time)
        idx, dist = self.index.query(ctx, cfg.k)
        if cfg.horizon > 1:
            return self._choose_sequence(believed, ctx, idx, dist, t_start)
        neighbours = self.index.strokes[idx]  # [B, k, K, 2]
        strokes, penalty = BLENDS[cfg.blend](neighbours, dist), None  # the proposal, not evaluated yet
        if cfg.verify:
            strokes, penalty, used = self._verify(obs, believed, strokes, neighbours, idx)
            spent += used
        searched = torch.zeros(B, dtype=torch.float64)  # each agent's escalation rollouts
        if cfg.fallback > 0:
            strokes, penalty, escalation = self._escalate(obs, believed, ctx, idx, dist, strokes, penalty)
            record |= escalation
            searched = escalation["escalation_rollouts"] + escalation["lookahead_rollouts"]
        if cfg.refine > 0:
            strokes, penalty, used = self._refine(obs, believed, strokes, penalty)
            spent += used
        if penalty is None:  # the choice's penalty, NaN where nothing evaluated it
            penalty = torch.full((B,), float("nan"), dtype=strokes.dtype, device=strokes.device)
        ms = (time.perf_counter() - t_start) * 1000
        return Choice(strokes, record={"current_estimate": water, "current_change": believed.changed.to(water.dtype),
                                       **record,
                                       "rollouts": torch.full((B,), float(spent)) + searched,
                                       "controller_ms": torch.full((B,), ms / B)},
                      info={"penalty": penalty, "neighbours": self.index.entry[idx], "distance": dist})

    def _choose_sequence(self, believed: Believed, ctx: torch.Tensor, idx: torch.Tensor, dist: torch.Tensor,
                         t_start: float) -> Choice:
        """:meth:`choose` over a horizon of H >= 2 cycles (docs/adaptive.md, "Over a horizon"):
        the candidate sequences (:meth:`_sequence_candidates`, their missing cycles found by
        chained lookups), verified over the H cycles from the belief, escalated and refined over
        the sequence; the first cycle is swum and the sequence kept for the next cycle's warm
        start. ``Choice.record`` adds ``sequence [B, H, K, 2]``; ``Choice.info`` holds
        ``prediction_rollouts [B]`` (the chained lookups' rollouts, in ``rollouts``)."""
        cfg, H, K = self.cfg, self.cfg.horizon, self.model.n_groups
        obs, water, record = believed.obs, believed.water, dict(believed.record)
        B, rows = len(obs.rows), torch.tensor(obs.rows)
        cands, missing = self._sequence_candidates(obs, idx, dist)
        cands, predicted = fill_by_lookup(self.model, self.water, self.sim, cands, missing, problem=obs.problem,
                                          start=obs.state, current=water, force_scale=believed.force_scale,
                                          t0=obs.t0, step_fn=self.verify_step, lookup=self._nearest)
        genes = self._within_bounds(cands.reshape(B, -1, H, 2 * K)).reshape(B, -1, H * 2 * K)
        spent, penalty, first = float(believed.spent), None, None
        if cfg.verify:
            genes, penalty, first, used = self._verify_sequences(obs, believed, genes)
            spent += used
        else:  # the blend, its tail looked up
            genes = genes[:, 0]
        sequence = genes.view(B, H, K, 2)
        searched = torch.zeros(B, dtype=torch.float64)
        if cfg.fallback > 0:
            sequence, penalty, escalation = self._escalate(obs, believed, ctx, idx, dist, sequence, penalty, first)
            record |= escalation
            searched = escalation["escalation_rollouts"] + escalation["lookahead_rollouts"]
        if cfg.refine > 0:
            sequence, penalty, used = self._refine(obs, believed, sequence, penalty)
            spent += used
        if penalty is None:
            penalty = torch.full((B,), float("nan"), dtype=sequence.dtype, device=sequence.device)
        self.sequence[rows.to(self.sequence.device)] = sequence.to(self.sequence)
        self.warm[rows] = True
        ms = (time.perf_counter() - t_start) * 1000
        return Choice(sequence[:, 0], record={"current_estimate": water,
                                              "current_change": believed.changed.to(water.dtype), **record,
                                              "sequence": sequence,
                                              "rollouts": torch.full((B,), spent) + searched + predicted,
                                              "controller_ms": torch.full((B,), ms / B)},
                      info={"penalty": penalty, "neighbours": self.index.entry[idx], "distance": dist,
                            "prediction_rollouts": predicted})

    def _sequence_candidates(self, obs: Observation, idx: torch.Tensor,
                             dist: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The candidate sequences of H cycles ``[B, n, H, K, 2]`` and which of their cycles are
        still to find by a chained lookup ``[B, n, H]``: the blend, the k neighbours and the
        nearest entry's runners-up (as at one cycle), each followed by chained lookups; the k
        neighbours each followed by its stored continuation (:func:`stored_sequences`); the
        sequence chosen a cycle before, shifted (:func:`warm_start`; before a swim's first choice,
        the nearest entry's stored sequence in its place). The blend is the first."""
        cfg, H = self.cfg, self.cfg.horizon
        rows = torch.tensor(obs.rows)
        if new_swim(obs):  # as the belief starts again
            self.warm[rows] = False
        neighbours = self.index.strokes[idx]  # [B, k, K, 2]
        firsts = self._with_runners_up([BLENDS[cfg.blend](neighbours, dist)[:, None], neighbours], neighbours, idx)
        chained, chained_missing = with_tail_missing(firsts, H)
        stored, stored_missing = stored_sequences(self.index, idx, H)
        warm, warm_missing = warm_start(self.sequence[rows.to(self.sequence.device)].to(stored))
        fresh = ~self.warm[rows].to(stored.device)
        warm = torch.where(fresh[:, None, None, None], stored[:, 0], warm)
        warm_missing = torch.where(fresh[:, None], stored_missing[:, 0], warm_missing)
        return (torch.cat([chained, stored, warm[:, None]], 1),
                torch.cat([chained_missing, stored_missing, warm_missing[:, None]], 1))

    def _nearest(self, ctx: torch.Tensor) -> torch.Tensor:
        """The strokes ``[M, K, 2]`` of the nearest key (symmetric images included) of ``ctx [M, D]``."""
        return self._nearest_key(ctx)[1]

    def _nearest_key(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The nearest key ``[M]`` (symmetric images included) of ``ctx [M, D]`` and its strokes ``[M, K, 2]``."""
        key = self.index.query(ctx, 1)[0][:, 0]
        return key, self.index.strokes[key]

    def _verify_sequences(self, obs: Observation, believed: Believed, genes: torch.Tensor):
        """Roll every candidate sequence ``genes [B, n, H 2K]`` out over its H cycles from the
        belief (each from ``1 + 2 robust`` draws where the filter draws, scored by the mean) and
        keep the lowest sequence score: ``(genes [B, H 2K], score [B], the first cycle's penalty
        [B] (eq. (13) plus the spin cost: what the coverage ratios compare), rollouts spent per
        agent)``."""
        B = len(obs.rows)
        if self.draws > 1:
            score, first = self._robust_sequence_scores(obs, genes)
        else:
            score, first = self._mean_sequence_scores(obs, believed.water, believed.force_scale, genes)
        best, on = score.argmin(1), torch.arange(B)
        return genes[on, best], score[on, best], first[on, best], genes.shape[1] * self.cfg.horizon * self.draws

    def _score_settings(self) -> dict:
        """:func:`~controllers.sequences.sequence_scores`'s settings: the planner's weights and
        terminal weights, its band, the spin cost at the first cycle's end."""
        return {"weights": self.planner.weights, "terminal": self.planner.terminal_weights,
                "band": self.planner.return_band * self.model.body_length,
                "end_cost": self._spin_cost if self.cfg.spin_weight else None}

    def _mean_sequence_scores(self, obs: Observation, water: torch.Tensor, force_scale: torch.Tensor | None,
                              genes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The sequence scores and first cycles' penalties ``[B, n]`` of ``genes [B, n, H 2K]``
        from the believed mean (state, ``water [B, 3]``, ``force_scale [B, 2]``)."""
        B, n, _ = genes.shape
        rep = lambda t: t.repeat_interleave(n, 0)
        rows = torch.arange(B, device=genes.device).repeat_interleave(n)
        score, first = sequence_scores(self.model, self.water, self.sim, problem_rows(obs.problem, rows),
                                       State(*(rep(t) for t in obs.state.astuple())), rep(water),
                                       genes.reshape(B * n, -1), force_scale=None if force_scale is None
                                       else rep(force_scale), t0=obs.t0, step_fn=self.verify_step,
                                       **self._score_settings())
        return score.view(B, n), first.view(B, n)

    def _robust_sequence_scores(self, obs: Observation, genes: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """As :meth:`_mean_sequence_scores`, each the mean over the belief's draws (rows as
        :meth:`_robust_evaluator`'s)."""
        B, n, _ = genes.shape
        states, currents, scales, problem, d = self._belief_draws(obs)
        src = self._draw_rows(B, n, d)
        score, first = sequence_scores(self.model, self.water, self.sim, problem_rows(problem, src),
                                       State(*(t[src] for t in states.astuple())), currents[src],
                                       genes.reshape(B * n, -1), force_scale=scales[src], t0=obs.t0,
                                       step_fn=self.verify_step, stroke_repeats=d, **self._score_settings())
        return score.view(B, n, d).mean(2), first.view(B, n, d).mean(2)

    def _belief_draws(self, obs: Observation):
        """This cycle's draws of the belief, agent-major: ``(states [B d], currents [B d, 3],
        scales [B d, 2], their cycle problems, d)``, the normal numbers from each agent's own
        generator."""
        model, rows = self.model, torch.tensor(obs.rows, device=self.model.device)
        B, m, d = len(obs.rows), self.cfg.robust, self.draws
        z = torch.stack([torch.randn(m, BELIEF_SIZE, generator=self.generators[r], dtype=torch.float64)
                         for r in obs.rows])
        states, currents, scales = self.estimator.samples(rows, z)  # [B*d], agent-major
        problem = shifted_problem(obs.problem, states.x, torch.arange(B, device=model.device).repeat_interleave(d))
        return states, currents, scales, problem, d

    def _draw_rows(self, B: int, n: int, d: int) -> torch.Tensor:
        """The draw of every row ``(b, j, k)`` (agent b, candidate j, draw k) of a verification
        batch: its row ``b * d + k`` of :meth:`_belief_draws`. ``[B n d]``."""
        src = (torch.arange(B)[:, None, None] * d + torch.arange(d)[None, None, :]).expand(B, n, d).reshape(-1)
        return src.to(self.model.device)

    def _verify(self, obs: Observation, believed: Believed, proposal: torch.Tensor, neighbours: torch.Tensor,
                idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, int]:
        """Simulate the ``proposal [B, K, 2]``, the ``neighbours [B, k, K, 2]`` (keys ``idx [B, k]``)
        and the nearest entry's runners-up from the belief (:meth:`_robust_evaluator` where it
        draws more than the mean) and keep the lowest penalty: ``(strokes [B, K, 2], penalty [B],
        rollouts spent per agent)``."""
        B, K = len(obs.rows), self.model.n_groups
        if self.draws > 1:
            evaluate = self._robust_evaluator(obs)
        else:
            evaluate = self._evaluator(obs, believed.water, believed.force_scale)
        cands = self._with_runners_up([proposal[:, None], neighbours], neighbours, idx)  # [B, 1 + k (+ R), K, 2]
        cands = self._within_bounds(cands.reshape(B, -1, 2 * K))
        e = evaluate(cands)
        best = e.argmin(1)
        return cands[torch.arange(B), best].view(B, K, 2), e[torch.arange(B), best], cands.shape[1] * self.draws

    def _robust_evaluator(self, obs: Observation):
        """``evaluate(genes [B, n, 2K]) -> [B, n]``: the mean of each candidate's penalty (as
        :meth:`_evaluator`'s) over ``1 + 2 robust`` draws of the belief (start state, current,
        force scale); a draw whose rollout diverged makes the candidate's score inf. Rows of the
        batch run (agent, candidate, draw), so a candidate's stroke coefficients are made once."""
        model, K, B = self.model, self.model.n_groups, len(obs.rows)
        states, currents, scales, problem, d = self._belief_draws(obs)
        band = self.planner.return_band * model.body_length

        def evaluate(genes: torch.Tensor) -> torch.Tensor:
            n = genes.shape[1]
            src = self._draw_rows(B, n, d)
            start = State(*(t[src] for t in states.astuple()))
            final = rollout(model, self.water, genes.reshape(B * n, 1, K, 2), start, Current.constant(currents[src]),
                            sim=self.sim, t0=obs.t0, step_fn=self.verify_step, record=False,
                            force_scale=scales[src], stroke_repeats=d).final()
            e = penalty_of(problem_rows(problem, src), final, model.axis, self.planner.weights, 1, band)
            e = (e + self._spin_cost(final) if self.cfg.spin_weight else e).view(B, n, d)
            return torch.where(torch.isfinite(e), e, torch.full_like(e, float("inf"))).mean(2)

        return evaluate

    def _evaluator(self, obs: Observation, water: torch.Tensor, force_scale: torch.Tensor | None):
        """``evaluate(genes [B, n, 2K]) -> [B, n]``: eq. (13) of every candidate's cycle from the
        current state in the believed ``water [B, 3]`` with the believed ``force_scale [B, 2]``
        (None: the model's own), plus ``spin_weight`` times the squared spin (rad per cycle) it
        leaves the body with."""
        return cycle_evaluator(self.model, self.water, self.sim, obs.problem, obs.state, Current.constant(water),
                               t0=obs.t0, step_fn=self.verify_step, weights=self.planner.weights,
                               band=self.planner.return_band * self.model.body_length,
                               end_cost=self._spin_cost if self.cfg.spin_weight else None, force_scale=force_scale)

    def _spin_cost(self, final: State) -> torch.Tensor:
        """``spin_weight`` times the squared spin (rad per cycle) cycles leave bodies with. ``[n]``."""
        spin = body_spin(self.model, final, cycle_time=self.cycle_time)
        return self.cfg.spin_weight * (spin * spin).sum(-1)

    def _bounds(self) -> tuple[torch.Tensor, torch.Tensor]:
        from .search import gene_bounds

        return gene_bounds(self.bounds, self.model.n_groups, dtype=self.model.dtype, device=self.model.device)

    def _within_bounds(self, genes: torch.Tensor) -> torch.Tensor:
        """``genes [..., 2K]`` clamped to the scene's stroke bounds."""
        low, high = self._bounds()
        return torch.minimum(torch.maximum(genes, low), high)

    def _with_runners_up(self, parts: list[torch.Tensor], neighbours: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        """The candidates ``parts`` (each ``[B, n_i, K, 2]``) and, with ``runners_up``, the nearest
        entry's (key ``idx[:, 0]``) runners-up after them, a missing one replaced by the nearest
        neighbour's strokes (``neighbours [B, k, K, 2]``): ``[B, n, K, 2]``."""
        if self.cfg.runners_up:
            runners = self.index.runners_up[idx[:, 0]]  # [B, R, K, 2]
            parts = [*parts, torch.where(torch.isfinite(runners), runners, neighbours[:, :1])]
        return torch.cat(parts, 1)

    def _coverage(self, obs: Observation, believed: Believed, ctx: torch.Tensor, idx: torch.Tensor,
                  dist: torch.Tensor, penalty: torch.Tensor | None,
                  first: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """How well the library covers each agent's situation (:mod:`controllers.confidence`): the
        ratios ``[B, 5]``, the escalated search's budget ``[B]`` (rollouts, 0: covered) and the
        look-ahead's rollouts ``[B]`` of the context ``ctx [B, D]`` in the believed water, the keys
        found ``idx, dist [B, k]``, the verified ``penalty [B]`` (None: not verified) of the
        choice's first cycle ``first [B, K, 2]``. Where the current is past its threshold and the
        choice was verified, ``confidence.lookahead`` cycles are predicted from the belief and the
        ``current`` ratio is theirs (:func:`~controllers.confidence.lookahead_ratio`)."""
        conf, water = self.cfg.confidence, believed.water
        spin = ctx[:, block_slices()["spin"]].norm(dim=-1)
        off = (obs.state.x - obs.problem.p0).norm(dim=-1) / self.model.body_length
        entry = entry_reference(conf, self.entry_penalty[self.index.entry[idx]], dist)  # the k neighbours'
        r = ratios(conf, self.reference, distance=dist[:, 0], penalty=penalty, entry_penalty=entry,
                   path_distance=off, spin=spin, current=water)
        checked = torch.zeros(r.shape[0], dtype=torch.float64)
        fast = torch.nonzero(r[:, SIGNALS.index("current")] > 1)[:, 0].cpu()
        if conf.lookahead >= 2 and penalty is not None and len(fast):
            ahead, spent = self._lookahead(obs, believed, first, fast)
            r[fast.to(r.device), SIGNALS.index("current")] = ahead.to(r)
            checked[fast] = float(spent)
        return r, budget(shortfall(r), self.cfg.fallback, conf, POPULATION).cpu(), checked

    def _lookahead(self, obs: Observation, believed: Believed, first: torch.Tensor,
                   rows: torch.Tensor) -> tuple[torch.Tensor, int]:
        """The ``current`` ratio ``[n]`` of the agents ``rows`` from the ``confidence.lookahead``
        cycles predicted after their choices' first cycles ``first [B, K, 2]``
        (:func:`~controllers.sequences.chained_prediction`, from the believed mean), and the
        rollouts it cost an agent. Each predicted cycle is the best of the candidates verification
        weighs at its start (:meth:`_verified_candidates`: the blend, the k neighbours, the
        nearest entry's runners-up) and the strokes of the cycle before, which verification does
        not weigh at one cycle: an optimistic extra (a lookup's strokes alone can be far worse
        than the verified choice, and the signal would read a shortfall the controller does not
        have; with the strokes before it escalated less and held coverage.yaml, measured)."""
        sub, on = observation_rows(obs, rows.tolist()), rows.to(believed.water.device)
        scale = believed.force_scale
        settings = self._score_settings()
        pred = chained_prediction(self.model, self.water, self.sim, first[on], self.cfg.confidence.lookahead,
                                  problem=sub.problem, start=sub.state, current=believed.water[on],
                                  force_scale=None if scale is None else scale[on], t0=obs.t0,
                                  step_fn=self.verify_step, query=self._verified_candidates,
                                  weights=settings["weights"], band=settings["band"], end_cost=settings["end_cost"],
                                  repeat=True)
        return lookahead_ratio(self.cfg.confidence, penalty=pred["penalty"],
                               entry_penalty=self.entry_penalty[self.index.entry[pred["key"]]],
                               path_distance=pred["distance"] / self.model.body_length), pred["rollouts"]

    def _verified_candidates(self, ctx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The nearest key ``[M]`` of ``ctx [M, D]`` and the candidates verification would weigh
        there ``[M, k + 1 (+ R), K, 2]``: the k neighbours' strokes, their blend and (with
        ``runners_up``) the nearest entry's runners-up."""
        cfg = self.cfg
        idx, dist = self.index.query(ctx, cfg.k)
        neighbours = self.index.strokes[idx]
        cands = self._with_runners_up([neighbours, BLENDS[cfg.blend](neighbours, dist)[:, None]], neighbours, idx)
        M, m, K = cands.shape[:3]  # within the scene's bounds, as verified
        return idx[:, 0], self._within_bounds(cands.reshape(M, m, 2 * K)).view(cands.shape)

    def _mean_evaluator(self, obs: Observation, water: torch.Tensor, force_scale: torch.Tensor | None,
                        tail: int = 0):
        """The objective of escalation and refine from the believed mean: :meth:`_evaluator` at
        one cycle (with a ``tail`` of cycles: :meth:`_tail_evaluator`); over a horizon the
        sequence score of ``genes [B, n, H 2K]`` (as verified)."""
        if self.cfg.horizon == 1:
            return self._tail_evaluator(obs, water, force_scale, tail) if tail else self._evaluator(obs, water,
                                                                                                   force_scale)
        return lambda genes: self._mean_sequence_scores(obs, water, force_scale, genes)[0]

    def _tail_evaluator(self, obs: Observation, water: torch.Tensor, force_scale: torch.Tensor | None, tail: int):
        """``evaluate(genes [B, n, 2K]) -> [B, n]``: each candidate's cycle and the ``tail`` cycles
        the lookups would swim after it (:func:`~controllers.sequences.chained_prediction`: the
        nearest key of each predicted end, from the believed mean), the sum of their eq. (13)
        plus spin costs; inf where one diverged. A candidate costs ``1 + tail`` rollouts. A
        choice that scores well for its own cycle but leaves the body where the library's strokes
        do badly (across the path, in a strong current) scores badly here."""
        B, K, settings = len(obs.rows), self.model.n_groups, self._score_settings()

        def evaluate(genes: torch.Tensor) -> torch.Tensor:
            n = genes.shape[1]
            rows = torch.arange(B, device=genes.device).repeat_interleave(n)
            rep = lambda t: t.repeat_interleave(n, 0)  # noqa: E731
            pred = chained_prediction(self.model, self.water, self.sim, genes.reshape(B * n, K, 2), 1 + tail,
                                      problem=problem_rows(obs.problem, rows),
                                      start=State(*(rep(t) for t in obs.state.astuple())), current=rep(water),
                                      force_scale=None if force_scale is None else rep(force_scale), t0=obs.t0,
                                      step_fn=self.verify_step, query=self._nearest_key, weights=settings["weights"],
                                      band=settings["band"], end_cost=settings["end_cost"])
            e = pred["first"] + pred["penalty"].sum(1)
            return torch.where(torch.isfinite(e), e, torch.full_like(e, float("inf"))).view(B, n)

        return evaluate

    def _escalate(self, obs: Observation, believed: Believed, ctx: torch.Tensor, idx: torch.Tensor,
                  dist: torch.Tensor, strokes: torch.Tensor, penalty: torch.Tensor | None,
                  first: torch.Tensor | None = None):
        """Where the library falls short (:meth:`_coverage`), a warm-started search of the budget
        the shortfall gives, from the believed mean, started from the choice scored there (the
        verified ``penalty`` may be a mean over belief draws, None where nothing was verified);
        agents with the same budget search as one batch. The strokes ``[B, K, 2]`` and penalties
        ``[B]`` after it (None where some agent's choice is still not evaluated) and the record
        fields (with each agent's ``escalation_rollouts``). Over a horizon ``strokes`` is the
        sequence ``[B, H, K, 2]``, searched whole, and ``first`` the verified first cycle's
        penalty ``[B]``, which the coverage ratios compare with the library's (one cycle's)."""
        water, scale = believed.water, believed.force_scale
        r, need, checked = self._coverage(obs, believed, ctx, idx, dist, penalty if first is None else first,
                                          strokes if first is None else strokes[:, 0])
        B = strokes.shape[0]
        spent = torch.zeros(B, dtype=torch.float64)
        strokes = strokes.clone()
        found = strokes.new_zeros(B) if penalty is None else penalty.clone()
        known = torch.full((B,), penalty is not None)
        tail = self.cfg.fallback_tail if self.cfg.horizon == 1 else 0
        per = self.cfg.horizon + tail  # rollouts a candidate costs
        for n in sorted(set(need.tolist()) - {0}):
            rows = torch.nonzero(need == n)[:, 0]
            sub, on = observation_rows(obs, rows.tolist()), rows.to(water.device)
            sub_scale = None if scale is None else scale[on]
            evaluate = self._mean_evaluator(sub, water[on], sub_scale, tail)
            start = evaluate(strokes[rows].reshape(len(rows), 1, -1))[:, 0]
            chosen, e, used = self._warm_search(sub, strokes[rows], start, evaluate, n, self.cfg.fallback_sigma,
                                                POPULATION, per=per)
            if tail:  # the choice's own cycle, as the verified penalty reads: one rollout more
                e = self._evaluator(sub, water[on], sub_scale)(chosen.reshape(len(rows), 1, -1))[:, 0]
            spent[rows] = float(used + per + (1 if tail else 0))  # the start's score: per rollouts
            strokes[rows], found[rows], known[rows] = chosen, e.to(found.dtype), True
        record = {"coverage_ratio": r, "escalated": (need > 0).to(torch.float64), "escalation_rollouts": spent,
                  "lookahead_rollouts": checked}
        return strokes, found if bool(known.all()) else None, record

    def _refine(self, obs: Observation, believed: Believed, strokes: torch.Tensor, penalty: torch.Tensor | None):
        """``refine`` rollouts of a warm-started search from the believed mean, step
        ``refine_sigma``, its mean at the choice ``strokes [B, K, 2]``: the strokes and penalties
        ``[B]`` after it and the rollouts spent per agent. ``penalty``: the choice's; where it is
        None (not evaluated) or not finite for some agent (a diverged rollout), the choice is
        scored here first, one rollout more (H over a horizon, where ``strokes`` is the sequence
        ``[B, H, K, 2]``)."""
        B = strokes.shape[0]
        evaluate = self._mean_evaluator(obs, believed.water, believed.force_scale)
        known = penalty is not None and bool(torch.isfinite(penalty).all())
        start = penalty if known else evaluate(strokes.reshape(B, 1, -1))[:, 0]
        chosen, e, used = self._warm_search(obs, strokes, start, evaluate, self.cfg.refine, self.cfg.refine_sigma,
                                            REFINE_POPULATION)
        return chosen, e, used + (0 if known else self.cfg.horizon)

    def _warm_search(self, obs: Observation, strokes: torch.Tensor, start: torch.Tensor, evaluate, rollouts: int,
                     sigma: float, population: int, per: int | None = None) -> tuple[torch.Tensor, torch.Tensor, int]:
        """A CMA-ES of about ``rollouts`` rollouts (generations of up to ``population``
        candidates), its mean at ``strokes [B, K, 2]`` whose penalty is ``start [B]``, first step
        ``sigma``, scored by ``evaluate``: the better of its best and the start (``strokes [B, K,
        2]``, ``penalty [B]``) and the rollouts it spent per agent. Over a horizon ``strokes`` is
        a sequence ``[B, H, K, 2]`` (16 H numbers searched); a candidate counts H rollouts, so
        ``rollouts`` buys ``rollouts // H`` candidates (``rollouts // per`` where a candidate costs
        ``per``: the escalation's tail)."""
        from .base import Streams, minimize

        B, H = strokes.shape[0], strokes[0].numel() // (2 * self.model.n_groups)
        K = H * self.model.n_groups  # the stroke pairs searched
        per = per or H
        candidates = rollouts // per
        pop = max(MIN_GENERATION, min(population, candidates))
        gens = max(1, candidates // pop)
        ocfg = OptimizerConfig(method="cmaes", bounds_a=self.bounds.bounds_a, bounds_b=self.bounds.bounds_b,
                               cmaes=CMAESConfig(population=pop, generations=gens, sigma0=sigma))
        opt = make_optimizer(ocfg, K, B, Streams([self.generators[r] for r in obs.rows], B), dtype=self.model.dtype,
                             device=self.model.device, init=strokes.reshape(B, 1, 2 * K))
        minimize(opt, evaluate)
        better = opt.best_penalty < start
        chosen = torch.where(better[:, None], opt.best_x, strokes.reshape(B, 2 * K)).view(strokes.shape)
        return chosen, torch.minimum(opt.best_penalty, start), opt.evaluations // B * per
