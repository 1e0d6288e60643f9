"""Drag and lift of the water on every surface element (MODEL.md section 4, eq. 6-12).

Works in the body frame: the water's velocity relative to the body is rotated in once per
agent, so the per-element geometry never has to be rotated. Coefficient curves are
piecewise-linear tables over ``|theta|`` in ``[0, pi/2]``, extended as an even function for
``c_d`` and an odd one for ``c_l`` (so a plate pushed from either side feels lift the right way).

Degenerate cases give zero force, never NaN: a zero-area element, a zero relative velocity,
and flow (almost) exactly along the normal (``|d x n| <= LIFT_CUTOFF``, where ``c_l(90 deg) = 0`` is
required, so the dropped lift is negligible).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .safe import divide_where, sqrt0

TINY = 1e-30  # an element's inverse area is 1 / (s + TINY): zero-area elements feel no force
LIFT_CUTOFF = 1e-6  # the lift is dropped where |v_t| <= LIFT_CUTOFF |v| (face-on flow, eq. 8-10)
SELECT_ROWS = 64  # compiled steps select among at most this many cells instead of gathering
_CELL = math.radians(5.0)  # the select path's cells are at most this wide (its atan series, below)


@dataclass(frozen=True)
class Coefficients:
    """``c_d`` and ``c_l`` as piecewise-linear tables on one uniform grid over ``[0, pi/2]``.

    The grid step is the largest that holds every breakpoint of both tables (the greatest
    common divisor of the breakpoints, in 1/1000 degree), so the lookup is exact and costs a
    multiply and a gather instead of a search. Per grid interval: ``cd0, cl0`` the values at its
    start, ``cd_slope, cl_slope`` the slopes (per radian), each ``[R]``.

    ``cells`` holds the same tables for a compiled step (:meth:`of_flow`), as host numbers in the
    tables' dtype, one row per cell of at most 5 degrees (the grid's intervals, split evenly if
    wider): ``(cd0, cd_slope, cl0, cl_slope, cos, sin, sin / (sin + cos))`` of the cell's start angle. None when
    that would take more than ``SELECT_ROWS`` cells (a very fine table): then compiled steps
    gather too.
    """

    step: float  # radians
    cd0: torch.Tensor  # [R]
    cd_slope: torch.Tensor
    cl0: torch.Tensor
    cl_slope: torch.Tensor
    cells: tuple[tuple[float, ...], ...] | None = None
    columns: torch.Tensor | None = None  # [R, 4]: the four columns side by side, for the eager gather

    @staticmethod
    def from_tables(drag: torch.Tensor, lift: torch.Tensor, *, dtype: torch.dtype | None = None,
                    device: torch.device | str | None = None) -> "Coefficients":
        """``drag, lift: [R, 2]`` rows (radians, value), first angle 0, last pi/2.

        The grid is built on the host in float64 (once per water, so the tables must be readable
        there: not meta tensors); the result is put on ``device`` in ``dtype``, by default those
        of ``drag``.
        """
        to = dict(dtype=dtype or drag.dtype, device=device or drag.device)
        drag, lift = (t.detach().to("cpu", torch.float64) for t in (drag, lift))
        millideg = [round(math.degrees(x) * 1000) for x in torch.cat([drag[:, 0], lift[:, 0]]).tolist()]
        g = 0
        for m in millideg:
            g = math.gcd(g, m)
        g = max(g, 10)  # at most 9000 intervals; finer breakpoints are rounded to 0.01 degree
        n = 90000 // g
        step = math.radians(g / 1000)
        grid = torch.arange(n + 1, dtype=torch.float64) * step
        cd = _interp(grid, drag[:, 0], drag[:, 1])
        cl = _interp(grid, lift[:, 0], lift[:, 1])
        cols = (cd[:-1], (cd[1:] - cd[:-1]) / step, cl[:-1], (cl[1:] - cl[:-1]) / step)
        split = math.ceil(step / _CELL - 1e-9)  # cells per grid interval
        cells = None
        if n * split <= SELECT_ROWS:
            start = torch.arange(n * split, dtype=torch.float64) * (step / split)
            j = torch.arange(n * split)
            row, off = j // split, (j % split).to(torch.float64) * (step / split)
            c, s = torch.cos(start), torch.sin(start)
            table = [cols[0][row] + cols[1][row] * off, cols[1][row], cols[2][row] + cols[3][row] * off, cols[3][row],
                     c, s, s / (s + c)]
            cells = tuple(zip(*(c.to(to["dtype"]).tolist() for c in table)))
        cols = tuple(c.to(**to) for c in cols)
        return Coefficients(step, *cols, cells=cells, columns=torch.stack(cols, 1))

    def __call__(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``theta: [...]`` in ``[-pi/2, pi/2]`` -> ``(c_d, c_l)``, each ``[...]``; c_d even, c_l odd."""
        mag = theta.abs()
        cell = torch.floor(mag * (1.0 / self.step)).clamp_max(self.cd0.numel() - 1)
        i = cell.long().clamp(0, self.cd0.numel() - 1)  # a NaN angle reads row 0 and stays NaN via dx
        dx = mag - cell * self.step
        if torch.compiler.is_compiling():  # what the unrolled compiled steps were measured with
            cd0, cds, cl0, cls = (t.take(i) for t in (self.cd0, self.cd_slope, self.cl0, self.cl_slope))
        else:  # eager: one gather of the four columns, 3 x faster than four takes, the same values
            cd0, cds, cl0, cls = torch.embedding(self.columns, i).unbind(-1)
        cd = cd0 + cds * dx
        cl = (cl0 + cls * dx) * torch.sign(theta)
        return cd, cl

    def of_flow(self, un: torch.Tensor, ut: torch.Tensor, select: bool | None = None):
        """``(c_d, c_l)`` at ``theta = atan2(un, ut)``, eq. (7), from the flow's normal part
        ``un`` and the size of its tangential part ``ut >= 0`` (``[...]`` each).

        The eager step takes ``atan2`` and gathers from the tables (:meth:`__call__`). Compiled
        (or with ``select=True``) it reads the same tables without ``atan2`` or a gather, the two
        most expensive operations of a compiled step: the cell ``k`` holding ``|theta|`` is the
        last whose start angle ``t_k`` lies below ``|theta|``, found by a chain of
        selects on ``|un| / (|un| + ut)`` (which a compiler vectorises; a gather becomes one scalar
        load per element; a cell chosen one off by rounding at its edge changes nothing but rounding), and
        the angle past the cell's start is ``atan(y / x)`` with ``(x, y)`` the flow turned back
        by ``t_k``; ``y / x <= tan 5 deg``, so an odd series to ``t^15`` gives ``atan`` to
        float64 rounding. The same function, up to rounding (tests/test_dynamics.py).
        """
        if select is None:
            select = self.cells is not None and torch.compiler.is_compiling()
        if not select:
            return self(torch.atan2(un, ut))
        a = un.abs()
        tiny = torch.finfo(a.dtype).tiny  # only a flow of exactly zero is clamped
        q = a / (a + ut).clamp_min(tiny)  # sin / (sin + cos) of |theta|: rises with it, one compare a cell
        vals = [torch.full_like(a, v) for v in self.cells[0][:6]]
        for row in self.cells[1:]:
            later = q > row[6]  # |theta| past this cell's start (no flow: q = 0, cell 0, as atan2 gives)
            vals = [torch.where(later, v, o) for v, o in zip(row[:6], vals)]
        cd0, cds, cl0, cls, c, s = vals
        t = (a * c - ut * s) / (ut * c + a * s).clamp_min(tiny)  # tan(|theta| - t_k), in [0, tan 5 deg]
        t2 = t * t
        poly = torch.full_like(t2, -1.0 / 15)
        for k in (13, 11, 9, 7, 5, 3, 1):  # atan t = t - t^3/3 + t^5/5 - ... (error < t^17/17)
            poly = poly * t2 + (1.0 / k if k % 4 == 1 else -1.0 / k)
        dx = t * poly
        return cd0 + cds * dx, (cl0 + cls * dx) * torch.sign(un)


