"""The background compile of a search's first cycle (torchagent/backends.py, CompiledStep): the
first cycle searched eagerly while another process fills torch's cache, the second compiled."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from controllers.planner import plan
from controllers.search import SearchController
from controllers.swim import swim
from torchagent.config import load_scene
from torchagent.scene import build_world

from .conftest import SCENES
from .library_helpers import SHORT


def test_background_compile_searches_the_first_cycle_eagerly_then_waits_for_the_compiler(monkeypatch, tmp_path):
    """background=True where the step is torch.compile's (here: no C compiler for the C step): a
    compiling process is started for the search batch, the first cycle is searched by the eager
    step on one thread (beside that process), the second waits for the process and uses the
    controller's compiled step. The compiler is faked here (it takes most of a minute): a
    stand-in process, and the eager step in the compiled step's place."""
    import importlib
    rollout_mod = importlib.import_module("torchagent.rollout")  # the module: the package exports a function of its name
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    from controllers.search import search_batch
    from torchagent.rollout import pick_unroll

    events = []

    class Started:
        def wait(self, timeout=None):
            events.append("joined")

    monkeypatch.setattr(rollout_mod, "compile_in_background",
                        lambda model, water, batch, unroll, sim: events.append(("started", batch, unroll)) or Started())
    # short cycles of a coarse body: the eager step searches both cycles here, and again for the plan
    # it is held to (what is tested is which step runs when, not the physics)
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT + ["planner.max_cycles=2", "sim.resolution=2",
                                                                      "sim.steps_per_cycle=20", "sim.dt=0.1"]))
    with pytest.warns(RuntimeWarning, match="C step cannot be had"):
        ctl = SearchController(world, background=True)
    assert ctl.step.made_with == "torch.compile"
    batch = search_batch(world.scene.optimizer, 1)
    assert events == [("started", batch, pick_unroll(world.sim.steps_per_cycle, batch))]

    def counting(step, name):
        def run(*args):
            events.append((name, torch.get_num_threads()))
            return step(*args)
        return run

    from torchagent.backends import EagerStep
    eager = ctl.step.eager
    ctl.step.eager, ctl.step.compiled, ctl.step.unroll = EagerStep(counting(eager, "eager")), counting(eager, "compiled"), 1
    threads = torch.get_num_threads()
    run = swim(world, ctl, tell_current=True).runs[0]
    assert torch.get_num_threads() == threads
    joined = events.index("joined")
    assert {e for e in events[1:joined] if e != "joined"} == {("eager", 1)}  # cycle 1: eager, one thread
    assert {e[0] for e in events[joined + 1:]} == {"compiled", "eager"}  # cycle 2: compiled (and the one-off batch)
    assert ("compiled", threads) in events[joined + 1:]
    alone = plan(world, backend="eager").runs[0]  # the same numbers: every step here is the eager one
    assert np.array_equal(run["strokes"], alone["strokes"]) and np.array_equal(run["position"], alone["position"])


def test_the_background_compile_process_fills_the_compile_cache(tmp_path, monkeypatch):
    """The real process: it unpickles the model and water, compiles the step for the batch and
    exits cleanly, leaving the compiled code in torch's on-disk cache. Euler's step, whose graph
    is half of Heun's (one derivative a step), compiles in about half of Heun's 40 s cold."""
    from torchagent.rollout import compile_in_background

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "cache"))
    world = build_world(load_scene(SCENES / "straight.yaml", ["sim.integrator=euler"]))
    proc = compile_in_background(world.model, world.water, 4, 1, sim=world.sim)
    assert proc.wait(timeout=600) == 0
    assert list((tmp_path / "cache").rglob("*.so")) and list((tmp_path / "cache").rglob("*.py"))
