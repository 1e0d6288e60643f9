"""Distance per cycle of the default agent under the full symmetric stroke, in body lengths.

    python tools/stroke_distance.py [--cycles 5] [--b 0.2 0.28 0.5 0.8]

Every actuated group swings by a = pi/6 (the largest the paper allows) with the same b;
the agent starts at rest in still water. Prints each cycle's advance along the axis.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from torchagent.config import load_scene  # noqa: E402
from torchagent.rollout import rollout  # noqa: E402
from torchagent.scene import build_world  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=5)
    ap.add_argument("--b", type=float, nargs="+", default=[0.2, 0.28, 0.5, 0.8])
    args = ap.parse_args()
    world = build_world(load_scene(ROOT / "scenes" / "straight.yaml"), dtype="float64")
    m, N = world.model, world.sim.steps_per_cycle
    B = len(args.b)
    s = torch.empty(B, args.cycles, m.n_groups, 2, dtype=torch.float64)
    s[..., 0] = math.pi / 6
    s[..., 1] = torch.tensor(args.b, dtype=torch.float64)[:, None, None]
    tr = rollout(m, world.water, s, world.start(B), world.current, sim=world.sim)
    x = tr.x[:, ::N, 0]  # the straight scene's path (and the agent's axis) runs along +x
    print(f"body length {m.body_length:.3f} m (rim diameter), cycle {N * world.sim.dt:.2f} s")
    print("b     " + " ".join(f"cycle {c + 1:>2}" for c in range(args.cycles)) + "   (body lengths per cycle)")
    for i, b in enumerate(args.b):
        d = (x[i, 1:] - x[i, :-1]) / m.body_length
        print(f"{b:<5} " + " ".join(f"{float(v):>8.3f}" for v in d))


if __name__ == "__main__":
    main()
