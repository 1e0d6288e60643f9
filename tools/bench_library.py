"""Library build rate: the in-process engine against Ray with local workers, side by side.

    python tools/bench_library.py [--cells 8] [--shard-size 4] [--workers 2] [--spec SPEC]

Builds the same sample of the spec's cells (``sweep.sample``) with ``--engine local`` and with
``--engine ray`` on a local Ray instance of ``--workers`` CPUs (one CPU per task), and prints
cycle searches and entries per hour for each, and the ratio. Making the step is part of the
cost (on a CPU the C step, built once per machine and kept in ``~/.cache/torchagent``; elsewhere
each Ray task torch.compiles its own, helped by torch's on-disk cache).
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controllers.build import build_library  # noqa: E402
from controllers.library import load_library  # noqa: E402
from controllers.sweep import load_spec  # noqa: E402


def sample_options(doc: str) -> argparse.ArgumentParser:
    """The options of a benchmark on a sample of a spec's cells: ``--spec``, ``--cells``, ``--shard-size``."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--spec", default=str(ROOT / "scenes" / "library" / "jellyfish.yaml"))
    ap.add_argument("--cells", type=int, default=8)
    ap.add_argument("--shard-size", type=int, default=4)
    return ap


def sample_spec(args):
    """The spec of ``sample_options``' arguments: ``--cells`` of its cells, in shards of ``--shard-size``."""
    return load_spec(args.spec, [f"sweep.sample={args.cells}", f"sweep.shard_size={args.shard_size}"])


def main() -> None:
    ap = sample_options(__doc__)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    spec = sample_spec(args)
    print(f"{args.cells} cells of {args.spec}, shards of {args.shard_size}; optimizer "
          f"{spec.base.get('optimizer', {})}")
    print(f"{'engine':>14} {'wall s':>8} {'cycle searches':>15} {'searches/h':>11} {'entries/h':>10}")
    rates = {}
    tmp = Path(tempfile.mkdtemp())
    try:
        for engine in ("local", "ray"):
            if engine == "ray":
                import ray

                ray.init(num_cpus=args.workers, include_dashboard=False, log_to_driver=False)
            out = tmp / f"{engine}.npz"
            t = time.perf_counter()
            build_library(spec, out, engine=engine)
            wall = time.perf_counter() - t
            if engine == "ray":
                ray.shutdown()
            n = load_library(out).n_entries  # one entry per cycle search
            rates[engine] = n / wall * 3600
            name = engine if engine == "local" else f"ray x{args.workers}"
            print(f"{name:>14} {wall:>8.1f} {n:>15} {rates[engine]:>11,.0f} {rates[engine]:>10,.0f}", flush=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"ray / local: {rates['ray'] / rates['local']:.2f}")


if __name__ == "__main__":
    main()
