"""Path-following quality on every shipped scene: the table in docs/benchmarks/planner.md ("Path following").

    python tools/quality_table.py [--set optimizer.mgg.families=25] [--out runs/quality]

Plans each scene on its own (so every wall time is that scene's), with the scene's own
optimizer settings (the paper's GA settings) unless --set overrides them, and prints a
Markdown table: scene, reached, cycles, mean and max distance to the path in body lengths,
wall time. The run files are kept in --out for `torchagent report` / `play`.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controllers.planner import plan  # noqa: E402
from torchagent.config import BACKEND_NAMES, load_scene  # noqa: E402
from torchagent.runfile import save_run  # noqa: E402
from torchagent.scene import build_world  # noqa: E402

SCENES = ["straight", "paper_gentle", "paper_sharp", "climb", "cross_current"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=str(ROOT / "runs" / "quality"))
    ap.add_argument("--scenes", nargs="+", default=SCENES)
    ap.add_argument("--backend", default=None, choices=BACKEND_NAMES, help="default: the scene's sim.backend")
    ap.add_argument("--no-compile", dest="backend", action="store_const", const="eager", help="--backend eager")
    ap.add_argument("--together", action="store_true",
                    help="plan all scenes in one batch (one search batch for all; the wall time is the batch's)")
    args = ap.parse_args()
    backend = args.backend
    rows = []
    if args.together:
        scenes = [load_scene(ROOT / "scenes" / f"{name}.yaml", args.overrides) for name in args.scenes]
        t = time.perf_counter()
        runs = plan([build_world(s) for s in scenes], backend=backend, background=False).runs
        wall = time.perf_counter() - t
        for name, run in zip(args.scenes, runs):
            save_run(Path(args.out) / f"{name}.npz", run)
            bl = run["body_length"]
            rows.append((name, "yes" if run["reached"] else "NO", len(run["penalty"]), run["distance"].mean() / bl,
                         run["distance"].max() / bl, wall))
        scene = scenes[0]
        print(f"all {len(scenes)} scenes planned together in one batch: {wall:.0f} s", file=sys.stderr)
    for name in ([] if args.together else args.scenes):
        scene = load_scene(ROOT / "scenes" / f"{name}.yaml", args.overrides)
        world = build_world(scene)
        t = time.perf_counter()
        run = plan(world, backend=backend, background=False).runs[0]
        wall = time.perf_counter() - t
        save_run(Path(args.out) / f"{name}.npz", run)
        bl = run["body_length"]
        rows.append((name, "yes" if run["reached"] else "NO", len(run["penalty"]), run["distance"].mean() / bl,
                     run["distance"].max() / bl, wall))
        print(f"{name}: done in {wall:.0f} s", file=sys.stderr, flush=True)
    o = scene.optimizer.mgg
    print(f"\nsettings: method {scene.optimizer.method}, population {o.population}, children {o.children}, "
          f"MGG steps {o.generations}, families {o.families}; overrides: {' '.join(args.overrides) or 'none'}\n")
    print("| scene | reached | cycles | mean distance (BL) | max distance (BL) | wall time (s) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.3f} | {r[4]:.3f} | {r[5]:.0f} |")


if __name__ == "__main__":
    main()
