"""The library lookup and the adaptive controller: exact lookups and their symmetric images, following a
path, verification, and the evaluate command."""
from __future__ import annotations

import json

import numpy as np
import torch
import yaml

from controllers.context import map_context
from controllers.library import SHIPPED, load_library
from controllers.replay import ReplayController
from controllers.swim import swim
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.scene import build_world
from torchagent.symmetry import map_strokes

from .conftest import FAST_STEP, SCENES


def test_an_exact_library_context_returns_that_entrys_strokes(small_library):
    from controllers.lookup import BLENDS, LibraryIndex

    _, lib_path = small_library
    lib = load_library(lib_path)
    index = LibraryIndex(lib, dtype=torch.float64)
    assert len(index) == 8 * lib.n_entries  # the entries and their 7 symmetric images
    q = torch.tensor(lib["context"][[3, 7]], dtype=torch.float64)
    idx, dist = index.query(q, 5)
    assert idx[:, 0].tolist() == [3, 7] and torch.all(dist[:, 0] == 0) and torch.all(dist[:, 1:] > 0)
    for blend in BLENDS.values():
        out = blend(index.strokes[idx], dist)
        np.testing.assert_array_equal(out.numpy(), lib["strokes"][[3, 7]])
    # an image's context finds the image, whose strokes are the permuted strokes
    sym = lib.agent_config().symmetries[3]
    idx, dist = index.query(torch.tensor(map_context(lib["context"][[3]], sym.matrix)), 1)
    np.testing.assert_allclose(index.strokes[idx[0, 0]].numpy(), map_strokes(lib["strokes"][3], sym))


def test_the_adaptive_controller_follows_a_straight_path_in_a_current_the_library_holds():
    from controllers.adaptive import AdaptiveController

    lib = load_library(SHIPPED)
    world = build_world(load_scene(SCENES / "straight.yaml", ["water.current=[0, 0.03, 0]"]))
    run = swim(world, AdaptiveController(world, lib, backend=FAST_STEP)).runs[0]
    bl = run["body_length"]
    assert run["reached"] and run["distance"].max() < 0.25 * bl and run["distance"].mean() < 0.1 * bl
    # the filter's 12 and 9 candidates from 3 draws of the belief: the budget is 50
    assert run["rollouts"][0] == 27 and np.all(run["rollouts"][1:] == 39)


def test_verification_charges_the_spin_a_cycle_leaves_and_only_that():
    from controllers.adaptive import AdaptiveConfig, AdaptiveController

    world = build_world(load_scene(SCENES / "straight.yaml", ["planner.max_cycles=1"]), dtype="float64")
    obs = swim(world, ReplayController(np.zeros((1, 8, 2)) + [0.3, 0.3])).records[0].obs  # at rest, on the path
    water = torch.zeros(1, 3, dtype=torch.float64)  # still water, the model's own forces (force scale None)
    plain, charged = (AdaptiveController(world, SHIPPED, config=AdaptiveConfig(spin_weight=w), backend=FAST_STEP)
                      for w in (0.0, 2.0))
    symmetric = torch.tensor([0.4, 0.3] * 8, dtype=torch.float64)
    one_sided = torch.tensor([0.4, 0.3] + [0.0, 0.3] * 7, dtype=torch.float64)  # group 0 alone
    genes = torch.stack([symmetric, one_sided])[None]  # [1, 2, 2K]
    extra = charged._evaluator(obs, water, None)(genes) - plain._evaluator(obs, water, None)(genes)
    assert abs(float(extra[0, 0])) < 1e-12  # a symmetric stroke from rest in still water leaves no spin
    assert float(extra[0, 1]) > 1e-4  # one flap swinging alone turns the body, and that is charged


