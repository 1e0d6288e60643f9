from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from torchagent.config import load_scene
from torchagent.scene import build_world

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"


@pytest.fixture(scope="session")
def straight_scene():
    return load_scene(SCENES / "straight.yaml")


@pytest.fixture(scope="session")
def world64(straight_scene):
    return build_world(straight_scene, dtype="float64")


def strokes_const(batch: int, cycles: int, K: int, a: float, b: float, dtype=torch.float64) -> torch.Tensor:
    s = torch.empty(batch, cycles, K, 2, dtype=dtype)
    s[..., 0] = a
    s[..., 1] = b
    return s


def random_strokes(gen: torch.Generator, batch: int, cycles: int, K: int, dtype=torch.float64) -> torch.Tensor:
    a = (torch.rand(batch, cycles, K, generator=gen, dtype=dtype) * 2 - 1) * (np.pi / 6)
    b = 0.2 + 0.6 * torch.rand(batch, cycles, K, generator=gen, dtype=dtype)
    return torch.stack([a, b], -1)


def kill_when_there(cmd: list[str], path: Path, timeout: float = 180.0) -> None:
    """Run ``cmd`` (in the repository) and SIGKILL it as soon as ``path`` appears (or at ``timeout`` s)."""
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + timeout
    while time.time() < deadline and not path.exists():
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)


# the tiny libraries the library, lookup, live and grow tests read (built once for the session)


@pytest.fixture(scope="session")
def small_library(tmp_path_factory):
    from controllers.build import build_library
    from controllers.sweep import load_spec

    from .library_helpers import _spec_file

    d = tmp_path_factory.mktemp("lib")
    spec = load_spec(_spec_file(d))
    out = d / "lib.npz"
    build_library(spec, out)
    return spec, out


@pytest.fixture(scope="session")
def cruise_library(tmp_path_factory):
    from controllers.build import build_library
    from controllers.sweep import load_spec

    from .library_helpers import _spec_file

    d = tmp_path_factory.mktemp("cruise")
    spec = load_spec(_spec_file(d, **{"sweep.paths.shapes": ["straight"], "sweep.seed": 1000,
                                      "sweep.starts": {"on_path": False, "perturbed": 0, "cruise": {"count": 1}}}))
    out = d / "cruise.npz"
    build_library(spec, out)
    return spec, out
