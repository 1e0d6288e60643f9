"""What a controller with a horizon expected: each cycle's chosen sequence rolled out again.

A controller that looks H cycles ahead (``planner.horizon: H >= 2``, MPPI) chooses at every cycle
start a sequence of H cycles' strokes and swims the first; its run file keeps them all
(``sequence [C, H, K, 2]``, docs/formats.md). :func:`predict` simulates every cycle's sequence
from the state the controller chose from, in the water it believed, all cycles as one batch
(:func:`~torchagent.rollout.rollout`; in water that changes in time, one batch per cycle, each
from its own start time), and returns the centres it predicted. What it chose from:

- the state: ``believed_*`` where the run records a belief (the filter), else ``observed_*``
  (a noisy scene without one), else the true state at the cycle's start (``plan``, which is
  shown the truth);
- the water: ``current_estimate`` (uniform, per cycle) with ``force_scale_estimate`` and
  ``lift_factor_estimate`` where recorded, else the water the run swam in (the current a ``plan``
  is told: the truth's); density and coefficient tables are the scene's.

For a ``plan`` run the first predicted cycle is the swum cycle itself (the swim simulates it with
the same step from the same state; bit for bit with the eager step where the run was swum in
float64, the prediction's dtype). [decision] The run file keeps the agent it swam (the
truth's where a ``truth`` section names another agent); the prediction rolls that agent out.
:func:`prediction_errors` compares the prediction with what happened: for each look-ahead h the
distance from the predicted end of cycle ``c + h - 1`` to the true centre then.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .config import parse_scene
from .observation import world_inertia
from .reading import load_yaml
from .rollout import Current, State, make_step, rollout
from .runfile import cycle_starts
from .scene import World, build_world

SAMPLES_PER_CYCLE = 6  # predicted centres a cycle (the cycle's ends among them)


@dataclass(frozen=True)
class Prediction:
    """``centres: [C, H * S + 1, 3]`` (m, world): each cycle's predicted centre, from its start
    over the H cycles of its sequence, ``S`` samples a cycle evenly in time, so ``centres[c, h S]``
    is the predicted end of cycle ``c + h - 1``; ``times: [H * S + 1]`` (s) from the cycle's start."""

    centres: np.ndarray
    times: np.ndarray
    samples_per_cycle: int

    @property
    def horizon(self) -> int:
        return (self.centres.shape[1] - 1) // self.samples_per_cycle

    def ends(self) -> np.ndarray:
        """The predicted cycle ends ``[C, H, 3]``: ``ends[c, h - 1]`` where cycle ``c + h - 1`` ends."""
        return self.centres[:, self.samples_per_cycle::self.samples_per_cycle]

    def ahead(self, cycle: int, offset: float) -> np.ndarray:
        """Cycle ``cycle``'s predicted track from ``offset`` (s) after its start on: ``[n, 3]``,
        its first point interpolated at ``offset``."""
        pts, t = self.centres[cycle], self.times
        offset = float(np.clip(offset, t[0], t[-1]))
        k = int(np.searchsorted(t, offset, side="right"))
        if k >= len(t):
            return pts[-1:]
        w = (offset - t[k - 1]) / (t[k] - t[k - 1])
        return np.concatenate([(pts[k - 1] + w * (pts[k] - pts[k - 1]))[None], pts[k:]])


def horizon_of(run) -> int:
    """The H of ``run``'s ``sequence [C, H, K, 2]``; 1 where it has none (a greedy controller)."""
    return int(run["sequence"].shape[1]) if "sequence" in run else 1


def belief_world(run) -> World:
    """The scene of ``run`` as its controller believed it (its ``truth`` section left out), with
    the agent the run file carries, in float64 on the CPU (as the run file's numbers are: a run
    swum in float32, the scene's default, is predicted to within float32's rounding)."""
    scene = run.scene_dict()
    scene = {k: v for k, v in (scene if isinstance(scene, dict) else {}).items() if k != "truth"}
    scene["agent"] = load_yaml(str(run["agent"]))
    return build_world(parse_scene(scene, f"{run.source} (scene)"), dtype="float64", device="cpu")


def chosen_from(run, model) -> State:
    """The state ``[C]`` each cycle's controller chose from: the believed, else the observed, else
    the true state at the cycle's start (see the module docstring)."""
    opts = {"dtype": model.dtype, "device": model.device}
    C = len(run["sequence"])
    for what in ("believed", "observed"):
        if f"{what}_position" in run:
            x, q, v, w = (torch.as_tensor(np.asarray(run[f"{what}_{k}"])[:C], **opts)
                          for k in ("position", "orientation", "velocity", "spin"))
            inertia, _ = world_inertia(model, q)  # eq. (5): L = R I0 R^T w
            return State(x, q, model.mass * v, (inertia @ w[..., None])[..., 0])
    s = cycle_starts(run)[:C]
    return State(*(torch.as_tensor(np.asarray(run[k])[s], **opts)
                   for k in ("position", "orientation", "momentum", "angular_momentum")))


