"""Sharded, resumable, crash-safe jobs, run here or on a Ray cluster: the machinery that
``library build`` and ``library grow`` share.

A job's output ``OUT`` gets a parts folder ``OUT.parts/`` stamped with the job's inputs as text
(``spec.yaml``); each finished shard is written there at once, atomically
(``PREFIX-NNNNN.npz``, :mod:`torchagent.durable`), with the digest of that text, its index, the
kind of step that made it and ``torchagent.__version__``. A rerun skips the shards that are
there and were made by the same inputs, step and version, and makes the others again
(:func:`shard_problem` says why). Engines: ``local`` runs the shards one after another in this
process; ``ray`` sends each to a Ray cluster as one task (:func:`run_shards`).
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable

import numpy as np
import torch

import torchagent
from torchagent.backends import (EAGER_BUILD, REGISTRY, build_difference, build_of, c_step_build,
                                 describe_build)
from torchagent.config import ConfigError, MissingExtra
from torchagent.durable import write_text

from .library import save_library

ENGINES = ("local", "ray")
NODE_CHECK_SECONDS = 600.0  # for every node to set up the runtime environment and answer


def digest(text: str) -> str:
    """A checksum of a job's inputs as text: shards of another job are never mixed in."""
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def shard_path(parts: Path, index: int, prefix: str = "shard") -> Path:
    return parts / f"{prefix}-{index:05d}.npz"


def step_build(kind: str, dtype: str = "float32") -> dict:
    """The build (:attr:`torchagent.backends.Step.build`) of the step a job of the step
    backend ``kind`` (``"eager"``, ``"native"`` or ``"compiled"``) runs in ``dtype``: for the C
    step its target and width, as ``$TORCHAGENT_MARCH`` and ``$TORCHAGENT_VEC_BYTES`` pick them
    (the library is built, or found in its cache)."""
    if kind != "native":
        return EAGER_BUILD | {"step": REGISTRY[kind].made_with}
    from torchagent.native import build

    lib, why = build(getattr(torch, dtype))
    if lib is None:
        raise ConfigError("--backend native", "", f"the C step cannot be had: {why}")
    return c_step_build(lib.target)


def shard_problem(parts: Path, job_digest: str, index: int, runs: dict, prefix: str = "shard") -> str:
    """"" if shard ``index``'s file is there, loads, and was made by the job of ``job_digest``,
    with the step build ``runs`` (:func:`step_build`: the backend and, for the C step, its target
    and width), by this torchagent version; else why it is to be made (again): the steps differ
    in the last bits, and so may two versions of the code or two targets of the C step. A shard
    from before the C step says only whether it was compiled (with torch.compile); one from before
    shards recorded the version, or the C step's target, cannot say which code made it, so it is
    made again too."""
    p = shard_path(parts, index, prefix)
    if not p.is_file():
        return "missing"
    try:
        with np.load(p, allow_pickle=False) as d:
            made = build_of(d)
            version = str(d["torchagent_version"]) if "torchagent_version" in d.files else None
            if str(d["spec_digest"]) != job_digest or int(d["shard"]) != index:
                return "made by another spec"
    except Exception:  # noqa: BLE001 - an unreadable shard is simply made again
        return "unreadable"
    differs = build_difference(made, runs)
    if differs:
        return differs
    if version != torchagent.__version__:
        return (f"made by torchagent {version}" if version else "made by a torchagent that recorded no version"
                ) + f", this is {torchagent.__version__}"
    return ""


def save_shard(parts: Path, job_digest: str, index: int, fields: dict, prefix: str = "shard") -> None:
    save_library(shard_path(parts, index, prefix),
                 fields | {"spec_digest": np.array(job_digest), "shard": np.int64(index)})


def load_shard(parts: Path, index: int, prefix: str = "shard") -> dict:
    with np.load(shard_path(parts, index, prefix), allow_pickle=False) as d:
        return {k: d[k] for k in d.files}


def prepare_parts(out: Path, text: str) -> Path:
    """``OUT.parts/``, made and stamped with ``text``; ConfigError if it holds another job's shards."""
    parts = out.with_name(out.name + ".parts")
    stamp = parts / "spec.yaml"
    if parts.is_dir() and stamp.is_file() and stamp.read_text() != text:
        raise ConfigError(parts, "", "holds the shards of a different spec: remove it (or build to another -o) "
                          "to start this build afresh")
    parts.mkdir(parents=True, exist_ok=True)
    if not stamp.is_file():
        write_text(stamp, text)
    return parts


def plan_shards(parts: Path, job_digest: str, n: int, runs: dict, prefix: str = "shard"
                ) -> tuple[list[int], dict[str, list[int]]]:
    """The shards of ``n`` to make, and those there that are made again, by why (``runs``: the
    step build the job runs, :func:`step_build`)."""
    problems = {i: shard_problem(parts, job_digest, i, runs, prefix) for i in range(n)}
    redo: dict[str, list[int]] = {}
    for i, why in problems.items():
        if why and why != "missing":
            redo.setdefault(why, []).append(i)
    return [i for i, why in problems.items() if why], redo


def check_version(name: str, fields: dict, runs: dict | None = None) -> None:
    """A shard made by another torchagent, or by another step build than ``runs`` (a Ray node
    that joined late, or one whose C step was built for another target), is refused."""
    if str(fields["torchagent_version"]) != torchagent.__version__:
        raise ConfigError(name, "", f"was made by torchagent {fields['torchagent_version']} on a Ray "
                          f"node; this is {torchagent.__version__}: every node must run the same code")
    differs = "" if runs is None else build_difference(build_of(fields), runs)
    if differs:
        raise ConfigError(name, "", f"was {differs}: every node must build the same step "
                          "(set TORCHAGENT_MARCH to one target, e.g. x86-64-v3, on every node)")


