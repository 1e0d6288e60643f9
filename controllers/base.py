"""One small optimiser interface: ``ask`` / ``tell`` over batched problems (after evosax).

An optimiser works on S independent problems at once, each with G genes inside box bounds.
``ask()`` returns candidates ``[S, n, G]``; ``tell(x, penalty)`` takes their penalties
``[S, n]`` (lower is better; NaN or inf always loses). The base class keeps the bookkeeping:
best so far, the best few distinct candidates seen (``runners_up``), evaluations spent, and the
best-penalty history. Randomness comes from :class:`Streams`: one generator shared by all
problems, or one per problem so that each problem's search depends on its own seed only.
"""
from __future__ import annotations

from typing import Callable, Sequence

import torch


class Streams:
    """Random numbers for S problems. With one shared ``torch.Generator`` each draw is one call
    of shape ``[S, ...]``; with a list of S generators, problem ``s`` draws ``[...]`` from its own
    (for S = 1 both give the same numbers)."""

    def __init__(self, generator: torch.Generator | Sequence[torch.Generator], problems: int):
        if isinstance(generator, torch.Generator):
            self.shared, self.each = generator, None
        else:
            self.shared, self.each = None, list(generator)
            if len(self.each) != problems:
                raise ValueError(f"{len(self.each)} generators for {problems} problems")

    def _draw(self, fn, shape: tuple[int, ...], **kw) -> torch.Tensor:
        if self.each is None:
            return fn(shape, generator=self.shared, **kw)
        return torch.stack([fn(shape[1:], generator=g, **kw) for g in self.each])

    def rand(self, *shape: int, dtype=torch.float32) -> torch.Tensor:
        """Uniform(0, 1), ``shape = (S, ...)``, on the CPU."""
        return self._draw(torch.rand, shape, dtype=dtype)

    def randn(self, *shape: int, dtype=torch.float32) -> torch.Tensor:
        return self._draw(torch.randn, shape, dtype=dtype)

    def exponential(self, *shape: int, dtype=torch.float64) -> torch.Tensor:
        """Exp(1) samples, ``shape = (S, ...)``, on the CPU: what :meth:`multinomial` draws."""
        return self._draw(lambda sh, generator, dtype: torch.empty(sh, dtype=dtype).exponential_(1, generator=generator),
                          shape, dtype=dtype)

    def multinomial(self, weights: torch.Tensor, q: torch.Tensor | None = None) -> torch.Tensor:
        """One draw per row of ``weights: [S, R, n]`` (CPU, float64, >= 0, each row some > 0) ->
        ``[S, R]``, with probability proportional to the weights.

        Drawn as torch.multinomial draws one sample: ``argmax(w / q)`` with ``q ~ Exp(1)`` of the
        weights' shape (the same numbers from the same generator state), so the random numbers do
        not depend on the weights and ``q`` (from :meth:`exponential`) may be drawn in advance."""
        if q is None:
            q = self.exponential(*weights.shape)
        return (weights / q).argmax(-1)


def finite_or_inf(penalty: torch.Tensor) -> torch.Tensor:
    """NaN and -inf penalties become +inf: they always lose."""
    return torch.where(torch.isfinite(penalty), penalty, torch.full_like(penalty, float("inf")))


def as_streams(generator, problems: int) -> Streams:
    return generator if isinstance(generator, Streams) else Streams(generator, problems)