def believed_water(run, world: World) -> tuple[Current, torch.Tensor | None]:
    """The current ``[C]`` (or shared) and force scales ``[C, 2]`` (None: 1) each cycle's
    controller believed (see the module docstring)."""
    C = len(run["sequence"])
    opts = {"dtype": world.dtype, "device": world.device}
    if "current_estimate" not in run:
        # no PyVista there: the water a run swam, read from its scene
        from .viz.water import run_water

        return run_water(run), None
    current = Current.constant(torch.as_tensor(np.asarray(run["current_estimate"])[:C], **opts))
    if "force_scale_estimate" not in run:
        return current, None
    scale = torch.as_tensor(np.asarray(run["force_scale_estimate"])[:C], **opts)
    lift = (torch.as_tensor(np.asarray(run["lift_factor_estimate"])[:C], **opts) if "lift_factor_estimate" in run
            else torch.ones_like(scale))
    return current, torch.stack([scale, lift], -1)


def steady(current: Current) -> bool:
    """Whether ``current`` is the same at every time (one schedule point, no scheduled part, no
    turbulence), so a cycle's rollout does not depend on when it starts."""
    flow = current.flow
    if current.times.numel() > 1 and not bool((current.velocities == current.velocities[:, :1]).all()):
        return False
    if flow is None:
        return True
    field_scheduled = flow.field is not None and any(flow.field.schedules)
    return not (any(flow.uniform_schedules) or flow.turbulence or field_scheduled)


def prediction_step(world: World, backend: str | None = None):
    """The step of ``backend`` for ``world`` (None: the C step where it can be had, else eager)."""
    sim = world.sim
    if backend is None:
        try:
            return make_step(world.model, world.water, sim.integrator, sim.dt, backend="native")
        except RuntimeError:  # no C compiler, another device: the torch step computes the same numbers
            backend = "eager"
    return make_step(world.model, world.water, sim.integrator, sim.dt, backend=backend)


def predict(run, *, world: World | None = None, samples_per_cycle: int = SAMPLES_PER_CYCLE,
            first: int = 0, backend: str | None = None) -> Prediction | None:
    """The centres each cycle's controller predicted over its horizon (see the module docstring),
    for cycles ``first ..`` of ``run``; None where the run holds no ``sequence``. ``world``: the
    run's :func:`belief_world` (built when None). ``backend``: the step (None: the C step where
    it can be had, else the eager step, the swim's own). -> :class:`Prediction` with ``centres [C - first, H * S + 1, 3]``."""
    if "sequence" not in run:
        return None
    world = belief_world(run) if world is None else world
    model, sim = world.model, world.sim
    seq = torch.as_tensor(np.asarray(run["sequence"]), dtype=model.dtype, device=model.device)
    C, H, N = seq.shape[0], seq.shape[1], sim.steps_per_cycle
    start = chosen_from(run, model)
    current, scale = believed_water(run, world)
    starts = cycle_starts(run)
    t0 = np.zeros(C) if steady(current) else np.asarray(run["time"])[starts[:C]]
    step = prediction_step(world, backend)
    S = max(1, int(samples_per_cycle))
    picks = np.round(np.arange(H * S + 1) * N / S).astype(int)  # every cycle's end among them
    centres = np.zeros((C - first, H * S + 1, 3))
    rows = np.arange(first, C)
    for t in np.unique(t0[rows]):  # one batch in water that is the same at every time
        idx = rows[t0[rows] == t]
        sel = torch.as_tensor(idx, device=model.device)
        traj = rollout(model, world.water, seq[sel], start[sel], current.select(sel), sim=sim, t0=float(t),
                       step_fn=step, force_scale=None if scale is None else scale[sel])
        centres[idx - first] = traj.x[:, picks].detach().cpu().double().numpy()
    return Prediction(centres, picks * sim.dt, S)


def prediction_errors(run, prediction: Prediction, body_length: float) -> list[dict]:
    """How far each look-ahead ``h = 1 .. H`` of ``prediction`` (all of ``run``'s cycles) lay from
    what happened: per h the mean and max distance (in body lengths) between the predicted end of
    cycle ``c + h - 1`` and the true centre where that cycle ended, over the cycles ``c`` whose
    ``c + h - 1`` the run swam (``pairs`` of them; mean and max None where there are none)."""
    true_ends = np.asarray(run["position"])[cycle_starts(run)[1:]]  # [C] where each swum cycle ended
    ends = prediction.ends()
    out = []
    for h in range(1, ends.shape[1] + 1):
        n = max(min(len(ends), len(true_ends) - h + 1), 0)
        d = np.linalg.norm(ends[:n, h - 1] - true_ends[h - 1:h - 1 + n], axis=-1) / body_length
        out.append({"ahead": h, "pairs": int(n), "mean_bl": float(d.mean()) if n else None,
                    "max_bl": float(d.max()) if n else None})
    return out
