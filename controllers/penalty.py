"""The penalty of one cycle, eq. (13)-(19) (MODEL.md section 6), vectorized over a population.

Lower is better. **[decision]** On the path, ``(p - x) / |p - x|`` is undefined and is taken as
zero (MODEL.md section 6); so is any other zero-length direction. Taken literally that term
jumps from zero to a unit vector at any rounding-sized distance from the path, which made the
search chase float noise, so it is ``(p - x) / max(|p - x|, band)``: zero on the path, growing
linearly inside a thin band (``planner.return_band``, 0.1 body lengths by default) and a unit
vector outside it, as in eq. (15) and (17). A non-finite result (a diverged rollout) becomes
``+inf``: it always loses and the optimisers never let it into a population.
"""
from __future__ import annotations

import torch

_EPS = 1e-12


def _unit(v: torch.Tensor) -> torch.Tensor:
    """``v / |v|``, zero where ``|v| = 0``. ``[B, 3]`` -> ``[B, 3]``."""
    n = v.norm(dim=-1, keepdim=True)
    return torch.where(n > _EPS, v / n.clamp_min(_EPS), torch.zeros_like(v))


def _toward(v: torch.Tensor, band: float) -> torch.Tensor:
    """``v / max(|v|, band)``: the return-to-path direction of eq. (15) and (17)."""
    n = v.norm(dim=-1, keepdim=True)
    return v / n.clamp_min(max(band, _EPS))


def cycle_penalty(x0: torch.Tensor, x1: torch.Tensor, r: torch.Tensor, p0: torch.Tensor, pdot0: torch.Tensor,
                  p1: torch.Tensor, pdot1: torch.Tensor,
                  weights: tuple[float, float, float, float] = (0.3, 0.3, 0.1, 0.3), *,
                  band: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """E of eq. (13) and its four terms.

    ``x0, x1: [B, 3]`` centre before and after the cycle; ``r: [B, 3]`` principal-axis direction
    after it; ``p0, p1: [B, 3]`` closest path points to ``x0, x1``; ``pdot0, pdot1: [B, 3]`` the
    path tangents there; ``band`` (m) the return band. Returns ``(E [B], terms [B, 4])``.
    """
    move = x1 - x0
    e1 = ((x1 - p1) ** 2).sum(-1)  # eq. (14)
    dx_star = _unit(pdot0) + _toward(p0 - x0, band)  # eq. (15)
    e2 = ((_unit(move) - _unit(dx_star)) ** 2).sum(-1)  # eq. (16)
    r_star = _unit(pdot1) + _toward(p1 - x1, band)  # eq. (17)
    e3 = ((_unit(r) - _unit(r_star)) ** 2).sum(-1)  # eq. (18)
    e4 = torch.exp(-move.norm(dim=-1))  # eq. (19)
    terms = torch.stack([e1, e2, e3, e4], -1)
    w = torch.tensor(weights, dtype=terms.dtype, device=terms.device)
    e = terms @ w  # eq. (13)
    bad = ~torch.isfinite(e) | ~torch.isfinite(x1).all(-1) | ~torch.isfinite(r).all(-1)
    return torch.where(bad, torch.full_like(e, float("inf")), e), terms
