"""The replay controller (controllers/replay.py): a plan's strokes swum again, exactly, and in a
current the plan did not know."""
from __future__ import annotations

import numpy as np

from controllers.planner import plan
from controllers.replay import ReplayController
from controllers.swim import swim
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.runfile import load_run, save_run
from torchagent.scene import build_world

from .conftest import SCENES
from .library_helpers import SHORT


def test_replaying_a_plan_reproduces_its_trajectory_exactly():
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    planned = plan(world, backend="eager").runs[0]
    again = swim(world, ReplayController(planned["strokes"]), max_cycles=10).runs[0]
    assert len(again["strokes"]) == len(planned["strokes"])  # the replay stops when its strokes are used up
    for key in ("position", "orientation", "momentum", "angular_momentum", "phi", "distance"):
        assert np.array_equal(again[key], planned[key]), key
    assert np.array_equal(again["penalty"], planned["penalty"])


def test_replay_cli_drifts_in_a_current_the_plan_did_not_know(tmp_path, capsys):
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    run_path = save_run(tmp_path / "still.npz", plan(world, backend="eager").runs[0])
    out = tmp_path / "side.npz"
    code = main(["replay", str(SCENES / "straight.yaml"), "--run", str(run_path), "-o", str(out),
                 "--set", "water.current=[0,0.05,0]"] + sum((["--set", s] for s in SHORT), []))
    assert code == 0 and "wrote" in capsys.readouterr().out
    side, still = load_run(out), load_run(run_path)
    assert np.array_equal(side["strokes"], still["strokes"])
    assert side["distance"].max() > 3 * still["distance"].max()  # off the path the plan kept to
    assert np.allclose(side["current"], [0, 0.05, 0]) and np.allclose(still["current"], 0)
