"""``torchagent evaluate``: the adaptive controller against replay and re-optimisation.

A cases file (YAML) lists scenes with a current each (constant or a schedule), possibly other
than any the library was built for (``held_out: true`` marks currents or paths it does not
hold). For every case, four methods swim the scene:

(a) ``replay``: the strokes planned in *still* water by the ``plan`` search, replayed in the
    case's water (the paper's failure case);
(b) ``adaptive``: the adaptive controller, not told the current;
(c) ``adaptive+refine``: the same with ``refine`` rollouts of a warm-started search per cycle;
(d) ``reoptimize``: the search controller told the true current, every cycle (``reoptimize``
    search settings); where a case has a ``truth``, re-optimisation is told it: it searches in
    the true water with the true body and sees the true state.

A case may also say how the real world differs from the scene the controllers believe
(``truth:``, as a scene's) and add noise to what they observe (``observation_noise:``, as a
scene's); both are scene sections, so ``truth: {density: 1173}`` swims the adaptive
controller, which believes the scene's 1020 kg/m^3, in water 15% denser.

Cases whose scenes share their settings swim together, as one batch. ``DIR/table.md`` and ``DIR/table.json`` get,
per case and method: reached, mean / max distance to the path (body lengths), cycles, rollouts
and milliseconds per cycle (the controller's own time: search, lookup, sensing), the current
estimate's error (mean, m/s; relative after two cycles; the median relative error from cycle 4
on), the force-scale and lift-factor estimates (medians from cycle 6 on; the filter's), and after a switch of the
current, the cycles until the agent is back within 0.1 body lengths. Every run is kept in
``DIR/runs/``.
"""
from __future__ import annotations

import copy
import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from torchagent.agree import batch_key
from torchagent.config import ConfigError, ObservationNoiseConfig, load_scene, true_scene
from torchagent.flowconfig import with_absolute_files
from torchagent.reading import Section, load_yaml, read_yaml
from torchagent.runfile import estimate_errors, save_run
from torchagent.scene import build_world

from .adaptive import AdaptiveConfig, AdaptiveController
from .library import Library
from .mppi import MPPIConfig
from .replay import ReplayController
from .search import SearchController
from .swim import Choice, swim

METHODS = ("replay", "adaptive", "adaptive+refine", "reoptimize", "mppi", "pytorch-mppi")
DEFAULT_METHODS = METHODS[:4]  # what runs unless methods are named
REFINE_ROLLOUTS = 2005  # a cases file's default refine: a tenth of the paper's GA budget a cycle (20,050 rollouts)
SENSED_FROM, SETTLED_FROM, SCALE_SETTLED_FROM = 2, 4, 6  # cycles in the water before an estimate is read
SLOW_WATER = 0.005  # m/s: a current estimate's relative error in slower water is taken against this
BACK_ON_PATH = 0.1  # body lengths: back on the path after a change of the water
COLUMNS = ("case", "method", "held_out", "reached", "mean_distance_bl", "max_distance_bl", "cycles",
           "rollouts_per_cycle", "ms_per_cycle", "escalated_share", "rollouts_not_escalated", "ms_not_escalated", "estimate_error_m_s", "estimate_error_cycle2",
           "estimate_rel_error_c4", "force_scale_c6", "lift_factor_c6", "recovery_cycles")


@dataclass(frozen=True)
class Case:
    name: str
    scene: Path
    current: object  # as a scene's water.current
    held_out: bool
    truth: object = None  # as a scene's truth section (None: none)
    observation_noise: object = None  # as a scene's observation_noise section


@dataclass(frozen=True)
class Cases:
    source: str
    cases: tuple[Case, ...]
    plan_overrides: tuple[str, ...]  # scene overrides of the still-water plan's search
    reoptimize_overrides: tuple[str, ...]
    refine: int
    overrides: tuple[str, ...]  # for every case's scene


