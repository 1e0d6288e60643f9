"""Every shipped YAML file parsed, as canonical JSON: the same parse gives the same text, bit for bit.

``python -m tests.config_snapshot > tests/fixtures/config_snapshot.json`` writes the fixture that
``tests/test_config_snapshot.py`` compares today's parse against. Floats are kept by ``repr``
(exact for float64), the type of every value is kept (an int is not a float, a tuple not a list),
paths are written relative to the repository, and large parts (an agent, a sweep's cells, a long
text) by a SHA-256 of their canonical form so that the fixture stays small.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "scenes"
OVERRIDES = {  # scenes parsed again with --set values, as a user gives them
    "straight.yaml": (["sim.dt=0.02", "optimizer.method=cmaes", "optimizer.cmaes.population=8"],
                      ["water.current=[{t: 0, velocity: [0, 0.1, 0]}, {t: 5, velocity: [0, 0, 0]}]",
                       "truth={density: 1100, drag_scale: 1.2}", "observation_noise={position: 0.01, seed: 3}"],
                      ["start={orientation: [1, 0, 0, 0], momentum: [0, 0, 1], angular_momentum: [0, 0, 0]}"],
                      ["start={position: [0, 0.1, 0], heading: [1, 1, 0], roll: 30, spin: [0, 0, 0.5]}",
                       "planner.weights=[1, 0, 0, 0]", "optimizer.mgg.families=5", "sim.integrator=rk4"]),
}


def _digest(value) -> str:
    return "sha256:" + hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()


def canon(obj, big: bool = False):
    """``obj`` as JSON-able data that keeps every type and every bit."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {"@": type(obj).__name__}
        out.update({f.name: canon(getattr(obj, f.name)) for f in dataclasses.fields(obj)})
        return {"@digest": _digest(out)} if type(obj).__name__ == "AgentConfig" and not big else out
    if isinstance(obj, np.ndarray):
        return {"@": "ndarray", "dtype": str(obj.dtype), "shape": list(obj.shape),
                "data": [repr(v) for v in obj.ravel().tolist()]}
    if isinstance(obj, (bool, type(None))):
        return obj
    if isinstance(obj, (int, float, np.integer, np.floating)):
        return f"{type(obj).__name__}:{obj!r}"
    if isinstance(obj, Path):
        return {"@": "Path", "path": canon(str(obj))}
    if isinstance(obj, str):
        text = obj.replace(str(ROOT), "<root>")
        return text if len(text) <= 200 else "sha256:" + hashlib.sha256(text.encode()).hexdigest()
    if isinstance(obj, (tuple, list)):
        items = [canon(v) for v in obj]
        return {"@tuple": items} if isinstance(obj, tuple) else items
    if isinstance(obj, dict):
        return {"@dict": [[canon(k), canon(v)] for k, v in obj.items()]}
    raise TypeError(f"no canonical form for {type(obj).__name__}")


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def snapshot() -> dict:
    """Every shipped scene, agent, strokes, build spec and cases file (and the shipped
    libraries' agents), parsed as the code parses them now."""
    from controllers.evaluate import case_scene, load_cases
    from controllers.library import load_library
    from controllers.sweep import load_spec
    from torchagent.config import load_agent, load_scene, load_strokes

    out: dict = {}
    for path in sorted(SCENES.glob("*.yaml")):
        out[_rel(path)] = canon(load_scene(path))
        for n, over in enumerate(OVERRIDES.get(path.name, ())):
            out[f"{_rel(path)} --set #{n}"] = canon(load_scene(path, over))
    for path in sorted((SCENES / "agents").glob("*.yaml")):
        out[_rel(path)] = canon(load_agent(path), big=True)
    groups = len(load_agent(SCENES / "agents" / "jellyfish.yaml").groups)
    for path in sorted((SCENES / "strokes").glob("*.yaml")):
        out[_rel(path)] = canon(load_strokes(path, groups))
    for path in sorted((SCENES / "library").glob("*.yaml")):
        spec = load_spec(path)
        cells = spec.cells()
        firsts = [next(c for c in cells if c.start == kind) for kind in ("on_path", "perturbed", "cruise")
                  if any(c.start == kind for c in cells)]
        out[_rel(path)] = {"spec": canon(spec), "cells": _digest(canon(cells)), "probe": canon(spec.probe_scene()),
                           "scenes": [canon(spec.scene(c, 0.4)) for c in firsts + [cells[-1]]]}
    for path in sorted((SCENES / "cases").glob("*.yaml")):
        cases = load_cases(path)
        out[_rel(path)] = {"cases": canon(cases),
                           "scenes": [canon(case_scene(cases, c)) for c in cases.cases],
                           "still": [canon(case_scene(cases, c, still=True, extra=cases.plan_overrides))
                                     for c in cases.cases[:2]]}
    for path in sorted((ROOT / "controllers" / "libraries").glob("*.npz")):
        out[f"{_rel(path)} (agent)"] = canon(load_library(path).agent_config())
    return out


def digests(snap: dict) -> dict:
    """Per file, a SHA-256 of each part's canonical form (a section or a list's item, two levels
    down: a failure names the file and the part, e.g. ``scenes/straight.yaml`` ``sim``)."""
    def parts(value, prefix: str, depth: int) -> dict:
        items = (value.items() if isinstance(value, dict) and "@digest" not in value and "@tuple" not in value
                 else enumerate(value) if isinstance(value, list) else ())
        if not depth or not items:
            return {prefix or "(all)": _digest(value)[7:23]}
        out = {}
        for k, v in items:
            out.update(parts(v, f"{prefix}[{k}]" if isinstance(k, int) else f"{prefix}.{k}" if prefix else k, depth - 1))
        return out

    return {name: parts(value, "", 2) for name, value in snap.items()}


if __name__ == "__main__":
    snap = digests(snapshot())
    sys.stdout.write("{\n" + ",\n".join(f"{json.dumps(k)}: {json.dumps(snap[k], sort_keys=True)}" for k in sorted(snap))
                     + "\n}\n")
