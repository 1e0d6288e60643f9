"""Short swims of the adaptive controller at a horizon of one cycle, and the fixture they are
compared with: ``python -m tests.adaptive_reference`` writes ``tests/fixtures/adaptive_h1.npz``
from the code as it is. It was written by the controller of the commit before horizons came in
(the adaptive controller that knew of one cycle alone), so ``tests/test_adaptive_horizon.py``
fails if ``horizon: 1`` stops being that controller, bit for bit. Rewrite it only where a change
to the controller's numbers is meant (and say so in the commit).

Each swim is straight.yaml with a side current, eager steps (the same numbers on every CPU that
runs this torch), two cycles: the default settings (the filter, robust draws, escalation) with
observation noise, and the one-force-scale filter verifying from its mean alone, with refine and
no escalation. (Not the last-cycle estimate: its current estimate differs in its last bits from
one process to the next, the controller before horizons' too.)
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = ROOT / "tests" / "fixtures" / "adaptive_h1.npz"
NOISE = "observation_noise={position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 4}"
SWIMS = {  # name: (scene overrides, AdaptiveConfig fields)
    "default": (["water.current=[0, 0.03, 0]", NOISE, "planner.max_cycles=2"], {}),
    "mean_refine": (["water.current=[0.01, -0.02, 0]", "planner.max_cycles=2"],
                    {"estimator": "force-scale", "robust": 0, "fallback": 0, "refine": 30}),
}
UNTIMED = ("controller_ms",)  # fields that hold a time, not a number the controller computed


def reference_runs(lib, **extra) -> dict[str, dict]:
    """The run fields of every swim of :data:`SWIMS` with the library ``lib``; ``extra``: more
    AdaptiveConfig fields for every swim (e.g. ``horizon=1``)."""
    from controllers.adaptive import AdaptiveConfig, AdaptiveController
    from controllers.swim import swim
    from torchagent.config import load_scene
    from torchagent.scene import build_world

    runs = {}
    for name, (overrides, fields) in SWIMS.items():
        world = build_world(load_scene(ROOT / "scenes" / "straight.yaml", overrides))
        controller = AdaptiveController(world, lib, config=AdaptiveConfig(**fields, **extra), backend="eager")
        runs[name] = swim(world, controller).runs[0]
    return runs


def flatten(runs: dict[str, dict]) -> dict[str, np.ndarray]:
    """``{swim/field: array}`` of the numeric fields of ``runs`` (text fields and times left out)."""
    out = {}
    for name, run in runs.items():
        for key, value in run.items():
            arr = np.asarray(value)
            if arr.dtype.kind in "fiub" and key not in UNTIMED:
                out[f"{name}/{key}"] = arr
    return out


def main() -> int:
    from controllers.library import load_library

    from .adaptive_helpers import SHIPPED  # the tests' library, the sweep

    np.savez_compressed(FIXTURE, **flatten(reference_runs(load_library(SHIPPED))))
    print(f"wrote {FIXTURE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
