"""Symmetries of an agent: orthogonal maps of the body frame that carry the control net and its
actuated groups onto themselves (the jellyfish's quarter turns and mirrors about its axis).

If ``T`` maps group ``k``'s points onto group ``perm[k]``'s, then swinging group ``k`` by ``phi``
about its axis ``n_k``, seen through ``T``, is swinging group ``perm[k]`` by ``sign[k] * phi``:
``T R(n, phi) T^-1 = R(det(T) T n, phi)``, so ``sign[k] = +1`` where ``n_perm[k] = det(T) T n_k``
and ``-1`` where it is the opposite. The water's drag and lift (eq. 6-12) commute with any
orthogonal map (lift is ``((d x n) x d)``, a polar vector), so the mapped strokes are optimal in
the mapped situation: what a library learns in one quadrant holds in the others.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Symmetry:
    """``matrix: [3, 3]`` orthogonal, body frame; ``perm: [K]`` group k -> group perm[k];
    ``sign: [K]`` +1 / -1 on the stroke amplitude ``a``."""

    matrix: np.ndarray
    perm: np.ndarray
    sign: np.ndarray

    @property
    def det(self) -> float:
        return float(np.sign(np.linalg.det(self.matrix)))


def find_symmetry(matrix, patches: np.ndarray, groups, axis, tol: float = 1e-6) -> Symmetry:
    """Check that ``matrix`` is a symmetry of the agent and work out how it permutes the groups.

    ``patches: [F, 4, 4, 3]``; ``groups``: items with ``points`` ``(patch, i, j)`` and ``axis``.
    The map is about the agent file's origin; a map that carries the body onto itself also keeps
    its centre of mass fixed, so it is the same map about the body frame's origin.
    Raises ValueError saying what does not map.
    """
    T = np.asarray(matrix, dtype=np.float64)
    if T.shape != (3, 3) or not np.allclose(T @ T.T, np.eye(3), atol=1e-6):
        raise ValueError("must be an orthogonal 3x3 matrix")
    scale = float(np.abs(patches).max()) or 1.0
    ax = np.asarray(axis, dtype=np.float64)
    if not np.allclose(T @ ax, ax, atol=1e-6):
        raise ValueError("must keep the principal axis fixed")
    pts = patches.reshape(-1, 3)
    mapped = pts @ T.T
    d = np.abs(mapped[:, None, :] - pts[None, :, :]).max(-1)
    if not np.all(d.min(1) <= tol * scale):
        raise ValueError("does not map the control net onto itself")
    sets = [np.array([patches[f, i, j] for f, i, j in g.points]) for g in groups]
    K = len(groups)
    perm, sign = np.zeros(K, dtype=np.int64), np.zeros(K, dtype=np.float64)
    det = float(np.sign(np.linalg.det(T)))
    for k, s in enumerate(sets):
        image = s @ T.T
        for m, other in enumerate(sets):
            if len(other) == len(image) and np.abs(image[:, None] - other[None]).max(-1).min(1).max() <= tol * scale:
                perm[k] = m
                break
        else:
            raise ValueError(f"does not map group {k} onto a group")
        n_img = det * (T @ np.asarray(groups[k].axis, dtype=np.float64))
        n_to = np.asarray(groups[perm[k]].axis, dtype=np.float64)
        if np.allclose(n_img, n_to, atol=1e-6):
            sign[k] = 1.0
        elif np.allclose(n_img, -n_to, atol=1e-6):
            sign[k] = -1.0
        else:
            raise ValueError(f"maps group {k}'s axis onto neither direction of group {perm[k]}'s")
    if sorted(perm.tolist()) != list(range(K)):
        raise ValueError("does not permute the groups")
    return Symmetry(T, perm, sign)


def map_strokes(strokes: np.ndarray, sym: Symmetry) -> np.ndarray:
    """Strokes ``[..., K, 2]`` of a situation -> those of its image under ``sym``."""
    out = np.empty_like(strokes)
    out[..., sym.perm, 0] = sym.sign * strokes[..., :, 0]
    out[..., sym.perm, 1] = strokes[..., :, 1]
    return out
