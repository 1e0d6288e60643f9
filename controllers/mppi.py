"""MPPI over stroke cycles: model-predictive path-integral control (Williams et al. 2017) with
one stroke cycle as its time step (docs/mppi.md).

One MPPI "time step" is one cycle's 2K stroke numbers (MODEL.md section 2), in the unit box
``[0, 1]^2K`` mapped onto the optimiser's bounds; the horizon is ``H`` cycles, a control sequence
``U: [H, 2K]``. Every cycle, per agent:

1. **believe** as the adaptive controller does (:class:`FilterTracker`, the filter of
   :mod:`controllers.estimator`): reset on a new swim, predict + update from the cycle just
   swum, the current pinned where ``know_current`` tells it; the state, current and force
   scales believed are what every rollout starts from and swims in;
2. **shift** the previous mean sequence by a cycle (the last cycle held), the box's centre on a
   new swim;
3. ``iterations`` times: **sample** ``samples`` sequences ``V = clip(U + sigma eps)``,
   ``eps ~ N(0, I)`` (:func:`sample_sequences`); **score** each by the horizon's sequence score
   (:func:`controllers.cycle.sequence_penalty`: each cycle's eq. (13) from where the one before
   ended plus the terminal term), all of them one batched rollout; **weight** them
   ``w = exp(-(S - min S) / lambda) / sum`` (:func:`path_integral_weights`) and move the mean to
   ``U = sum w V`` (:func:`update_mean`);
4. swim the mean's first cycle.

A cycle costs ``iterations x samples x H`` rollouts (an H-cycle sample counts H) plus the
filter's prediction. Each scene draws from its own generator (its ``seed``, or ``seed``), so a
seed repeats a swim bit for bit and a scene's swim does not depend on the scenes batched with it.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import torch

from torchagent.observation import velocities
from torchagent.reading import Section, apply_override, parse_section, setting
from torchagent.rollout import State, step_for
from torchagent.scene import World

from .cycle import CycleProblem, problem_rows, shifted_problem
from .estimator import Belief, BeliefConfig
from .sequences import sequence_scores
from .swim import Choice, Observation, check_together

SOURCE = "--mppi"  # where settings come from, as errors name it


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI's settings (``--mppi KEY=VALUE``; docs/mppi.md, "Settings")."""

    samples: int = setting(64, lo=1, hi=100_000)  # sequences sampled an iteration, each of `horizon` cycles
    iterations: int = setting(2, lo=1, hi=100)  # sample-weight-update rounds a cycle
    temperature: float = setting(0.01, lo=0.0, lo_open=True, hi=1e6)  # lambda: the weights' temperature
    sigma: float = setting(0.3, lo=0.0, lo_open=True, hi=1.0)  # the noise's standard deviation, unit box
    horizon: int = setting(2, lo=1, hi=8)  # cycles a sequence looks ahead; the first is swum

    @property
    def rollouts(self) -> int:
        """Rollouts a cycle's MPPI spends per agent (an H-cycle sample counts H)."""
        return self.samples * self.horizon * self.iterations

    def check(self, source: str = SOURCE) -> "MPPIConfig":
        """These settings against their bounds (the one place they are checked): a
        :class:`ConfigError` naming the key, else ``self``."""
        parse_section(MPPIConfig, Section(dataclasses.asdict(self), source))
        return self


def mppi_config(items: Sequence[str] = (), source: str = SOURCE) -> MPPIConfig:
    """The settings of ``items``, each ``KEY=VALUE`` (``samples=256``), over the defaults."""
    data: dict = {}
    for item in items:
        apply_override(data, item, source)
    return parse_section(MPPIConfig, Section(data, source))


# ------------------------------------------------------------------------------------------ the update


def sample_sequences(mean: torch.Tensor, sigma: float, n: int, generators: Sequence[torch.Generator]) -> torch.Tensor:
    """``n`` sequences per agent around ``mean: [B, H, D]`` (unit box): ``clip(U + sigma eps, 0, 1)``,
    ``eps`` standard normal from each agent's own generator. -> ``[B, n, H, D]``."""
    B, H, D = mean.shape
    eps = torch.stack([torch.randn(n, H, D, generator=g, dtype=torch.float64) for g in generators])
    return (mean[:, None] + sigma * eps.to(mean)).clamp(0.0, 1.0)


def path_integral_weights(cost: torch.Tensor, temperature: float) -> torch.Tensor:
    """``w = exp(-(S - min S) / lambda)`` normalised per agent, ``cost: [B, n]`` -> ``[B, n]``; a
    non-finite cost weighs 0, and an agent with no finite cost gets all-zero weights."""
    finite = torch.isfinite(cost)
    low = torch.where(finite, cost, torch.full_like(cost, float("inf"))).min(1, keepdim=True).values
    w = torch.where(finite, torch.exp(-(cost - low.where(torch.isfinite(low), torch.zeros_like(low))) / temperature),
                    torch.zeros_like(cost))
    total = w.sum(1, keepdim=True)
    return torch.where(total > 0, w / total.clamp_min(1e-300), torch.zeros_like(w))


