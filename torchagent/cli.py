"""The ``torchagent`` command line. Every command has ``--help``; bad input prints one line
naming the file and the key and exits with status 2."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .shipped import resolve

EXIT_BAD_INPUT = 2


def _names(module: str, registry: str) -> list[str]:
    """The names of a registry (a dict of name -> implementation, or a tuple of names): the one
    list a ``choices=`` reads."""
    import importlib

    return list(getattr(importlib.import_module(module), registry))


def _scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene file (YAML) or a shipped scene's name, e.g. scenes/straight.yaml or straight")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, YAML syntax (repeatable), e.g. --set water.current=[0.1,0,0]")
    p.add_argument("--device", default=None, help="torch device (cpu, cuda, cuda:1); default: the scene's sim.device")
    p.add_argument("--dtype", default=None, choices=_names("torchagent.config", "DTYPES"), help="default: the scene's sim.dtype")


def cmd_simulate(args) -> int:
    from .config import load_scene, load_strokes
    from .runfile import save_run
    from .scene import build_world, simulate

    scene = load_scene(resolve(args.scene, "scene"), args.overrides)
    out = writable_file(args.output)
    world = build_world(scene, dtype=args.dtype, device=_device(args.device, scene))
    strokes = load_strokes(resolve(args.strokes, "strokes"), world.model.n_groups,
                           amplitude_limit=scene.agent.amplitude_limit)
    fields = simulate(world, strokes, record_forces=args.forces)
    save_run(out, fields)
    x = fields["position"]
    moved = float(((x[-1] - x[0]) ** 2).sum() ** 0.5)
    print(f"simulated {len(strokes)} cycles ({len(x) - 1} steps): moved {moved:.3f} m "
          f"({moved / world.model.body_length:.2f} body lengths); wrote {out}")
    return 0


def writable_file(path: str | Path, what: str = "-o") -> Path:
    """Check, before any work, that ``path`` can be written: not a folder, its folder made and
    writable. Raises ConfigError naming the path."""
    import os
    import tempfile

    from .config import ConfigError

    path = Path(path)
    if path.is_dir():
        raise ConfigError(path, "", f"is a folder; {what} wants a file name here")
    blocker = next((p for p in path.parents if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise ConfigError(path, "", f"cannot be written: {blocker} is a file, not a folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".probe")
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise ConfigError(path, "", f"cannot be written ({err.strerror or err})") from None
    return path


def plan_outputs(output: str, scenes) -> list[Path]:
    """Where ``plan`` writes each scene's run: ``-o RUN.npz`` for one scene, else (several
    scenes, an existing folder, or a name without ``.npz``) ``DIR/<scene name>.npz``. Checked
    before any work: clashing names and unwritable places are errors."""
    from .config import ConfigError

    out = Path(output)
    if len(scenes) == 1 and out.suffix == ".npz" and not out.is_dir():
        return [writable_file(out)]
    if len(scenes) > 1 and out.suffix == ".npz" and not out.is_dir():
        raise ConfigError(output, "", "several scenes are planned into a folder: give -o DIR, not a .npz file")
    paths = [out / (Path(sc.source).stem + ".npz") for sc in scenes]
    seen: dict[Path, str] = {}
    for sc, p in zip(scenes, paths):
        if p in seen:
            raise ConfigError(sc.source, "", f"would write {p}, as {seen[p]} does: give the scenes different names")
        seen[p] = sc.source
    return [writable_file(p) for p in paths]


def search_bars(quiet: bool, total_cycles: int | None, desc: str = "cycles"):
    """tqdm bars for a swim with the search controller: cycles, and each cycle's search.
    Returns ``(progress(event, info), close())``."""
    from tqdm import tqdm

    bars = {"cycles": tqdm(total=total_cycles, desc=desc, unit="cycle", position=0, disable=quiet)}

    def progress(event, info):
        if event == "search_start":
            if "search" in bars:
                bars["search"].close()
            bars["search"] = tqdm(total=info["budget"], desc=f"cycle {info['cycle'] + 1} search", unit="step",
                                  position=1, leave=False, disable=quiet)
        elif event == "search":
            bar = bars["search"]
            bar.total = max(bar.total, info["budget"])
            bar.update(info["asks"] - bar.n)  # an ask may take several MGG steps (the GA's lookahead)
            bar.set_postfix(best=f"{float(info['best'].min()):.4f}")
        elif event == "cycle_end":
            if "search" in bars:
                bars.pop("search").close()
            bars["cycles"].update(1)
            bars["cycles"].set_postfix(active=info["active"])

    def close():
        for name, bar in bars.items():
            close_at_count(bar) if name == "cycles" else bar.close()

    return progress, close


def close_at_count(bar) -> None:
    """Close a tqdm bar at the count it reached: a swim that reaches the path's end in 16 of its
    40 cycles ends at 16/16, not 16/40."""
    if bar.total is not None and bar.n < bar.total:
        bar.total = bar.n
        bar.refresh()
    bar.close()


class StopOnSigint:
    """Ctrl-C once: ask the work to stop at the next safe point; twice: abort."""

    def __init__(self, message: str):
        self.message, self.now = message, False

    def __enter__(self):
        import signal

        self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        from tqdm import tqdm

        if self.now:
            raise KeyboardInterrupt
        self.now = True
        tqdm.write(self.message)

    def __exit__(self, *exc):
        import signal

        signal.signal(signal.SIGINT, self._old)
        return False

    def __call__(self) -> bool:
        return self.now


def cmd_plan(args) -> int:
    from controllers.planner import plan
    from .config import load_scene
    from .runfile import save_run
    from .runlog import Checkpoint
    from .scene import build_world
    from .summary import swim_line

    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    scenes = [load_scene(resolve(s, "scene"), overrides) for s in args.scene]
    outputs = plan_outputs(args.output, scenes)
    worlds = [build_world(sc, dtype=args.dtype, device=_device(args.device, sc)) for sc in scenes]
    progress, close = search_bars(args.quiet, scenes[0].planner.max_cycles)
    checkpoint = Checkpoint(outputs)

    with StopOnSigint("Ctrl-C: stopping after this cycle and saving what was planned (press again to abort)") as stop:
        try:
            result = plan(worlds, backend=args.backend, progress=progress, stop=stop, after_cycle=checkpoint)
        finally:
            close()
    for world, run, path in zip(worlds, result.runs, outputs):
        save_run(path, run)
        print(swim_line(world.scene.source, run, path))
    if result.interrupted:
        print("interrupted: the run files hold the cycles planned so far")
    return 0


def cmd_replay(args) -> int:
    from controllers.replay import ReplayController
    from controllers.swim import swim
    from .config import ConfigError, load_scene
    from .runfile import load_run, save_run
    from .runlog import Checkpoint
    from .scene import build_world
    from .summary import swim_line

    scene = load_scene(resolve(args.scene, "scene"), args.overrides)
    out = writable_file(args.output)
    world = build_world(scene, dtype=args.dtype, device=_device(args.device, scene))
    run = load_run(args.run)
    strokes = run["strokes"]
    if strokes.shape[1] != world.model.n_groups:
        raise ConfigError(args.run, "strokes", f"has {strokes.shape[1]} groups, {scene.agent.source} has "
                          f"{world.model.n_groups}")
    from .config import first_past_limit

    past = first_past_limit(strokes, scene.agent.amplitude_limit)
    if past:
        raise ConfigError(args.run, "strokes", f"cycle {past[0]}, group {past[1]}: |a| must be <= "
                          f"{scene.agent.amplitude_limit:g} rad (the agent's amplitude_limit)")
    with StopOnSigint("Ctrl-C: stopping after this cycle and saving what was swum") as stop:
        result = swim(world, ReplayController(strokes, dtype=world.dtype, device=world.device),
                      max_cycles=len(strokes), stop=stop, after_cycle=Checkpoint([out]))
    fields = result.runs[0]
    save_run(out, fields)
    print(swim_line(world.scene.source, fields, out))
    return 0


def cmd_adapt(args) -> int:
    from controllers.adaptive import AdaptiveController
    from controllers.library import load_library
    from controllers.swim import swim
    from .config import load_scene
    from .runfile import save_run
    from .runlog import Checkpoint
    from .scene import build_world
    from .summary import adapt_line

    scene = load_scene(resolve(args.scene, "scene"), args.overrides)
    out = writable_file(args.output)
    world = build_world(scene, dtype=args.dtype, device=_device(args.device, scene))
    lib = load_library(args.library)
    cfg = adaptive_config(args, k=args.k, blend=args.blend, refine=args.refine, know_current=args.know_current)
    controller = AdaptiveController(world, lib, config=cfg, backend=args.backend)
    from tqdm import tqdm

    bar = tqdm(total=scene.planner.max_cycles, desc="cycles", unit="cycle", disable=args.quiet)

    def progress(event, info):
        if event == "cycle_end":
            bar.update(1)

    with StopOnSigint("Ctrl-C: stopping after this cycle and saving what was swum") as stop:
        try:
            result = swim(world, controller, tell_current=args.know_current, progress=progress, stop=stop,
                          after_cycle=Checkpoint([out]))
        finally:
            close_at_count(bar)
    run = result.runs[0]
    save_run(out, run)
    print(adapt_line(scene.source, run, out))
    return 0


def cmd_evaluate(args) -> int:
    from tqdm import tqdm

    from controllers.evaluate import METHODS, load_cases, run_cases
    from controllers.library import load_library

    cases = load_cases(resolve(args.cases, "cases"), args.overrides)
    lib = load_library(args.library)
    methods = tuple(args.methods or METHODS)
    out = Path(args.output)
    writable_file(out / "table.json")
    bar = tqdm(total=len(methods), desc="methods", unit="method", disable=args.quiet)

    def progress(method):
        bar.set_postfix(now=method)
        if bar.n or method != methods[0]:
            bar.update(1)

    try:
        adaptive = adaptive_config(args)
        rows = run_cases(cases, lib, out, backend=args.backend, methods=methods, progress=progress,
                         adaptive=adaptive)
        bar.update(bar.total - bar.n)
    finally:
        bar.close()
    print((out / "table.md").read_text(), end="")
    print(f"wrote {out / 'table.md'}, {out / 'table.json'} and {len(rows)} runs in {out / 'runs'}")
    return 0


def _stoppable(args, bars: dict, run):
    """``run(stop)`` of a sharded job (``library build``, ``grow``) under Ctrl-C's stop, its progress
    ``bars`` closed after."""
    when = "after this shard" if args.engine == "local" else "now (running Ray tasks are cancelled)"
    with StopOnSigint(f"Ctrl-C: stopping {when}; finished shards are kept, rerun the same command to continue "
                      "(press again to abort at once)") as stop:
        try:
            return run(stop)
        finally:
            for bar in bars.values():
                if hasattr(bar, "close"):
                    bar.close()


def cmd_library_build(args) -> int:
    from tqdm import tqdm

    from controllers.build import build_library
    from controllers.sweep import load_spec

    spec = load_spec(resolve(args.spec, "spec"), args.overrides)
    out = writable_file(args.output)
    bars: dict = {}

    def progress(event, info):
        if event == "build_start":
            bars["cells"] = tqdm(total=info["cells"], desc="cells", unit="cell", disable=args.quiet)
            bars["entries"] = 0
            if info["done"]:
                tqdm.write(f"resuming: {info['done']} of {info['shards']} shards already built")
                bars["cells"].update(info["done_cells"])
            for why, shards in info.get("redo", {}).items():
                tqdm.write(f"{len(shards)} shard{'s' * (len(shards) > 1)} in {out}.parts {why}: building "
                           f"{'them' if len(shards) > 1 else 'it'} again")
        elif event == "shard_done":
            bars["entries"] += info["entries"]
            bars["cells"].update(info["cells"])
            bars["cells"].set_postfix(shard=info["shard"] + 1, entries=bars["entries"])
        elif event == "cycle_start" and "cycles" not in bars and not args.quiet:
            bars["cycles"] = tqdm(total=spec_cycles, desc="  shard cycles", unit="cycle", position=1, leave=False)
        elif event == "cycle_end" and "cycles" in bars:
            bars["cycles"].update(1)
            if info["active"] == 0 or bars["cycles"].n >= spec_cycles:
                close_at_count(bars.pop("cycles"))

    spec_cycles = spec.probe_scene().planner.max_cycles
    result = _stoppable(args, bars, lambda stop: build_library(
        spec, out, engine=args.engine, address=args.address, backend=args.backend,
        progress=progress, stop=stop))
    if result["done"] < result["shards"]:
        print(f"interrupted: {result['done']} of {result['shards']} shards built and kept in {out}.parts; "
              "rerun the same command to continue")
        return 130
    from controllers.library import load_library, summary

    s = summary(load_library(out))
    print(f"wrote {out}: {s['entries']} entries from {s['cells']} cells in {result['seconds']:.0f} s "
          f"({s['build_seconds']:.0f} s of shard work in all)")
    return 0


def cmd_library_grow(args) -> int:
    from tqdm import tqdm

    from controllers.grow import grow_library, load_job

    out = writable_file(args.output)
    if Path(args.library).resolve() == out.resolve():
        from .config import ConfigError
        raise ConfigError(out, "", "is the library being grown; write the grown library to a new file")
    job = load_job(args.library, resolve(args.cases, "cases"), perturbations=args.perturbations, cycles=args.cycles, seed=args.seed,
                   shard_size=args.shard_size, overrides=args.overrides, fallback=args.fallback)
    bars: dict = {}

    def progress(event, info):
        if event in ("collect_start", "search_start"):
            step = event.split("_")[0]
            if step == "search" and "collect" in bars:
                bars.pop("collect").close()
            unit = "swim" if step == "collect" else "cell"
            bars[step] = tqdm(total=info["cells"], desc="collect" if step == "collect" else "search", unit=unit,
                              disable=args.quiet)
            if info["done"]:
                tqdm.write(f"resuming: {info['done']} of {info['shards']} {step} shards already done")
                bars[step].update(info["done_cells"])
            for why, shards in info.get("redo", {}).items():
                tqdm.write(f"{len(shards)} {step} shard{'s' * (len(shards) > 1)} in {out}.parts {why}: making "
                           f"{'them' if len(shards) > 1 else 'it'} again")
        elif event == "shard_done":
            bars[info["step"]].update(info["cells"])

    result = _stoppable(args, bars, lambda stop: grow_library(
        job, out, engine=args.engine, address=args.address, backend=args.backend,
        progress=progress, stop=stop))
    if result["done"] < result["shards"]:
        print(f"interrupted: {result['done']} shards done and kept in {out}.parts; rerun the same command to continue")
        return 130
    from controllers.library import load_library, summary

    s = summary(load_library(out))
    print(f"wrote {out}: {s['entries']} entries from {s['cells']} cells; this grow added "
          f"{s['entries'] - job.library.n_entries} entries from {result['cells']} cells in {result['seconds']:.0f} s")
    return 0


def cmd_library_merge(args) -> int:
    from controllers.library import load_library, merge_libraries, save_library, summary

    out = writable_file(args.output)
    libs = [load_library(p) for p in args.libraries]
    if any(Path(p).resolve() == out.resolve() for p in args.libraries):
        from .config import ConfigError
        raise ConfigError(out, "", "is one of the libraries being merged; write the merge to a new file")
    save_library(out, merge_libraries(libs))
    s = summary(load_library(out))
    print(f"wrote {out}: {s['entries']} entries from {s['cells']} cells of {len(libs)} libraries")
    return 0


def cmd_library_info(args) -> int:
    from controllers.library import load_library, summary

    s = summary(load_library(args.library))
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{s['file']}: controller library, format version {s['format_version']}, built {s['built']} "
          f"in {s['build_seconds']:.0f} s of shard work" + (f", merged from {s['merged_from']} libraries"
                                                            if s["merged_from"] > 1 else ""))
    print(f"  agent {s['agent']} (checksum {s['agent_checksum']}, {s['symmetries']} symmetries)")
    print(f"  {s['entries']} entries from {s['cells']} cells ({s['cells_reached_end']} swam to their path's end); "
          f"context of {s['context_size']}, {s['runners_up']} runners-up per entry; mean penalty {s['mean_penalty']:.4f}")
    print(f"  currents: speeds {', '.join(f'{v:g}' for v in s['current_speeds_m_s'])} m/s, "
          f"{s['current_directions']} directions, {s['still_water_cells']} still-water cells")
    print("  path shapes: " + ", ".join(f"{k}" + (f" (curvature {', '.join(f'{c:g}' for c in v)} /BL)" if any(v) else "")
                                        for k, v in s["path_shapes"].items()))
    print("  starts: " + ", ".join(f"{k} {v}" for k, v in s["starts"].items()))
    print("  settings: " + ", ".join(f"{k} {v}" for k, v in s["settings"].items()))
    print(f"  optimizer: {s['optimizer']}")
    if s["grown_cells"]:
        print(f"  grown: {s['grown_entries']} entries from {s['grown_cells']} cells, from "
              + ", ".join(f"{o.split(':', 1)[1]} ({v['cells']} cells, {v['entries']} entries)"
                          for o, v in s["grown_from"].items()))
    return 0


def cmd_scenes(args) -> int:
    from . import shipped

    if args.copy:
        writable_file(Path(args.copy) / shipped.files()[0], "--copy DIR")
        copied = shipped.copy_to(args.copy)
        print(f"copied {len(copied)} files to {args.copy}; e.g. torchagent plan "
              f"{Path(args.copy) / 'paper_sharp.yaml'} -o r.npz")
        return 0
    print(f"shipped with torchagent, in {shipped.root()}; give a name wherever a file is asked for "
          "(torchagent plan paper_sharp -o r.npz), or copy them to edit (torchagent scenes --copy DIR):")
    for kind, what in shipped.WHAT.items():
        found = shipped.names(kind)
        print(f"{what}:")
        width = max(map(len, found), default=0)
        for name, path in found.items():
            print(f"  {name:<{width}}  {shipped.summary(path)}".rstrip())
    return 0


def cmd_report(args) -> int:
    from .runfile import load_run
    from .summary import run_summary

    s = run_summary(load_run(args.run))
    if args.json:
        print(json.dumps(s, indent=2))
        return 0
    print(f"{s['file']}: {s['cycles']} cycles, {s['steps']} steps, {s['duration_s']:.1f} s simulated, "
          f"moved {s['moved_m']:.3f} m ({s['moved_m'] / s['body_length_m']:.2f} body lengths)"
          + (f", {s['advance_per_cycle_bl']:.3f} body lengths per cycle" if "advance_per_cycle_bl" in s else ""))
    if "reached" in s:
        print(f"  reached the end: {'yes' if s['reached'] else 'NO'}" + ("  (interrupted)" if s["interrupted"] else ""))
        print(f"  distance to the path: mean {s['mean_distance_bl']:.3f}, max {s['max_distance_bl']:.3f} body lengths")
        print("  penalty per cycle: " + " ".join(f"{p:.4f}" for p in s["penalty"]))
    if "current_estimate_error_m_s" in s:
        print("  current estimate off by (m/s, per cycle; the first believes still water): "
              + " ".join(f"{e:.4f}" for e in s["current_estimate_error_m_s"]))
    if s.get("truth"):
        print("  the truth differed from the scene: " + ", ".join(f"{k} {v}" for k, v in s["truth"].items()))
    if s.get("observation_noise"):
        print("  observation noise (sd): " + ", ".join(f"{k} {v}" for k, v in s["observation_noise"].items()))
    if "force_scale_estimate" in s:
        f = s["force_scale_estimate"]
        print(f"  force scale believed: {f[-1]:.3f} +- {s['force_scale_std'][-1]:.3f} at the last cycle; per cycle: "
              + " ".join(f"{e:.3f}" for e in f))
    if "escalated_cycles" in s:
        short = ", ".join(f"{k} {n}" for k, n in s["short_in"].items() if n)
        parts = [f"escalated in {s['escalated_cycles']} of {s['cycles']} cycles ({100 * s['escalated_share']:.0f}%"
                 + (f"; short in: {short})" if short else ")")]
        if s["rollouts_per_escalated_cycle"] is not None:
            parts.append(f"{s['rollouts_per_escalated_cycle']:.0f} rollouts searching per escalated cycle")
        if s.get("rollouts_per_cycle") is not None:
            parts.append(f"{s['rollouts_per_cycle']:.1f} rollouts a cycle in all")
        if s["rollouts_not_escalated"] is not None:
            parts.append(f"{s['rollouts_not_escalated']:.1f} in the cycles that did not escalate")
        print("  " + ", ".join(parts))
    for what in ("belief", "observation"):
        if f"{what}_position_error_m" in s:
            print(f"  {what} off the true state (rms over cycle starts): position {s[f'{what}_position_error_m']:.4f} m, "
                  f"velocity {s[f'{what}_velocity_error_m_s']:.4f} m/s, heading {s[f'{what}_heading_error_deg']:.2f} deg")
    return 0


def _device(requested: str | None, scene) -> str:
    from .config import ConfigError

    dev = requested or scene.sim.device
    if dev.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(scene.source if requested is None else "--device", "sim.device" if requested is None else "",
                              f"device {dev!r} asked for, but CUDA is not available here (use cpu)")
    elif dev != "cpu":
        raise ConfigError(scene.source if requested is None else "--device", "sim.device" if requested is None else "",
                          f"unknown device {dev!r} (cpu, cuda or cuda:N)")
    return dev


def _backend_args(p, what: str = "the rollouts") -> None:
    """``--backend`` and its synonym ``--no-compile`` (``--backend eager``): the step backend."""
    from .config import BACKEND_NAMES

    p.add_argument("--backend", default=None, choices=BACKEND_NAMES,
                   help=f"step backend of {what} (default: the scene's sim.backend; auto: the C step where it "
                        "builds, else torch.compile)")
    p.add_argument("--no-compile", dest="backend", action="store_const", const="eager",
                   help="step them eagerly in torch: --backend eager")


def _shard_options(p) -> None:
    """The options of a sharded library job (``library build``, ``library grow``)."""
    p.add_argument("--engine", default="local", choices=_names("controllers.shards", "ENGINES"),
                   help="local: shards one after another in this process (default); ray: one Ray task per shard")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (default: start a local Ray instance on this machine's CPUs)")
    _backend_args(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="torchagent", description="Soft Bezier swimmers that follow a path.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("simulate", help="simulate given strokes from the path's start",
                       description="Simulate the scene's agent from the path's start with the strokes of a "
                                   "strokes file (strokes: [[[a1, b1], ..., [aK, bK]], ...], one entry per cycle) "
                                   "and write a run file (.npz).")
    _scene_args(p)
    p.add_argument("--strokes", required=True, help="strokes file (YAML) or a shipped one's name, e.g. symmetric")
    p.add_argument("-o", "--output", required=True, help="run file to write (.npz)")
    p.add_argument("--forces", action="store_true", help="also store per-element forces (for playback glyphs)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("plan", help="search strokes cycle by cycle so the agent follows the path",
                       description="Plan the scene's motion: each cycle's strokes are searched by the optimiser of "
                                   "the scene's optimizer section (MGG GA by default, the paper's settings), each "
                                   "population evaluated as one batched rollout; the best is simulated and the next "
                                   "cycle searched from there, until the path's end is reached or planner.max_cycles. "
                                   "Ctrl-C stops after the current cycle and saves what was planned.")
    p.add_argument("scene", nargs="+", help="scene file(s) or shipped scene names; several are planned together in one batch")
    p.add_argument("-o", "--output", required=True, help="run file (.npz), or a folder for several scenes")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, YAML syntax (repeatable), e.g. --set optimizer.mgg.families=25")
    p.add_argument("--device", default=None, help="torch device (cpu, cuda); default: the scene's sim.device")
    p.add_argument("--dtype", default=None, choices=_names("torchagent.config", "DTYPES"), help="default: the scene's sim.dtype")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scene's seed)")
    _backend_args(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("replay", help="swim a scene with the strokes of an earlier run, cycle by cycle",
                       description="Swim the scene (its water, its start) with the strokes of RUN, cycle by cycle, "
                                   "whatever the water does: the paper's failure case of strokes planned in one "
                                   "current replayed in another. Writes a run file with the distance to the path.")
    _scene_args(p)
    p.add_argument("--run", required=True, help="run file (.npz) whose strokes are replayed")
    p.add_argument("-o", "--output", required=True, help="run file to write (.npz)")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("adapt", help="swim a scene with the adaptive controller (library lookup, sensed current)",
                       description="Swim the scene choosing each cycle's strokes from a controller library: sense "
                                   "the current from the last cycle, look the situation up, verify the blend and the "
                                   "neighbours by simulation, optionally refine with a short search. The controller is "
                                   "not told the current unless --know-current. Writes a run file with "
                                   "current_estimate, rollouts and controller_ms per cycle.")
    _scene_args(p)
    from controllers.library import SHIPPED

    p.add_argument("--library", default=str(SHIPPED), help=f"library file (default: the shipped {SHIPPED.name})")
    p.add_argument("-o", "--output", required=True, help="run file to write (.npz)")
    p.add_argument("--refine", type=_nonneg, default=0, help="rollouts of a warm-started search per cycle (default 0)")
    p.add_argument("--know-current", action="store_true", help="give the controller the true current")
    p.add_argument("--k", type=_positive, default=5, help="neighbours looked up and verified (default 5)")
    p.add_argument("--blend", default="idw", choices=_names("controllers.lookup", "BLENDS"), help="how neighbours are blended")
    _verify_args(p)
    _backend_args(p, "the verification rollouts")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_adapt)

    p = sub.add_parser("evaluate", help="compare replay, adaptive, adaptive+refine and re-optimisation on cases",
                       description="For every case of CASES (a scene and a current), swim (a) the still-water plan "
                                   "replayed, (b) the adaptive controller, (c) adaptive + refine, (d) the search told "
                                   "the true current; write DIR/table.md, DIR/table.json and the runs in DIR/runs.")
    p.add_argument("cases", help="cases file (YAML) or a shipped one's name, e.g. scenes/cases/adaptive.yaml or adaptive")
    p.add_argument("--library", default=str(SHIPPED), help=f"library file (default: the shipped {SHIPPED.name})")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a value of every case's scene, e.g. --set planner.max_cycles=10")
    p.add_argument("--methods", nargs="+", choices=_names("controllers.evaluate", "METHODS"),
                   help="only these methods (default: all four)")
    _verify_args(p)
    _backend_args(p)
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    lib = sub.add_parser("library", help="build and inspect controller libraries",
                         description="Controller libraries: precomputed optimal cycles for many currents, path "
                                     "shapes and starts (README, 'Controller library').")
    lsub = lib.add_subparsers(dest="library_command", metavar="SUBCOMMAND")
    lsub.required = True
    p = lsub.add_parser("build", help="build a library from a spec",
                        description="Swim every cell of the spec's sweep (currents x path shapes x starts) with the "
                                    "search controller, one batch per shard, and store every cycle as an entry. "
                                    "Each finished shard is saved at once in OUT.parts/; rerunning the same command "
                                    "after a kill continues where it stopped. Ctrl-C stops after the current shard.")
    p.add_argument("spec", help="build spec (YAML) or a shipped one's name, e.g. scenes/library/jellyfish.yaml or jellyfish")
    p.add_argument("-o", "--output", required=True, help="library file to write (.npz)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a spec value, YAML syntax (repeatable), e.g. --set sweep.shard_size=8")
    _shard_options(p)
    p.set_defaults(func=cmd_library_build)
    p = lsub.add_parser("merge", help="join libraries built for the same agent and settings",
                        description="Write one library holding every entry and cell of the given libraries, e.g. "
                                    "sweeps built on different machines, or the start and cruise halves of the "
                                    "shipped library. They must share the agent and the settings.")
    p.add_argument("libraries", nargs="+", help="library files (.npz), two or more")
    p.add_argument("-o", "--output", required=True, help="library file to write (.npz)")
    p.set_defaults(func=cmd_library_merge)
    p = lsub.add_parser("grow", help="grow a library from the situations its adaptive controller visits",
                        description="Swim every case of CASES (and --perturbations seeded variants of each) with the "
                                    "adaptive controller, collect the cycles where it escalated or began more than "
                                    "0.1 BL off the path, search each as a new cell from exactly that state for "
                                    "--cycles cycles (as 'library build' searches its cells) and write LIB with the "
                                    "grown entries added. Finished shards are saved at once in OUT.parts/; rerunning "
                                    "the same command after a kill continues where it stopped (README, 'Growing a "
                                    "library'). Ctrl-C stops after the current shard.")
    p.add_argument("library", help="library file (.npz) to grow")
    p.add_argument("cases", help="cases file (YAML, as for evaluate) or a shipped one's name, e.g. grow: the swims "
                                 "to collect situations from")
    p.add_argument("-o", "--output", required=True, help="library file to write (.npz)")
    p.add_argument("--perturbations", type=int, default=2,
                   help="seeded variants of each case: current and start perturbed (default 2)")
    p.add_argument("--cycles", type=int, default=4, help="cycles searched per grown cell, each an entry (default 4, as a built cell)")
    p.add_argument("--seed", type=int, default=0, help="seed of the perturbations and the grown cells' searches")
    p.add_argument("--shard-size", type=int, default=None,
                   help="grown cells searched together as one batch (default: the library spec's shard_size)")
    from controllers.adaptive import FALLBACK

    p.add_argument("--fallback", type=_nonneg, default=FALLBACK, metavar="N",
                   help=f"the escalation cap of the adaptive controller that swims the cases (default {FALLBACK}, as "
                        "adapt's; 0: it never escalates and only the cycles off the band are collected)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a value of every case's scene, YAML syntax (repeatable), e.g. "
                        "--set planner.max_cycles=20")
    _shard_options(p)
    p.set_defaults(func=cmd_library_grow)
    p = lsub.add_parser("info", help="what a library holds",
                        description="Entries, cells, currents and path shapes covered, settings, build time.")
    p.add_argument("library", help="library file (.npz)")
    p.add_argument("--json", action="store_true", help="print JSON for scripts")
    p.set_defaults(func=cmd_library_info)

    p = sub.add_parser("report", help="summarise a run file",
                       description="Reached or not, cycles, mean and max distance to the path in body lengths, "
                                   "penalty per cycle.")
    p.add_argument("run", help="run file (.npz)")
    p.add_argument("--json", action="store_true", help="print JSON for scripts")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("scenes", help="list the shipped scenes, cases, library specs and strokes, or copy them",
                       description="List what is shipped with torchagent: scenes, evaluation cases, library build "
                                   "specs, strokes and agents. Any command takes a shipped name where it wants a file "
                                   "(torchagent plan paper_sharp -o r.npz). --copy DIR copies them all, with the "
                                   "folders they refer to each other by, to edit.")
    p.add_argument("--copy", metavar="DIR", default=None, help="copy every shipped file into DIR (nothing is overwritten)")
    p.set_defaults(func=cmd_scenes)

    _viz_commands(sub)
    return ap


def _nonneg(text: str) -> int:
    try:
        v = int(text)
        if v < 0:
            raise ValueError
        return v
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None


def _verify_args(p) -> None:
    """The adaptive controller's verification settings (``adapt`` and ``evaluate``)."""
    p.add_argument("--no-runners-up", action="store_true",
                   help="verify only the blend and the neighbours, not the nearest entry's runners-up")
    p.add_argument("--spin-weight", type=_nonneg_float, default=1.0,
                   help="verify by eq. (13) plus this times the squared spin (rad/cycle) a cycle leaves (default 1)")
    p.add_argument("--estimator", default="filter", choices=_names("controllers.adaptive", "ESTIMATORS"),
                   help="filter: a Kalman filter of the state, the current and a force scale across cycles "
                        "(default); last-cycle: the current alone from the last cycle, the observation taken "
                        "as exact (before issue #20)")
    p.add_argument("--robust", type=_nonneg, default=1,
                   help="verify every candidate from 1 + 2N draws of the belief, scored by the mean "
                        "(default 1; 0: from the believed mean alone)")
    from controllers.adaptive import FALLBACK, POPULATION

    p.add_argument("--fallback", type=_nonneg, default=FALLBACK, metavar="N",
                   help="where the library does not cover the situation (lookup distance, verified penalty, "
                        "distance to the path, spin or current speed past the library's own spread), escalate to a "
                        f"warm-started search of up to N rollouts that cycle (default {FALLBACK}; 0: never; "
                        f"else at least {POPULATION})")


