"""MPPI beside the adaptive controller: the same cases files, MPPI at fixed budgets and at the
adaptive controller's own spend, one table a file (docs/mppi.md, "Side by side").

    python tools/bench_mppi.py -o runs/mppi_side [--files adaptive coverage robust fields ...]
                               [--budgets 150 500 1000] [--horizon 2] [--iterations 2]
                               [--jobs 2] [--table]

For each file: ``torchagent evaluate FILE --methods adaptive`` (its defaults), then ``--methods
mppi pytorch-mppi`` at each budget and at the adaptive controller's measured rollouts a cycle on
that file. A budget B buys ``samples = (B - 12) / (horizon x iterations)`` samples of
``--horizon`` cycles, ``--iterations`` rounds, the other MPPI settings at their defaults (the
filter's prediction spends the 12). The evaluations run ``--jobs`` at a time, each with
``OMP_NUM_THREADS=1``; one already in ``-o`` (its ``table.json`` written) is not run again, so a
stopped run goes on where it stopped.
``--table`` prints the tables of what is there without running anything.

Each row: in the band (reached, mean <= 0.03 and max <= 0.15 BL on adaptive.yaml and
coverage.yaml; 0.05 / 0.25 elsewhere), reached, the mean of the cases' mean distances, the worst
max, rollouts and ms a cycle (over the cycles swum).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASES = ROOT / "scenes" / "cases"
FILES = ("adaptive", "coverage", "robust", "fields", "lookahead_blind", "strong_blind")
PREDICTION = 12  # rollouts a cycle the filter's prediction spends, MPPI's as the adaptive controller's
TIGHT = ("adaptive", "adaptive_validation", "coverage")  # files held to 0.03 / 0.15 BL


def rows_of(folder: Path) -> list[dict]:
    data = json.loads((folder / "table.json").read_text())
    return data["rows"] if isinstance(data, dict) else data


def per_cycle(rows: list[dict], key: str) -> float:
    """A per-cycle column (``rollouts_per_cycle``, ``ms_per_cycle``) over every cycle swum."""
    return sum(r[key] * r["cycles"] for r in rows) / sum(r["cycles"] for r in rows)


def spend(rows: list[dict]) -> float:
    """Rollouts a cycle over every cycle swum."""
    return per_cycle(rows, "rollouts_per_cycle")


def summary(rows: list[dict], tight: bool) -> dict:
    mean_band, max_band = (0.03, 0.15) if tight else (0.05, 0.25)
    return {"held": sum(bool(r["reached"]) and r["mean_distance_bl"] <= mean_band and r["max_distance_bl"] <= max_band
                        for r in rows),
            "reached": sum(bool(r["reached"]) for r in rows), "cases": len(rows),
            "mean": sum(r["mean_distance_bl"] for r in rows) / len(rows),
            "max": max(r["max_distance_bl"] for r in rows), "rollouts": spend(rows),
            "ms": per_cycle(rows, "ms_per_cycle")}


def evaluate(out: Path, name: str, args: list[str]) -> str:
    """``torchagent evaluate ARGS -o OUT/NAME``, unless it is there already; a line saying what ran."""
    folder = out / name
    if (folder / "table.json").exists():
        return f"{name}: there already"
    t = time.perf_counter()
    cmd = [sys.executable, "-c", "import sys; from torchagent.cli import main; sys.exit(main())", "evaluate",
           *args, "-o", str(folder), "-q"]
    done = subprocess.run(cmd, env=dict(os.environ, OMP_NUM_THREADS="1"), capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{name}: torchagent evaluate {' '.join(args)} failed:\n{done.stderr[-2000:]}")
    return f"{name}: {time.perf_counter() - t:.0f} s"


def mppi_args(file: str, budget: float, horizon: int, iterations: int) -> list[str]:
    samples = max(1, round((budget - PREDICTION) / (horizon * iterations)))
    return [str(CASES / f"{file}.yaml"), "--methods", "mppi", "pytorch-mppi", "--mppi", f"samples={samples}",
            "--mppi", f"horizon={horizon}", "--mppi", f"iterations={iterations}"]


def run_all(out: Path, files: list[str], budgets: list[int], horizon: int, iterations: int, jobs: int) -> None:
    with ThreadPoolExecutor(jobs) as pool:
        total = len(files) * (len(budgets) + 2)
        for k, line in enumerate(pool.map(lambda f: evaluate(out, f"{f}/adaptive", [str(CASES / f"{f}.yaml"),
                                                                                   "--methods", "adaptive"]), files)):
            print(f"[{k + 1}/{total}] {line}", flush=True)
        todo = [(f"{f}/mppi_own", mppi_args(f, spend(rows_of(out / f / "adaptive")), horizon, iterations))
                for f in files]  # the adaptive controller's own spend first: the comparison the tables are for
        todo += [(f"{f}/mppi_{b}", mppi_args(f, b, horizon, iterations)) for b in budgets for f in files]
        for k, line in enumerate(pool.map(lambda job: evaluate(out, *job), todo), start=len(files)):
            print(f"[{k + 1}/{total}] {line}", flush=True)


def tables(out: Path, files: list[str], budgets: list[int]) -> str:
    lines = []
    for f in files:
        if not (out / f / "adaptive" / "table.json").exists():
            continue
        tight = f in TIGHT
        lines += [f"\n{f}.yaml (in band: {'0.03 / 0.15' if tight else '0.05 / 0.25'} BL)\n",
                  "| method | budget | in band | reached | mean of means / worst max (BL) "
                  "| rollouts a cycle | ms a cycle |",
                  "|---|---|---|---|---|---|---|"]
        runs = [("adaptive", "defaults", out / f / "adaptive")]
        runs += [(None, str(b), out / f / f"mppi_{b}") for b in budgets] + [(None, "own", out / f / "mppi_own")]
        for method, budget, folder in runs:
            if not (folder / "table.json").exists():
                continue
            rows = rows_of(folder)
            for m in ([method] if method else ["mppi", "pytorch-mppi"]):
                s = summary([r for r in rows if r["method"] == m], tight)
                lines.append(f"| {m} | {budget} | {s['held']} / {s['cases']} | {s['reached']} | {s['mean']:.3f} / "
                             f"{s['max']:.3f} | {s['rollouts']:.0f} | {s['ms']:.1f} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", type=Path, required=True, help="folder of the evaluations")
    ap.add_argument("--files", nargs="+", default=list(FILES), help="cases files of scenes/cases")
    ap.add_argument("--budgets", nargs="+", type=int, default=[150, 500, 1000], help="rollouts a cycle")
    ap.add_argument("--horizon", type=int, default=2, help="MPPI's cycles a sample")
    ap.add_argument("--iterations", type=int, default=2, help="MPPI's rounds a cycle")
    ap.add_argument("--jobs", type=int, default=2, help="evaluations at a time")
    ap.add_argument("--table", action="store_true", help="print the tables of what is in -o, run nothing")
    args = ap.parse_args()
    for f in args.files:
        if not (CASES / f"{f}.yaml").is_file():
            ap.error(f"--files: no scenes/cases/{f}.yaml")
    if any(b <= PREDICTION for b in args.budgets):
        ap.error(f"--budgets: each must be over the prediction's {PREDICTION} rollouts")
    if not args.table:
        run_all(args.output, args.files, args.budgets, args.horizon, args.iterations, args.jobs)
    print(tables(args.output, args.files, args.budgets))


if __name__ == "__main__":
    main()
