"""One paper-sized cycle search (500 MGG steps x 40 children x 60 steps), timed.

    python tools/bench_search.py [--families 1 25] [--modes eager baseline compiled native] [--lookahead 8]

Searches the first cycle of scenes/paper_sharp.yaml with the planner's own evaluation and
prints wall time, rollouts (one agent, one cycle) per second and agent-steps per second, for
each families setting, eager, torch.compile'd (``compiled``), with the C step (``native``,
torchagent/native.py: what the planner uses on a CPU), and with the compiled step as it was
before issue #9 (``baseline``: tools/baseline_step.py, one MGG round per batch; ``x base`` is
measured side by side in this run). ``look`` is the MGG lookahead (rounds per batch at most; the same
search exactly), ``batches`` the rollout batches the search took, ``GA %`` the share of the
wall time in the optimiser's ask and tell (the rest is the evaluation: rollouts and
penalties). Compile time is reported apart, from a warm-up search (seed 1).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controllers.base import minimize  # noqa: E402
from controllers.cycle import Windows, cycle_problem  # noqa: E402
from controllers.search import cycle_evaluator, make_optimizer, search_batch  # noqa: E402
from torchagent.config import load_scene  # noqa: E402
from torchagent.path import CubicPath  # noqa: E402
from torchagent.rollout import make_step, pick_unroll  # noqa: E402
from torchagent.scene import build_world  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
from baseline_step import make_baseline_step  # noqa: E402


def search(world, families: int, backend: str, seed: int = 0, step_fn=None, make=make_step,
           lookahead: int = 8):
    scene = world.scene
    from dataclasses import replace
    ocfg = replace(scene.optimizer, mgg=replace(scene.optimizer.mgg, families=families, lookahead=lookahead))
    m, sim = world.model, world.sim
    path = CubicPath(world.path_tensor()[None])
    st = world.start(1)
    prob = cycle_problem(path, st, torch.zeros(1, dtype=m.dtype), Windows.for_paths(path, m.body_length))
    opt = make_optimizer(ocfg, m.n_groups, 1, torch.Generator().manual_seed(seed), dtype=m.dtype, device=m.device)
    step = step_fn or make(m, world.water, sim.integrator, sim.dt, backend=backend,
                           unroll=pick_unroll(sim.steps_per_cycle, search_batch(ocfg, 1)) if backend != "eager" else 1)
    evaluate = cycle_evaluator(m, world.water, sim, prob, st, world.current, step_fn=step,
                               weights=scene.planner.weights, band=scene.planner.return_band * m.body_length)
    spent = [0, 0.0]  # batches, seconds in rollouts

    def timed(genes, run):
        t0 = time.perf_counter()
        penalty = evaluate(genes, run)
        spent[0], spent[1] = spent[0] + 1, spent[1] + time.perf_counter() - t0
        return penalty

    t = time.perf_counter()
    minimize(opt, timed, step=step)  # as the planner's SearchController
    wall = time.perf_counter() - t
    opt.batches, opt.ga_share = spent[0], (wall - spent[1]) / wall
    return opt, opt.evaluations, step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--families", type=int, nargs="+", default=[1, 25])
    ap.add_argument("--modes", nargs="+", default=["eager", "baseline", "compiled", "native"],
                    choices=["eager", "baseline", "compiled", "native"])
    ap.add_argument("--lookahead", type=int, default=8,
                    help="MGG rounds per batch at most for eager and compiled (baseline: 1, as before issue #9)")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    world = build_world(load_scene(ROOT / "scenes" / "paper_sharp.yaml"), device=args.device)
    N = world.sim.steps_per_cycle
    print(f"one cycle search, paper settings (population 50, children 40, 500 MGG steps), {N} steps per rollout, "
          f"{world.scene.sim.dtype}, device {args.device}, {torch.get_num_threads()} threads")
    print(f"{'families':>8} {'mode':9} {'look':>4} {'batches':>7} {'wall s':>8} {'x base':>7} {'rollouts':>9} "
          f"{'rollouts/s':>11} {'agent-steps/s':>14} {'GA %':>5} {'best E':>8} {'warm-up s':>9}")
    for fam in args.families:
        base = None
        for mode in args.modes:
            warm = ""
            step = None
            make = make_baseline_step if mode == "baseline" else make_step
            look = 1 if mode == "baseline" else args.lookahead
            comp = {"eager": "eager", "baseline": "compiled", "compiled": "compiled", "native": "native"}[mode]
            if mode != "eager":
                t = time.perf_counter()
                _, _, step = search(world, fam, comp, seed=1, make=make, lookahead=look)
                warm = f"{time.perf_counter() - t:.1f}"
            t = time.perf_counter()
            opt, n, _ = search(world, fam, comp, step_fn=step, make=make, lookahead=look)
            wall = time.perf_counter() - t
            batches = opt.batches
            if mode == "baseline":
                base = wall
            ratio = f"{base / wall:.2f}" if base and mode in ("compiled", "native") else ""
            print(f"{fam:>8} {mode:9} {look:>4} {batches:>7} {wall:>8.2f} {ratio:>7} {n:>9} {n / wall:>11,.0f} "
                  f"{n * N / wall:>14,.0f} {100 * opt.ga_share:>5.1f} "
                  f"{float(opt.best_penalty[0]):>8.4f} {warm:>9}", flush=True)


if __name__ == "__main__":
    main()
