"""The CPU time an agent-step of the C step's rollout takes on one thread (the thread's own CPU
clock), for this tree and others side by side in one run.

    python tools/step_cpu.py [--batches 40 320 1000] [--dtypes float32 float64] [--rollouts 16000]
                             [--rev f1f7498 ...] [--scene scenes/paper_sharp.yaml]

Wall-clock figures on a shared machine move with what the neighbours do (a KVM guest lost 18% of
its time to steal in one run of these benchmarks); a thread's CPU clock does not count the time
the hypervisor took. For each tree, dtype and batch it runs, in a fresh process with torch on one
thread (so the C step runs on the calling thread), one cycle of random strokes rolled out
``--rollouts / batch`` times in each of five blocks, and prints the best block's CPU time per
agent-step, the rollout's torch work around the C call included. ``--rev`` adds the toolkit at
another revision (a temporary worktree, tools/baseline.py's ``checkout``). Set
``TORCHAGENT_MARCH=x86-64-v3`` (and ``ATEN_CPU_CAPABILITY=avx2``) to time the AVX2 code.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))

INNER = """
import sys, time, torch
sys.path.insert(0, sys.argv[1])
torch.set_num_threads(1)
from torchagent.config import load_scene
from torchagent.rollout import Current, SimParams, make_step, rollout
from torchagent.scene import build_world
scene = load_scene(sys.argv[2])
world = build_world(scene, dtype=sys.argv[3])
B, n, m = int(sys.argv[4]), int(sys.argv[5]), world.model
step = make_step(m, world.water, scene.sim.integrator, scene.sim.dt, backend="native")
gen = torch.Generator().manual_seed(0)
strokes = (torch.rand(B, 1, m.n_groups, 2, generator=gen) - 0.5).to(m.dtype)
strokes[..., 1] = 0.2 + 0.6 * torch.rand(B, 1, m.n_groups, generator=gen).to(m.dtype)  # b inside (0, 1)
start, still = world.start(B), Current.constant(torch.zeros(3, dtype=m.dtype))
sim = SimParams.of(scene.sim)
rollout(m, world.water, strokes, start, still, sim=sim, step_fn=step, record=False)
best = float("inf")
for _ in range(5):
    t = time.thread_time()
    for _ in range(n):
        rollout(m, world.water, strokes, start, still, sim=sim, step_fn=step, record=False)
    best = min(best, time.thread_time() - t)
print(best / (B * n * scene.sim.steps_per_cycle))
"""


def cpu_seconds(tree: Path, scene: Path, dtype: str, batch: int, rollouts: int) -> float:
    """The CPU seconds an agent-step, best of five blocks of ``rollouts`` rollouts."""
    out = subprocess.run([sys.executable, "-c", INNER, str(tree), str(scene), dtype, str(batch), str(rollouts)],
                         capture_output=True, text=True, check=True, cwd=tree).stdout
    return float(out.split()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[40, 320, 1000])
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    ap.add_argument("--rollouts", type=int, default=16000, help="agents a block rolls out (a cycle each), per batch")
    ap.add_argument("--rev", nargs="*", default=[], help="other revisions to count beside this tree")
    ap.add_argument("--scene", type=Path, default=ROOT / "scenes" / "paper_sharp.yaml")
    args = ap.parse_args()
    from contextlib import ExitStack

    from baseline import checkout
    with ExitStack() as stack:
        trees = [("this tree", ROOT)] + [(rev, stack.enter_context(checkout(rev))) for rev in args.rev]
        table(trees, args)


def table(trees, args) -> None:
    """The counts, a row per dtype and batch, a column per tree."""
    print(f"target {os.environ.get('TORCHAGENT_MARCH', 'native')}, one thread, {args.scene.name}; "
          "CPU microseconds an agent-step (a thread's own clock, best of 5 blocks)")
    print(f"{'dtype':8s} {'batch':>6s} " + " ".join(f"{name:>12s}" for name, _ in trees) + "  ratios")
    for dtype in args.dtypes:
        for batch in args.batches:
            n = max(1, args.rollouts // batch)
            per = [1e6 * cpu_seconds(tree, args.scene, dtype, batch, n) for _, tree in trees]
            ratios = " ".join(f"x {p / per[0]:.2f}" for p in per[1:])
            print(f"{dtype:8s} {batch:6d} " + " ".join(f"{p:12.2f}" for p in per) + f"  {ratios}")


if __name__ == "__main__":
    main()
