"""The rollout step as it was before issue #9 (commit 388ea5f), kept for the benchmarks only.

``tools/bench_rollout.py`` and ``tools/bench_search.py`` time it side by side with today's step
in one run, so the speed-up is a ratio measured on one machine under one load. Same physics as
:func:`torchagent.rollout.make_step` (the tests check today's step; this copy is not used by
the toolkit). Its pieces are the old ones, verbatim in substance: the per-element forces
stacked to ``[B, 3, E]`` and summed after, the coefficient tables read by ``take``.
"""
from __future__ import annotations

import torch

from torchagent import quaternion as quat
from torchagent.deform import Geometry
from torchagent.integrators import get_integrator
from torchagent.backends import CompiledStep, EagerStep
from torchagent.rollout import step_nodes
from torchagent.water import _TINY


def _coefficients(c, theta):
    mag = theta.abs()
    cell = torch.floor(mag * (1.0 / c.step)).clamp_max(c.cd0.numel() - 1)
    i = cell.long().clamp(0, c.cd0.numel() - 1)
    dx = mag - cell * c.step
    cd = c.cd0.take(i) + c.cd_slope.take(i) * dx
    cl = (c.cl0.take(i) + c.cl_slope.take(i) * dx) * torch.sign(theta)
    return cd, cl


def _element_forces(water, flow, omega, centres, areas, area, velocities):
    cx, cy, cz = centres.unbind(1)
    ax, ay, az = areas.unbind(1)
    fx, fy, fz = flow[:, :, None].unbind(1)
    ox, oy, oz = omega[:, :, None].unbind(1)
    vx, vy, vz = velocities.unbind(1)
    ux = fx - vx - (oy * cz - oz * cy)
    uy = fy - vy - (oz * cx - ox * cz)
    uz = fz - vz - (ox * cy - oy * cx)
    un = (ux * ax + uy * ay + uz * az) / (area + _TINY)
    uu = ux * ux + uy * uy + uz * uz
    ut = torch.sqrt((uu - un * un).clamp_min(0.0))
    theta = torch.atan2(un, ut)
    cd, cl = _coefficients(water.coefficients, theta)
    speed = torch.sqrt(uu)
    half_rho = 0.5 * water.density
    lift_over = torch.where(ut > 1e-6 * speed, cl * speed / ut, 0.0)
    k_u = half_rho * area * (cd * speed - lift_over * un)
    k_a = half_rho * lift_over * uu
    if water.facing_only:
        facing = (un < 0).to(k_u.dtype)
        k_u, k_a = k_u * facing, k_a * facing
    return torch.stack([k_u * ux + k_a * ax, k_u * uy + k_a * ay, k_u * uz + k_a * az], dim=1)


def _sum_forces(forces, centres):
    fx, fy, fz = forces.unbind(1)
    cx, cy, cz = centres.unbind(1)
    torque = torch.stack([cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx], dim=1)
    return forces.sum(-1), torque.sum(-1)


def _geometry(model, z, zdot):
    B = z.shape[0]
    E = model.n_elements
    g = (z @ model.geom_basis).view(B, 9, E) + model.geom_rest.view(9, E)
    centres = g[:, 0:3]
    d1x, d1y, d1z = g[:, 3:6].unbind(1)
    d2x, d2y, d2z = g[:, 6:9].unbind(1)
    areas = 0.5 * torch.stack([d1y * d2z - d1z * d2y, d1z * d2x - d1x * d2z, d1x * d2y - d1y * d2x], dim=1)
    area = torch.sqrt((areas * areas).sum(1))
    velocities = (zdot @ model.centre_basis).view(B, 3, E)
    return Geometry(centres, areas, area, velocities)


def _derivative(model, water, geom, y, v0):
    x, q, P, L = y
    R = quat.to_matrix(quat.normalize(q))
    Rt = R.transpose(1, 2)
    v = P / model.mass
    omega_b = (Rt @ L[..., None])[..., 0] @ model.inertia_inv
    flow_b = (Rt @ (v0 - v)[..., None])[..., 0]
    f = _element_forces(water, flow_b, omega_b, geom.centres, geom.areas, geom.area, geom.velocities)
    F_b, tau_b = _sum_forces(f, geom.centres)
    F = (R @ F_b[..., None])[..., 0]
    tau = (R @ tau_b[..., None])[..., 0]
    omega = (R @ omega_b[..., None])[..., 0]
    return (v, 0.5 * quat.omega_times(omega, q), F, tau)


def make_baseline_step(model, water, integrator: str, dt: float, backend: str = "eager", unroll: int = 1):
    """The old ``make_step``: same call signature and contract as today's (``backend``: eager or
    compiled)."""
    integ = get_integrator(integrator)
    D, _ = step_nodes(integrator)

    def one(g0, z, zdot, v0, y):
        geoms = [g0] + [_geometry(model, z[:, m], zdot[:, m]) for m in range(z.shape[1])]

        def f(node, yy):
            return _derivative(model, water, geoms[node], yy, v0[:, node])

        x, q, P, L = integ.step(f, y, dt)
        return (x, quat.normalize(q), P, L), geoms[-1]

    def step(g, z, zdot, v0, y):
        states = []
        for u in range(unroll):
            y, g = one(g, z[:, u * D:(u + 1) * D], zdot[:, u * D:(u + 1) * D], v0[:, u * D:(u + 1) * D + 1], y)
            states.append(y)
        return states, g

    if backend == "eager":
        return EagerStep(step, unroll)
    return CompiledStep(step, unroll, eager=make_baseline_step(model, water, integrator, dt))
