"""Cost per added entry: ``library grow`` against ``library build``, side by side.

    python tools/bench_grow.py [--cells 8] [--shard-size 4] [--max-cycles 10] [--perturbations 1] [--cycles 4]
                               [--cases straight_tail_down,gentle_outward,side_up,sharp_head_up] [--spec SPEC]

Builds a sample of ``--cells`` cells of the spec (``sweep.sample``, the spec's own optimizer and
step), then grows that library from the named cases of ``scenes/cases/grow.yaml`` (their swims cut
to ``--max-cycles`` cycles) with ``--perturbations`` variants each, ``--cycles`` searched cycles per
grown cell and shards of ``--shard-size``, in this process. Prints, for each, the wall time, the
entries it added and the seconds per entry; for the grow also its two steps apart (collecting:
the adaptive controller's swims; searching: the grown cells, as a build searches its cells).
"""
from __future__ import annotations

import shutil
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from bench_library import sample_options, sample_spec  # noqa: E402 - this folder, a script's first path
from controllers.build import build_library  # noqa: E402
from controllers.grow import grow_library, load_job  # noqa: E402
from controllers.library import load_library  # noqa: E402


def main() -> None:
    ap = sample_options(__doc__)
    ap.add_argument("--cases", default="straight_tail_down,gentle_outward,side_up,sharp_head_up")
    ap.add_argument("--max-cycles", type=int, default=10)
    ap.add_argument("--perturbations", type=int, default=1)
    ap.add_argument("--cycles", type=int, default=4)
    args = ap.parse_args()
    spec = sample_spec(args)
    tmp = Path(tempfile.mkdtemp())
    try:
        names = args.cases.split(",")
        shipped = yaml.safe_load((ROOT / "scenes" / "cases" / "grow.yaml").read_text())
        cases = [c | {"scene": str(ROOT / "scenes" / "cases" / c["scene"])} for c in shipped["cases"] if c["name"] in names]
        (tmp / "cases.yaml").write_text(yaml.safe_dump({"cases": cases}))
        print(f"build: {args.cells} cells of {args.spec}, shards of {args.shard_size}, optimizer "
              f"{spec.base.get('optimizer', {})}, {spec.probe_scene().planner.max_cycles} cycles a cell")
        t = time.perf_counter()
        build_library(spec, tmp / "lib.npz")
        build_s = time.perf_counter() - t
        built = load_library(tmp / "lib.npz").n_entries
        print(f"grow: cases {', '.join(names)} ({args.max_cycles} cycles each), {args.perturbations} perturbations, "
              f"{args.cycles} cycles a grown cell, shards of {args.shard_size}", flush=True)
        job = load_job(tmp / "lib.npz", tmp / "cases.yaml", perturbations=args.perturbations, cycles=args.cycles,
                       shard_size=args.shard_size, overrides=[f"planner.max_cycles={args.max_cycles}"])
        marks = {}
        t = time.perf_counter()
        result = grow_library(job, tmp / "grown.npz",
                              progress=lambda event, info: marks.setdefault(event, time.perf_counter()))
        grow_s = time.perf_counter() - t
        collect_s = marks["search_start"] - t
        grown = load_library(tmp / "grown.npz").n_entries - built
        swims = len(job.cases.cases) * (1 + args.perturbations)
        print(f"{'':>10} {'wall s':>8} {'entries':>8} {'s/entry':>8}")
        print(f"{'build':>10} {build_s:>8.1f} {built:>8} {build_s / built:>8.3f}")
        print(f"{'grow':>10} {grow_s:>8.1f} {grown:>8} {grow_s / max(grown, 1):>8.3f}   "
              f"({result['cells']} cells collected from {swims} swims)")
        print(f"{'  collect':>10} {collect_s:>8.1f} {'':>8} {collect_s / max(grown, 1):>8.3f}")
        print(f"{'  search':>10} {grow_s - collect_s:>8.1f} {'':>8} {(grow_s - collect_s) / max(grown, 1):>8.3f}")
        print(f"grow / build per entry: {grow_s / max(grown, 1) / (build_s / built):.2f}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
