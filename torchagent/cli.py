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

    for register in _EXTRA_COMMANDS:
        register(sub)
    return ap


_EXTRA_COMMANDS: list = []


def main(argv: list[str] | None = None) -> int:
    from .config import ConfigError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as err:
        print(f"torchagent {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except MissingExtra as err:
        print(f"torchagent {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT


class MissingExtra(RuntimeError):
    """An optional dependency (the ``viz`` extra) is not installed, or no off-screen GL works."""


if __name__ == "__main__":
    sys.exit(main())
