"""Cubic Bezier curves and bicubic Bezier patches (MODEL.md section 1).

Everything here is linear in the control points, so a tessellation is a fixed weight matrix
that maps control points to surface samples: ``samples = W @ ctrl``. The agent uses that to
turn its swinging control points into surface elements with one small matmul.
"""
from __future__ import annotations

import math

import numpy as np
import torch

_BINOM3 = (1.0, 3.0, 3.0, 1.0)


def bernstein3(u: np.ndarray) -> np.ndarray:
    """Cubic Bernstein basis. ``u: [...]`` -> ``[..., 4]``."""
    u = np.asarray(u, dtype=np.float64)[..., None]
    k = np.arange(4)
    return np.asarray(_BINOM3) * u**k * (1.0 - u) ** (3 - k)


def bernstein3_t(u: torch.Tensor, derivative: int = 0) -> torch.Tensor:
    """Cubic Bernstein basis (or its first/second derivative) in torch. ``u: [...]`` -> ``[..., 4]``."""
    u = u[..., None]
    v = 1.0 - u
    if derivative == 0:
        return torch.cat([v**3, 3 * u * v**2, 3 * u**2 * v, u**3], dim=-1)
    if derivative == 1:
        return torch.cat([-3 * v**2, 3 * v**2 - 6 * u * v, 6 * u * v - 3 * u**2, 3 * u**2], dim=-1)
    if derivative == 2:
        return torch.cat([6 * v, -12 * v + 6 * u, 6 * v - 12 * u, 6 * u], dim=-1)
    raise ValueError(f"derivative must be 0, 1 or 2, got {derivative}")


def patch_weights(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Weights of the 16 control points of a bicubic patch at parameters ``(u, v)``.

    ``u, v: [S]`` -> ``[S, 4, 4]`` with ``point = sum_ij w[s, i, j] * ctrl[i, j]``.
    """
    return bernstein3(u)[:, :, None] * bernstein3(v)[:, None, :]


def evaluate_patches(ctrl: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Points of every patch at ``(u, v)``. ``ctrl: [F, 4, 4, 3]``, ``u, v: [S]`` -> ``[F, S, 3]``."""
    return np.einsum("sij,fijc->fsc", patch_weights(u, v), ctrl)


def quarter_circle(theta0: float, radius: float = 1.0) -> np.ndarray:
    """Control points of the cubic Bezier closest to a quarter circle from ``theta0``. -> ``[4, 2]``.

    The usual k = 4/3 (sqrt 2 - 1) construction: exact at the ends and the midpoint, tangent
    continuous where consecutive quarters meet.
    """
    k = 4.0 / 3.0 * (math.sqrt(2.0) - 1.0)
    t1 = theta0 + math.pi / 2
    e0 = np.array([math.cos(theta0), math.sin(theta0)])
    e1 = np.array([math.cos(t1), math.sin(t1)])
    tan0 = np.array([-math.sin(theta0), math.cos(theta0)])
    tan1 = np.array([-math.sin(t1), math.cos(t1)])
    return radius * np.stack([e0, e0 + k * tan0, e1 - k * tan1, e1])


def split3(ctrl: np.ndarray, u: float) -> tuple[np.ndarray, np.ndarray]:
    """De Casteljau subdivision of a cubic at ``u``: the control points ``[4, D]`` of its pieces
    over ``[0, u]`` and ``[u, 1]``, each the exact sub-curve (reparametrised to ``[0, 1]``)."""
    p = np.asarray(ctrl, dtype=np.float64)
    a = (1 - u) * p[:-1] + u * p[1:]
    b = (1 - u) * a[:-1] + u * a[1:]
    c = (1 - u) * b[:-1] + u * b[1:]
    return np.stack([p[0], a[0], b[0], c[0]]), np.stack([c[0], b[1], a[2], p[3]])
