"""The situation at a cycle's start as a context vector in the agent's own frame.

One function, :func:`context`, used by the library build (each entry's key) and by whatever looks
entries up. Every vector is expressed in the body frame (the agent file's axes, rotated with the
agent), so one entry serves every position and heading; lengths are in body lengths (BL), times
in cycles. The 22 numbers (``CONTEXT_NAMES``, docs/library.md "Entries"):

=================  ===  ==========  ==============================================================
block              n    unit        what
=================  ===  ==========  ==============================================================
``water``          3    BL/cycle    water velocity relative to the agent, ``v0 - v``
``target``         3    1           unit direction from the centre of mass to the target point
``target_dist``    1    BL          distance to the target point
``offset``         3    BL          from the centre of mass to the closest path point ``p0 - x``
``tangent``        3    1           unit path tangent at the closest point
``curvature``      3    1/BL        curvature vector (``kappa N``) of the path at the target point
``velocity``       3    BL/cycle    the agent's velocity ``v = P / M``
``spin``           3    rad/cycle   the agent's angular velocity ``w = I^-1 L`` (a pseudovector)
=================  ===  ==========  ==============================================================

The *target point* is the path point ``lookahead`` body lengths of arc length ahead of the
closest point (0.3 BL, a little more than the agent's best advance per cycle), or the path's
end when less is left.
"""
from __future__ import annotations

import numpy as np
import torch

from torchagent import quaternion as quat
from torchagent.path import CubicPath
from torchagent.rollout import State

BLOCKS = (("water", 3), ("target", 3), ("target_dist", 1), ("offset", 3), ("tangent", 3), ("curvature", 3),
          ("velocity", 3), ("spin", 3))
CONTEXT_NAMES = tuple(n if size == 1 else f"{n}_{c}" for n, size in BLOCKS for c in ("xyz"[:size] if size > 1 else "-"))
CONTEXT_SIZE = len(CONTEXT_NAMES)
PSEUDOVECTORS = ("spin",)  # change sign under a mirror
LOOKAHEAD = 0.3  # body lengths of arc length from the closest point to the target point
_SAMPLES = 65


def block_slices() -> dict[str, slice]:
    """Where each block lies in the context vector."""
    out, i = {}, 0
    for name, size in BLOCKS:
        out[name] = slice(i, i + size)
        i += size
    return out


def target_point(path: CubicPath, u0: torch.Tensor, length: torch.Tensor | float) -> torch.Tensor:
    """``u`` of the path point ``length`` (m) of arc length after ``u0: [B]`` (1 where the path
    ends first), from a 65-sample polyline of ``[u0, 1]``. -> ``[B]``."""
    s = torch.linspace(0, 1, _SAMPLES, dtype=u0.dtype, device=u0.device)
    u = u0[:, None] + (1 - u0[:, None]) * s[None]  # [B, n]
    p = path.point(u)
    seg = (p[:, 1:] - p[:, :-1]).norm(dim=-1)  # [B, n-1]
    cum = torch.cat([torch.zeros_like(seg[:, :1]), seg.cumsum(1)], 1)  # [B, n]
    length = torch.as_tensor(length, dtype=u0.dtype, device=u0.device).expand_as(u0)
    i = (cum < length[:, None]).sum(1).clamp(1, _SAMPLES - 1)  # first sample at or past the length
    c0, c1 = cum.gather(1, (i - 1)[:, None])[:, 0], cum.gather(1, i[:, None])[:, 0]
    w = ((length - c0) / (c1 - c0).clamp_min(1e-12)).clamp(0, 1)
    u0i, u1i = u.gather(1, (i - 1)[:, None])[:, 0], u.gather(1, i[:, None])[:, 0]
    return torch.where(cum[:, -1] <= length, torch.ones_like(u0), u0i + w * (u1i - u0i))


def body_spin(model, state: State, *, cycle_time: float) -> torch.Tensor:
    """The angular velocity ``w = I0^-1 R^T L`` in body axes, rad per cycle (eq. 5). -> ``[B, 3]``."""
    R = quat.to_matrix(quat.normalize(state.q))
    return model.angular_velocity(R, state.L) * cycle_time


def context(model, state: State, path: CubicPath, u0: torch.Tensor, water: torch.Tensor, *, cycle_time: float,
            lookahead: float = LOOKAHEAD) -> torch.Tensor:
    """The context of B agents (see the module docstring).

    ``state``: rigid-body state ``[B]``; ``path``: ``[B, 4, 3]``; ``u0: [B]`` the closest point's
    path parameter (``CycleProblem.u0``); ``water: [B, 3]`` the current at the agent (world, m/s)
    as the caller knows it; ``cycle_time`` (s). -> ``[B, 22]``.
    """
    bl = model.body_length
    R = quat.to_matrix(quat.normalize(state.q))  # body -> world
    Rt = R.transpose(1, 2)
    body = lambda v: (Rt @ v[..., None])[..., 0]  # noqa: E731
    x = state.x
    v = state.P / model.mass
    spin = body_spin(model, state, cycle_time=cycle_time)
    u0 = u0.to(x.dtype)
    p0 = path.point(u0[:, None])[:, 0]
    t0 = path.tangent(u0[:, None])[:, 0]
    ut = target_point(path, u0, lookahead * bl)
    pt = path.point(ut[:, None])[:, 0]
    d1, d2 = path.tangent(ut[:, None])[:, 0], path._eval(ut[:, None], 2)[:, 0]
    speed2 = (d1 * d1).sum(-1, keepdim=True).clamp_min(1e-24)
    kappa_n = (d2 - (d2 * d1).sum(-1, keepdim=True) * d1 / speed2) / speed2  # curvature vector, 1/m
    to_target = pt - x
    dist = to_target.norm(dim=-1, keepdim=True)
    unit = lambda w: w / w.norm(dim=-1, keepdim=True).clamp_min(1e-12)  # noqa: E731
    per_cycle = cycle_time / bl
    parts = [body(water.to(x.dtype) - v) * per_cycle, body(unit(to_target)), dist / bl, body(p0 - x) / bl,
             body(unit(t0)), body(kappa_n) * bl, body(v) * per_cycle, spin]
    return torch.cat(parts, -1)


def map_context(ctx: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """The context ``[..., 22]`` of a situation -> that of its image under the body-frame
    symmetry ``matrix: [3, 3]`` (vectors turn with it; the spin also flips under a mirror)."""
    out = np.array(ctx, dtype=np.float64, copy=True)
    det = float(np.sign(np.linalg.det(matrix)))
    for name, sl in block_slices().items():
        if sl.stop - sl.start == 3:
            out[..., sl] = ctx[..., sl] @ np.asarray(matrix).T * (det if name in PSEUDOVECTORS else 1.0)
    return out
