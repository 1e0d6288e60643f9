"""Several runs shown together, as plain data (no PyVista here): their names, their colours and
the one timeline they share.

The swimmers do not interact: each run was swum on its own (or in one batch, which is the same),
and showing them together only lays them side by side in time. Frame ``g`` of the timeline is
the time ``g * dt`` of every run (they must share the time step); a run that has ended shows its
last frame (:meth:`Timeline.frame_of`).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..runfile import Run

AGENT_COLOR = (0.23, 0.55, 0.85)  # one run's body
PATH_COLOR = (1.0, 0.5, 0.05)  # and its path
# several runs: a body colour each, apart from the water's blue-to-green, the trail's black and
# the actuated groups' colours (the control points are drawn over the body); its path is a darker shade
SWIMMER_COLORS = [(0.23, 0.55, 0.85), (0.9, 0.3, 0.25), (0.95, 0.7, 0.1), (0.65, 0.4, 0.85), (0.95, 0.5, 0.75),
                  (0.55, 0.55, 0.55)]
PATH_SHADE = 0.6  # a swimmer's path colour: its body colour times this


def swimmer_colors(n: int) -> list[tuple[tuple, tuple]]:
    """``(body, path)`` colours (RGB in 0..1) of ``n`` swimmers: one run keeps the toolkit's own blue
    body and orange path; several each get a colour of :data:`SWIMMER_COLORS` (repeating past
    six) and its path a darker shade of it."""
    if n == 1:
        return [(AGENT_COLOR, PATH_COLOR)]
    out = []
    for i in range(n):
        body = SWIMMER_COLORS[i % len(SWIMMER_COLORS)]
        out.append((body, tuple(PATH_SHADE * c for c in body)))
    return out


def swimmer_names(runs: list[Run]) -> list[str]:
    """A name for each run, its file's stem (the scene's name for a plan or adapt of several
    scenes); repeats get ``-2``, ``-3``, ... so that every name is its own."""
    names, seen = [], {}
    for i, run in enumerate(runs):
        base = Path(str(getattr(run, "source", "") or f"run{i + 1}")).stem or f"run{i + 1}"
        n = seen.get(base, 0) + 1
        seen[base] = n
        names.append(base if n == 1 else f"{base}-{n}")
    return names


def identifier(name: str) -> str:
    """``name`` as an identifier (letters, digits, ``_``; not starting with a digit): a USD prim's name."""
    text = re.sub(r"\W", "_", name, flags=re.ASCII)
    return text if text and not text[0].isdigit() else f"_{text}"


@dataclass(frozen=True)
class Timeline:
    """The frames of several runs on one time axis: ``dt`` (s) shared, ``n_frames`` the longest
    run's, ``lengths: [R]`` each run's frames, ``time: [n_frames]`` (s), the longest run's."""

    dt: float
    lengths: tuple[int, ...]
    time: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.time)

    @property
    def longest(self) -> int:
        """The run that lasts longest (the first of those)."""
        return int(np.argmax(self.lengths))

    def frame_of(self, run: int, frame: int) -> int:
        """Run ``run``'s own frame at timeline frame ``frame``: the same, or its last once it ended."""
        return int(np.clip(frame, 0, self.lengths[run] - 1))


def run_dt(run: Run) -> float:
    """The run's time step (s): its ``dt``, else the step between its first two samples."""
    if "dt" in run:
        return float(run["dt"])
    t = np.asarray(run["time"])
    return float(t[1] - t[0]) if len(t) > 1 else 1.0


def timeline(runs: list[Run]) -> Timeline:
    """The runs' common :class:`Timeline`; runs of different time steps are a ConfigError naming the
    first that differs (their frames would not be the same instants)."""
    dts = [run_dt(r) for r in runs]
    for r, dt in zip(runs[1:], dts[1:]):
        if not np.isclose(dt, dts[0], rtol=1e-9, atol=0.0):
            raise ConfigError(getattr(r, "source", "run"), "dt",
                              f"time step {dt:g} s differs from {getattr(runs[0], 'source', 'the first run')}'s "
                              f"{dts[0]:g} s: runs shown together must share sim.dt")
    lengths = tuple(int(r.n_frames) for r in runs)
    longest = runs[int(np.argmax(lengths))]
    return Timeline(dts[0], lengths, np.asarray(longest["time"], dtype=np.float64))


def union_bounds(bounds: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """The box around every ``(lo [3], hi [3])`` of ``bounds``."""
    return np.min([b[0] for b in bounds], axis=0), np.max([b[1] for b in bounds], axis=0)
