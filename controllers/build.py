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
import os
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch
import yaml

import torchagent
from torchagent.config import ConfigError, MissingExtra
from torchagent.durable import write_text
from torchagent.rollout import State
from torchagent.runfile import agent_to_yaml
from torchagent.scene import build_world

from .context import CONTEXT_NAMES, LOOKAHEAD, context
from .library import FORMAT, VERSION, save_library, settings_of
from .search import SearchController, search_batch
from .sweep import LibrarySpec, parse_spec
from .swim import swim

ENGINES = ("local", "ray")


def step_kind(spec: LibrarySpec, compile: bool | str | None = None) -> bool | str:
    """The step a build uses, as ``make_step``'s ``compile``: False (eager), ``"native"`` (the C
    step: the spec's device is the CPU and a C compiler builds it here) or ``"torch"``. Chosen
    once, where the build starts, and given to every shard (a Ray node that cannot make that
    step fails with the reason), so that a library's entries all come from one step: the steps
    differ in the last bits."""
    use = spec.compile if compile is None else compile
    if use is not True:
        return use
    from torchagent.native import build

    probe = build_world(spec.scene(spec.cells()[0], 1.0))
    if probe.model.device.type == "cpu" and build(probe.model.dtype)[0] is not None:
        return "native"
    return "torch"


def build_shard(spec: LibrarySpec, index: int, *, compile: bool | str | None = None,
                progress: Callable[[str, dict], None] | None = None) -> dict:
    """Swim shard ``index``'s cells with the search controller (told the true current) in one
    batch; their entries and cell records as numpy arrays, and ``step``, the kind of step that
    ran them. ``compile``: as :class:`SearchController`'s (default: the spec's)."""
    t_start = time.perf_counter()
    cells = spec.shards()[index]
    probe = build_world(spec.scene(cells[0], 1.0))
    bl = probe.model.body_length
    worlds = [build_world(spec.scene(c, bl), like=probe) for c in cells]
    use_compile = spec.compile if compile is None else compile
    full = search_batch(worlds[0].scene.optimizer, spec.shard_size)  # every shard compiles the same step
    controller = SearchController(worlds, compile=use_compile, progress=progress, batch=full)
    ran = controller.step.kind
    result = swim(worlds, controller, tell_current=True, progress=progress)
    cycle_time = worlds[0].sim.dt * worlds[0].sim.steps_per_cycle
    model = worlds[0].model
    parts: dict[str, list] = {}
    for rec in result.records:
        obs, info = rec.obs, rec.choice.info
        water = obs.told.at(torch.tensor([obs.t0], dtype=model.dtype, device=model.device))[:, 0]
        ctx = context(model, obs.state, obs.path, obs.problem.u0, water, cycle_time=cycle_time)
        st: State = obs.state
        rows = {"context": ctx, "strokes": rec.choice.strokes, "runners_up": info["runners_up"],
                "runner_penalty": info["runner_penalty"], "penalty": rec.penalty,
                "cell": torch.tensor([cells[r].index for r in obs.rows]), "cycle": torch.full((len(obs.rows),), obs.cycle),
                "time": torch.full((len(obs.rows),), obs.t0), "progress": obs.problem.u0, "position": st.x,
                "orientation": st.q, "momentum": st.P, "angular_momentum": st.L, "water": water}
        for key, value in rows.items():
            parts.setdefault(key, []).append(value.detach().cpu().numpy())
    out = {k: np.concatenate(v).astype(np.int64 if k in ("cell", "cycle") else np.float64) for k, v in parts.items()}
    out.update({
        "cell_index": np.array([c.index for c in cells], dtype=np.int64),
        "cell_current": np.array([c.current for c in cells], dtype=np.float64),
        "cell_path": np.stack([w.scene.path for w in worlds]).astype(np.float64),
        "cell_shape": np.array([c.shape for c in cells]),
        "cell_curvature": np.array([c.curvature for c in cells], dtype=np.float64),
        "cell_start": np.array([c.start for c in cells]),
        "cell_seed": np.array([c.seed for c in cells], dtype=np.int64),
        "cell_reached": np.array([bool(r["reached"]) for r in result.runs]),
        "cell_cycles": np.array([len(r["strokes"]) for r in result.runs], dtype=np.int64),
        "seconds": np.float64(time.perf_counter() - t_start),
        "step": np.array(ran),
        "torchagent_version": np.array(torchagent.__version__),
    })
    return out


def _shard_path(parts: Path, index: int) -> Path:
    return parts / f"shard-{index:05d}.npz"


KIND_OF = {False: "eager", "native": "native", "torch": "torch.compile"}  # step_kind -> the step's kind


def _finished(parts: Path, spec: LibrarySpec, index: int, kind: bool | str) -> bool:
    """Shard ``index`` is there and may be resumed (:func:`_shard_problem`)."""
    return not _shard_problem(parts, spec, index, kind)