def update_mean(mean: torch.Tensor, V: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """The path-integral mean ``U = sum_j w_j V_j`` of ``V: [B, n, H, D]`` weighted ``w: [B, n]``;
    an agent whose weights are all zero keeps ``mean: [B, H, D]``."""
    new = (w[..., None, None] * V).sum(1)
    return torch.where((w.sum(1) > 0)[:, None, None], new, mean)


def shift(mean: torch.Tensor) -> torch.Tensor:
    """The sequence ``[B, H, D]`` a cycle later: its first cycle dropped, its last held."""
    return torch.cat([mean[:, 1:], mean[:, -1:]], 1)


def mppi_iterations(mean: torch.Tensor, cost: Callable[[torch.Tensor], torch.Tensor], cfg: MPPIConfig,
                    generators: Sequence[torch.Generator]) -> tuple[torch.Tensor, torch.Tensor]:
    """``cfg.iterations`` rounds of sample, score (``cost(V [B, n, H, D]) -> [B, n]``), weight and
    update from ``mean: [B, H, D]``. -> ``(mean [B, H, D], the last round's best cost [B])``."""
    best = torch.full(mean.shape[:1], float("inf"), dtype=torch.float64)
    for _ in range(cfg.iterations):
        V = sample_sequences(mean, cfg.sigma, cfg.samples, generators)
        S = cost(V)
        mean = update_mean(mean, V, path_integral_weights(S, cfg.temperature))
        best = S.min(1).values.double().cpu()
    return mean, best


# ------------------------------------------------------------------------------------------ the belief


class FilterTracker:
    """The adaptive controller's belief (:class:`~controllers.estimator.Belief` at its
    :class:`BeliefConfig`), kept for a controller's ``n`` scenes and moved on a cycle at a time
    as :class:`~controllers.adaptive.AdaptiveController` moves it."""

    def __init__(self, worlds: list[World], cfg: BeliefConfig, *, know_current: bool, backend: str):
        w0 = worlds[0]
        self.model, self.know_current = w0.model, know_current
        sensors = torch.stack([cfg.sensor_sd(w.scene.observation_noise) for w in worlds])
        self.step = step_for(w0.model, w0.water, w0.sim, backend, len(worlds) * cfg.runs)
        self.belief = Belief(w0.model, w0.water, w0.sim, len(worlds), cfg, sensors, step_fn=self.step)

    def believe(self, obs: Observation) -> tuple[Observation, torch.Tensor, torch.Tensor, int, dict]:
        """The belief at this cycle start: ``obs`` with the believed state (and its problem),
        the believed current ``[B, 3]``, force scales ``[B, 2]``, rollouts spent per agent and the
        record fields (the adaptive controller's names)."""
        rows = torch.tensor(obs.rows, device=self.model.device)
        b, spent = self.belief, 0
        if obs.cycle == 0 or obs.previous is None:  # a new swim: still water, the state as observed
            b.reset(rows, obs.state)
        else:
            if self.know_current:
                b.pin_current(rows, self._told(obs, obs.previous.t0))
            predicted, F, spent = b.predict(rows, obs.previous.strokes.to(self.model.dtype), obs.previous.t0)
            b.update(rows, predicted, F, obs.state)
        if self.know_current:
            b.pin_current(rows, self._told(obs, obs.t0))
        state, current, forces, _ = b.rows(rows)
        c_std, s_std, l_std = b.std(rows)
        v, w = velocities(self.model, state)
        record = {"current_estimate": current, "current_change": b.changed[rows.cpu()].to(current.dtype),
                  "current_std": c_std, "force_scale_estimate": forces[:, 0], "force_scale_std": s_std,
                  "lift_factor_estimate": forces[:, 1], "lift_factor_std": l_std,
                  "believed_position": state.x, "believed_orientation": state.q, "believed_velocity": v,
                  "believed_spin": w}
        obs = replace(obs, state=state, problem=shifted_problem(obs.problem, state.x))
        return obs, current, forces, spent, record

    def _told(self, obs: Observation, t: float) -> torch.Tensor:
        """The current the swim tells at the agents' centres at time ``t``. ``[B, 3]``."""
        if obs.told is None:
            raise ValueError("know_current needs the swim to tell the current: swim(..., tell_current=True)")
        at = torch.tensor([t], dtype=self.model.dtype, device=self.model.device)
        return obs.told.velocity_at(obs.state.x[:, None], at)[:, 0].to(self.model.dtype)


# ------------------------------------------------------------------------------------------ the controller


def box(optimizer, K: int, *, dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    """The stroke bounds ``(low [2K], high [2K])`` the unit box maps onto (the optimizer section's)."""
    from .search import gene_bounds

    return gene_bounds(optimizer, K, dtype=dtype, device=device)


def believed_sequence_cost(model, water, sim, problem: CycleProblem, start: State, current: torch.Tensor,
                           forces: torch.Tensor, *, low: torch.Tensor, high: torch.Tensor, t0: float, step_fn,
                           weights, terminal, band: float) -> Callable[[torch.Tensor], torch.Tensor]:
    """``cost(V [B, n, H, 2K] unit box) -> [B, n]``: the sequence score (eq. (13) per cycle plus the
    terminal term, :func:`~controllers.cycle.sequence_penalty`) of every sample rolled out as one
    batch from its agent's believed ``start [B]`` in its believed ``current [B, 3]`` with its
    ``forces [B, 2]``."""
    def cost(V: torch.Tensor) -> torch.Tensor:
        B, n, H, _ = V.shape
        genes = low + V.to(model.dtype) * (high - low)  # [B, n, H, 2K]
        rep = lambda t: t.repeat_interleave(n, 0)  # noqa: E731
        rows = problem_rows(problem, torch.arange(B, device=V.device).repeat_interleave(n))
        score, _ = sequence_scores(model, water, sim, rows, State(*(rep(t) for t in start.astuple())), rep(current),
                                   genes.reshape(B * n, -1), force_scale=rep(forces), t0=t0, step_fn=step_fn,
                                   weights=weights, terminal=terminal, band=band)
        return score.view(B, n)

    return cost


class MPPIController:
    """MPPI over stroke cycles (see the module docstring). ``seed`` overrides every scene's
    ``seed``; ``know_current`` pins the filter's current to the one the swim tells
    (``swim(..., tell_current=True)``). ``Choice.record``: the belief's fields (as the adaptive
    controller's), ``sequence [H, K, 2]`` (the mean swum from), ``rollouts`` and
    ``controller_ms``; ``Choice.info["penalty"]`` the last round's best sequence score."""

    def __init__(self, worlds: list[World] | World, *, config: MPPIConfig = MPPIConfig(),
                 belief: BeliefConfig = BeliefConfig(), know_current: bool = False, backend: str | None = None,
                 seed: int | None = None):
        worlds = [worlds] if isinstance(worlds, World) else list(worlds)
        check_together(worlds)
        self.cfg = config.check()
        w0 = worlds[0]
        self.model, self.water, self.sim, self.planner = w0.model, w0.water, w0.sim, w0.scene.planner
        backend = backend or w0.scene.sim.backend
        self.generators = [torch.Generator().manual_seed(w.scene.seed if seed is None else seed) for w in worlds]
        self.step = step_for(self.model, self.water, self.sim, backend, len(worlds) * config.samples)
        self.tracker = FilterTracker(worlds, belief, know_current=know_current, backend=backend)
        K = self.model.n_groups
        self.low, self.high = box(w0.scene.optimizer, K, dtype=self.model.dtype, device=self.model.device)
        self.mean = torch.full((len(worlds), config.horizon, 2 * K), 0.5, dtype=torch.float64)  # unit box

    @property
    def build(self) -> dict:
        """What makes this controller's choices: its step's build."""
        return self.step.build

    def choose(self, obs: Observation) -> Choice:
        t_start = time.perf_counter()
        B, K, H = len(obs.rows), self.model.n_groups, self.cfg.horizon
        obs, current, forces, spent, record = self.tracker.believe(obs)
        rows = torch.tensor(obs.rows)
        start = torch.full((B, H, 2 * K), 0.5, dtype=torch.float64) if obs.cycle == 0 else shift(self.mean[rows])
        cost = believed_sequence_cost(
            self.model, self.water, self.sim, obs.problem, obs.state, current, forces, low=self.low, high=self.high,
            t0=obs.t0, step_fn=self.step, weights=self.planner.weights, terminal=self.planner.terminal_weights,
            band=self.planner.return_band * self.model.body_length)
        mean, best = mppi_iterations(start, cost, self.cfg, [self.generators[r] for r in obs.rows])
        self.mean[rows] = mean
        sequence = (self.low + mean.to(self.model.dtype) * (self.high - self.low)).view(B, H, K, 2)
        ms = (time.perf_counter() - t_start) * 1000
        record |= {"sequence": sequence, "rollouts": torch.full((B,), float(spent + self.cfg.rollouts)),
                   "controller_ms": torch.full((B,), ms / B)}
        return Choice(sequence[:, 0], record=record, info={"penalty": best})
