"""Run files: one NumPy ``.npz`` per run, loadable with ``allow_pickle=False``.

Every field is a plain array; text (the scene, the agent) is stored as a 0-d unicode array.
The fields are listed in README.md ("Run files"). Writing goes through a temporary file and a
rename, so an interrupted write never leaves half a run behind.
"""
from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import yaml

from .config import AgentConfig, ConfigError, parse_agent

REQUIRED = {
    "time": (None,),
    "position": (None, 3),
    "orientation": (None, 4),
    "momentum": (None, 3),
    "angular_momentum": (None, 3),
    "phi": (None, None),
    "strokes": (None, None, 2),
    "current": (None, 3),
    "scene": (),
    "agent": (),
}


def agent_to_yaml(agent: AgentConfig) -> str:
    """The agent as agent-file YAML, so a run file carries its own geometry."""
    doc = {
        "name": agent.name,
        "mass": agent.mass,
        "axis": list(agent.axis),
        "patches": agent.patches.tolist(),
        "groups": [{"name": g.name, "axis": list(g.axis), "points": [list(p) for p in g.points]}
                   for g in agent.groups],
        "drag": agent.drag.tolist(),
        "lift": agent.lift.tolist(),
        "amplitude_limit": agent.amplitude_limit,
    }
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def save_run(path: str | Path, fields: dict) -> Path:
    """Write ``fields`` (arrays, numbers or strings) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: (np.array(v) if isinstance(v, str) else np.asarray(v)) for k, v in fields.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise TypeError(f"run field {k!r} is not a plain array")
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)
    return path


class Run(dict):
    """A loaded run file: a dict of arrays, with text fields as ``str``."""

    source: str = ""

    def text(self, key: str) -> str:
        return str(self[key])

    def agent_config(self) -> AgentConfig:
        return parse_agent(yaml.safe_load(self.text("agent")), f"{self.source} (agent)")

    def scene_dict(self) -> dict:
        return yaml.safe_load(self.text("scene")) or {}

    @property
    def n_frames(self) -> int:
        return len(self["time"])


def load_run(path: str | Path) -> Run:
    """Read and check a run file; a missing or corrupt one raises ConfigError naming the field."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "", "run file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            run = Run({k: data[k] for k in data.files})
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise ConfigError(path, "", f"not a readable .npz run file ({err})") from None
    run.source = str(path)
    for key, shape in REQUIRED.items():
        if key not in run:
            raise ConfigError(path, key, "missing from the run file")
        arr = run[key]
        if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
            raise ConfigError(path, key, f"has shape {list(arr.shape)}, expected {['N' if s is None else s for s in shape]}")
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ConfigError(path, key, "holds non-finite values")
    T = len(run["time"])
    for key in ("position", "orientation", "momentum", "angular_momentum", "phi", "current"):
        if len(run[key]) != T:
            raise ConfigError(path, key, f"has {len(run[key])} frames, time has {T}")
    return run
