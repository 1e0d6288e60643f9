"""The ``torchagent`` command line. Every command has ``--help``; bad input prints one line
naming the file and the key and exits with status 2.

Each command is its module's ``cmd_*``: parse, one library call, format. ``swim`` holds
simulate, plan, replay and adapt; ``evaluate`` evaluate; ``library`` library build, grow, merge
and info; ``look`` play, render, export, plot, report and scenes; ``common`` the option groups,
argument types, progress bars and Ctrl-C handling they share."""
from __future__ import annotations

import argparse
import sys

from ..outputs import plan_outputs, writable_file  # noqa: F401  (re-exported: the output checks)
from . import evaluate, library, look, swim
from .common import StopOnSigint, backend_args, close_at_count, search_bars  # noqa: F401

EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every command, in the order ``torchagent --help`` lists them."""
    ap = argparse.ArgumentParser(prog="torchagent", description="Soft Bezier swimmers that follow a path.")
    ap.add_argument("--version", action=_Version, help="print the version, the C step's target, vector width and "
                    "build key, and the step the auto backend picks here; then exit")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    swim.add_commands(sub)
    evaluate.add_commands(sub)
    library.add_commands(sub)
    look.add_report_and_scenes(sub)
    look.add_play(sub)
    look.add_files(sub)
    return ap


def version_lines() -> list[str]:
    """What ``torchagent --version`` prints: the toolkit's and torch's versions, the C step's
    target (``$TORCHAGENT_MARCH``), vector width and build key for float32, whether it is built, and
    the step ``auto`` picks on the CPU, as far as known without building anything."""
    import platform

    import torch

    from .. import __version__
    from ..config import ConfigError
    from ..native import MARCH_ENV, VEC_ENV, describe_here

    lines = [f"torchagent {__version__} (Python {platform.python_version()}, torch {torch.__version__}, "
             f"torch's CPU kernels {torch.backends.cpu.get_cpu_capability()})"]
    try:
        c = describe_here()
    except ConfigError as err:
        return lines + [f"C step: {err}", "auto picks: nothing until that is fixed (a command that steps exits "
                                          "with this error)"]
    if c["why"]:
        return lines + [f"C step: cannot be had here ({c['why']})",
                        "auto picks: torch.compile (the C step cannot be had)"]
    state = "built" if c["built"] else "built at its first use (about a second)"
    return lines + [f"C step: {c['target']}; float32 build key {c['key']}, {state} "
                    f"(${MARCH_ENV}, ${VEC_ENV} change it)", _auto_line(c["key"])]


def _auto_line(key: str) -> str:
    """What ``auto`` picks on the CPU as far as known without measuring: the pin, the cached
    calibration of the C build ``key``, or that it is calibrated at its first use."""
    import os

    import torch

    from ..backends import AUTO_ENV, cached_calibration

    names = {"native": "the C step (native)", "eager": "the eager step", "compiled": "torch.compile"}
    pinned = os.environ.get(AUTO_ENV, "").strip()
    if pinned:
        return f"auto picks: {names.get(pinned, pinned)} on the CPU (pinned by ${AUTO_ENV}), torch.compile on a GPU"
    cal = cached_calibration(torch.float32, key)
    if cal is None:
        return ("auto picks: the C step (native) on the CPU unless a short calibration at its first use finds the "
                "eager step faster; torch.compile on a GPU")
    return f"auto picks: {names[cal.faster]} on the CPU ({cal.describe()}), torch.compile on a GPU"


class _Version(argparse.Action):
    def __init__(self, option_strings, dest, **kw):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        print("\n".join(version_lines()))
        parser.exit()


def main(argv: list[str] | None = None) -> int:
    from ..config import ConfigError, MissingExtra

    args = build_parser().parse_args(argv)
    if args.command == "library":
        args.command = f"library {args.library_command}"
    try:
        return args.func(args)
    except (ConfigError, MissingExtra) as err:
        print(f"torchagent {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"torchagent {args.command}: interrupted (what was finished is saved, as the command's "
              "--help says)", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the output piped into a reader that stopped (| head): nothing more to say
        return _quiet_broken_pipe()


def _quiet_broken_pipe() -> int:
    """Point stdout at /dev/null so the interpreter's flush at exit raises no second error; 141
    (128 + SIGPIPE), as a shell reports a pipe's writer stopped by its reader."""
    import os

    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a real file (captured): nothing to silence
        pass
    return 141