class Optimizer:
    """Base class. Subclasses implement ``_ask`` and ``_tell`` and set ``budget`` (asks).

    ``init: [S, n, G]`` (optional) is a warm start: genes the search starts from (a library's
    strokes, an earlier cycle's best); each subclass says how it uses them.
    """

    def __init__(self, low: torch.Tensor, high: torch.Tensor, problems: int, *,
                 generator: torch.Generator | Sequence[torch.Generator] | Streams, keep: int = 4):
        """``low, high: [G]`` gene bounds; ``problems`` = S; ``keep`` how many best candidates
        the archive (``runners_up``) holds."""
        self.low, self.high = low, high
        self.S, self.G = problems, low.numel()
        self.streams = as_streams(generator, problems)
        self.best_x = torch.full((problems, self.G), float("nan"), dtype=low.dtype, device=low.device)
        self.best_penalty = torch.full((problems,), float("inf"), dtype=low.dtype, device=low.device)
        self.keep = keep
        self.archive_x = torch.full((problems, keep, self.G), float("nan"), dtype=low.dtype, device=low.device)
        self.archive_penalty = torch.full((problems, keep), float("inf"), dtype=low.dtype, device=low.device)
        self.history: list[torch.Tensor] = []  # best penalty [S] after each tell
        self.evaluations = 0
        self.asks = 0
        self.budget = 1

    @property
    def done(self) -> bool:
        return self.asks >= self.budget

    @property
    def width(self) -> int | None:
        """Candidates a problem that the pending ask's kind holds at most (an ask of that kind may
        hold fewer), or None where the pending ask is made once (the GA's initial population):
        what a step made for one batch size pads to or runs eagerly
        (:meth:`torchagent.backends.Step.batch`). Here: None."""
        return None

    @property
    def runners_up(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The best ``keep`` distinct candidates seen, best first, excluding the best itself:
        ``(genes [S, keep-1, G], penalties [S, keep-1])`` (inf / NaN where fewer were seen)."""
        return self.archive_x[:, 1:], self.archive_penalty[:, 1:]

    def uniform(self, *shape: int) -> torch.Tensor:
        """Uniform samples in the box. ``shape = (S, ...)`` -> ``[*shape, G]``."""
        u = self.streams.rand(*shape, self.G, dtype=self.low.dtype).to(self.low.device)
        return self.low + (self.high - self.low) * u

    def ask(self) -> torch.Tensor:
        self.asks += 1
        return self._ask()

    def tell(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        penalty = finite_or_inf(penalty)
        self._record(x, penalty)
        self._tell(x, penalty)
        self.history.append(self.best_penalty.clone())

    def _record(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        """The bookkeeping of one tell: evaluations, best so far, archive."""
        self.evaluations += penalty.numel()
        i = penalty.argmin(1)
        cand = penalty.gather(1, i[:, None])[:, 0]
        better = cand < self.best_penalty
        self.best_penalty = torch.where(better, cand, self.best_penalty)
        self.best_x = torch.where(better[:, None], x[torch.arange(self.S, device=x.device), i], self.best_x)
        self._archive(x, penalty)

    def _archive(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        """Merge ``x: [S, n, G]`` into the best-``keep`` archive; exact repeats count once."""
        all_x = torch.cat([self.archive_x, x], 1)
        all_e = torch.cat([self.archive_penalty, penalty], 1)
        order = all_e.argsort(dim=1, stable=True)
        all_x = all_x.gather(1, order[..., None].expand_as(all_x))
        all_e = all_e.gather(1, order)
        same = (all_x[:, 1:] == all_x[:, :-1]).all(-1) & (all_e[:, 1:] == all_e[:, :-1])
        all_e = torch.cat([all_e[:, :1], torch.where(same, torch.full_like(all_e[:, 1:], float("inf")), all_e[:, 1:])], 1)
        order = all_e.argsort(dim=1, stable=True)[:, : self.keep]
        self.archive_x = all_x.gather(1, order[..., None].expand(-1, -1, self.G))
        self.archive_penalty = all_e.gather(1, order)

    def _ask(self) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def _tell(self, x: torch.Tensor, penalty: torch.Tensor) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


def minimize(opt: Optimizer, evaluate: Callable[..., torch.Tensor],
             progress: Callable[[Optimizer], None] | None = None, step=None) -> Optimizer:
    """Run ``opt`` to its budget: the one loop every optimiser runs. ``evaluate(x [S, n, G]) ->
    [S, n]``; with a rollout ``step`` (a :mod:`torchagent.backends` step) ``evaluate(x, step)``,
    given each ask as that step takes it (:meth:`~torchagent.backends.Step.batch`: padded,
    or with another step) and the step to run it with, of whose penalties the ask's are kept.
    ``progress(opt)`` after every tell."""
    while not opt.done:
        x = opt.ask()
        if step is None:
            penalty = evaluate(x)
        else:
            batch, run = step.batch(x, opt.width)
            penalty = evaluate(batch, run)[:, :x.shape[1]]
        opt.tell(x, penalty)
        if progress is not None:
            progress(opt)
    return opt
