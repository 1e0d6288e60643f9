"""What the adaptive controller's tests share: the shipped library (a session fixture), a noise
setting, and one scene swum with the adaptive controller."""
from __future__ import annotations

import pytest

from controllers.adaptive import AdaptiveConfig, AdaptiveController
from controllers.library import load_library
from controllers.swim import swim
from torchagent.config import load_scene
from torchagent.scene import build_world

from .conftest import ROOT, SCENES

# the shipped sweep library (the default, jellyfish_grown.npz, is it and grown cells): the tests'
# figures and fixtures were taken on it, and its 6,496 entries index faster
SHIPPED = ROOT / "controllers" / "libraries" / "jellyfish.npz"
NOISE = "observation_noise={position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 4}"


@pytest.fixture(scope="session")
def lib():
    """The shipped sweep library, loaded once a test run (its derived tables, built at first use, with it)."""
    return load_library(SHIPPED)


def adapt_run(lib, overrides, cycles, config=AdaptiveConfig(), dtype=None, tell=False):
    """straight.yaml with ``overrides`` swum ``cycles`` cycles by the adaptive controller of ``lib``
    (``tell``: told the current): the run's fields."""
    world = build_world(load_scene(SCENES / "straight.yaml", list(overrides) + [f"planner.max_cycles={cycles}"]),
                        dtype=dtype)
    return swim(world, AdaptiveController(world, lib, config=config), tell_current=tell).runs[0]
