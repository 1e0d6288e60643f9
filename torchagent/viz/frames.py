"""What a frame of a run shows, as plain arrays (no PyVista here).

From a run file: the deformed surface and control points in world coordinates, the trail of
the centre, the path, the current, per-element forces and the overlay text. The surface is
rebuilt from the stored stroke angles ``phi`` with the run's own agent, at a display
resolution of its own (finer than the simulation's by default).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..agent import AgentModel
from ..config import ConfigError
from ..prediction import Prediction, belief_world, predict
from ..runfile import Run, escalation_text
from ..runlog import Rows
from ..runfile import steps_per_cycle
from .water import LatticeWater, lattice, read_run_water


def quat_matrix(q: np.ndarray) -> np.ndarray:
    """``q: [..., 4]`` (w, x, y, z) -> ``[..., 3, 3]``."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], -1).reshape(q.shape[:-1] + (3, 3))


def weld_index(points: np.ndarray, tol: float) -> np.ndarray:
    """Which points coincide: ``points: [G, 3]`` -> ``[G]``, the same number for points closer than
    about ``tol`` on every axis (the copies of a node on two patches' seams, a patch's collapsed
    edge at the apex)."""
    _, index = np.unique(np.round(np.asarray(points) / tol).astype(np.int64), axis=0, return_inverse=True)
    return index.reshape(-1)


def vertex_normals(nodes: np.ndarray, corners: np.ndarray, weld: np.ndarray) -> np.ndarray:
    """Unit normals at a quad mesh's nodes, smooth across seams. ``nodes: [T, G, 3]``, ``corners:
    [E, 4]`` (counter-clockwise seen from outside, as :class:`~torchagent.agent.Tessellation`'s),
    ``weld: [G]`` (:func:`weld_index`) -> ``[T, G, 3]``: at each node the sum of the area vectors
    of the quads around it and around every node welded to it, normalised (outward)."""
    T, G = nodes.shape[:2]
    a = nodes[:, corners]  # [T, E, 4, 3]
    area = np.cross(a[:, :, 2] - a[:, :, 0], a[:, :, 3] - a[:, :, 1])  # [T, E, 3]
    W = int(weld.max()) + 1
    slots = (np.arange(T)[:, None, None] * W + weld[corners][None]).ravel()  # [T * E * 4]
    per = np.repeat(area[:, :, None], 4, axis=2).reshape(-1, 3)
    acc = np.stack([np.bincount(slots, per[:, c], minlength=T * W) for c in range(3)], -1).reshape(T, W, 3)
    n = acc[:, weld]
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-300)


def bezier_points(ctrl: np.ndarray, n: int = 200) -> np.ndarray:
    """Samples of the cubic Bezier with ``ctrl: [4, 3]``. -> ``[n, 3]``."""
    u = np.linspace(0, 1, n)[:, None]
    return ((1 - u) ** 3 * ctrl[0] + 3 * u * (1 - u) ** 2 * ctrl[1] + 3 * u ** 2 * (1 - u) * ctrl[2]
            + u ** 3 * ctrl[3])


@dataclass
class FrameInfo:
    time: float
    cycle: int
    penalty: float | None
    distance: float | None
    current: tuple | None = None  # the true current at this frame (m/s)
    estimate: tuple | None = None  # the controller's belief in this cycle (adaptive runs)
    estimate_std: tuple | None = None  # its standard deviation per axis (the filter's)
    force_scale: tuple | None = None  # (estimate, standard deviation) of the force scale (the filter's)
    lift_factor: tuple | None = None  # and of the lift's own factor (the filter's second scale)
    coverage: str | None = None  # whether the library covered this cycle or the controller escalated

    def text(self, speed: float | None = None) -> str:
        parts = [f"t = {self.time:6.2f} s", f"cycle {self.cycle}"]
        if self.penalty is not None:
            parts.append(f"penalty {self.penalty:.4f}")
        if self.distance is not None:
            parts.append(f"distance to path {self.distance:.3f} m")
        if self.estimate is not None:
            vec = lambda v: "(" + ", ".join(f"{c:+.3f}" for c in v) + ")"  # noqa: E731
            sd = "" if self.estimate_std is None else f" +- {vec(self.estimate_std)}"
            parts.append(f"current {vec(self.current)} m/s, estimate {vec(self.estimate)}{sd}")
        if self.force_scale is not None:
            parts.append(f"force scale {self.force_scale[0]:.3f} +- {self.force_scale[1]:.3f}")
        if self.lift_factor is not None:
            parts.append(f"lift factor {self.lift_factor[0]:.3f} +- {self.lift_factor[1]:.3f}")
        if self.coverage is not None:
            parts.append(self.coverage)
        if speed is not None:
            parts.append(f"speed x{speed:g}")
        return "\n".join(parts)


