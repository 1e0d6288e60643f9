"""What the adaptive controller believes at a cycle's start, one object per estimator
(``AdaptiveConfig.estimator``, :data:`ESTIMATORS`), each answering the same calls:

- :meth:`believe` ``(obs) -> Believed``: the observation with the believed state, the believed
  current ``[B, 3]``, whether a sudden change was seen ``[B]``, the rollouts it spent, the run
  file's fields it adds and the believed force scale ``[B, 2]`` (None: the model's own);
- :meth:`draws` ``(robust)``: how many draws of the belief a candidate is verified from, and
  :meth:`samples` the draws.

:class:`FilterEstimator` is the Kalman filter of :mod:`controllers.estimator` (``filter``, and
``force-scale`` with the lift factor held at 1); :class:`LastCycleEstimator` senses the current
alone from the previous cycle, the observation taken as exact (:mod:`controllers.sensing`). Both
start a new swim (:func:`new_swim`) from still water and the state as observed, and with
``know_current`` read the current the swim tells (:func:`told_current`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from torchagent.observation import velocities

from .cycle import shifted_problem
from .estimator import Belief
from .sensing import ITERATION_RUNS, estimate_current
from .swim import Observation


@dataclass(frozen=True)
class Believed:
    """One cycle start's belief of a batch of ``B`` agents (:meth:`FilterEstimator.believe`)."""

    obs: Observation  # the observation, its state replaced by the believed one (and its cycle problem)
    water: torch.Tensor  # [B, 3] the believed current, m/s, world
    changed: torch.Tensor  # [B] bool: a sudden change was seen
    spent: int  # rollouts per agent the belief took
    record: dict  # the run file's per-cycle fields it adds, each [B, ...]
    force_scale: torch.Tensor | None  # [B, 2] the believed force scale and lift factor; None: the model's own


def new_swim(obs: Observation) -> bool:
    """Whether ``obs`` starts a swim: nothing was seen before it, so the belief starts again."""
    return obs.cycle == 0 or obs.previous is None


def told_current(model, obs: Observation, t: float) -> torch.Tensor:
    """The current ``[B, 3]`` the swim tells at time ``t`` (in a field: the water at the body's
    centre), for ``know_current``; a swim that tells none is a ValueError saying how to ask."""
    if obs.told is None:
        raise ValueError("know_current needs the swim to tell the current: swim(..., tell_current=True)")
    at = torch.tensor([t], dtype=model.dtype, device=model.device)
    return obs.told.velocity_at(obs.state.x[:, None], at)[:, 0]


