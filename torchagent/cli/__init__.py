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
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    swim.add_commands(sub)
    evaluate.add_commands(sub)
    library.add_commands(sub)
    look.add_report_and_scenes(sub)
    look.add_play(sub)
    look.add_files(sub)
    return ap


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