def _shard_problem(parts: Path, spec: LibrarySpec, index: int, kind: bool | str) -> str:
    """"" if shard ``index``'s file is there, loads, and was made by this spec, with the step
    ``kind`` (of :func:`step_kind`), by this torchagent version; else why it is to be made (again):
    the steps differ in the last bits, and so may two versions of the code. A shard from before
    the C step says only whether it was compiled (with torch.compile); one from before shards
    recorded the version cannot say which code made it, so it is made again too."""
    p = _shard_path(parts, index)
    if not p.is_file():
        return "missing"
    try:
        with np.load(p, allow_pickle=False) as d:
            made = str(d["step"]) if "step" in d.files else ("torch.compile" if bool(d["compiled"]) else "eager")
            version = str(d["torchagent_version"]) if "torchagent_version" in d.files else None
            if str(d["spec_digest"]) != spec.digest or int(d["shard"]) != index:
                return "made by another spec"
    except Exception:  # noqa: BLE001 - an unreadable shard is simply made again
        return "unreadable"
    if made != KIND_OF[kind]:
        return f"made with the {made} step, this build runs the {KIND_OF[kind]} step"
    if version != torchagent.__version__:
        return (f"made by torchagent {version}" if version else "made by a torchagent that recorded no version"
                ) + f", this is {torchagent.__version__}"
    return ""


def _save_shard(parts: Path, spec: LibrarySpec, index: int, fields: dict) -> None:
    save_library(_shard_path(parts, index), fields | {"spec_digest": np.array(spec.digest), "shard": np.int64(index)})


def _prepare_parts(out: Path, spec: LibrarySpec) -> Path:
    parts = out.with_name(out.name + ".parts")
    stamp = parts / "spec.yaml"
    if parts.is_dir() and stamp.is_file() and stamp.read_text() != spec.text:
        raise ConfigError(parts, "", "holds the shards of a different spec: remove it (or build to another -o) "
                          "to start this build afresh")
    parts.mkdir(parents=True, exist_ok=True)
    if not stamp.is_file():
        write_text(stamp, spec.text)
    return parts


def build_library(spec: LibrarySpec, out: str | Path, *, engine: str = "local", address: str | None = None,
                  compile: bool | None = None, progress: Callable[[str, dict], None] | None = None,
                  stop: Callable[[], bool] = lambda: False, cpus_per_task: int = 1) -> dict:
    """Build (or finish building) ``spec``'s library into ``out``. ``progress(event, info)`` gets
    ``"build_start"`` (``shards``, ``done``, ``cells``), ``"shard_done"`` (``shard``, ``cells``,
    ``entries``) and, for the local engine, the swim's and search's events. ``stop()`` is asked
    between shards (Ctrl-C). Returns ``{"path", "done", "shards", "interrupted", "seconds"}``."""
    if engine not in ENGINES:
        raise ConfigError("--engine", "", f"must be one of {', '.join(ENGINES)}, got {engine!r}")
    out = Path(out)
    t0 = time.perf_counter()
    parts = _prepare_parts(out, spec)
    shards = spec.shards()
    kind = step_kind(spec, compile)  # every shard runs this one
    problems = {i: _shard_problem(parts, spec, i, kind) for i in range(len(shards))}
    todo = [i for i, why in problems.items() if why]
    redo: dict[str, list[int]] = {}  # shard files there that are made again, by why
    for i, why in problems.items():
        if why and why != "missing":
            redo.setdefault(why, []).append(i)
    if progress:
        progress("build_start", {"shards": len(shards), "done": len(shards) - len(todo),
                                 "cells": sum(len(s) for s in shards),
                                 "done_cells": sum(len(s) for i, s in enumerate(shards) if i not in todo),
                                 "redo": redo})

    def saved(i: int, fields: dict) -> None:
        if str(fields["torchagent_version"]) != torchagent.__version__:  # a Ray node that joined late
            raise ConfigError(f"shard {i}", "", f"was made by torchagent {fields['torchagent_version']} on a Ray "
                              f"node; this is {torchagent.__version__}: every node must run the same code")
        _save_shard(parts, spec, i, fields)
        if progress:
            progress("shard_done", {"shard": i, "cells": len(shards[i]), "entries": len(fields["penalty"])})

    interrupted = False
    if engine == "local":
        for i in todo:
            saved(i, build_shard(spec, i, compile=kind, progress=progress))
            if stop() and i != todo[-1]:
                interrupted = True
                break
    else:
        interrupted = _run_ray(spec, todo, saved, address=address, compile=kind, stop=stop,
                               cpus_per_task=cpus_per_task)
    done = sum(_finished(parts, spec, i, kind) for i in range(len(shards)))
    result = {"path": out, "done": done, "shards": len(shards), "interrupted": interrupted,
              "seconds": time.perf_counter() - t0}
    if done == len(shards):
        merge(spec, parts, out)
        shutil.rmtree(parts, ignore_errors=True)
    return result


