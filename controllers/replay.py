"""The replay controller: the strokes of an earlier run, cycle by cycle, whatever the water does
(the paper's failure case, MODEL.md section 8: strokes planned in one current swum in another)."""
from __future__ import annotations

import numpy as np
import torch

from .swim import Choice, Observation


class ReplayController:
    """``strokes``: per scene ``[C, K, 2]`` (a run file's ``strokes``). Cycle ``c`` swims the
    scene's cycle ``c``; a scene whose strokes are used up stops there."""

    def __init__(self, strokes: list[np.ndarray] | np.ndarray, *, dtype=torch.float32, device="cpu"):
        self.strokes = [torch.as_tensor(np.asarray(s), dtype=dtype, device=device)
                        for s in (strokes if isinstance(strokes, list) else [strokes])]

    def choose(self, obs: Observation) -> Choice:
        c = obs.cycle
        have = [c < len(self.strokes[r]) for r in obs.rows]
        K = self.strokes[obs.rows[0]].shape[1]
        rest = torch.tensor([[0.0, 0.5]] * K, dtype=self.strokes[0].dtype, device=self.strokes[0].device)
        strokes = torch.stack([self.strokes[r][c] if h else rest for r, h in zip(obs.rows, have)])
        return Choice(strokes, exhausted=torch.tensor([not h for h in have]))
