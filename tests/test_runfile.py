"""Run files that grow a cycle at a time (torchagent.runlog, torchagent.npzstream): every
checkpoint, the live player's run and a killed plan's file hold, field for field and bit for bit,
what today's full rebuild (torchagent.runfile.swim_fields) makes from the same cycles; and the
run summary counts the run's own steps per cycle."""
from __future__ import annotations

import json
import sys
import zlib

import numpy as np
import pytest
import torch

from controllers.planner import plan
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.npzstream import GrowingNpz, crc32_combine
from torchagent.runfile import Run, load_run, save_run, swim_fields
from torchagent.runlog import Checkpoint, GrowingRun
from torchagent.scene import build_world

from .conftest import ROOT, SCENES, kill_when_there

TINY = ["path.control_points=[[0,0,0],[0.15,0,0],[0.3,0,0],[0.45,0,0]]", "planner.end_distance=0.2",
        "planner.max_cycles=4", "optimizer.method=cmaes", "optimizer.cmaes.population=6",
        "optimizer.cmaes.generations=3"]


def assert_same_fields(got: dict, want: dict) -> None:
    """The same fields in the same order, each of the same dtype and shape and the same bytes."""
    assert list(got) == list(want)
    for key in want:
        a, b = np.asarray(got[key]), np.asarray(want[key])
        assert (a.dtype, a.shape) == (b.dtype, b.shape), key
        assert a.tobytes() == b.tobytes(), key


@pytest.fixture
def appended(monkeypatch):
    """What every GrowingRun was given, cycle by cycle: the arguments of swim_fields."""
    given: dict[int, dict] = {}
    real = GrowingRun.append

    def append(self, traj, strokes, penalty, record):
        g = given.setdefault(id(self), {"trajs": [], "strokes": [], "penalty": [], "record": {}})
        g["trajs"].append(traj)
        g["strokes"].append(strokes)
        g["penalty"].append(penalty)
        for key, value in record.items():
            g["record"].setdefault(key, []).append(value)
        real(self, traj, strokes, penalty, record)

    monkeypatch.setattr(GrowingRun, "append", append)

    def rebuilt(run: GrowingRun, interrupted: bool) -> dict:
        g = given[id(run)]
        return swim_fields(run.world, g["trajs"], g["strokes"], g["penalty"], g["record"], reached=run.reached,
                           interrupted=interrupted)

    return rebuilt


def test_every_checkpoint_is_the_file_a_full_rebuild_writes(tmp_path, appended):
    worlds = [build_world(load_scene(SCENES / "straight.yaml", TINY + extra))
              for extra in ([], ["water.current=[0, 0.02, 0]"])]
    outputs = [tmp_path / "a.npz", tmp_path / "b.npz"]
    checkpoint, loops = Checkpoint(outputs), []

    def after_cycle(loop):
        checkpoint(loop)
        for s, path in enumerate(outputs):
            want = tmp_path / f"full{s}.npz"
            save_run(want, appended(loop.runs[s], interrupted=True))  # what today's checkpoint wrote
            assert_same_fields(load_run(path), load_run(want))
        loops.append(loop)

    result = plan(worlds, compile=False, after_cycle=after_cycle)
    assert len(loops) == 4
    for s, path in enumerate(outputs):
        last = load_run(path)
        assert len(last["strokes"]) == 4 and len(last["distance"]) == 4 * 60 + 1 and bool(last["interrupted"])
        assert_same_fields(result.runs[s], appended(loops[-1].runs[s], interrupted=False))
        final = save_run(tmp_path / f"final{s}.npz", result.runs[s])  # what plan writes at the end
        assert_same_fields({k: v for k, v in load_run(final).items() if k != "interrupted"},
                           {k: v for k, v in last.items() if k != "interrupted"})