def _interp(x: torch.Tensor, xp: torch.Tensor, fp: torch.Tensor) -> torch.Tensor:
    """np.interp in torch: ``x: [N]`` through the points ``(xp, fp): [R]``."""
    i = (torch.searchsorted(xp.contiguous(), x.contiguous(), right=True) - 1).clamp(0, len(xp) - 2)
    t = (x - xp[i]) / (xp[i + 1] - xp[i])
    return fp[i] + t * (fp[i + 1] - fp[i])


@dataclass(frozen=True)
class Water:
    """The water's fixed parameters, as tensors ready for the step loop."""

    density: float
    coefficients: Coefficients
    facing_only: bool = False


def element_forces(water: Water, flow: torch.Tensor, omega: torch.Tensor, centres: torch.Tensor,
                   areas: torch.Tensor, area: torch.Tensor, velocities: torch.Tensor,
                   lift: torch.Tensor | None = None) -> torch.Tensor:
    """Drag plus lift on every element, body frame, in component planes.

    ``flow: [B, 3]`` water velocity relative to the centre of mass (``v0 - v``, body frame), or
    ``[B, 3, E]`` in a field (``v0(x_i) - v``, each element's own);
    ``omega: [B, 3]`` angular velocity (body frame); ``centres: [B, 3, E]`` element positions
    ``x_i`` relative to the centre of mass; ``areas: [B, 3, E]`` vector areas ``s_i n_i``;
    ``area: [B, E]`` ``s_i``; ``velocities: [B, 3, E]`` deformation velocities ``xdot_i``;
    ``lift: [B]`` a factor on each agent's lift alone (None: 1; a believed lift table's error,
    MODEL.md section 8). Returns ``D_i + L_i: [B, 3, E]``.
    """
    return torch.stack(_element_forces(water, flow, omega, centres, areas, area, velocities, lift), dim=1)


