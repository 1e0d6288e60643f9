"""The water's velocity where it varies in space or by part in time, as tensors (MODEL.md section 4.1).

:class:`Flow` is what a :class:`~torchagent.rollout.Current` adds to its plain velocity: the
scheduled uniform parts and the turbulences (the same at every point, so part of the velocity
every node gets, :meth:`Flow.at`), and the parts that vary in space, a :class:`Field`, which the
step evaluates at every element centre (eq. 6 with ``v0`` at ``x_i``). A batch shares one flow.
The part kinds and their numbers are :mod:`torchagent.flowconfig`'s; the C step (native_step.c,
``field_velocity``) evaluates the same formulas from :meth:`Field.packed`.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch

from .flowconfig import NUMBERS, PART_CODES, FlowConfig, Schedule, TurbulenceConfig, schedule_at

SMALL_U = 1e-8  # below this (rho / r_c)^2 the Lamb-Oseen factor (1 - e^-u) / u is its series 1 - u/2
TURBULENCE_SAMPLES = 16  # samples of a turbulence per timescale (then piecewise linear in time)
TURBULENCE_BLOCK = 1024  # samples drawn per seeded block


@dataclass(frozen=True)
class Field:
    """The parts of a flow that vary in space, on one device and dtype.

    ``kinds: [P]`` names (``shear``, ``vortex``, ``jet``, ``grid``); ``numbers: [P, NUMBERS]`` each
    part's numbers in :data:`~torchagent.flowconfig.LAYOUT` order, zeros after; ``grids``: per part
    its velocities ``[nx, ny, nz, 3]`` (None but for a grid); ``schedules``: per part the schedules
    whose product scales it (:meth:`weights`)."""

    kinds: tuple[str, ...]
    numbers: torch.Tensor
    grids: tuple[torch.Tensor | None, ...]
    schedules: tuple[tuple[Schedule, ...], ...]
    rows: tuple[tuple[float, ...], ...] = ()  # ``numbers`` as host floats (the torch formulas' constants)
    _packed: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)  # packed(), by dtype

    @property
    def n_parts(self) -> int:
        return len(self.kinds)

    def weights(self, t: torch.Tensor) -> torch.Tensor:
        """Each part's scale at times ``t: [T]`` -> ``[T, P]``, in ``t``'s dtype and device."""
        return scales(self.schedules, t)

    def velocity(self, points: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """The water velocity at ``points: [M, 3, N]`` (world, m) with the parts scaled by
        ``weights: [M, P]`` -> ``[M, 3, N]`` (m/s)."""
        px, py, pz = points.unbind(1)
        out = [torch.zeros_like(px) for _ in range(3)]
        for p, kind in enumerate(self.kinds):
            part = PARTS[kind](self.rows[p], px, py, pz, self.grids[p])
            w = weights[:, p, None].to(px.dtype)
            out = [o + w * v for o, v in zip(out, part)]
        return torch.stack(out, 1)

    def packed(self, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """What the C step reads: ``(info [P, 2] int32: the part's code and its grid's first number in
        grid_data, numbers [P, NUMBERS], grid_data [G])`` on the CPU in ``dtype``."""
        if dtype in self._packed:
            return self._packed[dtype]
        info, data, at = [], [], 0
        for kind, g in zip(self.kinds, self.grids):
            info.append((PART_CODES[kind], at))
            if g is not None:
                data.append(g.reshape(-1).to("cpu", dtype))
                at += g.numel()
        grid = torch.cat(data) if data else torch.zeros(1, dtype=dtype)
        out = (torch.tensor(info, dtype=torch.int32), self.numbers.to("cpu", dtype).contiguous(), grid.contiguous())
        self._packed[dtype] = out  # made once: a large grid is not copied at every call
        return out


def scales(schedules: tuple[tuple[Schedule, ...], ...], t: torch.Tensor) -> torch.Tensor:
    """Each part's scale, the product of its ``schedules``, at times ``t: [T]`` -> ``[T, P]`` in
    ``t``'s dtype and device."""
    tt = t.detach().to("cpu", torch.float64).numpy()
    w = np.stack([schedule_at(s, tt) for s in schedules], -1)
    return torch.as_tensor(w).to(dtype=t.dtype, device=t.device)


