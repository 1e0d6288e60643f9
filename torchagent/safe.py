"""Operations of the torch step whose gradients stay finite where the plain ones give inf or NaN
(MODEL.md section 4, "Gradients"), with the plain ones' forward values bit for bit.

The plain ``torch.sqrt`` has an infinite derivative at 0, and ``torch.where(keep, a / b, 0)``
still divides by the ``b = 0`` it does not keep: its backward multiplies the zero gradient of the
branch not taken by an infinite one, which is NaN. Here the branch not taken never sees the bad
input at all.
"""
from __future__ import annotations

import torch


def sqrt0(x: torch.Tensor) -> torch.Tensor:
    """``torch.sqrt(x)`` with the derivative 0 where ``x`` is 0 (a norm of a zero vector, whose
    input ``|v|^2`` has a zero derivative there too); the same values, signed zeros and NaN
    included."""
    nonzero = x != 0
    return torch.where(nonzero, torch.sqrt(torch.where(nonzero, x, 1.0)), x * 0)


def divide_where(keep: torch.Tensor, num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    """``torch.where(keep, num / den, 0)`` without dividing by the ``den`` it does not keep."""
    return torch.where(keep, num / torch.where(keep, den, 1.0), 0.0)
