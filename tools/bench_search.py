"""One paper-sized cycle search (500 MGG steps x 40 children x 60 steps), timed.

    python tools/bench_search.py [--families 1 25] [--modes eager baseline compiled native] [--lookahead 8]
                                 [--baseline REV]

Searches the first cycle of scenes/paper_sharp.yaml with the planner's own evaluation and
prints wall time, rollouts (one agent, one cycle) per second and agent-steps per second, for
each families setting, eager, torch.compile'd (``compiled``), with the C step (``native``,
torchagent/native.py: what the planner uses on a CPU), and with the toolkit as it was at the git
revision ``--baseline`` (``baseline``; by default the last commit before the C step: its compiled
step and one MGG round per batch, measured the same way by tools/baseline.py in a temporary
worktree and a subprocess; ``x base`` is measured side by side in this run). ``look`` is the MGG
lookahead (rounds per batch at most; the same search exactly), ``batches`` the rollout batches
the search took, ``GA %`` the share of the wall time in the optimiser's ask and tell (the rest is
the evaluation: rollouts and penalties). Compile time is reported apart, from a warm-up search
(seed 1).
"""
from __future__ import annotations

import argparse
import sys
from contextlib import nullcontext
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from torchagent.config import load_scene  # noqa: E402
from torchagent.scene import build_world  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
from baseline import add_baseline_argument, checkout, measure_at, measure_search  # noqa: E402

SCENE = ROOT / "scenes" / "paper_sharp.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--families", type=int, nargs="+", default=[1, 25])
    ap.add_argument("--modes", nargs="+", default=["eager", "baseline", "compiled", "native"],
                    choices=["eager", "baseline", "compiled", "native"])
    ap.add_argument("--lookahead", type=int, default=8,
                    help="MGG rounds per batch at most for eager and compiled (baseline: 1, as before the C step)")
    add_baseline_argument(ap)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    world = build_world(load_scene(SCENE), device=args.device)
    N = world.sim.steps_per_cycle
    print(f"one cycle search, paper settings (population 50, children 40, 500 MGG steps), {N} steps per rollout, "
          f"{world.scene.sim.dtype}, device {args.device}, {torch.get_num_threads()} threads")
    with checkout(args.baseline) if "baseline" in args.modes else nullcontext() as tree:
        if tree is not None:
            print(f"baseline: {args.baseline} (a worktree at {tree})")
        print(f"{'families':>8} {'mode':9} {'look':>4} {'batches':>7} {'wall s':>8} {'x base':>7} {'rollouts':>9} "
              f"{'rollouts/s':>11} {'agent-steps/s':>14} {'GA %':>5} {'best E':>8} {'warm-up s':>9}")
        for fam in args.families:
            base = None
            for mode in args.modes:
                if mode == "baseline":  # that revision's own MGG: one round per batch
                    look = 1
                    row = measure_at(tree, "measure_search", scene=str(tree / SCENE.relative_to(ROOT)),
                                     device=args.device, families=fam, backend=args.baseline_backend,
                                     lookahead=None)
                    base = row["wall"]
                else:
                    look = args.lookahead
                    row = measure_search(str(SCENE), args.device, fam, mode, look, world=world)
                wall, n = row["wall"], row["rollouts"]
                ratio = f"{base / wall:.2f}" if base and mode in ("compiled", "native") else ""
                warm = "" if row["warm"] is None else f"{row['warm']:.1f}"
                print(f"{fam:>8} {mode:9} {look:>4} {row['batches']:>7} {wall:>8.2f} {ratio:>7} {n:>9} "
                      f"{n / wall:>11,.0f} {n * N / wall:>14,.0f} {100 * row['ga_share']:>5.1f} "
                      f"{row['best']:>8.4f} {warm:>9}", flush=True)


if __name__ == "__main__":
    main()
