"""The deformed surface elements of a batch of agents, body frame (MODEL.md sections 1-2).

The element geometry depends on the strokes and the cycle time only, never on the state, so
the stroke coefficients of a whole cycle are computed at once (:func:`cycle_coefficients`) and
each step turns them into geometry with one matmul against the agent's basis
(:attr:`AgentModel.geom_basis`).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .agent import AgentModel
from .safe import sqrt0
from .stroke import phi, phi_rate


@dataclass(frozen=True)
class Geometry:
    """Surface elements at one instant, body frame, relative to the rest centre of mass.

    Vectors are stored as component planes, ``[B, 3, E]``, which keeps every per-element
    operation a contiguous row operation. ``centres: [B, 3, E]``, ``areas: [B, 3, E]``
    (vector area ``s n``, outward), ``area: [B, E]``, ``velocities: [B, 3, E]`` deformation
    velocity ``xdot_i`` (m/s).
    """

    centres: torch.Tensor
    areas: torch.Tensor
    area: torch.Tensor
    velocities: torch.Tensor


def cycle_coefficients(strokes: torch.Tensor, times: torch.Tensor, duration: float):
    """Angles and their modal coefficients over a cycle.

    ``strokes: [B, K, 2]`` (a, b), ``times: [S]`` cycle times in ``[0, 1]``, ``duration`` the
    cycle's length in seconds. Returns ``phi: [B, S, K]``, ``z: [B, S, 2K]`` =
    ``[cos phi - 1, sin phi]`` and ``zdot: [B, S, 2K]``, its time derivative (1/s).
    """
    a = strokes[:, None, :, 0]
    b = strokes[:, None, :, 1]
    t = times[None, :, None]
    ang = phi(a, b, t)  # eq. (2)
    rate = phi_rate(a, b, t) / duration
    c, s = torch.cos(ang), torch.sin(ang)
    z = torch.cat([c - 1.0, s], dim=-1)
    zdot = torch.cat([-rate * s, rate * c], dim=-1)
    return ang, z, zdot


def cycle_angles(strokes: torch.Tensor, times: torch.Tensor) -> torch.Tensor:
    """The angles of :func:`cycle_coefficients` alone: ``phi: [B, S, K]`` (the same numbers), for
    a step that makes the modal coefficients itself (the C step)."""
    return phi(strokes[:, None, :, 0], strokes[:, None, :, 1], times[None, :, None])


def geometry(model: AgentModel, z: torch.Tensor, zdot: torch.Tensor) -> Geometry:
    """Elements from modal coefficients. ``z, zdot: [B, 2K]``."""
    B = z.shape[0]
    E = model.n_elements
    g = (z @ model.geom_basis).view(B, 9, E) + model.geom_rest.view(9, E)  # the add fuses downstream
    centres = g[:, 0:3]
    d1x, d1y, d1z = g[:, 3:6].unbind(1)
    d2x, d2y, d2z = g[:, 6:9].unbind(1)
    areas = 0.5 * torch.stack([d1y * d2z - d1z * d2y, d1z * d2x - d1x * d2z, d1x * d2y - d1y * d2x], dim=1)
    area = sqrt0((areas * areas).sum(1))  # a zero-area element gets a finite gradient
    velocities = (zdot @ model.centre_basis).view(B, 3, E)
    return Geometry(centres, areas, area, velocities)

