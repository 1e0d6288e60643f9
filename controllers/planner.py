"""The cycle planner (MODEL.md sections 5-7): the swim loop driven by the search controller,
told the true current. From the path's start each cycle's strokes are searched, the best is
simulated for real, and the next cycle is searched from there (see :mod:`controllers.swim` and
:mod:`controllers.search`)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from torchagent.scene import World

from .search import SearchController
from .swim import CycleRecord, swim


@dataclass
class PlanResult:
    """Per scene: the run-file fields of the planned motion; the cycle records."""

    runs: list[dict]
    interrupted: bool = False
    records: list[CycleRecord] | None = None


def plan(worlds: list[World] | World, *, seed: int | None = None, backend: str | None = None,
         background: bool = True, progress: Callable[[str, dict], None] | None = None, stop: Callable[[], bool] = lambda: False,
         after_cycle=None) -> PlanResult:
    """Plan every scene of ``worlds`` cycle by cycle, all their searches in one batch.

    ``backend``: the search's step backend (None: the scenes' ``sim.backend``, by default
    ``auto``: the C step on a CPU with a C compiler, else torch.compile, about 4 x faster than
    eager); a compiled step compiles while the first cycle is searched with the eager step where
    ``background``, else before the first search (see :class:`~controllers.search.SearchController`).
    ``progress(event, info)`` gets the swim's ``"cycle_start"`` and
    ``"cycle_end"`` and the search's ``"search_start"`` and ``"search"`` events; ``after_cycle(swim)``
    is called after every cycle (see :func:`controllers.swim.swim`).
    """
    controller = SearchController(worlds, seed=seed, backend=backend, background=background, progress=progress)
    result = swim(worlds, controller, tell_current=True, progress=progress, stop=stop, after_cycle=after_cycle)
    return PlanResult(result.runs, result.interrupted, result.records)
