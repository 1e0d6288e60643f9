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


SWEEP_DIGITS = 12  # a sweep's cell scenes (paths and starts made with sin and cos) are compared to this


def _digest(value) -> str:
    return "sha256:" + hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()


def canon(obj, big: bool = False, known: dict | None = None, digits: int | None = None):
    """``obj`` as JSON-able data that keeps every type and every bit. ``known``: the fields each
    dataclass had when the fixture was written; a field added since is left out while it holds
    its default (a new setting changes no old file's parse), kept when it does not. ``digits``:
    floats rounded to that many significant digits (for values computed with numpy's sin and cos,
    whose last bit differs between processors' vector units)."""
    if digits is not None:
        return _rounded(canon(obj, big, known), digits)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        name = type(obj).__name__
        out = {"@": name}
        out.update({f.name: canon(getattr(obj, f.name), known=known) for f in dataclasses.fields(obj)
                    if known is None or name not in known or f.name in known[name]
                    or getattr(obj, f.name) is not f.default and getattr(obj, f.name) != f.default})
        return {"@digest": _digest(out)} if name == "AgentConfig" and not big else out
    if isinstance(obj, np.ndarray):
        return {"@": "ndarray", "dtype": str(obj.dtype), "shape": list(obj.shape),
                "data": [repr(v) for v in obj.ravel().tolist()]}
    if isinstance(obj, (bool, type(None))):
        return obj
    if isinstance(obj, (int, float, np.integer, np.floating)):
        return f"{type(obj).__name__}:{obj!r}"
    if isinstance(obj, Path):
        return {"@": "Path", "path": canon(str(obj), known=known)}
    if isinstance(obj, str):
        text = obj.replace(str(ROOT), "<root>")
        return text if len(text) <= 200 else "sha256:" + hashlib.sha256(text.encode()).hexdigest()
    if isinstance(obj, (tuple, list)):
        items = [canon(v, known=known) for v in obj]
        return {"@tuple": items} if isinstance(obj, tuple) else items
    if isinstance(obj, dict):
        return {"@dict": [[canon(k, known=known), canon(v, known=known)] for k, v in obj.items()]}
    raise TypeError(f"no canonical form for {type(obj).__name__}")


def _rounded(value, digits: int):
    """A canonical form with every float (``float:...`` and an ndarray's data) to ``digits``
    significant digits."""
    if isinstance(value, dict):
        if value.get("@") == "ndarray" and value["dtype"].startswith("float"):
            return value | {"data": [repr(float(f"{float(v):.{digits}g}")) for v in value["data"]]}
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, list):
        return [_rounded(v, digits) for v in value]
    if isinstance(value, str) and value.startswith(("float:", "float64:")):
        kind, number = value.split(":", 1)
        number = number.removeprefix("np.float64(").removesuffix(")")  # numpy's repr of its scalars
        return f"{kind}:{float(f'{float(number):.{digits}g}')!r}"
    return value


def _rel(path: Path) -> str:
    return str(path.relative_to(ROOT))


def snapshot(known: dict | None = None) -> dict:
    """Every shipped scene, agent, strokes, build spec and cases file (and the shipped
    libraries' agents), parsed as the code parses them now (``known``: see :func:`canon`)."""
    import functools

    from controllers.evaluate import case_scene, load_cases
    from controllers.library import load_library
    from controllers.sweep import load_spec
    from torchagent.config import load_agent, load_scene, load_strokes

    c = functools.partial(canon, known=known)
    out: dict = {}
    for path in sorted(SCENES.glob("*.yaml")):
        out[_rel(path)] = c(load_scene(path))
        for n, over in enumerate(OVERRIDES.get(path.name, ())):
            out[f"{_rel(path)} --set #{n}"] = c(load_scene(path, over))
    for path in sorted((SCENES / "agents").glob("*.yaml")):
        out[_rel(path)] = c(load_agent(path), big=True)
    groups = len(load_agent(SCENES / "agents" / "jellyfish.yaml").groups)
    for path in sorted((SCENES / "strokes").glob("*.yaml")):
        out[_rel(path)] = c(load_strokes(path, groups))
    for path in sorted((SCENES / "library").glob("*.yaml")):
        spec = load_spec(path)
        cells = spec.cells()
        firsts = [next(x for x in cells if x.start == kind) for kind in ("on_path", "perturbed", "cruise")
                  if any(x.start == kind for x in cells)]
        out[_rel(path)] = {"spec": c(spec), "cells": _digest(c(cells)), "probe": c(spec.probe_scene()),
                           "scenes": [c(dataclasses.replace(spec.scene(cell, 0.4), text=""), digits=SWEEP_DIGITS)
                                      for cell in firsts + [cells[-1]]]}  # the text holds those numbers too
    for path in sorted((SCENES / "cases").glob("*.yaml")):
        cases = load_cases(path)
        out[_rel(path)] = {"cases": c(cases),
                           "scenes": [c(case_scene(cases, case)) for case in cases.cases],
                           "still": [c(case_scene(cases, case, still=True, extra=cases.plan_overrides))
                                     for case in cases.cases[:2]]}
    for path in sorted((ROOT / "controllers" / "libraries").glob("*.npz")):
        out[f"{_rel(path)} (agent)"] = c(load_library(path).agent_config())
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


def schema() -> dict:
    """The fields of every dataclass a parse gives, by class name (what the fixture knew)."""
    from controllers.evaluate import Case, Cases
    from controllers.sweep import Cell, CruiseStarts, LibrarySpec
    from torchagent import config
    from torchagent.symmetry import Symmetry

    classes = [v for v in vars(config).values() if dataclasses.is_dataclass(v) and v.__module__ == config.__name__]
    classes += [Case, Cases, Cell, CruiseStarts, LibrarySpec, Symmetry]
    return {cls.__name__: [f.name for f in dataclasses.fields(cls)] for cls in classes}


if __name__ == "__main__":
    snap = digests(snapshot()) | {"@schema": schema()}
    sys.stdout.write("{\n" + ",\n".join(f"{json.dumps(k)}: {json.dumps(snap[k], sort_keys=True)}" for k in sorted(snap))
                     + "\n}\n")
