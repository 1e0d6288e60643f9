"""The water of a run on a lattice of points, as plain arrays (no PyVista here).

A run file keeps its scene's text; :func:`run_water` reads the current from it again (the
scene's ``water.current`` or its ``truth.current``, whichever the run felt) and
:func:`sample` evaluates it on a regular lattice (:func:`lattice`) covering the region of the
path and the trajectory. :class:`LatticeWater` keeps, once per lattice, each spatial part's
velocity at every point: a field is linear in its parts' scales (MODEL.md section 4.1), so the
water at time t is ``u(t) + sum_p w_p(t) f_p(points)``, a few multiplications per frame,
exactly what :func:`sample` gives.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..config import TruthConfig, WaterConfig
from ..reading import ConfigError, Section, parse_section
from ..rollout import Current
from ..runfile import Run
from ..scene import make_current

LATTICE_POINTS = 14  # points along the region's longest side (the others at the same spacing)
CHANGE = 0.02  # a drawn water is redrawn when a point's velocity moved by this share of the largest speed


@dataclass(frozen=True)
class Lattice:
    """Points ``origin + (i, j, k) * spacing`` for ``i < nx, j < ny, k < nz`` (VTK image data)."""

    origin: np.ndarray  # [3] m
    spacing: float  # m, the same along every axis
    shape: tuple[int, int, int]

    @property
    def n_points(self) -> int:
        return int(np.prod(self.shape))

    def points(self) -> np.ndarray:
        """``[N, 3]``, x fastest, then y, then z (VTK's point order), ``N = nx * ny * nz``."""
        axes = [self.origin[a] + self.spacing * np.arange(self.shape[a]) for a in range(3)]
        z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
        return np.stack([x.ravel(), y.ravel(), z.ravel()], -1)


def lattice(lo: np.ndarray, hi: np.ndarray, n: int = LATTICE_POINTS) -> Lattice:
    """A lattice over the box ``lo .. hi`` (``[3]`` each, m) with ``n >= 2`` points along its longest
    side and the same spacing along the others (at least 2 points each), centred on the box."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    span = np.maximum(hi - lo, 0.0)
    h = max(float(span.max()), 1e-9) / (max(int(n), 2) - 1)
    shape = tuple(int(max(2, np.floor(s / h + 1e-9) + 1)) for s in span)
    extent = h * (np.asarray(shape) - 1)
    return Lattice((lo + hi) / 2 - extent / 2, h, shape)  # type: ignore[arg-type]


def sample(current: Current, lo: np.ndarray, hi: np.ndarray, n: int, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The water of ``current`` at time ``t`` (s) on :func:`lattice` ``(lo, hi, n)``.
    -> ``(points [N, 3] m, velocities [N, 3] m/s)``, the points in VTK order."""
    pts = lattice(lo, hi, n).points()
    return pts, velocity_at(current, pts, t)


def velocity_at(current: Current, points: np.ndarray, t: float) -> np.ndarray:
    """``points: [N, 3]`` (world, m) at time ``t`` -> ``[N, 3]`` m/s (:meth:`Current.velocity_at`)."""
    dt = current.velocities.dtype
    p = torch.as_tensor(np.asarray(points), dtype=dt)[:, None, :]  # [N, 1, 3]: one time, N agents
    v = current.velocity_at(p, torch.tensor([float(t)], dtype=dt))
    return v[:, 0].detach().cpu().double().numpy()


class LatticeWater:
    """A current on a lattice, for drawing: ``velocities(t) -> [N, 3]`` (m/s) at :attr:`points`."""

    def __init__(self, current: Current, lat: Lattice):
        self.current, self.lattice = current, lat
        self.points = lat.points()  # [N, 3]
        field = current.field
        dt = current.velocities.dtype
        self.parts = np.zeros((0,) + self.points.shape)  # [P, N, 3]: each part at scale 1
        if field is not None:
            pts = torch.as_tensor(self.points.T[None], dtype=dt)  # [1, 3, N]
            eye = torch.eye(field.n_parts, dtype=dt)
            self.parts = np.stack([field.velocity(pts, eye[p:p + 1])[0].T.double().numpy()
                                   for p in range(field.n_parts)])

    @property
    def varies_in_space(self) -> bool:
        return self.current.field is not None

    def state(self, t: np.ndarray) -> np.ndarray:
        """What the water at times ``t: [T]`` depends on: ``[T, 3 + P]``, the velocity that is the
        same everywhere and each spatial part's scale."""
        tt = torch.as_tensor(np.atleast_1d(np.asarray(t, np.float64)), dtype=self.current.velocities.dtype)
        return self.current.nodes(tt)[0].detach().cpu().double().numpy()

    def velocities(self, t: float | None = None, *, state: np.ndarray | None = None) -> np.ndarray:
        """``[N, 3]`` m/s at time ``t`` (or for a ``state: [3 + P]`` of :meth:`state`)."""
        s = self.state(np.array([t]))[0] if state is None else np.asarray(state)
        return s[:3] + np.tensordot(s[3:], self.parts, axes=1) if len(self.parts) else np.broadcast_to(
            s[:3], self.points.shape).copy()

    def max_speed(self, t: np.ndarray) -> float:
        """The largest speed on the lattice over times ``t: [T]`` (m/s)."""
        return max((float(np.linalg.norm(self.velocities(state=s), axis=1).max()) for s in self.state(t)), default=0.0)

    def changed(self, a: np.ndarray, b: np.ndarray, scale: float) -> bool:
        """Whether the water of state ``b`` differs from that of ``a`` noticeably: some point's
        velocity by more than :data:`CHANGE` of ``scale`` (m/s, the largest speed drawn)."""
        d = np.asarray(b) - np.asarray(a)
        return float(np.abs(self.velocities(state=d)).max()) > CHANGE * max(scale, 1e-12)


def run_water(run: Run) -> Current:
    """The water a run swam in (float64, CPU), read from its scene's text: ``truth.current`` where
    the scene has one and the run felt it (a swim simulates the truth; ``simulate`` the scene's
    water), else ``water.current``. Which one the run felt is decided by the water it recorded
    at its centre of mass (``current``). A grid's file is read again (the run keeps its absolute
    path); a missing one is a ConfigError naming it."""
    scene = run.scene_dict()
    source = f"{run.source} (scene)"
    water = scene.get("water") if isinstance(scene, dict) else None
    cands = [parse_section(WaterConfig, Section(water if isinstance(water, dict) else {}, source, "water")).current]
    truth = scene.get("truth") if isinstance(scene, dict) else None
    if isinstance(truth, dict) and "current" in truth:
        cands.insert(0, parse_section(TruthConfig, Section({"current": truth["current"]}, source, "truth")).current)
    currents = [make_current(c.times, c.velocities, flow=c.flow) for c in cands]
    if len(currents) == 1:
        return currents[0]
    idx = np.unique(np.linspace(0, run.n_frames - 1, min(run.n_frames, 16)).round().astype(int))
    felt = np.asarray(run["current"])[idx]
    errors = []
    for c in currents:
        pts = torch.as_tensor(np.asarray(run["position"])[idx], dtype=torch.float64)[None]
        v = c.velocity_at(pts, torch.as_tensor(np.asarray(run["time"])[idx], dtype=torch.float64))[0].numpy()
        errors.append(float(np.abs(v - felt).max()))
    return currents[int(np.argmin(errors))]  # a tie (the same water) keeps the truth


def read_run_water(run: Run) -> tuple[Current | None, str | None]:
    """:func:`run_water`, or ``(None, why)`` where the scene's water cannot be read again."""
    try:
        return run_water(run), None
    except ConfigError as err:
        return None, f"the water is not drawn: {err}"