class FilterEstimator:
    """The belief of the Kalman filter (:class:`controllers.estimator.Belief`, ``belief``) of
    ``len(worlds)`` agents: the state, the current, the force scale and the lift factor."""

    def __init__(self, worlds: list, cfg, step):
        """``cfg``: the AdaptiveConfig (its ``belief``, ``know_current``); ``step(batch)``: a step
        for batches of that many agents."""
        w0, n = worlds[0], len(worlds)
        self.model, self.know_current = w0.model, cfg.know_current
        belief = cfg.belief
        if cfg.estimator == "force-scale":  # the lift factor held at 1: one force scale
            belief = replace(belief, lift_prior=0.0, lift_walk=0.0)
        sensors = torch.stack([cfg.belief.sensor_sd(w.scene.observation_noise) for w in worlds])  # [n, 12]
        self.belief = Belief(w0.model, w0.water, w0.sim, n, belief, sensors, step_fn=step(n * belief.runs))

    def draws(self, robust: int) -> int:
        """Draws of the belief a candidate is verified from: the mean and ``robust`` antithetic pairs."""
        return 1 + 2 * robust

    def samples(self, rows: torch.Tensor, z: torch.Tensor):
        """The draws of :meth:`controllers.estimator.Belief.samples`."""
        return self.belief.samples(rows, z)

    def believe(self, obs: Observation) -> Believed:
        """Predict the cycle just swum and fuse the observation (a new swim: the state as observed)."""
        rows = torch.tensor(obs.rows, device=self.model.device)
        b, spent = self.belief, 0
        if new_swim(obs):
            b.reset(rows, obs.state)
        else:
            if self.know_current:
                b.pin_current(rows, told_current(self.model, obs, obs.previous.t0))
            predicted, F, spent = b.predict(rows, obs.previous.strokes.to(self.model.dtype), obs.previous.t0)
            b.update(rows, predicted, F, obs.state)
        if self.know_current:
            b.pin_current(rows, told_current(self.model, obs, obs.t0))
        state, water, forces, _ = b.rows(rows)
        obs = replace(obs, state=state, problem=shifted_problem(obs.problem, state.x))
        return Believed(obs, water, b.changed[rows.cpu()], spent, self._record(rows, state, forces), forces)

    def _record(self, rows: torch.Tensor, state, forces: torch.Tensor) -> dict:
        """The run file's fields of the belief of ``rows``: the spreads, the innovation, the
        believed state (a held lift factor is no estimate: nothing recorded of it)."""
        b = self.belief
        c_std, s_std, l_std = b.std(rows)
        v, w = velocities(self.model, state)
        record = {"current_std": c_std, "force_scale_estimate": forces[:, 0], "force_scale_std": s_std,
                  "innovation_nis": b.nis[rows.cpu()], "believed_position": state.x, "believed_orientation": state.q,
                  "believed_velocity": v, "believed_spin": w}
        if not b.cfg.lift_held:
            record |= {"lift_factor_estimate": forces[:, 1], "lift_factor_std": l_std}
        return record


class LastCycleEstimator:
    """The current alone of ``len(worlds)`` agents, sensed from each one's last cycle
    (:func:`controllers.sensing.estimate_current`), the observation taken as the state:
    ``current: [n, 3]`` the latest estimate."""

    def __init__(self, worlds: list, cfg, step):
        """``cfg``: the AdaptiveConfig (``sensing_iterations``, ``change_threshold``,
        ``know_current``); ``step(batch)``: a step for batches of that many agents."""
        w0, n = worlds[0], len(worlds)
        self.model, self.water, self.sim = w0.model, w0.water, w0.sim
        self.iterations, self.threshold = cfg.sensing_iterations, cfg.change_threshold
        self.know_current = cfg.know_current
        self.current = torch.zeros(n, 3, dtype=self.model.dtype, device=self.model.device)
        self.step_fn = step(n * ITERATION_RUNS)

    def draws(self, robust: int) -> int:
        """One: the estimate holds no spread to draw from."""
        return 1

    def samples(self, rows: torch.Tensor, z: torch.Tensor):
        raise ValueError("the last-cycle estimate holds no spread to draw from (it verifies from one draw)")

    def believe(self, obs: Observation) -> Believed:
        """The current that explains the last cycle (a new swim: still water); a jump of more
        than ``change_threshold`` is a sudden change."""
        rows = torch.tensor(obs.rows, device=self.current.device)
        if new_swim(obs):
            self.current[rows] = 0.0
        spent = 0
        if self.know_current:
            new = told_current(self.model, obs, obs.t0).to(self.model.dtype)
        elif new_swim(obs):
            new = self.current[rows]
        else:
            prev = obs.previous
            new, _ = estimate_current(self.model, self.water, self.sim, prev.start, prev.strokes.to(self.model.dtype),
                                      prev.end, self.current[rows], iterations=self.iterations, step_fn=self.step_fn)
            spent = ITERATION_RUNS * self.iterations
        jumped = (new - self.current[rows]).norm(dim=-1) > self.threshold
        self.current[rows] = new
        return Believed(obs, new, jumped, spent, {}, None)


# the belief; the same with one force scale (no lift factor); the current alone from the last cycle
ESTIMATORS = {"filter": FilterEstimator, "force-scale": FilterEstimator, "last-cycle": LastCycleEstimator}