def _shear(n, px, py, pz, _):
    """v0 + G x."""
    v, G = n[0:3], n[3:12]
    return (v[0] + G[0] * px + G[1] * py + G[2] * pz,
            v[1] + G[3] * px + G[4] * py + G[5] * pz,
            v[2] + G[6] * px + G[7] * py + G[8] * pz)


def _vortex(n, px, py, pz, _):
    """Lamb-Oseen: speed gamma / (2 pi rho) (1 - exp(-rho^2 / r_c^2)) about the axis through the
    centre, rho the distance from the axis; written as gamma / (2 pi r_c^2) f(u) (a x r) with
    u = rho^2 / r_c^2 and f(u) = (1 - e^-u) / u, finite on the axis."""
    (cx, cy, cz), (ax, ay, az), gamma, rc = n[0:3], n[3:6], n[6], n[7]
    rx, ry, rz = px - cx, py - cy, pz - cz
    along = rx * ax + ry * ay + rz * az
    qx, qy, qz = rx - along * ax, ry - along * ay, rz - along * az
    u = (qx * qx + qy * qy + qz * qz) * (1.0 / (rc * rc))
    f = torch.where(u > SMALL_U, -torch.expm1(-u) / u.clamp_min(SMALL_U), 1.0 - 0.5 * u)
    k = f * (gamma / (2.0 * math.pi * rc * rc))
    return k * (ay * rz - az * ry), k * (az * rx - ax * rz), k * (ax * ry - ay * rx)


def _jet(n, px, py, pz, _):
    """speed exp(-rho^2 / w^2) along the direction, rho the distance from the jet's axis."""
    (ox, oy, oz), (dx, dy, dz), speed, width = n[0:3], n[3:6], n[6], n[7]
    rx, ry, rz = px - ox, py - oy, pz - oz
    along = rx * dx + ry * dy + rz * dz
    qx, qy, qz = rx - along * dx, ry - along * dy, rz - along * dz
    s = speed * torch.exp(-(qx * qx + qy * qy + qz * qz) * (1.0 / (width * width)))
    return s * dx, s * dy, s * dz


def _grid(n, px, py, pz, values):
    """Trilinear in the grid's cells; a point outside the grid takes the value at the nearest
    point of its boundary (the coordinates clamped)."""
    shape = [int(round(n[6 + a])) for a in range(3)]
    flat = values.reshape(-1, 3)
    idx, frac = [], []
    for a, p in enumerate((px, py, pz)):
        f = ((p - n[a]) * (1.0 / n[3 + a])).clamp(0.0, shape[a] - 1.0)
        i = torch.floor(f).clamp_max(shape[a] - 2.0)
        idx.append(i.long())
        frac.append(f - i)
    (i, j, k), (tx, ty, tz) = idx, frac
    out = [torch.zeros_like(px) for _ in range(3)]
    for di in (0, 1):
        wi = tx if di else 1.0 - tx
        for dj in (0, 1):
            wj = ty if dj else 1.0 - ty
            for dk in (0, 1):
                wk = tz if dk else 1.0 - tz
                row = flat[((i + di) * shape[1] + (j + dj)) * shape[2] + (k + dk)]  # [..., 3]
                w = wi * wj * wk
                out = [o + w * row[..., c] for c, o in enumerate(out)]
    return tuple(out)


PARTS = {"shear": _shear, "vortex": _vortex, "jet": _jet, "grid": _grid}


