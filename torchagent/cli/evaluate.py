"""``evaluate``: the four methods on every case of a cases file, as a table."""
from __future__ import annotations

from pathlib import Path

from .common import (adaptive_config, adaptive_defaults, backend_args, horizon_option, library_option, names,
                     output_option, quiet_option, resolve, set_option, verify_args, writable_file)
from .swim import mppi_option


def cmd_evaluate(args) -> int:
    from tqdm import tqdm

    from controllers.evaluate import DEFAULT_METHODS, load_cases, run_cases
    from controllers.library import load_library
    from controllers.mppi import mppi_config

    adaptive = adaptive_config(args, horizon=adaptive_defaults().horizon if args.horizon is None else args.horizon)
    cases = load_cases(resolve(args.cases, "cases"), args.overrides)
    if args.horizon is not None:  # after the file's own reoptimize section: the flag wins
        from dataclasses import replace

        cases = replace(cases, reoptimize_overrides=cases.reoptimize_overrides + (f"planner.horizon={args.horizon}",))
    mppi = mppi_config(args.mppi)
    lib = load_library(args.library)
    methods = tuple(args.methods or DEFAULT_METHODS)
    out = Path(args.output)
    writable_file(out / "table.json")
    bar = tqdm(total=len(methods), desc="methods", unit="method", disable=args.quiet)

    def progress(method):
        bar.set_postfix(now=method)
        if bar.n or method != methods[0]:
            bar.update(1)

    try:
        rows = run_cases(cases, lib, out, backend=args.backend, methods=methods, progress=progress,
                         adaptive=adaptive, mppi=mppi)
        bar.update(bar.total - bar.n)
    finally:
        bar.close()
    print((out / "table.md").read_text(), end="")
    print(f"wrote {out / 'table.md'}, {out / 'table.json'} and {len(rows)} runs in {out / 'runs'}")
    return 0


def add_commands(sub) -> None:
    p = sub.add_parser("evaluate", help="compare replay, adaptive, adaptive+refine and re-optimisation on cases",
                       description="For every case of CASES (a scene and a current), swim (a) the still-water plan "
                                   "replayed, (b) the adaptive controller, (c) adaptive + refine, (d) the search told "
                                   "the true current; write DIR/table.md, DIR/table.json and the runs in DIR/runs.")
    p.add_argument("cases", help="cases file (YAML) or a shipped one's name, e.g. scenes/cases/adaptive.yaml or adaptive")
    library_option(p)
    output_option(p, "output folder")
    set_option(p, "override a value of every case's scene, e.g. --set planner.max_cycles=10")
    p.add_argument("--methods", nargs="+", choices=names("controllers.evaluate", "METHODS"),
                   help="only these methods (default: the first four; mppi and pytorch-mppi run when named)")
    horizon_option(p, "cycles the adaptive methods' choices look ahead and re-optimisation's search optimises "
                      "together, each swimming the first (the adaptive controller's horizon, default "
                      f"{adaptive_defaults().horizon}; re-optimisation's planner.horizon, default: the cases file's "
                      "reoptimize section's, else 1)")
    mppi_option(p)
    verify_args(p)
    backend_args(p)
    quiet_option(p, "no progress bar")
    p.set_defaults(func=cmd_evaluate)