def load_cases(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Cases:
    """Read and check a cases file; every case's scene is loaded once here so errors name it."""
    path = Path(path)
    data = read_yaml(path, "cases")
    top = Section(data, str(path))
    raw = top.raw("cases")
    if not isinstance(raw, list) or not raw:
        top.fail("cases", "must be a non-empty list of {name, scene, current}")
    cases, names = [], set()
    for n, item in enumerate(raw):
        cs = Section(item, str(path), f"cases[{n}]")
        name = str(cs.raw("name", f"case{n}"))
        if name in names or not name.replace("_", "").replace("-", "").isalnum():
            cs.fail("name", f"must be unique and plain (letters, digits, - and _), got {name!r}")
        names.add(name)
        scene = cs.raw("scene")
        if not isinstance(scene, str):
            cs.fail("scene", "must be a scene file path (relative to the cases file)")
        scene_path = Path(scene) if Path(scene).is_absolute() else path.parent / scene
        if not scene_path.is_file():
            cs.fail("scene", f"scene file {scene_path} not found")
        # a grid field's file in a case lies beside the cases file, not its scene: named by absolute path
        given = with_absolute_files({"water": {"current": cs.raw("current", [0.0, 0.0, 0.0])}, "truth": cs.raw("truth")},
                                    path.parent)
        cases.append(Case(name, scene_path, given["water"]["current"], cs.boolean("held_out", False),
                          given["truth"], cs.raw("observation_noise")))
        cs.finish()
    settings = lambda key: tuple(_settings(top, key))  # noqa: E731
    out = Cases(str(path), tuple(cases), settings("plan"), settings("reoptimize"),
                top.integer("refine", REFINE_ROLLOUTS, lo=0), tuple(overrides))
    top.finish()
    for n, case in enumerate(out.cases):
        try:
            case_scene(out, case)  # validates the scene with its current, truth and noise
        except ConfigError as err:
            if err.source != str(case.scene) or err.key.split(".")[0] not in ("water", "truth", "observation_noise"):
                raise
            key = err.key if not err.key.startswith("water.current") else err.key[len("water."):]
            raise ConfigError(path, f"cases[{n}].{key}", err.problem) from None
    return out


def _settings(top: Section, key: str) -> list[str]:
    """A section of scene values (e.g. ``optimizer: {...}``) as ``key=value`` overrides."""
    sec = top.raw(key, {})
    if not isinstance(sec, dict):
        top.fail(key, "must be a mapping of scene sections, e.g. {optimizer: {method: cmaes}}")
    return [f"{k}={yaml.safe_dump(v, default_flow_style=True).strip()}" for k, v in sec.items()]


def case_scene(cases: Cases, case: Case, *, still: bool = False, extra: tuple[str, ...] = ()):
    """The case's scene as its controllers believe it (with its ``truth`` and noise sections);
    ``still``: in still water, no truth and no noise (the plan that is replayed)."""
    flow = lambda v: yaml.safe_dump(v, default_flow_style=True).strip()  # noqa: E731
    current = [0.0, 0.0, 0.0] if still else copy.deepcopy(case.current)
    over = list(cases.overrides) + list(extra) + [f"water.current={flow(current)}"]
    for key, value in (("truth", case.truth), ("observation_noise", case.observation_noise)):
        if value is not None and not still:
            over.append(f"{key}={flow(value)}")
    return load_scene(case.scene, over)


def told_truth(scene):
    """The scene of a controller told the truth: the true water and body, no noise. Its text
    (kept in run files) says so in a comment and holds neither ``truth`` nor ``observation_noise``."""
    data = load_yaml(scene.text) or {}
    told = {k: data.pop(k) for k in ("truth", "observation_noise") if k in data}
    text = f"# told the truth: {json.dumps(told)}\n" + yaml.safe_dump(data, sort_keys=False)
    return replace(true_scene(scene), observation_noise=ObservationNoiseConfig(), text=text)


class Timed:
    """A controller wrapped so that each cycle records ``controller_ms`` and ``rollouts``."""

    def __init__(self, inner):
        self.inner = inner

    def choose(self, obs) -> Choice:
        import torch

        t = time.perf_counter()
        choice = self.inner.choose(obs)
        ms = (time.perf_counter() - t) * 1000
        B = len(obs.rows)
        rec = dict(choice.record)
        rec.setdefault("controller_ms", torch.full((B,), ms / B))
        rec.setdefault("rollouts", choice.info.get("rollouts", torch.zeros(B)).double())
        return Choice(choice.strokes, rec, choice.info, choice.exhausted)


def run_cases(cases: Cases, library: Library, out: str | Path, *, backend: str | None = None,
              methods: tuple[str, ...] = DEFAULT_METHODS, progress: Callable[[str], None] | None = None,
              adaptive: AdaptiveConfig = AdaptiveConfig(), mppi: MPPIConfig = MPPIConfig()) -> list[dict]:
    """Swim every case with every method; write the runs and both tables; return the rows.
    Cases whose scenes share their settings swim together, as one batch. ``adaptive``: the
    adaptive controller's settings (its ``refine`` is the cases file's for adaptive+refine, 0 else);
    ``mppi``: both MPPIs' settings.
    ``backend``: the step backend of every swim (None: each scene's ``sim.backend``)."""
    if "pytorch-mppi" in methods:  # before any swim: a missing extra is the one line printed
        from .mppi_package import require_package

        require_package()
    out = Path(out)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    runs: dict[tuple[str, int], dict] = {}
    for method in methods:
        if progress:
            progress(method)
        for group in _batches(cases):
            for n, run in zip(group, _swim_method(cases, [cases.cases[n] for n in group], method, library, backend,
                                                            adaptive, mppi)):
                runs[method, n] = run
                save_run(out / "runs" / f"{cases.cases[n].name}_{method.replace('+', '_')}.npz", run)
    rows = [row(case, method, runs[method, n]) for method in methods for n, case in enumerate(cases.cases)]
    write_tables(rows, out, cases, library)
    return rows


def _batches(cases: Cases) -> list[list[int]]:
    """Indices of the cases whose scenes can swim together (:func:`torchagent.agree.batch_key`)."""
    groups: dict[tuple, list[int]] = {}
    for n, case in enumerate(cases.cases):
        groups.setdefault(batch_key(case_scene(cases, case)), []).append(n)
    return list(groups.values())


def _swim_method(cases: Cases, group: list[Case], method: str, library: Library, backend: str | None,
                 adaptive: AdaptiveConfig, mppi: MPPIConfig = MPPIConfig()) -> list[dict]:
    worlds = [build_world(case_scene(cases, c)) for c in group]
    if method in ("mppi", "pytorch-mppi"):
        return swim(worlds, _mppi(method, worlds, mppi, adaptive.know_current, backend),
                    tell_current=adaptive.know_current).runs
    if method == "replay":
        still = [build_world(case_scene(cases, c, still=True, extra=cases.plan_overrides)) for c in group]
        planned = swim(still, SearchController(still, backend=backend), tell_current=True).runs
        return swim(worlds, Timed(ReplayController([r["strokes"] for r in planned], dtype=worlds[0].dtype))).runs
    if method == "reoptimize":
        re = [build_world(told_truth(case_scene(cases, c, extra=cases.reoptimize_overrides))) for c in group]
        return swim(re, Timed(SearchController(re, backend=backend)), tell_current=True).runs
    cfg = replace(adaptive, refine=cases.refine if method == "adaptive+refine" else 0)
    return swim(worlds, AdaptiveController(worlds, library, config=cfg, backend=backend),
                tell_current=cfg.know_current).runs


def _mppi(method: str, worlds, config: MPPIConfig, know_current: bool, backend: str | None):
    """Our MPPI or the package's, with the adaptive controller's belief."""
    if method == "mppi":
        from .mppi import MPPIController as MPPI
    else:
        from .mppi_package import PackageMPPIController as MPPI
    return MPPI(worlds, config=config, know_current=know_current, backend=backend)


def row(case: Case, method: str, run: dict) -> dict:
    bl = float(run["body_length"])
    starts = run["cycle_start"][:-1]
    truth = run["current"][starts]
    r = {"case": case.name, "method": method, "held_out": case.held_out, "reached": bool(run["reached"]),
         "mean_distance_bl": float(run["distance"].mean() / bl), "max_distance_bl": float(run["distance"].max() / bl),
         "cycles": int(len(run["strokes"])), "rollouts_per_cycle": float(np.mean(run["rollouts"])),
         "ms_per_cycle": float(np.median(run["controller_ms"][1:] if len(starts) > 1 else run["controller_ms"])),
         "escalated_share": None, "rollouts_not_escalated": None, "ms_not_escalated": None,
         "estimate_error_m_s": None, "estimate_error_cycle2": None, "estimate_rel_error_c4": None,
         "force_scale_c6": None, "lift_factor_c6": None, "recovery_cycles": None}
    if "escalated" in run:  # the adaptive controller's escalation: the cycles it searched, and the rest
        calm = run["escalated"] == 0
        r["escalated_share"] = float(1.0 - calm.mean())
        if calm.any():
            r["rollouts_not_escalated"] = float(np.mean(run["rollouts"][calm]))
            ms = run["controller_ms"][1:][calm[1:]] if calm[1:].any() else run["controller_ms"][calm]
            r["ms_not_escalated"] = float(np.median(ms))
    if "current_estimate" in run and len(starts) > 1:
        err = estimate_errors(run)
        r["estimate_error_m_s"] = float(err[1:].mean())
        speed = np.linalg.norm(truth, axis=1)
        n = SENSED_FROM
        if len(err) > n and speed[n] > 1e-9:
            r["estimate_error_cycle2"] = float(err[n] / speed[n])  # relative, after two cycles in the water
        n = SETTLED_FROM
        if len(err) > n:  # relative to the speed, or to SLOW_WATER in slow water
            r["estimate_rel_error_c4"] = float(np.median(err[n:] / np.maximum(speed[n:], SLOW_WATER)))
    n = SCALE_SETTLED_FROM
    if "force_scale_estimate" in run and len(run["force_scale_estimate"]) > n:
        r["force_scale_c6"] = float(np.median(run["force_scale_estimate"][n:]))
    if "lift_factor_estimate" in run and len(run["lift_factor_estimate"]) > n:
        r["lift_factor_c6"] = float(np.median(run["lift_factor_estimate"][n:]))
    change = AdaptiveConfig.change_threshold  # a jump of the true current that counts as a change
    jumps = np.nonzero(np.linalg.norm(np.diff(truth, axis=0), axis=1) > change)[0]
    if len(jumps):
        first = jumps[-1] + 1  # the first cycle that starts in the new water
        d = run["distance"][starts[first:]] / bl
        back = np.nonzero(d < BACK_ON_PATH)[0]
        r["recovery_cycles"] = int(back[0]) if len(back) else None
    return r


def write_tables(rows: list[dict], out: Path, cases: Cases, library: Library) -> None:
    from torchagent.durable import write_text

    write_text(out / "table.json", json.dumps({"cases": cases.source, "library": library.source, "rows": rows},
                                               indent=2))
    fmt = lambda v: "-" if v is None else ("yes" if v is True else "no" if v is False else  # noqa: E731
                                           f"{v:.3f}" if isinstance(v, float) else str(v))
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(fmt(r[c]) for c in COLUMNS) + " |" for r in rows]
    write_text(out / "table.md", "\n".join(lines) + "\n")
