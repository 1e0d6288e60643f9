"""Drag and lift of the water on every surface element (MODEL.md section 4, eq. 6-12).

Works in the body frame: the water's velocity relative to the body is rotated in once per
agent, so the per-element geometry never has to be rotated. Coefficient curves are
piecewise-linear tables over ``|theta|`` in ``[0, pi/2]``, extended as an even function for
``c_d`` and an odd one for ``c_l`` (so a plate pushed from either side feels lift the right way).

Degenerate cases give zero force, never NaN: a zero-area element, a zero relative velocity,
and flow (almost) exactly along the normal (``|d x n| < 1e-6``, where ``c_l(90 deg) = 0`` is
required, so the dropped lift is negligible).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

_TINY = 1e-30


@dataclass(frozen=True)
class Coefficients:
    """``c_d`` and ``c_l`` as piecewise-linear tables on one uniform grid over ``[0, pi/2]``.

    The grid step is the largest that holds every breakpoint of both tables (the greatest
    common divisor of the breakpoints, in 1/1000 degree), so the lookup is exact and costs a
    multiply and a gather instead of a search. ``values: [R, 4]`` rows are
    ``(cd0, cd_slope, cl0, cl_slope)`` per grid interval.
    """

    step: float  # radians
    cd0: torch.Tensor  # [R]
    cd_slope: torch.Tensor
    cl0: torch.Tensor
    cl_slope: torch.Tensor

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
        return Coefficients(step, cd[:-1].to(**to), ((cd[1:] - cd[:-1]) / step).to(**to),
                            cl[:-1].to(**to), ((cl[1:] - cl[:-1]) / step).to(**to))

    def __call__(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``theta: [...]`` in ``[-pi/2, pi/2]`` -> ``(c_d, c_l)``, each ``[...]``; c_d even, c_l odd."""
        mag = theta.abs()
        cell = torch.floor(mag * (1.0 / self.step)).clamp_max(self.cd0.numel() - 1)
        i = cell.long().clamp(0, self.cd0.numel() - 1)  # a NaN angle reads row 0 and stays NaN via dx
        dx = mag - cell * self.step
        cd = self.cd0.take(i) + self.cd_slope.take(i) * dx
        cl = (self.cl0.take(i) + self.cl_slope.take(i) * dx) * torch.sign(theta)
        return cd, cl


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
                   areas: torch.Tensor, area: torch.Tensor, velocities: torch.Tensor) -> torch.Tensor:
    """Drag plus lift on every element, body frame, in component planes.

    ``flow: [B, 3]`` water velocity relative to the centre of mass (``v0 - v``, body frame);
    ``omega: [B, 3]`` angular velocity (body frame); ``centres: [B, 3, E]`` element positions
    ``x_i`` relative to the centre of mass; ``areas: [B, 3, E]`` vector areas ``s_i n_i``;
    ``area: [B, E]`` ``s_i``; ``velocities: [B, 3, E]`` deformation velocities ``xdot_i``.
    Returns ``D_i + L_i: [B, 3, E]``.
    """
    cx, cy, cz = centres.unbind(1)
    ax, ay, az = areas.unbind(1)
    fx, fy, fz = flow[:, :, None].unbind(1)
    ox, oy, oz = omega[:, :, None].unbind(1)
    vx, vy, vz = velocities.unbind(1)
    ux = fx - vx - (oy * cz - oz * cy)  # eq. (6): v0 - xdot_i - v - w x x_i
    uy = fy - vy - (oz * cx - ox * cz)
    uz = fz - vz - (ox * cy - oy * cx)
    un = (ux * ax + uy * ay + uz * az) / (area + _TINY)  # v_i . n_i
    uu = ux * ux + uy * uy + uz * uz  # |v_i|^2
    ut = torch.sqrt((uu - un * un).clamp_min(0.0))  # |v_t|
    theta = torch.atan2(un, ut)  # eq. (7)
    cd, cl = water.coefficients(theta)
    speed = torch.sqrt(uu)
    # eq. (8)-(10): D = 1/2 c_d rho s |v|^2 d with d = v/|v|;  L = 1/2 c_l rho s |v|^2 l with
    # l = (n - (d.n) d) / |d x n|, which gives s |v|^2 l = |v| (|v|^2 s n - (v.n) s v) / |v_t|.
    half_rho = 0.5 * water.density
    # near face-on flow (|d x n| -> 0) c_l -> 0 as fast as |v_t|; below 1e-6 the lift is dropped
    lift_over = torch.where(ut > 1e-6 * speed, cl * speed / ut, 0.0)
    k_u = half_rho * area * (cd * speed - lift_over * un)
    k_a = half_rho * lift_over * uu
    if water.facing_only:  # only elements whose outer face meets the flow feel it
        facing = (un < 0).to(k_u.dtype)
        k_u, k_a = k_u * facing, k_a * facing
    return torch.stack([k_u * ux + k_a * ax, k_u * uy + k_a * ay, k_u * uz + k_a * az], dim=1)


def sum_forces(forces: torch.Tensor, centres: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Total force and torque about the centre of mass, eq. (11)-(12).
    ``forces, centres: [B, 3, E]`` -> ``([B, 3], [B, 3])``."""
    fx, fy, fz = forces.unbind(1)
    cx, cy, cz = centres.unbind(1)
    torque = torch.stack([cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx], dim=1)
    return forces.sum(-1), torque.sum(-1)
