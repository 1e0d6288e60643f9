"""Building a controller library: every cell of a spec swum with the search controller, every
cycle an entry; resumable, crash-safe, and spread over a Ray cluster when asked.

Cells are grouped into fixed shards (``sweep.shard_size``, in the spec's cell order); a shard's
cells are searched together as one batch. Each finished shard is written at once, atomically,
to ``LIB.npz.parts/shard-NNNNN.npz``; a rerun of the same command skips the shards already
there, so a build killed at any moment (SIGINT, SIGKILL) continues without repeating or losing
a finished shard. When all shards are there they are merged, in order, into ``LIB.npz``
(atomically) and the parts folder is removed. A shard depends only on its cells (their seeds and
the spec), so the merged library equals an uninterrupted build's, whichever engine ran it.

Engines: ``local`` (default) runs the shards one after another in this process; ``ray`` sends
each shard to a Ray cluster as one task (``--address``; a local instance by default), torch
pinned to the task's CPUs, failed tasks retried, results saved here as they come back. Ray is an
optional extra (``pip install torchagent[cluster]``); nothing else imports it.
"""
from __future__ import annotations

import datetime as _dt
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import yaml

import torchagent
from torchagent.backends import build_of, check_backend, resolve_backend
from torchagent.config import ConfigError
from torchagent.reading import load_yaml
from torchagent.rollout import State
from torchagent.runfile import agent_to_yaml
from torchagent.scene import build_world

from .context import CONTEXT_NAMES, LOOKAHEAD, context
from .library import FORMAT, VERSION, save_library, settings_of
from .search import SearchController, search_batch
from .shards import (ENGINES, check_version, load_shard, plan_shards, prepare_parts, run_shards, save_shard,
                     shard_problem, step_build)
from .sweep import LibrarySpec, parse_spec
from .swim import swim


def build_backend(spec: LibrarySpec, backend: str | None = None) -> str:
    """The step backend a build uses, ``"eager"``, ``"native"`` or ``"compiled"``: ``backend``,
    else the spec's (``sweep.compile: false`` is eager, else its scene's ``sim.backend``), with
    ``auto`` resolved here (the C step where the spec's device is the CPU and a C compiler builds
    it). Chosen once, where the build starts, and given to every shard (a Ray node that cannot
    make that step fails with the reason), so that a library's entries all come from one step:
    the steps differ in the last bits."""
    use = backend or (spec.probe_scene().sim.backend if spec.compile else "eager")
    if use != "auto":
        return check_backend(use)
    probe = build_world(spec.scene(spec.cells()[0], 1.0))
    return resolve_backend(use, probe.model, probe.water, probe.sim.integrator, probe.sim.dt)


def build_shard(spec: LibrarySpec, index: int, *, backend: str | None = None,
                progress: Callable[[str, dict], None] | None = None) -> dict:
    """Swim shard ``index``'s cells with the search controller (told the true current) in one
    batch; their entries and cell records as numpy arrays, and ``step``, the kind of step that
    ran them. ``backend``: as :class:`SearchController`'s (default: the spec's, :func:`build_backend`)."""
    t_start = time.perf_counter()
    cells = spec.shards()[index]
    probe = build_world(spec.scene(cells[0], 1.0))
    bl = probe.model.body_length
    worlds = [build_world(spec.scene(c, bl), like=probe) for c in cells]
    out, result = search_cells(worlds, [c.index for c in cells], batch=spec.shard_size,
                               backend=backend or build_backend(spec), progress=progress)
    out.update({
        "cell_index": np.array([c.index for c in cells], dtype=np.int64),
        "cell_current": np.array([c.current for c in cells], dtype=np.float64),
        "cell_path": np.stack([w.scene.path for w in worlds]).astype(np.float64),
        "cell_shape": np.array([c.shape for c in cells]),
        "cell_curvature": np.array([c.curvature for c in cells], dtype=np.float64),
        "cell_start": np.array([c.start for c in cells]),
        "cell_seed": np.array([c.seed for c in cells], dtype=np.int64),
        "seconds": np.float64(time.perf_counter() - t_start),
    })
    if spec.fields:  # only then: a library of uniform water keeps its fields as before
        out["cell_field"] = np.array([c.field for c in cells])
    return out


def search_cells(worlds: list, cell_ids: list[int], *, batch: int, backend: str,
                 progress: Callable[[str, dict], None] | None = None, max_cycles: int | None = None):
    """Swim the cells ``worlds`` (numbered ``cell_ids``) with the search controller told the
    true current, as one batch (its step compiled for ``batch`` cells, so every shard of a job
    makes the same step), every cycle an entry: the entry fields (N rows) with ``cell_reached``
    and ``cell_cycles`` (C), the step's build (``step``, ``step_target``, ``step_vec_bytes``) and
    ``torchagent_version``; and the swim's result."""
    full = search_batch(worlds[0].scene.optimizer, batch)
    controller = SearchController(worlds, backend=backend, progress=progress, batch=full)
    ran = controller.step.build
    result = swim(worlds, controller, tell_current=True, progress=progress, max_cycles=max_cycles)
    cycle_time = worlds[0].sim.dt * worlds[0].sim.steps_per_cycle
    model = worlds[0].model
    parts: dict[str, list] = {}
    for rec in result.records:
        obs, info = rec.obs, rec.choice.info
        at = torch.tensor([obs.t0], dtype=model.dtype, device=model.device)
        water = obs.told.velocity_at(obs.state.x[:, None], at)[:, 0]  # in a field: the water at the centre
        ctx = context(model, obs.state, obs.path, obs.problem.u0, water, cycle_time=cycle_time)
        st: State = obs.state
        rows = {"context": ctx, "strokes": rec.choice.strokes, "runners_up": info["runners_up"],
                "runner_penalty": info["runner_penalty"], "penalty": rec.penalty,
                "cell": torch.tensor([cell_ids[r] for r in obs.rows]), "cycle": torch.full((len(obs.rows),), obs.cycle),
                "time": torch.full((len(obs.rows),), obs.t0), "progress": obs.problem.u0, "position": st.x,
                "orientation": st.q, "momentum": st.P, "angular_momentum": st.L, "water": water}
        for key, value in rows.items():
            parts.setdefault(key, []).append(value.detach().cpu().numpy())
    out = {k: np.concatenate(v).astype(np.int64 if k in ("cell", "cycle") else np.float64) for k, v in parts.items()}
    out.update({
        "cell_reached": np.array([bool(r["reached"]) for r in result.runs]),
        "cell_cycles": np.array([len(r["strokes"]) for r in result.runs], dtype=np.int64),
        **{k: np.array(v) for k, v in ran.items()},
        "torchagent_version": np.array(torchagent.__version__),
    })
    return out, result


