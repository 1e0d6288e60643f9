"""What the library tests share: a short plan's settings, a tiny sweep spec, and a tampered copy of a
library."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from controllers.library import save_library

from .conftest import SCENES


SHORT = ["path.control_points=[[0,0,0],[0.15,0,0],[0.3,0,0],[0.45,0,0]]", "planner.end_distance=0.2",
         "planner.max_cycles=3", "optimizer.mgg.generations=60", "optimizer.mgg.families=10",
         "optimizer.mgg.population=40", "optimizer.mgg.children=8"]


SPEC = {
    "agent": str(SCENES / "agents" / "jellyfish.yaml"),
    "sim": {"dt": 0.0333, "steps_per_cycle": 60, "resolution": 4},
    "optimizer": {"method": "cmaes", "cmaes": {"population": 6, "generations": 2}},
    "planner": {"max_cycles": 2},
    "sweep": {"currents": {"speeds": [0.05], "directions": [[0, 1, 0]]},
              "paths": {"shapes": ["straight", "left"], "curvatures": [0.5], "length": 2.0},
              "starts": {"perturbed": 1}, "shard_size": 2, "compile": False},
}


def _spec_file(tmp_path: Path, **changes) -> Path:
    spec = yaml.safe_load(yaml.safe_dump(SPEC))
    for key, value in changes.items():
        node = spec
        *parents, last = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def _tampered(tmp_path, lib_path, **changes):
    with np.load(lib_path, allow_pickle=False) as d:
        fields = {k: d[k] for k in d.files}
    fields.update(changes)
    for k, v in list(fields.items()):
        if v is None:
            del fields[k]
    return save_library(tmp_path / "bad.npz", fields)
