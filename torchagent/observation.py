"""What a swimmer's sensors report: the state as 12 numbers, and the true state plus Gaussian noise.

A state ``(x, q, P, L)`` is read as ``[x (m), heading, v (m/s), w (rad/s)]``, all in world axes:
the centre, the orientation, the velocity ``v = P / M`` and the angular velocity
``w = R I0^-1 R^T L`` (eq. 5). A small change of it is 12 numbers ``[dx, r, dv, dw]`` with ``r``
a rotation vector turning the orientation in world axes (``q' = exp(r) q``): :func:`perturb`
applies such a change, :func:`difference` measures one, so that
``difference(perturb(s, d), s) = d`` (to rounding). The observation noise of a scene
(``observation_noise``, MODEL.md section 8) is independent Gaussian noise on each of the 12
numbers, drawn once per cycle start from the scene's own stream (:func:`observe`).
"""
from __future__ import annotations

import math

import torch

from . import quaternion as quat
from .rollout import State

TANGENT = 12  # numbers of a change of state: position, rotation (a rotation vector), velocity, spin
POSITION, ROTATION, VELOCITY, SPIN = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)  # their places in it


def world_inertia(model, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(I, I^-1)`` in world axes, ``R I0 R^T`` and ``R I0^-1 R^T`` (eq. 5). ``q: [B, 4]`` -> ``[B, 3, 3]`` each."""
    R = quat.to_matrix(quat.normalize(q))
    Rt = R.transpose(1, 2)
    return R @ model.inertia.to(R) @ Rt, R @ model.inertia_inv.to(R) @ Rt


def velocities(model, state: State) -> tuple[torch.Tensor, torch.Tensor]:
    """``(v, w)``: velocity and angular velocity ``[B, 3]`` each, world axes (eq. 5)."""
    _, inv = world_inertia(model, state.q)
    return state.P / model.mass, (inv @ state.L[..., None])[..., 0]


def perturb(model, state: State, delta: torch.Tensor) -> State:
    """``state`` changed by ``delta: [B, 12]`` (``[dx, r, dv, dw]``, see the module docstring)."""
    dx, r, dv, dw = delta.to(state.x).split(3, -1)
    q = quat.normalize(quat.multiply(quat.from_rotation_vector(r), state.q))
    v, w = velocities(model, state)
    inertia, _ = world_inertia(model, q)
    return State(state.x + dx, q, model.mass * (v + dv), (inertia @ (w + dw)[..., None])[..., 0])


def difference(model, a: State, b: State) -> torch.Tensor:
    """The change ``[B, 12]`` that takes ``b`` to ``a`` (``perturb(b, difference(a, b)) = a``)."""
    va, wa = velocities(model, a)
    vb, wb = velocities(model, b)
    r = quat.rotation_vector(quat.multiply(quat.normalize(a.q), quat.conjugate(quat.normalize(b.q))))
    return torch.cat([a.x - b.x, r, va - vb, wa - wb], -1)


def noise_sd(noise) -> torch.Tensor:
    """The 12 standard deviations of an :class:`~torchagent.config.ObservationNoiseConfig`, in
    the units of :func:`perturb` (the heading's degrees as radians). -> ``[12]`` float64."""
    per = (noise.position, math.radians(noise.heading), noise.velocity, noise.spin)
    return torch.tensor([p for p in per for _ in range(3)], dtype=torch.float64)


def observe(model, state: State, sd: torch.Tensor, generator: torch.Generator) -> State:
    """A noisy copy of ``state: [B]``: ``perturb`` by independent Gaussian numbers of standard
    deviations ``sd: [B, 12]`` (or ``[12]``), drawn from ``generator`` (on the CPU, float64, so a
    seed repeats on every device). Rows whose ``sd`` is all zero are returned exactly."""
    B = state.x.shape[0]
    sd = sd.to(torch.float64).expand(B, TANGENT)
    delta = torch.randn(B, TANGENT, generator=generator, dtype=torch.float64) * sd
    noisy = perturb(model, state, delta.to(device=state.x.device))
    quiet = (sd == 0).all(-1).to(state.x.device)
    return State(*(torch.where(quiet.view(B, *([1] * (t.dim() - 1))), t, n)
                   for t, n in zip(state.astuple(), noisy.astuple())))
