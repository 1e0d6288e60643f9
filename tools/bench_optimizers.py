"""MGG GA against CMA-ES on the same cycle searches: penalty reached against rollouts spent.

    python tools/bench_optimizers.py [--seeds 5] [--families 10]

Two cycle problems from the default agent: the start of scenes/straight.yaml, and the start
of scenes/paper_sharp.yaml with the agent turned 30 degrees off the path's tangent (it must
turn back). Each optimiser runs --seeds independent searches at once (one batched problem per
seed) with the paper's budget (50 + 500 x 40 rollouts). Prints best / median / worst of the
seeds' best penalty at several budgets.
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import replace
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controllers.base import minimize  # noqa: E402
from controllers.cycle import Windows, cycle_problem  # noqa: E402
from controllers.search import cycle_evaluator, make_optimizer  # noqa: E402
from torchagent import quaternion as quat  # noqa: E402
from torchagent.config import load_scene  # noqa: E402
from torchagent.path import CubicPath  # noqa: E402
from torchagent.rollout import State, step_for  # noqa: E402
from torchagent.scene import build_world  # noqa: E402


def problem(name: str, turn_deg: float):
    world = build_world(load_scene(ROOT / "scenes" / f"{name}.yaml"))
    st = world.start(1)
    if turn_deg:
        rq = quat.from_axis_angle(torch.tensor([[0.0, 0.0, 1.0]]), torch.tensor([-math.radians(turn_deg)]))
        st = State(st.x, quat.multiply(rq.to(st.q.dtype), st.q), st.P, st.L)
    return world, st


def run(world, st, method: str, seeds: int, families: int, step):
    m, sim, scene = world.model, world.sim, world.scene
    o = scene.optimizer  # CMA-ES gets the GA's budget (population + 500 x 40 rollouts) in generations of 40
    ocfg = replace(o, method=method, mgg=replace(o.mgg, families=families),
                   cmaes=replace(o.cmaes, population=o.mgg.children, generations=-(-o.mgg.rollouts // o.mgg.children)))
    path = CubicPath(world.path_tensor()[None].expand(seeds, 4, 3))
    S = State(*(t.expand(seeds, -1).contiguous() for t in st.astuple()))
    prob = cycle_problem(path, S, torch.zeros(seeds, dtype=m.dtype), Windows.for_paths(path, m.body_length))
    opt = make_optimizer(ocfg, m.n_groups, seeds, torch.Generator().manual_seed(0), dtype=m.dtype, device=m.device)
    evaluate = cycle_evaluator(m, world.water, sim, prob, S, world.current, step_fn=step,
                               weights=scene.planner.weights, band=scene.planner.return_band * m.body_length)
    curve = []  # (evaluations per seed, best [seeds])
    minimize(opt, evaluate, progress=lambda o: curve.append((o.evaluations // seeds, o.best_penalty.clone())), step=step)
    return curve


def at(curve, budget):
    best = None
    for evals, b in curve:
        if evals <= budget:
            best = b
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--families", type=int, default=10, help="MGG families evaluated per batch")
    args = ap.parse_args()
    budgets = [1000, 2000, 5000, 10000, 20050]
    for name, turn in (("straight", 0.0), ("paper_sharp", 30.0)):
        world, st = problem(name, turn)
        step = step_for(world.model, world.water, world.sim, world.scene.sim.backend, args.seeds * args.families * 40)
        print(f"\n{name}{f', turned {turn:g} deg off the tangent' if turn else ''}: best / median / worst of "
              f"{args.seeds} seeds' best penalty")
        print(f"{'rollouts':>9} " + " ".join(f"{m:>26}" for m in ("mgg", "cmaes")))
        curves = {m: run(world, st, m, args.seeds, args.families, step) for m in ("mgg", "cmaes")}
        for b in budgets:
            cells = []
            for m in ("mgg", "cmaes"):
                v = at(curves[m], b)
                cells.append("-" if v is None else f"{float(v.min()):.4f} / {float(v.median()):.4f} / {float(v.max()):.4f}")
            print(f"{b:>9} " + " ".join(f"{c:>26}" for c in cells), flush=True)


if __name__ == "__main__":
    main()
