"""The search controller: each cycle's strokes found by an optimiser (MGG GA or CMA-ES, MODEL.md
section 5), every population evaluated as one batched rollout from the agents' current states in
the water they are told. It is the only controller that may be told the true current (the swim's
``tell_current``); a warm start (``init``) lets a caller seed each search, e.g. from a library.

With ``planner.horizon: H >= 2`` a search optimises a sequence of H cycles' strokes (16 H
numbers), scored by :func:`~controllers.cycle.sequence_penalty` (each cycle's eq. (13) plus a
terminal term at the horizon's end), and swims the first cycle; ``H = 1`` is the paper's greedy
search, bit for bit. A candidate of H cycles counts H rollouts.
"""
from __future__ import annotations

from typing import Callable

import torch

from torchagent.config import OptimizerConfig
from torchagent.rollout import Current, State, rollout, step_for
from torchagent.scene import World

from .base import Optimizer, Streams, minimize
from .cmaes import CMAES
from .cycle import CycleProblem, penalty_of, problem_rows, sequence_penalty
from .ga import MGG, in_flight
from .swim import Choice, Observation, check_together

OPTIMIZERS = {"mgg": MGG, "cmaes": CMAES}  # the names are torchagent.config.OPTIMIZER_SECTIONS'


def gene_bounds(cfg: OptimizerConfig, K: int, *, dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    """``[2K]`` bounds, genes ordered ``a_1, b_1, ..., a_K, b_K``."""
    low = torch.tensor([cfg.bounds_a[0], cfg.bounds_b[0]] * K, dtype=dtype, device=device)
    high = torch.tensor([cfg.bounds_a[1], cfg.bounds_b[1]] * K, dtype=dtype, device=device)
    return low, high


def make_optimizer(cfg: OptimizerConfig, K: int, problems: int, generator, *, dtype, device,
                   init: torch.Tensor | None = None, keep: int = 4) -> Optimizer:
    """The optimiser ``cfg.method`` with its own section's settings. ``init: [S, n, 2K]`` warm start."""
    low, high = gene_bounds(cfg, K, dtype=dtype, device=device)
    return OPTIMIZERS[cfg.method].from_config(low, high, problems, generator=generator, cfg=cfg.settings,
                                              init=init, keep=keep)


def search_batch(cfg: OptimizerConfig, problems: int) -> int:
    """Candidates per regular ask, all problems together (what a compiled step is made for)."""
    s = cfg.settings
    if cfg.method == "mgg":
        return problems * s.families * s.children * in_flight(s.population, s.families, s.lookahead, problems)
    return problems * s.population


def cycle_evaluator(model, water, sim, problem: CycleProblem, start: State, current: Current, *, t0: float = 0.0,
                    step_fn=None, weights=(0.3, 0.3, 0.1, 0.3), band: float = 0.0,
                    end_cost: Callable[[State], torch.Tensor] | None = None, force_scale: torch.Tensor | None = None):
    """``evaluate(genes [S, n, 2K], step=None) -> penalty [S, n]``: every candidate's cycle as
    one batched rollout from its scene's ``start`` (rows of ``start``, ``current`` and ``problem``
    are scenes), with ``step`` (None: ``step_fn``; :func:`~controllers.base.minimize` gives each
    ask the step that takes it). ``end_cost(final) -> [S*n]``,
    if given, is added to eq. (13): a cost of the state each candidate's cycle ends in.
    ``force_scale: [S]`` multiplies each scene's water forces (None: 1); ``[S, 2]`` with the lift's
    own factor after it."""
    K = model.n_groups

    def evaluate(genes: torch.Tensor, step=None) -> torch.Tensor:
        A, n, _ = genes.shape
        strokes = genes.reshape(A * n, 1, K, 2)
        st = State(*(t.repeat_interleave(n, 0) for t in start.astuple()))
        cur = current.repeat_interleave(n)
        scale = None if force_scale is None else force_scale.repeat_interleave(n, 0)
        final = rollout(model, water, strokes, st, cur, sim=sim, t0=t0, step_fn=step or step_fn, record=False,
                        force_scale=scale).final()
        e = penalty_of(problem, final, model.axis, weights, n, band)
        return (e if end_cost is None else e + end_cost(final)).view(A, n)

    return evaluate


def sequence_evaluator(model, water, sim, problem: CycleProblem, start: State, current: Current, *, horizon: int,
                       terminal: tuple[float, float], t0: float = 0.0, step_fn=None,
                       weights=(0.3, 0.3, 0.1, 0.3), band: float = 0.0):
    """``evaluate(genes [S, n, 2K H], step=None) -> score [S, n]``: as :func:`cycle_evaluator`, for
    sequences of ``horizon`` cycles (genes cycle-major) rolled out as one batch and scored by
    :func:`~controllers.cycle.sequence_penalty` with the ``terminal`` weights."""
    K, N = model.n_groups, sim.steps_per_cycle

    def evaluate(genes: torch.Tensor, step=None) -> torch.Tensor:
        A, n, _ = genes.shape
        st = State(*(t.repeat_interleave(n, 0) for t in start.astuple()))
        traj = rollout(model, water, genes.reshape(A * n, horizon, K, 2), st, current.repeat_interleave(n), sim=sim,
                       t0=t0, step_fn=step or step_fn)
        rows = problem_rows(problem, torch.arange(A, device=genes.device).repeat_interleave(n))
        e = sequence_penalty(rows, traj.x[:, ::N], traj.q[:, ::N], model.axis, weights, terminal, band)
        return e.view(A, n)

    return evaluate


class SearchController:
    """Search every cycle (see the module docstring).

    ``seed`` overrides every scene's own ``seed``; each scene's search draws from its own
    generator, so its result does not depend on the scenes batched with it. ``optimizer``
    overrides the scenes' optimizer section. ``init(obs) -> [B, n, 2K] | None`` warm-starts each
    search. ``progress(event, info)`` gets ``"search_start"`` (``budget``) and ``"search"`` (after
    every ask/tell: ``best`` per agent, ``asks``, ``budget``). ``keep`` candidates are archived:
    ``Choice.info`` holds ``penalty [B]`` (the search's best), ``runners_up [B, keep-1, K, 2]``
    and ``runner_penalty [B, keep-1]``; ``Choice.record`` the best-penalty ``history [B, asks]``.
    ``batch``: the search batch to make a compiled step for (default: these worlds' own), so that
    callers with batches of several sizes (a library build's last, smaller shard) compile one kind.

    ``backend``: the step backend (:mod:`torchagent.backends`; None: the scenes' ``sim.backend``).
    ``background``: where that is the compiled step, it compiles in another process while the
    first cycle's search runs with the eager step, and every later cycle runs compiled
    (:meth:`~torchagent.backends.CompiledStep.in_background`).
    """

    def __init__(self, worlds: list[World] | World, *, seed: int | None = None, backend: str | None = None,
                 background: bool = False, optimizer: OptimizerConfig | None = None,
                 init: Callable[[Observation], torch.Tensor | None] | None = None,
                 progress: Callable[[str, dict], None] | None = None, keep: int = 4, batch: int | None = None):
        worlds = [worlds] if isinstance(worlds, World) else list(worlds)
        check_together(worlds)
        w0 = worlds[0]
        self.model, self.water, self.sim = w0.model, w0.water, w0.sim
        self.cfg = optimizer or w0.scene.optimizer
        self.planner = w0.scene.planner
        self.generators = [torch.Generator().manual_seed(w.scene.seed if seed is None else seed) for w in worlds]
        self.init, self.progress, self.keep = init, progress, keep
        batch = batch or search_batch(self.cfg, len(worlds))
        self.step = step_for(self.model, self.water, self.sim, backend or w0.scene.sim.backend, batch,
                             background=background)

    @property
    def build(self) -> dict:
        """What makes this controller's choices: its step's build (:attr:`~torchagent.backends.Step.build`)."""
        return self.step.build

    def choose(self, obs: Observation) -> Choice:
        if obs.told is None:
            raise ValueError("the search controller searches in the water it is told: swim(..., tell_current=True)")
        with self.step.search() as step:
            return self._search(obs, step)

    def _search(self, obs: Observation, step) -> Choice:
        model, B, K, H = self.model, len(obs.rows), self.model.n_groups, self.planner.horizon
        streams = Streams([self.generators[r] for r in obs.rows], B)
        init = self.init(obs) if self.init is not None else None
        if init is not None and H > 1 and init.shape[-1] == 2 * K:  # a cycle's warm start: held over the horizon
            init = init.repeat(1, 1, H)
        opt = make_optimizer(self.cfg, K * H, B, streams, dtype=model.dtype, device=model.device, init=init,
                             keep=self.keep)
        if self.progress:
            self.progress("search_start", {"cycle": obs.cycle, "budget": opt.budget})
        told = None if self.progress is None else lambda o: self.progress(
            "search", {"cycle": obs.cycle, "best": o.best_penalty, "asks": o.asks, "budget": o.budget})
        minimize(opt, self._evaluator(obs, step), told, step=step)
        runners, runner_penalty = opt.runners_up
        record = {"history": torch.stack(opt.history, 1)}
        if H > 1:  # the sequence the first cycle of which is swum
            record["sequence"] = opt.best_x.view(B, H, K, 2)
        return Choice(opt.best_x.view(B, H, K, 2)[:, 0], record=record,
                      info={"penalty": opt.best_penalty, "runners_up": runners.view(B, -1, H, K, 2)[:, :, 0],
                            "runner_penalty": runner_penalty,
                            "rollouts": torch.full((B,), opt.evaluations // B * H)})

    def _evaluator(self, obs: Observation, step):
        """The search's objective: one cycle's eq. (13), or a sequence's score over the horizon."""
        args = (self.model, self.water, self.sim, obs.problem, obs.state, obs.told)
        kw = dict(t0=obs.t0, step_fn=step, weights=self.planner.weights,
                  band=self.planner.return_band * self.model.body_length)
        if self.planner.horizon == 1:
            return cycle_evaluator(*args, **kw)
        return sequence_evaluator(*args, horizon=self.planner.horizon, terminal=self.planner.terminal_weights, **kw)
