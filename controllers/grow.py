"""Growing a controller library from the situations its own controller visits (Stolle & Atkeson
2006's trajectory libraries; DAgger, Ross et al. 2011): ``torchagent library grow``.

1. **Collect.** Every case of a cases file (:mod:`controllers.evaluate`'s format) and
   ``perturbations`` seeded variants of it (the current's speed scaled by up to 20% either way
   and its direction turned by up to 30 degrees; the start moved up to 0.15 BL aside and turned
   up to 15 degrees) are swum, one batch per case, by the adaptive controller with its defaults.
   A cycle is collected where the controller escalated (the run's per-cycle ``escalated`` > 0,
   where the controller records it) or the agent began it more than 0.1 body lengths off the
   path: the true state at its start (run file), its time, the true current then, the path and
   the progress along it.
2. **Search.** Each collected situation becomes a cell: the case's path cut by de Casteljau
   subdivision from the closest-point window's back (0.5 BL before the progress) to its end,
   that current held constant, started from exactly that state (``start.orientation``,
   ``momentum``, ``angular_momentum``), swum ``cycles`` cycles by the search controller told the
   current, with the library's own build settings, as ``library build`` searches its cells
   (:func:`controllers.build.search_cells`), in fixed shards of ``shard_size`` cells.
3. **Add.** The output holds every entry and cell of the library and the grown ones
   (:func:`controllers.library.merge_libraries`), each grown cell with ``cell_origin``
   ``"grow:<cases file>:<case>"`` and ``cell_origin_time``; its spec list ends with the grow's
   record.

Both steps are sharded, resumable and crash-safe, locally or on Ray (:mod:`controllers.shards`):
collection shards ``collect-NNNNN.npz`` (one per case) and search shards ``search-NNNNN.npz``
in ``OUT.parts/``, stamped with the grow's inputs. A shard depends only on its inputs, so a
grow killed at any moment and resumed, or run on Ray, writes the same bits.
"""
from __future__ import annotations

import copy
import datetime as _dt
import hashlib
import math
import shutil
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import yaml

import torchagent
from torchagent.backends import build_difference, build_of, describe_build
from torchagent.bezier import split3
from torchagent.config import MAX_HORIZON, ConfigError, SceneConfig, parse_scene
from torchagent.path import CubicPath
from torchagent.reading import load_yaml
from torchagent.scene import build_world

from .adaptive import FALLBACK, AdaptiveConfig, AdaptiveController, fallback_problem
from .build import build_backend, search_cells
from .cycle import Windows
from .evaluate import BACK_ON_PATH, Cases, case_scene, load_cases
from .library import ENTRY_FIELDS, Library, load_library, merge_libraries, save_library, specs
from .shards import check_version, digest, load_shard, plan_shards, prepare_parts, run_shards, save_shard, step_build
from .sweep import LibrarySpec, _perpendicular, _tilted, parse_spec
from .swim import swim

BAND = BACK_ON_PATH  # body lengths off the path at a cycle's start that make it a situation to grow from
SPEED_SCALE = 0.2  # a perturbation scales the current's speed by up to this either way,
TURN_DEGREES = 30.0  # turns its direction by up to this,
START_OFFSET = 0.15  # moves the start up to this many BL aside
START_HEADING = 15.0  # and turns it by up to this many degrees
SITUATION_FIELDS = ("position", "orientation", "momentum", "angular_momentum", "time", "current", "progress",
                    "path", "member", "cycle", "escalated")


@dataclass(frozen=True)
class GrowJob:
    """A grow's inputs: the library (and the spec its cells were searched with), the cases, and
    the settings; ``text`` says all of them (the parts folder's stamp, the shards' digest)."""

    library: Library
    cases: Cases
    perturbations: int
    cycles: int
    seed: int
    shard_size: int
    base: LibrarySpec
    text: str
    fallback: int = FALLBACK  # the collecting controller's escalation cap (AdaptiveConfig.fallback)
    horizon: int = 1  # the collecting controller's horizon (AdaptiveConfig.horizon)

    @property
    def digest(self) -> str:
        return digest(self.text)

    def groups(self) -> list[list[SceneConfig]]:
        """Per case: its scene, then its perturbations' (a collection shard each)."""
        bl = float(self.library["body_length"])
        return [[case_scene(self.cases, case)] + [perturbed_scene(self.cases, case, n, k, self.seed, bl)
                                                  for k in range(self.perturbations)]
                for n, case in enumerate(self.cases.cases)]


