"""The cycle planner and the plan / report commands."""
from __future__ import annotations

import json
import os
import signal
import sys

import numpy as np
import pytest

from controllers.planner import plan
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.runfile import load_run
from torchagent.scene import build_world

from .conftest import FAST_STEP, SCENES, Watched

SHORT = ["path.control_points=[[0,0,0],[0.15,0,0],[0.3,0,0],[0.45,0,0]]", "planner.end_distance=0.2",
         "planner.max_cycles=6", "optimizer.mgg.generations=200", "optimizer.mgg.families=20", "optimizer.mgg.population=40",
         "optimizer.mgg.children=16"]


def _world(name="straight", extra=()):
    return build_world(load_scene(SCENES / f"{name}.yaml", SHORT + list(extra)))


@pytest.fixture(scope="module")
def straight_plan():
    return plan(_world(), backend=FAST_STEP).runs[0]


def test_planner_follows_a_straight_path_in_still_water(straight_plan):
    run = straight_plan
    bl = run["body_length"]
    assert run["reached"]
    assert run["distance"].max() < 0.1 * bl
    assert np.all(np.diff(run["position"][::60, 0]) > 0)  # forward every cycle
    assert len(run["penalty"]) == len(run["strokes"]) == len(run["history"])
    assert np.all(np.diff(run["history"], axis=1) <= 1e-12)  # best-so-far only improves
    np.testing.assert_allclose(run["history"][:, -1], run["penalty"], rtol=1e-3)  # the real rollout agrees
    assert run["position"].shape[0] == len(run["strokes"]) * 60 + 1


def test_a_seed_repeats_a_plan_bit_for_bit(straight_plan):
    again = plan(_world(), backend=FAST_STEP).runs[0]
    assert np.array_equal(again["strokes"], straight_plan["strokes"])
    assert np.array_equal(again["position"], straight_plan["position"])
    other = plan(_world(extra=["seed=99"]), backend=FAST_STEP).runs[0]
    assert not np.array_equal(other["strokes"][0], straight_plan["strokes"][0])


def test_several_scenes_plan_in_one_batch():
    a = _world("straight")
    b = build_world(load_scene(SCENES / "straight.yaml", SHORT + ["water.current=[0, 0.01, 0]"]))
    runs = plan([a, b], backend=FAST_STEP).runs
    assert len(runs) == 2 and all(r["reached"] for r in runs)
    assert runs[1]["current"][0, 1] == pytest.approx(0.01)
    assert not np.array_equal(runs[0]["position"], runs[1]["position"])


def test_a_run_file_records_the_c_step_that_chose_its_strokes():
    import torch
    from torchagent import native
    world = _world(extra=["planner.max_cycles=1"])
    res = plan(world, backend="native")
    target = native.build(getattr(torch, world.scene.sim.dtype))[0].target
    run = res.runs[0]
    assert (str(run["step"]), str(run["step_target"]), int(run["step_vec_bytes"])) == (
        "native", target.name, target.vec_bytes)


def test_stop_ends_after_the_current_cycle():
    res = plan(_world(extra=["planner.max_cycles=5"]), backend=FAST_STEP, stop=lambda: True)
    assert res.interrupted and len(res.runs[0]["strokes"]) == 1 and bool(res.runs[0]["interrupted"])


def test_a_cycle_limit_says_the_end_was_not_reached(tmp_path, capsys):
    out = tmp_path / "r.npz"
    code = main(["plan", str(SCENES / "straight.yaml"), "-o", str(out), "--backend", FAST_STEP, "-q"]
                + sum((["--set", s] for s in SHORT + ["planner.max_cycles=1"]), []))
    assert code == 0
    assert "did NOT reach the end" in capsys.readouterr().out
    code = main(["report", str(out), "--json"])
    rep = json.loads(capsys.readouterr().out)
    assert rep["reached"] is False and rep["cycles"] == 1 and len(rep["penalty"]) == 1
    assert rep["step"].startswith(f"the {FAST_STEP} step")  # --backend: what chose the strokes
    assert rep["max_distance_bl"] >= rep["mean_distance_bl"] >= 0


@pytest.mark.parametrize("setting,message", [
    ("optimizer.mgg.population=1", "optimizer.mgg.population: must be >= 2"),
    ("optimizer.method=annealing", "optimizer.method: must be one of mgg, cmaes"),
    ("optimizer.mgg.crossover_rate=1.5", "optimizer.mgg.crossover_rate: must be <= 1"),
    ("optimizer.mgg.families=30", "optimizer.mgg.families: each family takes two parents"),
    ("optimizer.bounds.b=[0.0, 0.8]", "optimizer.bounds.b: needs 0 < low < high < 1"),
    ("optimizer.childs=3", "optimizer.childs: unknown key"),
])
def test_bad_optimizer_values_fail_with_one_clear_line(tmp_path, capsys, setting, message):
    code = main(["plan", str(SCENES / "straight.yaml"), "-o", str(tmp_path / "r.npz"), "--set", setting])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "straight.yaml" in err and len(err.strip().splitlines()) == 1


def test_plan_writes_the_documented_fields(straight_plan):
    for key in ("penalty", "history", "path", "distance", "reached", "strokes", "position", "cycle_start"):
        assert key in straight_plan
    assert straight_plan["path"].shape == (4, 3)
    assert straight_plan["distance"].shape == straight_plan["time"].shape


def test_ctrl_c_saves_what_was_planned(tmp_path):
    out = tmp_path / "r.npz"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    args = [sys.executable, "-m", "torchagent.cli", "plan", str(SCENES / "straight.yaml"), "-o", str(out),
            "--backend", FAST_STEP] + sum((["--set", s] for s in SHORT + ["planner.max_cycles=30",
                                                                  "planner.end_distance=0.01",
                                                                  "optimizer.mgg.generations=200"]), [])
    watched = Watched(args, env=env)
    # the first search's progress bar: Ctrl-C's handler is in place, and the cycle it stops after is under way
    watched.wait_for("cycle 1 search", timeout=120)
    watched.proc.send_signal(signal.SIGINT)
    stdout, stderr = watched.finish(timeout=600)  # the rest of cycle 1's search: 2.5 min was seen on a busy machine
    proc = watched.proc
    assert proc.returncode == 0, stderr[-2000:]
    assert "interrupted" in stdout
    run = load_run(out)
    assert bool(run["interrupted"]) and 1 <= len(run["strokes"]) < 30
