"""A run that grows a cycle at a time: the run file of a swim so far, kept up to date at the cost
of the new cycle, not of the run's length.

:class:`GrowingRun` holds one scene's run: :meth:`~GrowingRun.append` takes a swum cycle (the
pieces :func:`torchagent.runfile.swim_fields` joins, one cycle of them); :meth:`~GrowingRun.fields`
gives the run-file fields, :meth:`~GrowingRun.write` the file (through a
:class:`~torchagent.npzstream.GrowingNpz`, durably). Both first take in the cycles appended since
they last ran: their samples are converted once, and the distance to the path (a closest-point
search per sample, independent of every other sample) is found for the new samples only, so
the result is bit for bit that of the closest-point pass over the whole trajectory.
:class:`Checkpoint` writes a swim's runs after every cycle.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from .npzstream import GrowingNpz
from .path import CubicPath
from .runfile import _stack_padded, pad_to, run_constants, save_run

SAMPLES = {"time": "time", "position": "x", "orientation": "q", "momentum": "P", "angular_momentum": "L",
           "phi": "phi", "current": "current"}  # run-file field: the Trajectory's name
CLOSEST_SAMPLES = 256  # the dense sampling of the distance's closest-point search


class Rows:
    """An array that grows along its first axis: ``extend`` costs the new rows (the buffer
    doubles when full), ``view()`` is the ``[n, ...]`` rows so far, without a copy."""

    def __init__(self):
        self.buf: np.ndarray | None = None
        self.n = 0

    def extend(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows)
        if self.buf is None:
            self.buf = np.empty((max(2 * len(rows), 16),) + rows.shape[1:], rows.dtype)
        elif self.n + len(rows) > len(self.buf):
            grown = np.empty((max(2 * len(self.buf), self.n + len(rows)),) + self.buf.shape[1:], self.buf.dtype)
            grown[:self.n] = self.buf[:self.n]
            self.buf = grown
        self.buf[self.n:self.n + len(rows)] = rows
        self.n += len(rows)

    def view(self) -> np.ndarray:
        return self.buf[:self.n]


class GrowingRun:
    """One scene's run so far (``world``: the world that was simulated, the truth; ``build``: what
    made the controller's choices, ``step``, ``step_target`` and ``step_vec_bytes``, as
    :attr:`torchagent.backends.Step.build` gives them)."""

    def __init__(self, world, build: dict | None = None):
        self.world = world
        self.path = CubicPath(world.path_tensor())
        self.build = build or {}
        self.constants = run_constants(world) | {k: np.array(v) for k, v in self.build.items()}
        self.rows = {key: Rows() for key in (*SAMPLES, "strokes", "penalty", "distance", "cycle_start")}
        self.records: dict[str, list[np.ndarray]] = {}  # per key the cycles' arrays, as given
        self.record_rows: dict[str, Rows] = {}  # per key the stacked, padded rows
        self.reached = False
        self.cycles = 0
        self.pending: list[dict] = []  # cycles' trajectories not taken in yet
        self.file: GrowingNpz | None = None
        self.in_file: dict[str, tuple[Rows, int]] = {}  # per growing field: the rows the file has

    def append(self, traj: dict, strokes: np.ndarray, penalty: float, record: dict[str, np.ndarray]) -> None:
        """One swum cycle: ``traj`` ``x, q, P, L, phi, current`` ``[N+1, ...]`` and ``time``
        ``[N+1]`` (tensors; its first sample is the last one of the cycle before), the strokes
        ``[K, 2]``, the real penalty, and the controller's per-cycle record (arrays)."""
        self.pending.append(traj)
        self.rows["strokes"].extend(np.asarray(strokes)[None])
        self.rows["penalty"].extend(np.asarray([penalty]))
        spc = self.world.sim.steps_per_cycle
        self.rows["cycle_start"].extend(np.arange(0 if not self.cycles else self.cycles + 1, self.cycles + 2) * spc)
        for key, value in record.items():
            self._record(key, np.asarray(value))
        self.cycles += 1

    def _record(self, key: str, value: np.ndarray) -> None:
        """Stack one cycle's record as :func:`~torchagent.runfile._stack_padded` does the whole list:
        padded to the longest so far, the earlier rows padded again when this one is longer."""
        values = self.records.setdefault(key, [])
        values.append(value)
        rows = self.record_rows.get(key)
        width = rows.buf.shape[1] if rows is not None and rows.buf.ndim > 1 else 0
        if rows is None or (np.ndim(values[0]) and len(value) > width):
            self.record_rows[key] = rows = Rows()
            rows.extend(_stack_padded(values))
        else:
            rows.extend(pad_to(value, width)[None] if np.ndim(values[0]) else value[None])

    def _take_in(self) -> None:
        """Convert the pending cycles' samples and find their distances to the path."""
        if not self.pending:
            return
        skip = 0 if self.rows["time"].n == 0 else 1
        parts = self.pending
        for key, name in SAMPLES.items():
            joined = torch.cat([p[name][skip if i == 0 else 1:] for i, p in enumerate(parts)], 0)
            if key == "position":
                dist = self.path.closest(joined, samples=CLOSEST_SAMPLES).distance
                self.rows["distance"].extend(dist.detach().cpu().double().numpy())
            self.rows[key].extend(joined.detach().cpu().double().numpy())
        self.pending = []

    def fields(self, *, interrupted: bool = False, copy: bool = True) -> dict:
        """The run-file fields so far, those of :func:`~torchagent.runfile.swim_fields` on every
        cycle appended; ``copy=False``: the growing arrays as views, without a copy (they keep the
        cycles so far; later ones are not seen in them)."""
        self._take_in()
        out = {}
        for key, value in self._layout(interrupted):
            out[key] = value if not isinstance(value, Rows) else value.view().copy() if copy else value.view()
        return out

    def _layout(self, interrupted: bool):
        """``(key, Rows or value)`` in the order of :func:`~torchagent.runfile.swim_fields`."""
        yield from ((key, self.rows[key]) for key in SAMPLES)
        yield from self.constants.items()
        yield from (("strokes", self.rows["strokes"]), ("penalty", self.rows["penalty"]),
                    ("path", self.world.scene.path), ("distance", self.rows["distance"]),
                    ("reached", np.array(self.reached)), ("interrupted", np.array(interrupted)),
                    ("cycle_start", self.rows["cycle_start"]))
        yield from self.record_rows.items()

    def write(self, path: str | Path, *, interrupted: bool = False) -> Path:
        """Write the run file so far to ``path``, durably; its compressed rows are kept, so the
        next write compresses only the cycles appended since."""
        self._take_in()
        if self.file is None:
            self.file = GrowingNpz("run")
        for key, value in self._layout(interrupted):
            if not isinstance(value, Rows):
                self.file.set(key, value)
                continue
            rows, done = self.in_file.get(key, (value, 0))
            if rows is not value:  # stacked again (a longer record): written again from its start
                self.file.reset(key)
                done = 0
            self.file.extend(key, value.view()[done:])
            self.in_file[key] = (value, value.n)
        try:
            return self.file.write(path)
        except OverflowError:  # past a plain zip's 4 GiB: numpy's zip64 writer
            return save_run(path, self.fields(interrupted=interrupted, copy=False))


class Checkpoint:
    """``after_cycle(swim)`` of :func:`controllers.swim.swim` that writes the run so far of every
    scene swum in the last cycle to its file in ``outputs`` (``interrupted`` until the swim ends),
    so every finished cycle is on disk at once: a kill loses none. A write costs the new cycle,
    whatever the run's length (:meth:`GrowingRun.write`)."""

    def __init__(self, outputs: list[str | Path]):
        self.outputs = [Path(p) for p in outputs]

    def __call__(self, loop) -> None:
        swum = loop.records[-1].obs.rows
        for s, path in enumerate(self.outputs):
            if loop.runs[s].cycles and s in swum:
                loop.runs[s].write(path, interrupted=True)