def merge(spec: LibrarySpec, parts: Path, out: Path) -> Path:
    """Join the shard files, in shard order, into the library file."""
    shards = []
    for i in range(len(spec.shards())):
        with np.load(_shard_path(parts, i), allow_pickle=False) as d:
            shards.append({k: d[k] for k in d.files})
    cat = lambda key: np.concatenate([s[key] for s in shards])  # noqa: E731
    entries = ("context", "strokes", "runners_up", "runner_penalty", "penalty", "cell", "cycle", "time", "progress",
               "position", "orientation", "momentum", "angular_momentum", "water")
    cells = ("cell_current", "cell_path", "cell_shape", "cell_curvature", "cell_start", "cell_seed", "cell_reached",
             "cell_cycles")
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
    return save_library(out, fields)


def _run_ray(spec: LibrarySpec, todo: list[int], saved, *, address, compile, stop, cpus_per_task: int) -> bool:
    """One Ray task per shard; each result is saved here as it arrives. True if stopped early."""
    try:
        import ray
    except ImportError:
        raise MissingExtra("--engine ray needs Ray: pip install 'torchagent[cluster]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(**ray_init_options(address))
    try:
        _check_nodes(ray, spec, compile, cpus_per_task, "--address" if address else "--engine ray")
        task = ray.remote(num_cpus=cpus_per_task, max_retries=3, retry_exceptions=True)(_ray_shard)
        pending = {task.remote(spec.text, spec.source, i, compile): i for i in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for ref in ready:
                saved(pending.pop(ref), ray.get(ref))
            if stop() and pending:  # keep every shard that has finished, cancel the rest
                ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0)
                for ref in ready:
                    saved(pending.pop(ref), ray.get(ref))
                for ref in pending:
                    ray.cancel(ref, force=True)
                return True
    finally:
        if started:
            ray.shutdown()
    return False


def ray_init_options(address: str | None) -> dict:
    """``ray.init``'s arguments: a local instance on this machine's CPUs, or the cluster at
    ``address``, to which this torchagent (the ``torchagent`` and ``controllers`` packages, the C
    step's source and the shipped library with them) travels in Ray's runtime environment, so
    that its nodes run this code whatever they have installed."""
    import controllers

    opts: dict = {"address": address, "include_dashboard": False, "log_to_driver": False}
    if address:
        opts["runtime_env"] = {"py_modules": [torchagent, controllers]}
    else:
        opts["num_cpus"] = os.cpu_count()
    return opts


NODE_CHECK_SECONDS = 600.0  # for every node to set up the runtime environment and answer


def node_facts(kind: bool | str, dtype: str) -> dict:
    """What a node's shards depend on: its Python, torch and torchagent versions, and, where the
    build runs the C step (``kind == "native"``), why this node cannot build it ("" if it can)."""
    import platform

    facts = {"python": ".".join(platform.python_version_tuple()[:2]), "torch": torch.__version__,
             "torchagent": torchagent.__version__, "C step": ""}
    if kind == "native":
        from torchagent.native import build

        facts["C step"] = build(getattr(torch, dtype))[1]
    return facts


def node_mismatch(head: dict, node: dict, name: str) -> str:
    """"" if ``node``'s facts (:func:`node_facts`) let it build shards as this machine does, else
    one line saying what differs."""
    if node["C step"]:
        return f"node {name} cannot build the C step this build runs ({node['C step']})"
    for key in ("torchagent", "torch", "python"):
        if node[key] != head[key]:
            return f"node {name} runs {key} {node[key]}, this machine {head[key]}"
    return ""


def _check_nodes(ray, spec: LibrarySpec, kind: bool | str, cpus_per_task: int, where: str) -> None:
    """One small task on every node that can take a shard: each must run this torchagent with
    this torch and Python, and make the step the build runs; else ConfigError, one line."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    dtype = spec.probe_scene().sim.dtype
    head = node_facts(kind, dtype)
    nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) >= cpus_per_task]
    probe = ray.remote(num_cpus=0, max_retries=0)(node_facts)
    asks = {n["NodeManagerAddress"]: probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(
        n["NodeID"], soft=False)).remote(kind, dtype) for n in nodes}
    try:
        answers = dict(zip(asks, ray.get(list(asks.values()), timeout=NODE_CHECK_SECONDS)))
    except ray.exceptions.GetTimeoutError:
        raise ConfigError(where, "", f"not every Ray node answered within {NODE_CHECK_SECONDS:g} s") from None
    except ray.exceptions.RayError as err:  # e.g. a node that cannot import torch
        raise ConfigError(where, "", f"a Ray node cannot run torchagent: {str(err).splitlines()[-1][:300]}") from None
    for name, facts in answers.items():
        why = node_mismatch(head, facts, name)
        if why:
            raise ConfigError(where, "", f"{why}: every node needs this Python, torch and a C compiler "
                              "(README, 'Beyond one machine')")


def _ray_shard(spec_text: str, source: str, index: int, compile: bool | str | None) -> dict:
    """A Ray task: rebuild the spec from its text (the agent is inline) and build one shard with
    torch limited to the CPUs Ray gave the task."""
    import ray

    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 1)
    torch.set_num_threads(max(1, int(cpus)))
    return build_shard(parse_spec(yaml.safe_load(spec_text), source), index, compile=compile)
