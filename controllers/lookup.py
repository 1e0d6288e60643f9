"""Looking a situation up in a controller library, and blending what is found.

The library's contexts are folded out by the agent's symmetries (each entry and its images,
strokes permuted: :mod:`torchagent.symmetry`), z-scored per component (the spread of the plain
library's contexts), and searched by brute force on the batch (``torch.cdist`` then ``topk``;
at a few tens of thousands of keys that takes about a millisecond for ~10 queries, less
than building a k-d tree would save). Blend rules (``BLENDS``) turn the k neighbours into one
proposal; the adaptive controller verifies it against the neighbours' own strokes.
"""
from __future__ import annotations

import numpy as np
import torch

from torchagent.symmetry import map_strokes

from .context import map_context
from .library import Library


class LibraryIndex:
    """The searchable form of a library. ``keys: [N', D]`` z-scored contexts (N' = N x (1 +
    symmetries) when folded), ``strokes: [N', K, 2]``, ``entry: [N']`` the library entry each
    key came from, ``image: [N']`` which symmetry (0: none), ``runners_up: [N', R, K, 2]``,
    ``successor: [N']`` the key of the entry's successor (:attr:`Library.successor`: the same
    cell's next cycle) in the same image, -1 where the entry has none: a mirrored entry's
    continuation is the mirror of the entry's continuation. Keys run image-major: key = image x
    N + entry."""

    def __init__(self, lib: Library, *, symmetries: bool = True, dtype=torch.float32, device="cpu"):
        ctx, strokes, runners = [lib["context"]], [lib["strokes"]], [lib["runners_up"]]
        syms = lib.agent_config().symmetries if symmetries else ()
        for s in syms:
            ctx.append(map_context(lib["context"], s.matrix))
            strokes.append(map_strokes(lib["strokes"], s))
            runners.append(map_strokes(lib["runners_up"], s))
        n = lib.n_entries
        self.scale = torch.tensor(np.maximum(lib["context"].std(0), 1e-3), dtype=dtype, device=device)
        self.keys = torch.tensor(np.concatenate(ctx), dtype=dtype, device=device) / self.scale
        self.strokes = torch.tensor(np.concatenate(strokes), dtype=dtype, device=device)
        # the search's next best distinct candidates [N', R, K, 2] (NaN where a search kept fewer)
        self.runners_up = torch.tensor(np.concatenate(runners), dtype=dtype, device=device)
        self.entry = torch.arange(n, device=device).repeat(1 + len(syms))
        self.image = torch.arange(1 + len(syms), device=device).repeat_interleave(n)
        after = torch.as_tensor(lib.successor, device=device)[self.entry]
        self.successor = torch.where(after >= 0, self.image * n + after, after)

    @staticmethod
    def of(lib: Library, *, symmetries: bool = True, dtype=torch.float32, device="cpu") -> "LibraryIndex":
        """The index of ``lib`` with these settings, made once per library (``lib.tables``) and
        shared by every controller of it."""
        return lib.tables.get("index", (symmetries, str(dtype), str(device)),
                              lambda: LibraryIndex(lib, symmetries=symmetries, dtype=dtype, device=device))

    def __len__(self) -> int:
        return self.keys.shape[0]

    def query(self, context: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The ``k`` nearest keys of ``context: [B, D]`` -> ``(index [B, k], distance [B, k])``,
        nearest first (distance in z-scored units)."""
        q = context.to(self.keys) / self.scale
        d = torch.cdist(q, self.keys, compute_mode="donot_use_mm_for_euclid_dist")  # exact: a match is 0
        dist, idx = d.topk(min(k, len(self)), dim=1, largest=False)
        return idx, dist

    def continuation(self, idx: torch.Tensor, cycles: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The stored continuation of the keys ``idx [...]``: the strokes of their next ``cycles``
        successors ``[..., cycles, K, 2]`` (NaN past a cell's end) and whether each is there
        ``[..., cycles]`` (False from the first missing successor on)."""
        if not cycles:  # nothing asked for: empty along the cycle axis
            return (self.strokes.new_zeros(*idx.shape, 0, *self.strokes.shape[1:]),
                    torch.zeros(*idx.shape, 0, dtype=torch.bool, device=idx.device))
        key, strokes, there = idx, [], []
        nan = torch.full_like(self.strokes[0], float("nan"))
        for _ in range(cycles):
            key = torch.where(key >= 0, self.successor[key.clamp_min(0)], key)  # -1 stays -1
            there.append(key >= 0)
            strokes.append(torch.where((key >= 0)[..., None, None], self.strokes[key.clamp_min(0)], nan))
        return torch.stack(strokes, -3), torch.stack(there, -1)


def blend_nearest(strokes: torch.Tensor, dist: torch.Tensor) -> torch.Tensor:
    """The nearest neighbour's strokes. ``strokes: [B, k, K, 2]``, ``dist: [B, k]`` -> ``[B, K, 2]``."""
    return strokes[:, 0]


def blend_idw(strokes: torch.Tensor, dist: torch.Tensor, power: float = 2.0) -> torch.Tensor:
    """Inverse-distance weighted mean (weights ``d^-power``); an exact match returns its own strokes."""
    w = 1.0 / dist.clamp_min(1e-12) ** power
    w = torch.where((dist <= 1e-9).any(1, keepdim=True), (dist <= 1e-9).to(w), w)
    w = w / w.sum(1, keepdim=True)
    return (w[..., None, None] * strokes).sum(1)


BLENDS = {"nearest": blend_nearest, "idw": blend_idw}