class Playback:
    """Per-frame geometry of a run. Frames are the run's samples, ``0 .. n_frames - 1``."""

    def __init__(self, run: Run, *, resolution: int = 10, world=None):
        """``world``: the scene as the run's controller believed it, for the predicted trail
        (:func:`~torchagent.prediction.belief_world`; None: read from the run when it has a
        ``sequence``)."""
        self.model = AgentModel(run.agent_config(), resolution=resolution, dtype=torch.float64)
        self._prediction_world, self.prediction, self.prediction_note = world, None, None
        self.set_run(run)
        self.steps_per_cycle = steps_per_cycle(run)
        self.path = run["path"] if "path" in run else _scene_path(run)
        self.path_points = bezier_points(self.path) if self.path is not None else None
        self.forces = run["forces"] if "forces" in run else None
        self.body_length = float(run["body_length"]) if "body_length" in run else self.model.body_length
        tess = self.model.tess
        # quad faces of the display surface, in VTK's padded format [4, a, b, c, d, 4, ...]
        self.faces = np.hstack([np.full((len(tess.corners), 1), 4), tess.corners]).ravel()
        self.group_of_point = self.model.group_of_point.numpy()
        self.sim_model = AgentModel(run.agent_config(), resolution=int(run["resolution"]) if "resolution" in run else 4,
                                    dtype=torch.float64)
        water, self.water_note = read_run_water(run)
        self.set_water(water)

    def set_water(self, current, bounds: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """The water to draw (a :class:`~torchagent.rollout.Current`, or None: none): ``self.water``,
        a :class:`~torchagent.viz.water.LatticeWater` over ``bounds`` (``(lo [3], hi [3])``, m;
        default :meth:`bounds`), or None where the water is the same everywhere (the current's
        arrow shows it)."""
        self.water_current, self.water = current, None
        if current is not None and current.field is not None:
            self.water = LatticeWater(current, lattice(*(self.bounds() if bounds is None else bounds)))

    def set_run(self, run: Run) -> None:
        """Show ``run`` (the same agent)."""
        self._rotation, self.n_frames = Rows(), 0
        self.extend(run)

    def extend(self, run: Run) -> None:
        """Show ``run``, the run shown with frames added at its end (a live swim, each cycle): only
        the new frames are converted, so this costs a cycle's frames however long the run is."""
        self._rotation.extend(quat_matrix(run["orientation"][self.n_frames:]))
        self.rotation = self._rotation.view()  # [T, 3, 3]
        self.run = run
        self.n_frames = run.n_frames
        self.position = run["position"]
        self.phi = torch.as_tensor(run["phi"], dtype=torch.float64)  # no copy: a view of the run's array
        self.time = run["time"]
        self.current = run["current"]
        self._extend_prediction(run)

    def _extend_prediction(self, run: Run) -> None:
        """Predict the cycles of ``run``'s ``sequence`` not predicted yet (:attr:`prediction`: None
        without one, or where the run's scene cannot be read again: :attr:`prediction_note` says why)."""
        done = 0 if self.prediction is None else len(self.prediction.centres)
        if "sequence" not in run or len(run["sequence"]) <= done or self.prediction_note is not None:
            return
        try:
            if self._prediction_world is None:
                self._prediction_world = belief_world(run)
            new = predict(run, world=self._prediction_world, first=done)
        except ConfigError as err:
            self.prediction_note = f"the predicted trail is not drawn: {err}"
            return
        self.prediction = new if self.prediction is None else Prediction(
            np.concatenate([self.prediction.centres, new.centres]), new.times, new.samples_per_cycle)

    def predicted(self, frame: int) -> np.ndarray | None:
        """The predicted track ahead of the body at ``frame``: where the controller, at the start of
        the cycle the frame is in, expected the centre to go from the frame's time over the rest
        of its horizon. ``[n, 3]``, None without a prediction."""
        if self.prediction is None:
            return None
        starts = self.run.get("cycle_start")
        cycle = min(frame // self.steps_per_cycle, len(self.prediction.centres) - 1)
        start = int(starts[cycle]) if starts is not None else cycle * self.steps_per_cycle
        return self.prediction.ahead(cycle, float(self.time[frame] - self.time[start]))

    def to_world(self, frame: int, pts_body: np.ndarray) -> np.ndarray:
        return pts_body @ self.rotation[frame].T + self.position[frame]

    def surface(self, frame: int) -> np.ndarray:
        """Display surface nodes, world frame. -> ``[G, 3]``. The grid's product in numpy: torch's
        (a threaded BLAS call) costs tens of times more for one frame where the cores are busy,
        as they are while a live swim's next cycle is swum beside it."""
        if not hasattr(self, "_grid"):
            self._grid = self.model.grid_weights.numpy()
        return self.to_world(frame, self._grid @ self.model.control_points(self.phi[frame]).numpy())

    def surfaces(self, frames) -> np.ndarray:
        """:meth:`surface` of many frames at once. ``frames: [T]`` -> ``[T, G, 3]``."""
        f = np.asarray(frames, dtype=np.int64)
        body = self.model.surface(self.phi[torch.as_tensor(f)]).numpy()
        return np.einsum("tij,tgj->tgi", self.rotation[f], body) + self.position[f][:, None]

    def normals(self, nodes: np.ndarray) -> np.ndarray:
        """Unit outward normals of display surfaces ``nodes: [T, G, 3]`` (:meth:`surfaces`) -> ``[T, G, 3]``."""
        if not hasattr(self, "_weld"):
            rest = self.model.surface(torch.zeros(self.model.n_groups, dtype=torch.float64)).numpy()
            self._weld = weld_index(rest, 1e-9 * self.body_length)
        return vertex_normals(nodes, self.model.tess.corners, self._weld)

    def control_points_at(self, frames) -> np.ndarray:
        """:meth:`control_points` of many frames at once. ``frames: [T]`` -> ``[T, P, 3]``."""
        f = np.asarray(frames, dtype=np.int64)
        body = self.model.control_points(self.phi[torch.as_tensor(f)]).numpy()
        return np.einsum("tij,tpj->tpi", self.rotation[f], body) + self.position[f][:, None]

    def control_points(self, frame: int) -> np.ndarray:
        """``[P, 3]`` world frame."""
        return self.to_world(frame, self.model.control_points(self.phi[frame]).numpy())

    def element_centres(self, frame: int) -> np.ndarray:
        """Centres of the simulation's elements, world frame (where forces act). -> ``[E, 3]``."""
        m = self.sim_model
        return self.to_world(frame, m.tess.centre @ m.control_points(self.phi[frame]).numpy())

    def info(self, frame: int) -> FrameInfo:
        cycle = min(frame // self.steps_per_cycle, max(len(self.run["strokes"]) - 1, 0))
        pen = float(self.run["penalty"][cycle]) if "penalty" in self.run and len(self.run["penalty"]) else None
        dist = float(self.run["distance"][frame]) if "distance" in self.run else None
        run = self.run
        est = tuple(run["current_estimate"][cycle]) if "current_estimate" in run else None
        std = tuple(run["current_std"][cycle]) if "current_std" in run else None
        scale = ((float(run["force_scale_estimate"][cycle]), float(run["force_scale_std"][cycle]))
                 if "force_scale_estimate" in run else None)
        lift = ((float(run["lift_factor_estimate"][cycle]), float(run["lift_factor_std"][cycle]))
                if "lift_factor_estimate" in run else None)
        return FrameInfo(float(self.time[frame]), cycle + 1, pen, dist, tuple(self.current[frame]), est, std, scale,
                         lift, escalation_text(run, cycle))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        pts = [self.position]
        if self.path_points is not None:
            pts.append(self.path_points)
        allp = np.concatenate(pts)
        pad = self.body_length
        return allp.min(0) - pad, allp.max(0) + pad


def _scene_path(run: Run):
    scene = run.scene_dict()
    try:
        return np.asarray(scene["path"]["control_points"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        return None
