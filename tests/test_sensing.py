"""Sensing the current: the last-cycle estimate converges in a closed loop (the belief filter:
tests/test_estimator.py)."""
from __future__ import annotations

import numpy as np
import torch

from controllers.library import SHIPPED, load_library
from controllers.swim import swim
from torchagent.config import load_scene
from torchagent.rollout import Current
from torchagent.scene import build_world

from .conftest import SCENES


def test_sensing_converges_on_a_steady_current_in_a_closed_loop():
    """The last-cycle sensing (``estimator: last-cycle``): the current alone from the last cycle."""
    from controllers.adaptive import AdaptiveConfig, AdaptiveController

    lib = load_library(SHIPPED)
    truth = np.array([0.02, -0.03, 0.01])
    world = build_world(load_scene(SCENES / "straight.yaml", [f"water.current={truth.tolist()}",
                                                              "planner.max_cycles=4"]))
    last_cycle = AdaptiveConfig(estimator="last-cycle")
    result = swim(world, AdaptiveController(world, lib, config=last_cycle, backend="eager"))
    sensed = result.runs[0]
    est = sensed["current_estimate"]
    assert np.allclose(est[0], 0)  # the first cycle believes still water
    err = np.linalg.norm(est - truth, axis=1) / np.linalg.norm(truth)
    assert err[2] < 0.10 and err[3] < 0.02, err  # within 10 % after two cycles, then closer
    # once the estimate has converged, being told the current changes nothing: same choice
    from dataclasses import replace

    last = result.records[-1].obs
    sensing = AdaptiveController(world, lib, config=last_cycle, backend="eager")
    sensing.estimator.current[:] = torch.tensor(est[-1], dtype=sensing.estimator.current.dtype)
    knowing = AdaptiveController(world, lib, config=AdaptiveConfig(know_current=True, estimator="last-cycle"),
                                 backend="eager")
    told = replace(last, told=Current.constant(torch.tensor(truth, dtype=torch.float32)))
    a, b = sensing.choose(last), knowing.choose(told)
    np.testing.assert_allclose(a.record["current_estimate"].numpy(), b.record["current_estimate"].numpy(), atol=2e-4)
    np.testing.assert_array_equal(a.strokes.numpy(), b.strokes.numpy())