def load_job(library: str | Path, cases: str | Path, *, perturbations: int = 2, cycles: int = 4, seed: int = 0,
             shard_size: int | None = None, overrides: list[str] | tuple[str, ...] = (),
             fallback: int = FALLBACK, horizon: int = 1) -> GrowJob:
    """Read and check a grow's inputs; bad ones raise ConfigError, one line naming the file and key.
    ``overrides``: ``key=value`` for every case's scene (as ``evaluate --set``); ``fallback``: the
    escalation cap of the adaptive controller that swims the cases (0: it never escalates, and
    only the cycles off the band are collected); ``horizon``: its horizon (cycles each choice looks
    ahead)."""
    if problem := fallback_problem(fallback):
        raise ConfigError("--fallback", "", problem)
    if not 1 <= horizon <= MAX_HORIZON:
        raise ConfigError("--horizon", "", f"must be 1 to {MAX_HORIZON} cycles, got {horizon}")
    if cycles < 1:
        raise ConfigError("--cycles", "", f"must be >= 1, got {cycles}")
    if perturbations < 0:
        raise ConfigError("--perturbations", "", f"must be >= 0, got {perturbations}")
    if seed < 0:
        raise ConfigError("--seed", "", f"must be >= 0, got {seed}")
    if shard_size is not None and shard_size < 1:
        raise ConfigError("--shard-size", "", f"must be >= 1, got {shard_size}")
    lib = load_library(library)
    built = [sp for sp in specs(lib) if isinstance(sp, dict) and "sweep" in sp]
    if not built:
        raise ConfigError(lib.source, "spec", "holds no build spec whose settings the grown cells could be searched with")
    base = parse_spec(copy.deepcopy(built[0]), f"{lib.source} (spec)")
    cs = load_cases(cases, overrides)
    for case in cs.cases:
        lib.check_world(build_world(case_scene(cs, case)))
    with open(library, "rb") as f:
        lib_digest = hashlib.sha256(f.read()).hexdigest()[:16]
    record = {"library": str(library), "library_digest": lib_digest, "cases": str(cases),
              "scenes": {c.name: case_scene(cs, c).text for c in cs.cases},
              "agents": {c.name: case_scene(cs, c).agent.checksum() for c in cs.cases},
              "perturbations": perturbations, "cycles": cycles, "seed": seed,
              "shard_size": base.shard_size if shard_size is None else shard_size}
    if fallback != FALLBACK:  # the default is not written: a job that does not set it keeps its digest
        record["fallback"] = fallback
    if horizon != 1:  # as the fallback: a job at one cycle keeps its digest
        record["horizon"] = horizon
    return GrowJob(lib, cs, perturbations, cycles, seed, record["shard_size"], base,
                   yaml.safe_dump(record, sort_keys=True), fallback, horizon)


