"""The adaptive controller told the current, on the noise cases of a cases file: the target
"told the current, position noise alone (1 cm) and the full noise: every case reached,
mean <= 0.05 BL" (docs/benchmarks/robust.md: the defaults, with and without
``--position-only``).

    python tools/told_current.py [scenes/cases/robust.yaml] -o runs/told [--position-only] \
        [--estimator filter|force-scale|last-cycle] [--fallback N] [--library LIB]

Keeps the cases with an ``observation_noise`` section (with ``--position-only`` those whose noise
has a position part, their noise reduced to it and its seed), swims each with the adaptive
controller given the true current (``know_current``; with the filter, the default, it still
estimates the state, the force scale and the lift factor), and writes the evaluate tables
(``DIR/table.md``, ``DIR/table.json``) and runs as ``torchagent evaluate`` does. Prints a
summary: cases reached, those with mean <= 0.05 BL (the target) and those also with max <= 0.25
BL (the band of the other robust targets).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controllers.adaptive import ESTIMATORS, FALLBACK, AdaptiveConfig  # noqa: E402
from controllers.evaluate import load_cases, run_cases  # noqa: E402
from controllers.library import load_library  # noqa: E402
from torchagent.cli.common import nonneg  # noqa: E402
from torchagent.config import ConfigError  # noqa: E402
from torchagent.shipped import resolve  # noqa: E402

LIBRARY = ROOT / "controllers" / "libraries" / "jellyfish.npz"


def noise_cases(cases, position_only: bool):
    """``cases`` with only its cases that have observation noise, their noise reduced to the
    position's where ``position_only``."""
    kept = []
    for c in cases.cases:
        if not c.observation_noise:
            continue
        noise = c.observation_noise
        if position_only:
            if not noise.get("position"):
                continue  # no position noise to keep
            noise = {k: v for k, v in noise.items() if k in ("position", "seed")}
        kept.append(replace(c, observation_noise=noise))
    if not kept:
        what = "position noise" if position_only else "an observation_noise section"
        raise ConfigError(cases.source, "cases", f"no case has {what}")
    return replace(cases, cases=tuple(kept))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("cases", nargs="?", default="robust", help="cases file or a shipped one's name (default robust)")
    ap.add_argument("-o", "--output", required=True, help="output folder")
    ap.add_argument("--position-only", action="store_true", help="the noise on the position alone")
    ap.add_argument("--estimator", default=AdaptiveConfig().estimator, choices=ESTIMATORS)
    ap.add_argument("--fallback", type=nonneg, default=FALLBACK,
                    help=f"escalation's cap (default {FALLBACK}; 0: never)")
    ap.add_argument("--library", default=str(LIBRARY), help="library file (default: the shipped jellyfish.npz)")
    args = ap.parse_args()
    try:
        cases = noise_cases(load_cases(resolve(args.cases, "cases")), args.position_only)
        config = AdaptiveConfig(know_current=True, estimator=args.estimator, fallback=args.fallback)
        rows = run_cases(cases, load_library(args.library), args.output, methods=("adaptive",), adaptive=config)
    except ConfigError as err:  # one line and exit 2, as torchagent's commands
        ap.exit(2, f"{ap.prog}: error: {err}\n")
    within = [r for r in rows if r["reached"] and r["mean_distance_bl"] <= 0.05]
    band = [r for r in within if r["max_distance_bl"] <= 0.25]
    print(f"told the current{', position noise alone' if args.position_only else ''}: "
          f"{sum(r['reached'] for r in rows)} of {len(rows)} reached, {len(within)} within mean 0.05 BL, "
          f"{len(band)} of them within max 0.25 BL too")
    for r in rows:
        print(f"  {r['case']:24s} {'reached' if r['reached'] else 'NOT reached':12s} "
              f"mean {r['mean_distance_bl']:.3f} max {r['max_distance_bl']:.3f} BL")


if __name__ == "__main__":
    main()