class Turbulence:
    """An Ornstein-Uhlenbeck velocity ``[3]``, the same at every point: stationary, each component
    with standard deviation ``intensity`` and autocorrelation ``exp(-|dt| / timescale)``.

    Sampled exactly (``u_{k+1} = rho u_k + intensity sqrt(1 - rho^2) xi``, ``rho = exp(-h / timescale)``)
    every ``h = timescale / TURBULENCE_SAMPLES`` from t = 0 and linear between samples, so it is a
    function of time alone: a seed gives the same water whichever times are asked, in any order.
    The normals come in blocks, block ``b`` from its own seeded generator ``(seed, b)``; samples are
    drawn as far as a call needs and kept."""

    def __init__(self, cfg: TurbulenceConfig):
        self.cfg = cfg
        self.h = cfg.timescale / TURBULENCE_SAMPLES
        self.rho = math.exp(-1.0 / TURBULENCE_SAMPLES)
        self._u = np.zeros((0, 3))

    def _grow(self, n: int) -> None:
        k = self._u.shape[0]
        if n <= k:
            return
        blocks = range(k // TURBULENCE_BLOCK, -(-n // TURBULENCE_BLOCK))
        xi = np.concatenate([np.random.default_rng([self.cfg.seed, b]).standard_normal((TURBULENCE_BLOCK, 3))
                             for b in blocks])
        u = np.empty((len(blocks) * TURBULENCE_BLOCK, 3))
        s, c = self.cfg.intensity, math.sqrt(1.0 - self.rho ** 2)
        prev = None if k == 0 else self._u[-1]
        for m in range(u.shape[0]):
            prev = s * xi[m] if prev is None else self.rho * prev + s * c * xi[m]
            u[m] = prev
        self._u = np.concatenate([self._u, u])

    def at(self, t: torch.Tensor) -> torch.Tensor:
        """``t: [T]`` seconds (>= 0) -> ``[T, 3]`` m/s, in ``t``'s dtype and device."""
        tt = np.clip(t.detach().to("cpu", torch.float64).numpy() / self.h, 0.0, None)
        i = np.floor(tt).astype(np.int64)
        self._grow(int(i.max(initial=0)) + 2)
        f = (tt - i)[:, None]
        v = self._u[i] * (1.0 - f) + self._u[i + 1] * f
        return torch.as_tensor(v).to(dtype=t.dtype, device=t.device)


@dataclass(frozen=True)
class Flow:
    """What a current adds to its plain velocity: ``field`` (the parts that vary in space, or
    None), ``uniform: [U, 3]`` scheduled uniform parts with ``uniform_schedules``, and turbulences."""

    field: Field | None
    uniform: torch.Tensor
    uniform_schedules: tuple[tuple[Schedule, ...], ...]
    turbulence: tuple[Turbulence, ...]

    def at(self, t: torch.Tensor) -> torch.Tensor:
        """The part that is the same at every point, at ``t: [T]`` -> ``[T, 3]``."""
        out = torch.zeros(t.numel(), 3, dtype=t.dtype, device=t.device)
        if self.uniform_schedules:
            out = out + scales(self.uniform_schedules, t) @ self.uniform.to(t)
        for turb in self.turbulence:
            out = out + turb.at(t)
        return out


def make_flow(cfg: FlowConfig, *, dtype: torch.dtype, device) -> Flow | None:
    """The tensors of a :class:`FlowConfig` (None when it is empty)."""
    if cfg.empty:
        return None
    opts = dict(dtype=dtype, device=device)
    spatial = [p for p in cfg.parts if p.kind != "uniform"]
    uniform = [p for p in cfg.parts if p.kind == "uniform"]
    field = None
    if spatial:
        numbers = torch.zeros(len(spatial), NUMBERS, dtype=torch.float64)
        for i, p in enumerate(spatial):
            numbers[i, :len(p.numbers)] = torch.tensor(p.numbers, dtype=torch.float64)
        grids = tuple(None if p.grid is None else torch.as_tensor(p.grid.values).to(**opts) for p in spatial)
        field = Field(tuple(p.kind for p in spatial), numbers.to(**opts), grids, tuple(p.schedules for p in spatial),
                      tuple(tuple(r) for r in numbers.tolist()))
    vel = torch.tensor([p.numbers for p in uniform], **opts).reshape(-1, 3)
    return Flow(field, vel, tuple(p.schedules for p in uniform), tuple(Turbulence(t) for t in cfg.turbulence))
