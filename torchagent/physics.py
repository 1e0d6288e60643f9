"""The physics of one step in torch: the state's derivative (eq. (4) with eq. (5) and the water
forces, MODEL.md sections 2-4) and the integrator steps built on it, as the eager and compiled
steps of :mod:`torchagent.backends` run them. All work per element is done in the body frame;
only per-agent vectors are rotated."""
from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import torch

from . import quaternion as quat
from .deform import Geometry, geometry
from .field import Field
from .integrators import State4, get_integrator, step_nodes
from .water import Water, element_forces, sum_forces, total_forces

if TYPE_CHECKING:
    from .agent import AgentModel


def derivative(model: AgentModel, water: Water, geom: Geometry, y: State4, v0: torch.Tensor,
               want_forces: bool = False, fused: bool = True, scale: torch.Tensor | None = None,
               field: Field | None = None):
    """``dY/dt`` of eq. (4) with eq. (5) and the water forces. ``v0: [B, 3]`` world frame, the water
    velocity that is the same everywhere; in a ``field`` of P parts ``v0: [B, 3 + P]``, with each
    part's scale after it, and the water at element i is ``v0 + field(x + R x_i)`` (MODEL.md
    section 4.1); ``scale: [B]`` a factor on each agent's water forces (None: 1; a believed density
    or table error, MODEL.md section 8), or ``[B, 2]``: that factor and one more on the lift alone
    (a lift table off by its own factor).
    ``fused``: force and torque as six sums of ``[B, E]`` planes (:func:`total_forces`, one loop
    per force pass when compiled), else the per-element forces stacked to ``[B, 3, E]`` and summed
    (:func:`sum_forces`), which compiles to faster code at small batches. Same numbers."""
    lift = None
    if scale is not None and scale.dim() == 2:
        scale, lift = scale[:, 0], scale[:, 1]
    x, q, P, L = y
    R = quat.to_matrix(quat.normalize(q))  # [B, 3, 3]
    Rt = R.transpose(1, 2)
    v = P / model.mass  # eq. (5)
    omega_b = model.angular_velocity(R, L)  # eq. (5), body axes
    if field is None:
        flow_b = (Rt @ (v0 - v)[..., None])[..., 0]  # [B, 3]
    else:  # the water at every element centre, eq. (6) with v0 = v0(x_i): [B, 3, E]
        felt = field.velocity(R @ geom.centres + x[..., None], v0[:, 3:])
        flow_b = Rt @ ((v0[:, :3] - v)[..., None] + felt)
    if fused:
        F_b, tau_b = total_forces(water, flow_b, omega_b, geom.centres, geom.areas, geom.area, geom.velocities, lift)
    else:
        F_b, tau_b = sum_forces(element_forces(water, flow_b, omega_b, geom.centres, geom.areas, geom.area,
                                               geom.velocities, lift), geom.centres)  # eq. (6)-(12)
    if scale is not None:
        F_b, tau_b = F_b * scale[:, None], tau_b * scale[:, None]
    F = (R @ F_b[..., None])[..., 0]
    tau = (R @ tau_b[..., None])[..., 0]
    omega = (R @ omega_b[..., None])[..., 0]
    dy = (v, 0.5 * quat.omega_times(omega, q), F, tau)  # eq. (4)
    if want_forces:  # per-element forces and element centres, [B, 3, E], world
        f = element_forces(water, flow_b, omega_b, geom.centres, geom.areas, geom.area, geom.velocities, lift)
        f = f if scale is None else f * scale[:, None, None]
        return dy, R @ f, R @ geom.centres + x[..., None]
    return dy


FUSED_FROM = 32  # batches from which an unrolled torch step sums the element forces fused (see torch_step)


def torch_step(model: AgentModel, water: Water, integrator: str, dt: float, unroll: int):
    """``unroll`` integrator steps of the torch step as one pure function of tensors:
    ``step(g0, z, zdot, v0, y, scale, field) -> (states [B, unroll, 13], g_end)``, the arguments
    and results of :class:`~torchagent.backends.Step`.

    An unrolled step (the small batches) reads the coefficient tables by gathering, not by the
    select chain of :meth:`Coefficients.of_flow` (in a 10-step graph that chain makes compiling
    several times slower for little speed), and sums stacked element forces below
    :data:`FUSED_FROM` agents, where the fused sums are slower. ``tools/bench_rollout.py`` measures
    both (docs/benchmarks/step.md)."""
    integ = get_integrator(integrator)
    D, _ = step_nodes(integrator)
    if unroll > 1 and water.coefficients.cells is not None:
        water = replace(water, coefficients=replace(water.coefficients, cells=None))

    def one(g0: Geometry, z: torch.Tensor, zdot: torch.Tensor, v0: torch.Tensor, y: State4, scale, field):
        geoms = [g0] + [geometry(model, z[:, m], zdot[:, m]) for m in range(z.shape[1])]

        def f(node: int, yy: State4) -> State4:
            return derivative(model, water, geoms[node], yy, v0[:, node], fused=fused, scale=scale, field=field)

        fused = unroll == 1 or y[0].shape[0] >= FUSED_FROM  # decided when a graph is traced
        x, q, P, L = integ.step(f, y, dt)
        return (x, quat.normalize(q), P, L), geoms[-1]

    def step(g: Geometry, z: torch.Tensor, zdot: torch.Tensor, v0: torch.Tensor, y: State4, scale, field):
        states = []
        for u in range(unroll):
            y, g = one(g, z[:, u * D:(u + 1) * D], zdot[:, u * D:(u + 1) * D], v0[:, u * D:(u + 1) * D + 1], y,
                       scale, field)
            states.append(torch.cat(y, 1))
        return torch.stack(states, 1), g  # x, q, P, L side by side

    return step
