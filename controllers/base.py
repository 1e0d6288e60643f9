"""One small optimiser interface: ``ask`` / ``tell`` over batched problems (after evosax).

An optimiser works on S independent problems at once, each with G genes inside box bounds.
``ask()`` returns candidates ``[S, n, G]``; ``tell(x, penalty)`` takes their penalties
``[S, n]`` (lower is better; NaN or inf always loses). The base class keeps the bookkeeping:
best so far, evaluations spent, and the best-penalty history.
"""
from __future__ import annotations

from typing import Callable

import torch


class Optimizer:
    """Base class. Subclasses implement ``_ask`` and ``_tell`` and set ``budget`` (asks)."""

    def __init__(self, low: torch.Tensor, high: torch.Tensor, problems: int, *, generator: torch.Generator):
        """``low, high: [G]`` gene bounds; ``problems`` = S."""
        self.low, self.high = low, high
        self.S, self.G = problems, low.numel()
        self.gen = generator
        self.best_x = torch.full((problems, self.G), float("nan"), dtype=low.dtype, device=low.device)
        self.best_penalty = torch.full((problems,), float("inf"), dtype=low.dtype, device=low.device)
        self.history: list[torch.Tensor] = []  # best penalty [S] after each tell
        self.evaluations = 0
        self.asks = 0
        self.budget = 1

    @property
    def done(self) -> bool:
        return self.asks >= self.budget

    def uniform(self, *shape: int) -> torch.Tensor:
        """Uniform samples in the box. -> ``[*shape, G]``."""
        u = torch.rand(*shape, self.G, generator=self.gen, dtype=self.low.dtype).to(self.low.device)
        return self.low + (self.high - self.low) * u

    def ask(self) -> torch.Tensor:
        self.asks += 1
        return self._ask()

    def tell(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        penalty = torch.where(torch.isfinite(penalty), penalty, torch.full_like(penalty, float("inf")))
        self.evaluations += penalty.numel()
        i = penalty.argmin(1)
        cand = penalty.gather(1, i[:, None])[:, 0]
        better = cand < self.best_penalty
        self.best_penalty = torch.where(better, cand, self.best_penalty)
        self.best_x = torch.where(better[:, None], x[torch.arange(self.S), i], self.best_x)
        self._tell(x, penalty)
        self.history.append(self.best_penalty.clone())

    def _ask(self) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _tell(self, x: torch.Tensor, penalty: torch.Tensor) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


def minimize(opt: Optimizer, evaluate: Callable[[torch.Tensor], torch.Tensor],
             progress: Callable[[Optimizer], None] | None = None) -> Optimizer:
    """Run ``opt`` to its budget. ``evaluate: [S, n, G] -> [S, n]``."""
    while not opt.done:
        x = opt.ask()
        opt.tell(x, evaluate(x))
        if progress is not None:
            progress(opt)
    return opt