def perturbed_scene(cases: Cases, case, n: int, k: int, seed: int, body_length: float) -> SceneConfig:
    """Perturbation ``k`` of case ``n``: its current (and the truth's, where it has one) scaled and
    turned, its start moved (``body_length``: m) and turned, all drawn from ``(seed, n, k)``."""
    rng = np.random.default_rng([seed, n, k])
    scale = 1.0 + rng.uniform(-SPEED_SCALE, SPEED_SCALE)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    turn = _rotation(axis, math.radians(rng.uniform(-TURN_DEGREES, TURN_DEGREES)))
    moved = lambda v: (scale * turn @ np.asarray(v, dtype=np.float64)).tolist()  # noqa: E731
    truth = copy.deepcopy(case.truth)
    if isinstance(truth, dict) and "current" in truth:
        truth["current"] = _map_current(truth["current"], moved)
    scene = case_scene(cases, case)
    st, p = scene.start, np.asarray(scene.path)
    tangent = p[1] - p[0] if np.linalg.norm(p[1] - p[0]) > 1e-12 else p[3] - p[0]
    heading = np.asarray(st.heading if st.heading is not None else tangent / np.linalg.norm(tangent))
    position = np.asarray(p[0] if st.position is None else st.position, dtype=np.float64)
    aside = rng.uniform(0, START_OFFSET) * body_length * _perpendicular(heading, rng)
    start = {"position": (position + aside).tolist()}
    vec = lambda v: [float(x) for x in v]  # noqa: E731
    if st.orientation is None:
        start |= {"heading": vec(_tilted(heading, START_HEADING, rng)), "roll": float(st.roll)}
    else:
        start["orientation"] = vec(st.orientation)
    start |= {"momentum": vec(st.momentum)} if st.momentum is not None else {"velocity": vec(st.velocity)}
    start |= {"angular_momentum": vec(st.angular_momentum)} if st.angular_momentum is not None else {"spin": vec(st.spin)}
    flow = lambda v: yaml.safe_dump(v, default_flow_style=True).strip()  # noqa: E731
    varied = replace(case, current=_map_current(case.current, moved), truth=truth)
    return replace(case_scene(cases, varied, extra=(f"start={flow(start)}",)),
                   source=f"{case.scene} (case {case.name}, perturbation {k})")


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation matrix ``[3, 3]`` by ``angle`` (rad) about the unit ``axis`` (Rodrigues)."""
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def _map_current(raw, f):
    """A ``water.current`` value (a vector or a schedule) with every velocity mapped by ``f``; a
    flow field is kept as it is (it is anchored in space, and a case and its perturbations swim
    in one batch, which holds one field): its perturbations vary the start alone."""
    if isinstance(raw, dict):
        return raw
    if isinstance(raw, list) and raw and isinstance(raw[0], dict):
        return [item | {"velocity": f(item["velocity"])} for item in raw]
    return f(raw)


def collect_shard(lib: Library, scenes: list[SceneConfig], backend: str, fallback: int = FALLBACK,
                  horizon: int = 1) -> dict:
    """Swim ``scenes`` (one batch) with the adaptive controller and keep the situations to grow
    from (module docstring), in scene then cycle order: ``position [n, 3]``, ``orientation [n,
    4]``, ``momentum [n, 3]``, ``angular_momentum [n, 3]`` (true, from the run), ``time [n]``,
    ``current [n, 3]`` (true), ``progress [n]`` (the swim's ``u``), ``path [n, 4, 3]``,
    ``member [n]`` (which scene), ``cycle [n]``, ``escalated [n]`` (1: collected because the
    controller escalated)."""
    t_start = time.perf_counter()
    worlds = [build_world(sc) for sc in scenes]
    config = AdaptiveConfig(fallback=fallback, horizon=horizon)
    controller = AdaptiveController(worlds, lib, config=config, backend=backend)
    result = swim(worlds, controller, tell_current=config.know_current)
    progress: dict[tuple[int, int], float] = {}
    for rec in result.records:
        for j, s in enumerate(rec.obs.rows):
            progress[s, rec.obs.cycle] = float(rec.obs.progress[j])
    rows: dict[str, list] = {k: [] for k in SITUATION_FIELDS}
    for s, run in enumerate(result.runs):
        bl, starts = float(run["body_length"]), run["cycle_start"][:-1]
        escalated = np.asarray(run["escalated"]) if "escalated" in run else None  # [C], with escalation
        for c, step in enumerate(starts):
            up = escalated is not None and escalated[c] > 0
            if not (up or run["distance"][step] > BAND * bl):
                continue
            rows["escalated"].append(int(up))
            for key in ("position", "orientation", "momentum", "angular_momentum", "time", "current"):
                rows[key].append(np.asarray(run[key][step], dtype=np.float64))
            rows["progress"].append(progress[s, c])
            rows["path"].append(np.asarray(run["path"], dtype=np.float64))
            rows["member"].append(s)
            rows["cycle"].append(c)
    shapes = {"position": (3,), "orientation": (4,), "momentum": (3,), "angular_momentum": (3,), "current": (3,),
              "path": (4, 3)}
    out = {k: np.array(v, dtype=np.int64 if k in ("member", "cycle", "escalated") else np.float64).reshape(-1, *shapes.get(k, ()))
           for k, v in rows.items()}
    return out | {k: np.array(v) for k, v in controller.build.items()} | {
                  "torchagent_version": np.array(torchagent.__version__),
                  "seconds": np.float64(time.perf_counter() - t_start)}


def cell_scene(base: LibrarySpec, situation: dict, seed: int, body_length: float) -> SceneConfig:
    """A collected situation as a cell's scene (module docstring, step 2): the library spec's
    scene sections, the situation's current held constant, the path cut from the window's back
    before its progress to its end, started from exactly its state."""
    ctrl = situation["path"]
    windows = Windows.for_paths(CubicPath(torch.tensor(ctrl[None], dtype=torch.float64)), body_length)
    cut = max(0.0, float(situation["progress"]) - float(windows.back[0]))
    data = copy.deepcopy(base.base)
    data.setdefault("water", {})["current"] = [float(v) for v in situation["current"]]
    data["path"] = {"control_points": split3(ctrl, cut)[1].tolist()}
    data["seed"] = int(seed)
    data["start"] = {k: [float(v) for v in situation[k]] for k in ("position", "orientation", "momentum",
                                                                   "angular_momentum")}
    return parse_scene(data, f"{base.source} (grown cell)")


def search_shard(_shared, scenes: list[SceneConfig], cell_ids: list[int], batch: int, cycles: int,
                 backend: str) -> dict:
    """Search the grown cells ``scenes`` (numbered ``cell_ids``) for ``cycles`` cycles each, as
    ``library build`` searches a shard; their entries and ``cell_reached``, ``cell_cycles``."""
    t_start = time.perf_counter()
    probe = build_world(scenes[0])
    worlds = [probe] + [build_world(sc, like=probe) for sc in scenes[1:]]
    out, _ = search_cells(worlds, cell_ids, batch=batch, backend=backend, max_cycles=cycles)
    return out | {"seconds": np.float64(time.perf_counter() - t_start)}


def grow_library(job: GrowJob, out: str | Path, *, engine: str = "local", address: str | None = None,
                 backend: str | None = None, progress: Callable[[str, dict], None] | None = None,
                 stop: Callable[[], bool] = lambda: False, cpus_per_task: int = 1) -> dict:
    """Grow (or finish growing) ``job``'s library into ``out``. ``progress(event, info)`` gets
    ``"collect_start"`` (``shards``, ``done``), ``"search_start"`` (``shards``, ``done``,
    ``cells``, ``done_cells``, ``redo``) and ``"shard_done"`` (``step``, ``shard``, ``cells``,
    ``entries``). ``stop()`` is asked between shards. Returns ``{"path", "done", "shards",
    "interrupted", "seconds", "cells"}``; the file is written when every shard is done."""
    out = Path(out)
    t0 = time.perf_counter()
    parts = prepare_parts(out, job.text)
    kind = build_backend(job.base, backend)
    dtype = job.base.probe_scene().sim.dtype
    runs = step_build(kind, dtype)
    check_base_build(job.library, runs)
    groups = job.groups()

    def run(step: str, n: int, sizes: list[int], local, remote, shared) -> tuple[bool, int]:
        todo, redo = plan_shards(parts, job.digest, n, runs, step)
        if progress:
            progress(f"{step}_start", {"shards": n, "done": n - len(todo), "cells": sum(sizes), "redo": redo,
                                       "done_cells": sum(s for i, s in enumerate(sizes) if i not in todo)})

        def saved(i: int, fields: dict) -> None:
            check_version(f"{step} shard {i}", fields, runs)
            save_shard(parts, job.digest, i, fields, step)
            if progress:
                progress("shard_done", {"step": step, "shard": i, "cells": sizes[i],
                                        "entries": len(fields["penalty"]) if "penalty" in fields else 0})

        stopped = run_shards(todo, saved, engine=engine, address=address, kind=kind, dtype=dtype, stop=stop,
                             cpus_per_task=cpus_per_task, local=local, remote=remote, shared=shared)
        return stopped, n - len(plan_shards(parts, job.digest, n, runs, step)[0])

    common = dict(path=out, seconds=0.0, cells=0)
    stopped, done = run("collect", len(groups), [len(g) for g in groups],
                        lambda i: collect_shard(job.library, groups[i], kind, job.fallback, job.horizon),
                        lambda i: (collect_shard, (groups[i], kind, job.fallback, job.horizon)), job.library)
    if done < len(groups):
        return common | {"done": done, "shards": len(groups), "interrupted": stopped,
                         "seconds": time.perf_counter() - t0}
    collected = [load_shard(parts, i, "collect") for i in range(len(groups))]
    situations, origins = collected_situations(job, collected)
    bl = float(job.library["body_length"])
    scenes = [cell_scene(job.base, s, job.seed + i, bl) for i, s in enumerate(situations)]
    size = job.shard_size
    chunks = [list(range(i, min(i + size, len(scenes)))) for i in range(0, len(scenes), size)]
    shard_args = lambda i: ([scenes[c] for c in chunks[i]], chunks[i], size, job.cycles, kind)  # noqa: E731
    stopped, done = run("search", len(chunks), [len(c) for c in chunks], lambda i: search_shard(None, *shard_args(i)),
                        lambda i: (search_shard, shard_args(i)), None)
    result = common | {"done": len(groups) + done, "shards": len(groups) + len(chunks), "interrupted": stopped,
                       "seconds": time.perf_counter() - t0, "cells": len(scenes)}
    if done == len(chunks):
        searched = [load_shard(parts, i, "search") for i in range(len(chunks))]
        save_library(out, grown_fields(job, collected, searched, situations, origins, scenes, runs))
        shutil.rmtree(parts, ignore_errors=True)
    return result


def collected_situations(job: GrowJob, collected: list[dict]) -> tuple[list[dict], list[str]]:
    """The situations of the collection shards ``collected`` (one per case), in case then cycle
    order, each a dict of :data:`SITUATION_FIELDS`, and the ``cell_origin`` each cell grown from
    one will have (``"grow:<cases file>:<case>"``)."""
    situations, origins = [], []
    for n, shard in enumerate(collected):
        for r in range(len(shard["time"])):
            situations.append({k: shard[k][r] for k in SITUATION_FIELDS})
            origins.append(f"grow:{job.cases.source}:{job.cases.cases[n].name}")
    return situations, origins


def check_base_build(lib: Library, runs: dict) -> None:
    """Before any shard: a library that records another step build than the grow's (``runs``,
    :func:`~controllers.shards.step_build`) is a ConfigError naming the file, since its entries
    and the grown ones would differ in their last bits (the merge would refuse them at the end)."""
    base = build_of(lib)
    if base is not None and base["step_target"] is not None and build_difference(base, runs):
        raise ConfigError(lib.source, "step_target", f"was made with {describe_build(base)}, this grow runs "
                          f"{describe_build(runs)}: grow it with the step that built it (--backend, TORCHAGENT_MARCH)")


def grown_fields(job: GrowJob, collected: list[dict], searched: list[dict], situations: list[dict],
                 origins: list[str], scenes: list[SceneConfig], made: dict) -> dict:
    """The output library: the job's library and the grown cells merged, the grow's record last
    in its specs; ``made``: the step build that searched the grown cells."""
    lib = job.library
    empty = {k: lib[k][:0] for k in ENTRY_FIELDS}
    cat = lambda key: np.concatenate([empty[key]] + [s[key] for s in searched])  # noqa: E731
    grown = Library({k: cat(k) for k in ENTRY_FIELDS})
    n = len(situations)
    bool_cells = lambda key: np.concatenate([np.zeros(0, bool)] + [s[key] for s in searched])  # noqa: E731
    grown.update({
        "cell_current": np.array([s["current"] for s in situations], dtype=np.float64).reshape(n, 3),
        "cell_path": np.array([sc.path for sc in scenes], dtype=np.float64).reshape(n, 4, 3),
        "cell_shape": np.array(["grown"] * n, dtype=str),
        "cell_curvature": np.zeros(n), "cell_start": np.array(["collected"] * n, dtype=str),
        "cell_seed": np.array([job.seed + i for i in range(n)], dtype=np.int64),
        "cell_reached": bool_cells("cell_reached"),
        "cell_cycles": np.concatenate([np.zeros(0, np.int64)] + [s["cell_cycles"] for s in searched]),
        "cell_origin": np.array(origins, dtype=str), "cell_origin_time": np.array([s["time"] for s in situations],
                                                                                dtype=np.float64).reshape(n),
    })
    record = load_yaml(job.text)
    record.pop("scenes")
    record |= {"optimizer": job.base.base.get("optimizer", {}), "collected": n}
    grown.update({k: lib[k] for k in ("format", "version", "agent", "agent_checksum", "settings", "context_names",
                                      "body_length", "lookahead")})
    grown.update({k: np.array(v) for k, v in made.items()})  # what searched the new cells
    grown.update({
        "spec": yaml.safe_dump({"grow": record}, sort_keys=True),
        "built": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "build_seconds": float(sum(float(s["seconds"]) for s in collected + searched)),
    })
    grown.source = f"{lib.source} (grown)"
    return merge_libraries([lib, grown])
