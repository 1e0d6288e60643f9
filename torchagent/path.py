"""The target path: a cubic Bezier ``p(u)``, ``0 <= u <= 1`` (MODEL.md sections 1 and 6).

Closest points are found by dense sampling, then Newton steps on ``(p(u) - x) . p'(u) = 0``,
kept inside a per-query window ``[lo, hi]`` so that the progress along a path that comes near
itself never jumps back (or ahead) to another branch.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from .bezier import bernstein3_t


@dataclass(frozen=True)
class ClosestPoint:
    """``u: [B]``, ``point: [B, 3]``, ``tangent: [B, 3]`` (dp/du), ``distance: [B]``."""

    u: torch.Tensor
    point: torch.Tensor
    tangent: torch.Tensor
    distance: torch.Tensor


class CubicPath:
    """``control_points: [4, 3]`` (one path) or ``[B, 4, 3]`` (one path per query row)."""

    def __init__(self, control_points: torch.Tensor):
        cp = torch.as_tensor(control_points)
        self.ctrl = cp if cp.dim() == 3 else cp[None]

    def _eval(self, u: torch.Tensor, derivative: int) -> torch.Tensor:
        """``u: [B, S]`` -> ``[B, S, 3]``."""
        w = bernstein3_t(u.to(self.ctrl.dtype), derivative)
        return torch.einsum("bsk,bkc->bsc", w, self.ctrl.expand(u.shape[0], 4, 3))

    def point(self, u: torch.Tensor) -> torch.Tensor:
        """``u: [B, S]`` -> ``[B, S, 3]``."""
        return self._eval(u, 0)

    def tangent(self, u: torch.Tensor) -> torch.Tensor:
        """``dp/du``. ``u: [B, S]`` -> ``[B, S, 3]``."""
        return self._eval(u, 1)

    def closest(self, x: torch.Tensor, lo: torch.Tensor | float = 0.0, hi: torch.Tensor | float = 1.0,
                *, samples: int = 64, newton: int = 8) -> ClosestPoint:
        """Closest path point to ``x: [B, 3]`` with ``u`` in ``[lo, hi]`` (``[B]`` or scalars)."""
        B = x.shape[0]
        dt = self.ctrl.dtype
        lo = torch.as_tensor(lo, dtype=dt, device=x.device).expand(B).clamp(0, 1)
        hi = torch.as_tensor(hi, dtype=dt, device=x.device).expand(B).clamp(0, 1)
        hi = torch.maximum(hi, lo)
        s = torch.linspace(0, 1, samples, dtype=dt, device=x.device)
        u = lo[:, None] + (hi - lo)[:, None] * s[None]  # [B, S]
        d2 = ((self.point(u) - x[:, None].to(dt)) ** 2).sum(-1)
        u = u.gather(1, d2.argmin(1, keepdim=True))  # [B, 1]
        xx = x[:, None].to(dt)
        for _ in range(newton):
            p, dp, ddp = self._eval(u, 0), self._eval(u, 1), self._eval(u, 2)
            g = ((p - xx) * dp).sum(-1)
            h = (dp * dp).sum(-1) + ((p - xx) * ddp).sum(-1)
            step = torch.where(h > 1e-12, g / h.clamp_min(1e-12), torch.zeros_like(g))
            u = torch.minimum(torch.maximum(u - step, lo[:, None]), hi[:, None])
        p, dp = self._eval(u, 0)[:, 0], self._eval(u, 1)[:, 0]
        return ClosestPoint(u[:, 0], p, dp, (p - x.to(dt)).norm(dim=-1))

