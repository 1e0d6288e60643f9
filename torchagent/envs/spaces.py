"""The environment's action and observation: one cycle's strokes, and the situation at its start.

**Action** ``[2K]`` (16 for the jellyfish's 8 groups) in ``[-1, 1]``: ``a_1, b_1, ..., a_K, b_K``
(eq. 1-2: group ``k``'s swing amplitude and the fraction of the cycle its power stroke takes), each
scaled linearly to the scene's stroke bounds (``optimizer.bounds``: ``-1`` is the low bound,
``1`` the high one). The scaling is done in float64 and rounded to the model's dtype once, so the
strokes of a float32 model come back exactly from :meth:`StrokeScale.actions`.

**Observation** (float32): the 22 numbers of the context the controller library's lookup uses
(:func:`controllers.context.context`, ``CONTEXT_NAMES``: the water relative to the agent, the
target point, the offset from the path, the path's tangent and curvature, the agent's velocity
and spin, all in the body frame, in body lengths and cycles), its water block from the scene's
believed current (``water.current``), never its ``truth``; with ``observe="belief"`` five more,
:data:`BELIEF_NAMES`: the filter's believed current in the body frame (BL per cycle) and its
force scale and lift factor (:mod:`controllers.estimator`).
"""
from __future__ import annotations

import numpy as np
import torch

from controllers.context import CONTEXT_NAMES

BELIEF_NAMES = ("belief_current_x", "belief_current_y", "belief_current_z", "belief_force_scale",
                "belief_lift_factor")
OBSERVE = {"context": CONTEXT_NAMES, "belief": CONTEXT_NAMES + BELIEF_NAMES}  # observe=: the numbers' names


def action_names(groups: int) -> tuple[str, ...]:
    """``a_1, b_1, ..., a_K, b_K`` (1-based as the agent file's groups are counted)."""
    return tuple(f"{p}_{k + 1}" for k in range(groups) for p in "ab")


class StrokeScale:
    """Actions in ``[-1, 1]`` to strokes within ``bounds_a``, ``bounds_b`` (an
    :class:`~torchagent.config.OptimizerConfig`'s) and back, for ``groups`` groups."""

    def __init__(self, bounds, groups: int, dtype: torch.dtype):
        lo = torch.tensor([bounds.bounds_a[0], bounds.bounds_b[0]], dtype=torch.float64)
        hi = torch.tensor([bounds.bounds_a[1], bounds.bounds_b[1]], dtype=torch.float64)
        self.mid, self.half, self.groups, self.dtype = (lo + hi) / 2, (hi - lo) / 2, groups, dtype

    def strokes(self, actions) -> torch.Tensor:
        """``actions: [B, 2K]`` (any real numbers; clipped to ``[-1, 1]``) -> strokes ``[B, K, 2]``
        in the model's dtype. Non-finite actions are a ValueError naming the envs."""
        a = torch.as_tensor(np.asarray(actions, dtype=np.float64))
        if a.dim() != 2 or a.shape[1] != 2 * self.groups:
            raise ValueError(f"actions must be [num_envs, {2 * self.groups}], got {list(a.shape)}")
        bad = ~torch.isfinite(a).all(1)
        if bool(bad.any()):
            raise ValueError(f"non-finite actions for envs {bad.nonzero()[:, 0].tolist()}")
        a = a.clamp(-1.0, 1.0).view(-1, self.groups, 2)
        return (self.mid + self.half * a).to(self.dtype)

    def actions(self, strokes: torch.Tensor) -> np.ndarray:
        """Strokes ``[B, K, 2]`` -> the actions ``[B, 2K]`` (float64) that give them."""
        a = (strokes.detach().cpu().to(torch.float64) - self.mid) / self.half
        return a.reshape(a.shape[0], -1).numpy()
