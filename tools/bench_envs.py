"""The Gymnasium vector environment's cost: env steps a second (one step = one stroke cycle of every
env) beside the raw rollout of the same batch with the same step, for each ``--envs`` and
``--backends``, in one run on this CPU.

    python tools/bench_envs.py [--scene straight] [--envs 1 64 1024] [--backends auto eager]
        [--reps 5] [--observe context] [--randomize FILE]

Each row times ``--reps`` env steps (random actions, drawn beforehand) and as many rollouts of
one cycle of the same batch from the env's own states (``torchagent.rollout.rollout``, the env's
step, ``record=False``, the scene's current), alternated so that a busy machine slows both
alike, after two steps of each to warm up; the figures are the medians. ``overhead`` is the env
step's time over the rollout's, less one: what the wrapper costs (the closest-point searches of
the cycle's start and end, eq. (13), the context, autoresets, the arrays handed back). The
target is at most 10% at 1,024 envs with the default observation.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from torchagent.envs import SwimVectorEnv  # noqa: E402
from torchagent.native import _cpu_name  # noqa: E402
from torchagent.rollout import rollout  # noqa: E402


def measure(scene: str, num_envs: int, backend: str, reps: int, observe: str, randomize) -> dict:
    env = SwimVectorEnv(scene, num_envs, backend=backend, observe=observe, randomize=randomize)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (reps + 2, num_envs, 2 * env.K))
    strokes = env.scale.strokes(actions[0]).view(num_envs, 1, env.K, 2)

    def raw() -> None:
        rollout(env.true_model, env.water, strokes, env.state, env.truth.current, sim=env.sim,
                step_fn=env.step_fn, record=False)

    t_env, t_raw = [], []
    for i in range(reps + 2):
        t = time.perf_counter()
        env.step(actions[i])
        t_env.append(time.perf_counter() - t)
        t = time.perf_counter()
        raw()
        t_raw.append(time.perf_counter() - t)
    e, r = statistics.median(t_env[2:]), statistics.median(t_raw[2:])
    return {"backend": backend, "envs": num_envs, "env_steps": 1 / e, "raw": 1 / r, "overhead": e / r - 1}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="straight")
    ap.add_argument("--envs", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--backends", nargs="+", default=["auto", "eager"])
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--observe", default="context")
    ap.add_argument("--randomize", default=None, help="a randomize YAML file (default: none)")
    args = ap.parse_args()
    print(f"CPU: {_cpu_name()}; torch threads {torch.get_num_threads()}; scene {args.scene}; observe {args.observe}; "
          f"randomize {args.randomize or 'none'}")
    print(f"{'backend':>8} {'envs':>6} {'env steps/s':>12} {'agent-cycles/s':>15} {'raw rollouts/s':>15} "
          f"{'overhead':>9}")
    for backend in args.backends:
        for n in args.envs:
            row = measure(args.scene, n, backend, args.reps, args.observe, args.randomize)
            print(f"{row['backend']:>8} {n:>6} {row['env_steps']:>12.2f} {row['env_steps'] * n:>15.0f} "
                  f"{row['raw']:>15.2f} {100 * row['overhead']:>8.1f}%", flush=True)


if __name__ == "__main__":
    main()
