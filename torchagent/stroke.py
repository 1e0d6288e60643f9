"""The oscillation of an actuated control point, eq. (1)-(2) (MODEL.md section 2)."""
from __future__ import annotations

import torch


def phi(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Rotation angle at cycle time ``t = n / N`` in ``[0, 1]``, eq. (2).

    ``a, b: [...]`` broadcast with ``t: [...]``. ``phi(0) = phi(1) = 0``, ``phi(b) = a``.
    """
    rise = a * torch.sin(torch.pi * t / (2 * b))
    fall = a * torch.cos(torch.pi * (t - b) / (2 * (1 - b)))
    return torch.where(t <= b, rise, fall)


def phi_rate(a: torch.Tensor, b: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """``d phi / d t`` per unit of cycle time (divide by the cycle's duration for rad/s)."""
    rise = a * (torch.pi / (2 * b)) * torch.cos(torch.pi * t / (2 * b))
    fall = -a * (torch.pi / (2 * (1 - b))) * torch.sin(torch.pi * (t - b) / (2 * (1 - b)))
    return torch.where(t <= b, rise, fall)