def build_library(spec: LibrarySpec, out: str | Path, *, engine: str = "local", address: str | None = None,
                  backend: str | None = None, progress: Callable[[str, dict], None] | None = None,
                  stop: Callable[[], bool] = lambda: False, cpus_per_task: int = 1) -> dict:
    """Build (or finish building) ``spec``'s library into ``out``. ``progress(event, info)`` gets
    ``"build_start"`` (``shards``, ``done``, ``cells``), ``"shard_done"`` (``shard``, ``cells``,
    ``entries``) and, for the local engine, the swim's and search's events. ``stop()`` is asked
    between shards (Ctrl-C). Returns ``{"path", "done", "shards", "interrupted", "seconds"}``."""
    if engine not in ENGINES:
        raise ConfigError("--engine", "", f"must be one of {', '.join(ENGINES)}, got {engine!r}")
    out = Path(out)
    t0 = time.perf_counter()
    parts = prepare_parts(out, spec.text)
    shards = spec.shards()
    kind = build_backend(spec, backend)  # every shard runs this one
    runs = step_build(kind, spec.probe_scene().sim.dtype)
    todo, redo = plan_shards(parts, spec.digest, len(shards), runs)
    if progress:
        progress("build_start", {"shards": len(shards), "done": len(shards) - len(todo),
                                 "cells": sum(len(s) for s in shards),
                                 "done_cells": sum(len(s) for i, s in enumerate(shards) if i not in todo),
                                 "redo": redo})

    def saved(i: int, fields: dict) -> None:
        check_version(f"shard {i}", fields, runs)
        save_shard(parts, spec.digest, i, fields)
        if progress:
            progress("shard_done", {"shard": i, "cells": len(shards[i]), "entries": len(fields["penalty"])})

    interrupted = run_shards(todo, saved, engine=engine, address=address, kind=kind, stop=stop,
                             cpus_per_task=cpus_per_task, dtype=spec.probe_scene().sim.dtype,
                             local=lambda i: build_shard(spec, i, backend=kind, progress=progress),
                             remote=lambda i: (_ray_shard, (spec.text, spec.source, i, kind)))
    done = sum(not shard_problem(parts, spec.digest, i, runs) for i in range(len(shards)))
    result = {"path": out, "done": done, "shards": len(shards), "interrupted": interrupted,
              "seconds": time.perf_counter() - t0}
    if done == len(shards):
        merge(spec, parts, out)
        shutil.rmtree(parts, ignore_errors=True)
    return result


def merge(spec: LibrarySpec, parts: Path, out: Path) -> Path:
    """Join the shard files, in shard order, into the library file."""
    shards = [load_shard(parts, i) for i in range(len(spec.shards()))]
    cat = lambda key: np.concatenate([s[key] for s in shards])  # noqa: E731
    entries = ("context", "strokes", "runners_up", "runner_penalty", "penalty", "cell", "cycle", "time", "progress",
               "position", "orientation", "momentum", "angular_momentum", "water")
    cells = ("cell_current", "cell_path", "cell_shape", "cell_curvature", "cell_start", "cell_seed", "cell_reached",
             "cell_cycles") + (("cell_field",) if spec.fields else ())
    fields = {k: cat(k) for k in entries + cells}
    order = np.argsort(cat("cell_index"), kind="stable")  # cells by index (shards are in order already)
    for k in cells:
        fields[k] = fields[k][order]
    scene = spec.scene(spec.cells()[0], 1.0)
    agent = scene.agent
    world = build_world(scene)
    fields.update({
        "format": np.array(FORMAT), "version": np.int64(VERSION), "agent": np.array(agent_to_yaml(agent)),
        "agent_checksum": np.array(agent.checksum()),
        "settings": np.array(yaml.safe_dump(settings_of(scene), sort_keys=True)),
        "spec": np.array(spec.text), "context_names": np.array(CONTEXT_NAMES), "lookahead": np.float64(LOOKAHEAD),
        "body_length": np.float64(world.model.body_length),
        "built": np.array(_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")),
        "build_seconds": np.float64(sum(float(s["seconds"]) for s in shards)),
    })
    fields.update({k: np.array(v) for k, v in build_of(shards[0]).items()})  # every shard's (plan_shards saw to it)
    return save_library(out, fields)


def _ray_shard(_shared, spec_text: str, source: str, index: int, backend: str | None) -> dict:
    """A Ray task: rebuild the spec from its text (the agent is inline) and build one shard."""
    return build_shard(parse_spec(load_yaml(spec_text), source), index, backend=backend)