def run_shards(todo: list[int], saved: Callable[[int, dict], None], *, engine: str,
               local: Callable[[int], dict], remote: Callable[[int], tuple], shared=None,
               address: str | None = None, kind: str = "eager", dtype: str = "float32",
               stop: Callable[[], bool] = lambda: False, cpus_per_task: int = 1) -> bool:
    """Make the shards ``todo``, ``saved(i, fields)`` each as it is done; True if ``stop()``
    ended it early. ``local(i)``: shard ``i`` in this process; ``remote(i) -> (fn, args)``: a
    module-level function that makes it as a Ray task, ``fn(shared, *args)``, ``shared`` put into
    Ray's object store once (e.g. a library every task needs)."""
    if engine not in ENGINES:
        raise ConfigError("--engine", "", f"must be one of {', '.join(ENGINES)}, got {engine!r}")
    if not todo:
        return False
    if engine == "local":
        for i in todo:
            saved(i, local(i))
            if stop() and i != todo[-1]:
                return True
        return False
    return _run_ray(todo, saved, remote, shared, address=address, kind=kind, dtype=dtype, stop=stop,
                    cpus_per_task=cpus_per_task)


def _run_ray(todo, saved, remote, shared, *, address, kind, dtype, stop, cpus_per_task: int) -> bool:
    """One Ray task per shard; each result is saved here as it arrives. True if stopped early."""
    try:
        import ray
    except ImportError:
        raise MissingExtra("--engine ray needs Ray: pip install 'torchagent[cluster]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(**ray_init_options(address))
    try:
        check_nodes(ray, kind, dtype, cpus_per_task, "--address" if address else "--engine ray")
        task = ray.remote(num_cpus=cpus_per_task, max_retries=3, retry_exceptions=True)(_pinned)
        ref = ray.put(shared)
        pending = {}
        for i in todo:
            fn, args = remote(i)
            pending[task.remote(fn, ref, *args)] = i
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
            for r in ready:
                saved(pending.pop(r), ray.get(r))
            if stop() and pending:  # keep every shard that has finished, cancel the rest
                ready, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0)
                for r in ready:
                    saved(pending.pop(r), ray.get(r))
                for r in pending:
                    ray.cancel(r, force=True)
                return True
    finally:
        if started:
            ray.shutdown()
    return False


def _pinned(fn, shared, *args):
    """A Ray task: ``fn(shared, *args)`` with torch limited to the CPUs Ray gave the task."""
    import ray

    cpus = ray.get_runtime_context().get_assigned_resources().get("CPU", 1)
    torch.set_num_threads(max(1, int(cpus)))
    return fn(shared, *args)


def ray_init_options(address: str | None) -> dict:
    """``ray.init``'s arguments: a local instance on this machine's CPUs, or the cluster at
    ``address``, to which this torchagent (the ``torchagent`` and ``controllers`` packages, the C
    step's source and the shipped library with them) travels in Ray's runtime environment, so
    that its nodes run this code whatever they have installed."""
    import controllers

    from torchagent.native import MARCH_ENV, VEC_ENV

    opts: dict = {"address": address, "include_dashboard": False, "log_to_driver": False}
    env = {k: os.environ[k] for k in (MARCH_ENV, VEC_ENV) if os.environ.get(k)}  # the C step's target, everywhere
    if address:
        opts["runtime_env"] = {"py_modules": [torchagent, controllers]} | ({"env_vars": env} if env else {})
    else:
        opts["num_cpus"] = os.cpu_count()
        if env:
            opts["runtime_env"] = {"env_vars": env}
    return opts


def node_facts(kind: str, dtype: str) -> dict:
    """What a node's shards depend on: its Python, torch and torchagent versions, and, where the
    build runs the C step (``kind == "native"``), why this node cannot build it ("" if it can)."""
    import platform

    facts = {"python": ".".join(platform.python_version_tuple()[:2]), "torch": torch.__version__,
             "torchagent": torchagent.__version__, "C step": "", "C target": ""}
    if kind == "native":
        from torchagent.native import build

        lib, facts["C step"] = build(getattr(torch, dtype))
        facts["C target"] = describe_build(c_step_build(lib.target)) if lib is not None else ""
    return facts


def node_mismatch(head: dict, node: dict, name: str) -> str:
    """"" if ``node``'s facts (:func:`node_facts`) let it build shards as this machine does, else
    one line saying what differs."""
    if node["C step"]:
        return f"node {name} cannot build the C step this build runs ({node['C step']})"
    if node.get("C target", "") != head.get("C target", ""):
        return (f"node {name} runs {node.get('C target') or 'a C step of unknown target'}, this machine "
                f"{head['C target']}: set TORCHAGENT_MARCH to one target (e.g. x86-64-v3) on every node")
    for key in ("torchagent", "torch", "python"):
        if node[key] != head[key]:
            return f"node {name} runs {key} {node[key]}, this machine {head[key]}"
    return ""


def check_nodes(ray, kind: str, dtype: str, cpus_per_task: int, where: str) -> None:
    """One small task on every node that can take a shard: each must run this torchagent with
    this torch and Python, and make the step the job runs; else ConfigError, one line."""
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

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
                              "(docs/library.md, 'Beyond one machine: Ray')")
