"""Unit quaternions ``[w, x, y, z]``, batch first (MODEL.md section 3, eq. 4-5)."""
from __future__ import annotations

import torch


def multiply(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Hamilton product. ``p, q: [..., 4]`` -> ``[..., 4]``."""
    pw, px, py, pz = p.unbind(-1)
    qw, qx, qy, qz = q.unbind(-1)
    return torch.stack([
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    ], dim=-1)


def omega_times(w: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """``[0, w] * q``, the quaternion product of eq. (4). ``w: [..., 3]``, ``q: [..., 4]`` -> ``[..., 4]``."""
    wx, wy, wz = w.unbind(-1)
    qw, qx, qy, qz = q.unbind(-1)
    return torch.stack([
        -wx * qx - wy * qy - wz * qz,
        wx * qw + wy * qz - wz * qy,
        -wx * qz + wy * qw + wz * qx,
        wx * qy - wy * qx + wz * qw,
    ], dim=-1)


def to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrix R of a unit quaternion. ``q: [..., 4]`` -> ``[..., 3, 3]`` (body to world)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(q.shape[:-1] + (3, 3))


def rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``R(q) v``. ``q: [..., 4]``, ``v: [..., 3]`` -> ``[..., 3]``."""
    return (to_matrix(q) @ v[..., None])[..., 0]


def from_axis_angle(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """``axis: [..., 3]`` (unit), ``angle: [...]`` -> ``[..., 4]``."""
    half = 0.5 * angle
    return torch.cat([torch.cos(half)[..., None], axis * torch.sin(half)[..., None]], dim=-1)


def from_two_vectors(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """The shortest rotation taking direction ``a`` to direction ``b``. ``[..., 3]`` -> ``[..., 4]``."""
    a = a / a.norm(dim=-1, keepdim=True)
    b = b / b.norm(dim=-1, keepdim=True)
    d = (a * b).sum(-1)
    c = torch.cross(a, b, dim=-1)
    q = torch.cat([(1 + d)[..., None], c], dim=-1)
    # antiparallel: turn half way round any axis perpendicular to a
    helper = torch.where((a[..., :1].abs() < 0.9), torch.tensor([1.0, 0, 0], dtype=a.dtype, device=a.device),
                         torch.tensor([0, 1.0, 0], dtype=a.dtype, device=a.device))
    perp = torch.cross(a, helper, dim=-1)
    flip = torch.cat([torch.zeros_like(d)[..., None], perp], dim=-1)
    q = torch.where((d < -1 + 1e-9)[..., None], flip, q)
    return q / q.norm(dim=-1, keepdim=True)


def normalize(q: torch.Tensor) -> torch.Tensor:
    return q / q.norm(dim=-1, keepdim=True)


def from_rotation_vector(r: torch.Tensor) -> torch.Tensor:
    """The turn by ``|r|`` radians about ``r / |r|`` (the exponential map). ``[..., 3]`` -> ``[..., 4]``."""
    angle = r.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    # sin(a/2)/a, with its series near 0 (no division by a zero angle)
    k = torch.where(angle > 1e-4, torch.sin(half) / angle.clamp_min(1e-30), 0.5 - angle * angle / 48)
    return torch.cat([torch.cos(half), r * k], dim=-1)


def rotation_vector(q: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`from_rotation_vector`, the shorter way round (angle <= pi). ``[..., 4]`` -> ``[..., 3]``."""
    q = torch.where(q[..., :1] < 0, -q, q)  # q and -q are the same turn
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., :1])
    k = torch.where(s > 1e-8, angle / s.clamp_min(1e-30), 2.0 / q[..., :1].clamp_min(1e-30))
    return v * k


def conjugate(q: torch.Tensor) -> torch.Tensor:
    """The inverse turn of a unit quaternion. ``[..., 4]`` -> ``[..., 4]``."""
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)
