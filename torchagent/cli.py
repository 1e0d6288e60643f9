"""The ``torchagent`` command line. Every command has ``--help``; bad input prints one line
naming the file and the key and exits with status 2."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_BAD_INPUT = 2


def _scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scene", help="scene file (YAML), e.g. scenes/straight.yaml")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, YAML syntax (repeatable), e.g. --set water.current=[0.1,0,0]")
    p.add_argument("--device", default=None, help="torch device (cpu, cuda, cuda:1); default: the scene's sim.device")
    p.add_argument("--dtype", default=None, choices=["float32", "float64"], help="default: the scene's sim.dtype")


def cmd_simulate(args) -> int:
    from .config import load_scene, load_strokes
    from .runfile import save_run
    from .scene import build_world, simulate

    scene = load_scene(args.scene, args.overrides)
    world = build_world(scene, dtype=args.dtype, device=_device(args.device, scene))
    strokes = load_strokes(args.strokes, world.model.n_groups)
    fields = simulate(world, strokes, record_forces=args.forces)
    out = save_run(args.output, fields)
    x = fields["position"]
    moved = float(((x[-1] - x[0]) ** 2).sum() ** 0.5)
    print(f"simulated {len(strokes)} cycles ({len(x) - 1} steps): moved {moved:.3f} m "
          f"({moved / world.model.body_length:.2f} body lengths); wrote {out}")
    return 0


def cmd_plan(args) -> int:
    import signal

    from tqdm import tqdm

    from controllers.planner import plan
    from .config import load_scene
    from .runfile import save_run
    from .scene import build_world

    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    scenes = [load_scene(s, overrides) for s in args.scene]
    worlds = [build_world(sc, dtype=args.dtype, device=_device(args.device, sc)) for sc in scenes]
    out = Path(args.output)
    if len(worlds) > 1 and out.suffix == ".npz":
        from .config import ConfigError
        raise ConfigError("-o", "", "several scenes are planned into a folder: give -o DIR, not a .npz file")
    pcfg = scenes[0].planner
    bars = {"cycles": tqdm(total=pcfg.max_cycles, desc="cycles", unit="cycle", position=0, disable=args.quiet)}
    stop = {"now": False}

    def on_sigint(signum, frame):
        if stop["now"]:
            raise KeyboardInterrupt
        stop["now"] = True
        tqdm.write("Ctrl-C: stopping after this cycle and saving what was planned (press again to abort)")

    def progress(event, info):
        if event == "cycle_start":
            bars["search"] = tqdm(total=info["budget"], desc=f"cycle {info['cycle'] + 1} search", unit="step",
                                  position=1, leave=False, disable=args.quiet)
        elif event == "search":
            bar = bars["search"]
            bar.total = max(bar.total, info["budget"])
            bar.update(1)
            bar.set_postfix(best=f"{float(info['best'].min()):.4f}")
        elif event == "cycle_end":
            bars["search"].close()
            bars["cycles"].update(1)
            bars["cycles"].set_postfix(active=info["active"])

    old = signal.signal(signal.SIGINT, on_sigint)
    try:
        result = plan(worlds, compile=not args.no_compile, progress=progress, stop=lambda: stop["now"])
    finally:
        signal.signal(signal.SIGINT, old)
        for bar in bars.values():
            bar.close()
    for world, run in zip(worlds, result.runs):
        path = out if len(worlds) == 1 else out / (Path(world.scene.source).stem + ".npz")
        save_run(path, run)
        bl = run["body_length"]
        state = "reached the end" if run["reached"] else "did NOT reach the end"
        print(f"{world.scene.source}: {state} in {len(run['penalty'])} cycles; distance to path mean "
              f"{run['distance'].mean() / bl:.3f}, max {run['distance'].max() / bl:.3f} body lengths; wrote {path}")
    if result.interrupted:
        print("interrupted: the run files hold the cycles planned so far")
    return 0


def run_summary(run) -> dict:
    """What ``torchagent report`` prints, as a dict."""
    import numpy as np

    bl = float(run["body_length"]) if "body_length" in run else 1.0
    out = {
        "file": run.source,
        "cycles": int(len(run["strokes"])),
        "steps": int(len(run["time"]) - 1),
        "duration_s": float(run["time"][-1] - run["time"][0]),
        "body_length_m": bl,
        "moved_m": float(np.linalg.norm(run["position"][-1] - run["position"][0])),
    }
    n = int(run["steps_per_cycle"]) if "steps_per_cycle" in run else 60
    starts = run["position"][::n]
    if len(starts) > 1:
        out["advance_per_cycle_bl"] = float(np.linalg.norm(np.diff(starts, axis=0), axis=1).mean() / bl)
    if "distance" in run:
        out.update({
            "reached": bool(run["reached"]),
            "interrupted": bool(run["interrupted"]) if "interrupted" in run else False,
            "mean_distance_bl": float(run["distance"].mean() / bl),
            "max_distance_bl": float(run["distance"].max() / bl),
            "penalty": [float(p) for p in run["penalty"]],
        })
    return out


def cmd_report(args) -> int:
    from .runfile import load_run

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


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="torchagent", description="Soft Bezier swimmers that follow a path.")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("simulate", help="simulate given strokes from the path's start",
                       description="Simulate the scene's agent from the path's start with the strokes of a "
                                   "strokes file (strokes: [[[a1, b1], ..., [aK, bK]], ...], one entry per cycle) "
                                   "and write a run file (.npz).")
    _scene_args(p)
    p.add_argument("--strokes", required=True, help="strokes file (YAML)")
    p.add_argument("-o", "--output", required=True, help="run file to write (.npz)")
    p.add_argument("--forces", action="store_true", help="also store per-element forces (for playback glyphs)")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("plan", help="search strokes cycle by cycle so the agent follows the path",
                       description="Plan the scene's motion: each cycle's strokes are searched by the optimiser of "
                                   "the scene's optimizer section (MGG GA by default, the paper's settings), each "
                                   "population evaluated as one batched rollout; the best is simulated and the next "
                                   "cycle searched from there, until the path's end is reached or planner.max_cycles. "
                                   "Ctrl-C stops after the current cycle and saves what was planned.")
    p.add_argument("scene", nargs="+", help="scene file(s); several are planned together in one batch")
    p.add_argument("-o", "--output", required=True, help="run file (.npz), or a folder for several scenes")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scene value, YAML syntax (repeatable), e.g. --set optimizer.families=25")
    p.add_argument("--device", default=None, help="torch device (cpu, cuda); default: the scene's sim.device")
    p.add_argument("--dtype", default=None, choices=["float32", "float64"], help="default: the scene's sim.dtype")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scene's seed)")
    p.add_argument("--no-compile", action="store_true", help="do not torch.compile the rollout step")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("report", help="summarise a run file",
                       description="Reached or not, cycles, mean and max distance to the path in body lengths, "
                                   "penalty per cycle.")
    p.add_argument("run", help="run file (.npz)")
    p.add_argument("--json", action="store_true", help="print JSON for scripts")
    p.set_defaults(func=cmd_report)

    _viz_commands(sub)
    return ap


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
    p.add_argument("run", help="run file (.npz)")
    p.add_argument("--size", type=_size, default=(1024, 768), help="window size, e.g. 1280x720")
    p.add_argument("--resolution", type=int, default=10, help="display tessellation per patch (default 10)")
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

    run = load_run(args.run)
    if not has_display():
        raise MissingExtra("play needs a display (none found: DISPLAY is unset); "
                           "use `torchagent render RUN -o out.mp4` to render off-screen")
    Player(run, size=args.size, resolution=args.resolution).show()
    return 0


def cmd_render(args) -> int:
    from .runfile import load_run
    from .viz.render import render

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
    files = export(load_run(args.run), args.output, every=args.every, progress=_bar("export"))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def cmd_plot(args) -> int:
    from .runfile import load_run
    from .viz.plots import plot

    files = plot(load_run(args.run), args.output)
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def main(argv: list[str] | None = None) -> int:
    from .config import ConfigError, MissingExtra

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"torchagent {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except MissingExtra as err:
        print(f"torchagent {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