def adaptive_config(args, **kw):
    """The AdaptiveConfig of ``adapt`` / ``evaluate`` / ``play --live`` arguments."""
    from controllers.adaptive import AdaptiveConfig

    return AdaptiveConfig(runners_up=not args.no_runners_up, spin_weight=args.spin_weight,
                          estimator=args.estimator, robust=args.robust, fallback=args.fallback, **kw)


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
        if not v >= 0 or v == float("inf"):
            raise ValueError
        return v
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}") from None


def _positive(text: str) -> int:
    v = _nonneg(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w < 16 or h < 16 or w > 8192 or h > 8192:
            raise ValueError
        return w, h
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480 (16..8192 each), got {text!r}") from None


def _viz_commands(sub) -> None:
    from .viz.player import keys_help

    p = sub.add_parser("play", help="interactive PyVista playback of a run",
                       description="Open a window showing the run: the deforming body, its control points "
                                   "(actuated groups in colour), the path, the trail, the current and, if the run "
                                   "stored them (simulate --forces), force glyphs. A slider scrubs time, another sets "
                                   "the speed; check boxes toggle control points, forces, trail and the follow "
                                   "camera. " + keys_help() + ". Needs a display; use render for files.",
                       epilog=keys_help())
    p.add_argument("run", help="run file (.npz); with --live, a scene file (YAML)")
    p.add_argument("--size", type=_size, default=(1024, 768), help="window size, e.g. 1280x720")
    p.add_argument("--resolution", type=int, default=10, help="display tessellation per patch (default 10)")
    p.add_argument("--live", action="store_true",
                   help="swim the scene live with the adaptive controller; sliders set the current's speed, "
                        "azimuth and elevation from the next cycle on; space pauses, Right runs a cycle at once")
    from controllers.library import SHIPPED

    p.add_argument("--library", default=str(SHIPPED), help="with --live: the library (default: the shipped one)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="with --live: override a scene value, e.g. --set truth.density=1173 (repeatable)")
    p.add_argument("--no-noise", action="store_true",
                   help="with --live: start with the scene's observation noise off (key n switches it)")
    _backend_args(p, "with --live: the rollouts")
    p.set_defaults(func=cmd_play)

    p = sub.add_parser("render", help="render a run off-screen to .mp4, .gif or .png",
                       description="Render off-screen (no display needed). .mp4 and .gif play the run; .png "
                                   "writes one frame (--frame, default the last) or, with --strip N, N snapshots "
                                   "of the body along its path in one picture, like the paper's Fig. 7.")
    p.add_argument("run", help="run file (.npz)")
    p.add_argument("-o", "--output", required=True, help="output file: .mp4, .gif or .png")
    p.add_argument("--size", type=_size, default=(640, 480), help="image size, e.g. 640x480 (.mp4: multiples of 16)")
    p.add_argument("--fps", type=float, default=30.0, help="video frame rate (default 30)")
    p.add_argument("--frame", type=int, default=None, help="frame index for a .png (default: the last)")
    p.add_argument("--strip", type=int, default=0, help=".png: overlay this many snapshots along the run")
    p.add_argument("--every", type=int, default=None,
                   help="video: write every N-th simulation step (default: real time at --fps)")
    p.add_argument("--forces", action="store_true", help="draw force glyphs (the run must hold forces)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("export", help="export a run as a VTK time series for ParaView",
                       description="Write DIR/agent.pvd (surface elements with cell data force and area), "
                                   "DIR/control_points.pvd (point data group), DIR/trail.pvd and DIR/path.vtp. "
                                   "Open agent.pvd in ParaView and press play.")
    p.add_argument("run", help="run file (.npz)")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.add_argument("--every", type=int, default=1, help="write every N-th frame (default 1)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("plot", help="plot penalty histories and distance to the path (PNG)",
                       description="Write DIR/penalty.png (each cycle's best-penalty history) and "
                                   "DIR/distance.png (distance to the path over time) for a planned run.")
    p.add_argument("run", help="run file (.npz) from torchagent plan")
    p.add_argument("-o", "--output", required=True, help="output folder")
    p.set_defaults(func=cmd_plot)


def _bar(desc: str, quiet: bool = False):
    from tqdm import tqdm

    state = {}

    def progress(done: int, total: int) -> None:
        if "bar" not in state:
            state["bar"] = tqdm(total=total, desc=desc, unit="frame", disable=quiet)
        state["bar"].update(done - state["bar"].n)
        if done >= total:
            state["bar"].close()

    return progress


def cmd_play(args) -> int:
    from .config import MissingExtra
    from .runfile import load_run
    from .viz.backend import has_display
    from .viz.player import Player

    if args.live:
        return _play_live(args)
    run = load_run(args.run)
    if not has_display():
        raise MissingExtra("play needs a display (none found: DISPLAY is unset); "
                           "use `torchagent render RUN -o out.mp4` to render off-screen")
    Player(run, size=args.size, resolution=args.resolution).show()
    return 0


def _play_live(args) -> int:
    from controllers.adaptive import AdaptiveController
    from controllers.library import load_library
    from .config import MissingExtra, load_scene
    from .scene import build_world
    from .viz.backend import has_display
    from .viz.live import LivePlayer

    scene = load_scene(resolve(args.run, "scene"), args.overrides)
    world = build_world(scene)
    controller = AdaptiveController(world, load_library(args.library), backend=args.backend)
    if not has_display():
        raise MissingExtra("play --live needs a display (none found: DISPLAY is unset)")
    player = LivePlayer(world, controller, size=args.size, resolution=args.resolution)
    if args.no_noise:
        player.toggle_noise()
    player.show()
    return 0


def cmd_render(args) -> int:
    from .runfile import load_run
    from .viz.render import render

    writable_file(args.output)
    run = load_run(args.run)
    if args.forces and "forces" not in run:
        from .config import ConfigError
        raise ConfigError(args.run, "forces", "the run holds no per-element forces (simulate with --forces)")
    out = render(run, args.output, size=args.size, fps=args.fps, frame=args.frame, strip=args.strip,
                 every=args.every, forces=args.forces, progress=_bar("render"))
    print(f"wrote {out}")
    return 0


def cmd_export(args) -> int:
    from .runfile import load_run
    from .viz.export import export

    if args.every < 1:
        from .config import ConfigError
        raise ConfigError("--every", "", "must be >= 1")
    writable_file(Path(args.output) / "agent.pvd", "-o DIR")
    files = export(load_run(args.run), args.output, every=args.every, progress=_bar("export"))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def cmd_plot(args) -> int:
    from .runfile import load_run
    from .viz.plots import plot

    writable_file(Path(args.output) / "penalty.png", "-o DIR")
    files = plot(load_run(args.run), args.output)
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def main(argv: list[str] | None = None) -> int:
    from .config import ConfigError, MissingExtra

    args = build_parser().parse_args(argv)
    if args.command == "library":
        args.command = f"library {args.library_command}"
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"torchagent {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except MissingExtra as err:
        print(f"torchagent {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"torchagent {args.command}: interrupted (what was finished is saved, as the command's "
              "--help says)", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the output piped into a reader that stopped (| head): nothing more to say
        import os

        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit
        except (OSError, ValueError):  # stdout is not a real file (captured): nothing to silence
            pass
        return 141


if __name__ == "__main__":
    sys.exit(main())