def total_forces(water: Water, flow: torch.Tensor, omega: torch.Tensor, centres: torch.Tensor,
                 areas: torch.Tensor, area: torch.Tensor, velocities: torch.Tensor,
                 lift: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Total force and torque about the centre of mass, eq. (11)-(12), of :func:`element_forces`
    without storing them: six sums over the elements of ``[B, E]`` planes, each a reduction over
    the same rows, so a compiler fuses the whole force pass into one loop over the elements
    (stacking to ``[B, 3, E]`` first split it into several loops with buffers between them).
    Same numbers as ``sum_forces(element_forces(...), centres)``. Arguments as there ->
    ``(F [B, 3], tau [B, 3])``, body frame."""
    fx, fy, fz = _element_forces(water, flow, omega, centres, areas, area, velocities, lift)
    cx, cy, cz = centres.unbind(1)
    F = torch.stack([fx.sum(-1), fy.sum(-1), fz.sum(-1)], dim=1)  # eq. (11)
    tau = torch.stack([(cy * fz - cz * fy).sum(-1), (cz * fx - cx * fz).sum(-1), (cx * fy - cy * fx).sum(-1)],
                      dim=1)  # eq. (12)
    return F, tau


def _element_forces(water, flow, omega, centres, areas, area, velocities, lift=None):
    """:func:`element_forces` as three ``[B, E]`` planes (x, y, z)."""
    cx, cy, cz = centres.unbind(1)
    ax, ay, az = areas.unbind(1)
    fx, fy, fz = (flow if flow.dim() == 3 else flow[:, :, None]).unbind(1)  # [B, 1] or, in a field, [B, E]
    ox, oy, oz = omega[:, :, None].unbind(1)
    vx, vy, vz = velocities.unbind(1)
    ux = fx - vx - (oy * cz - oz * cy)  # eq. (6): v0 - xdot_i - v - w x x_i
    uy = fy - vy - (oz * cx - ox * cz)
    uz = fz - vz - (ox * cy - oy * cx)
    un = (ux * ax + uy * ay + uz * az) / (area + TINY)  # v_i . n_i
    uu = ux * ux + uy * uy + uz * uz  # |v_i|^2
    ut = sqrt0((uu - un * un).clamp_min(0.0))  # |v_t| (sqrt0: a finite gradient at 0, the same values)
    cd, cl = water.coefficients.of_flow(un, ut)  # eq. (7) and the tables
    if lift is not None:  # the lift table off by a factor of its own (c_l x 1 is c_l, bit for bit)
        cl = cl * lift[:, None]
    speed = sqrt0(uu)
    # eq. (8)-(10): D = 1/2 c_d rho s |v|^2 d with d = v/|v|;  L = 1/2 c_l rho s |v|^2 l with
    # l = (n - (d.n) d) / |d x n|, which gives s |v|^2 l = |v| (|v|^2 s n - (v.n) s v) / |v_t|.
    half_rho = 0.5 * water.density
    # near face-on flow (|d x n| -> 0) c_l -> 0 as fast as |v_t|; below LIFT_CUTOFF the lift is dropped
    lift_over = divide_where(ut > LIFT_CUTOFF * speed, cl * speed, ut)  # never divides by the ut it drops
    k_u = half_rho * area * (cd * speed - lift_over * un)
    k_a = half_rho * lift_over * uu
    if water.facing_only:  # only elements whose outer face meets the flow feel it
        facing = (un < 0).to(k_u.dtype)
        k_u, k_a = k_u * facing, k_a * facing
    return k_u * ux + k_a * ax, k_u * uy + k_a * ay, k_u * uz + k_a * az


def sum_forces(forces: torch.Tensor, centres: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Total force and torque about the centre of mass, eq. (11)-(12).
    ``forces, centres: [B, 3, E]`` -> ``([B, 3], [B, 3])``."""
    fx, fy, fz = forces.unbind(1)
    cx, cy, cz = centres.unbind(1)
    torque = torch.stack([cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx], dim=1)
    return forces.sum(-1), torque.sum(-1)
