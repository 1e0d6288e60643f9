"""The adaptive controller's cost per cycle: lookup alone, and the whole choice (sensing, lookup,
verification, as the controller records it in ``controller_ms``) for batches of agents, eager
and with the controller's default step (``native``: the C step on a CPU; ``torch.compile``
elsewhere), in one run.

    python tools/bench_adaptive.py [--library LIB] [--batches 1 6 10] [--cycles 8] [--no-compile]
        [--configs filter:1 filter:1:0 filter:0:0 last-cycle:0:0 filter:1:1000:2]

Every agent swims ``scenes/long_straight.yaml`` in a 3 cm/s side current with the adaptive
controller (defaults: k = 5, runners-up, spin weight 1), for each ``--configs`` entry
``ESTIMATOR:ROBUST[:FALLBACK[:HORIZON]]`` side by side (``filter:1`` the default, escalation on;
``filter:1:0`` the same without escalation; ``filter:1:1000:2`` the default over a horizon of two
cycles; ``last-cycle:0:0`` the current alone from the last
cycle, no filter), in the scene's observation noise (position 1 cm, velocity
3 mm/s, heading 2 degrees, spin 0.01 rad/s). The figure per batch is the median time
of one ``choose`` call over the cycles after the first two (the first compiles, the second
senses for the first time) that did not escalate (the time target counts those; the
count of escalated cycles is printed), and that divided by the batch (the time per agent). Lookup alone is
the median of 200 ``LibraryIndex.query`` calls.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controllers.adaptive import AdaptiveConfig, AdaptiveController  # noqa: E402
from controllers.library import SHIPPED, load_library  # noqa: E402
from controllers.lookup import LibraryIndex  # noqa: E402
from controllers.swim import swim  # noqa: E402
from torchagent.config import load_scene  # noqa: E402
from torchagent.scene import build_world  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--library", default=str(SHIPPED))
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 6, 10])
    ap.add_argument("--cycles", type=int, default=8)
    ap.add_argument("--no-compile", action="store_true", help="eager only")
    ap.add_argument("--no-eager", action="store_true", help="the controller's default step only")
    ap.add_argument("--configs", nargs="+", default=["filter:1", "filter:1:0", "filter:0:0", "last-cycle:0:0"],
                    help="ESTIMATOR:ROBUST[:FALLBACK[:HORIZON]] settings to time side by side")
    args = ap.parse_args()
    lib = load_library(args.library)
    print(f"{lib.source}: {lib.n_entries} entries; torch {torch.__version__}, {torch.get_num_threads()} threads")
    index = LibraryIndex(lib)
    gen = torch.Generator().manual_seed(0)
    print(f"lookup, {len(index)} keys (symmetric images included), k = 5:")
    for B in args.batches:
        q = torch.tensor(lib["context"][:B]) + 0.1 * torch.randn(B, lib["context"].shape[1], generator=gen)
        times = []
        for _ in range(200):
            t = time.perf_counter()
            index.query(q, 5)
            times.append(time.perf_counter() - t)
        print(f"  batch {B:3d}: {statistics.median(times) * 1e3:7.2f} ms a query")
    scene = load_scene(ROOT / "scenes" / "long_straight.yaml", [
        "water.current=[0, 0.03, 0]", "observation_noise={position: 0.01, velocity: 0.003, heading: 2, spin: 0.01}"])
    print(f"choose (belief + lookup + verification), median over cycles 3-{args.cycles}:")
    for setting in args.configs:
        estimator, robust, *rest = setting.split(":")
        named = dict(zip(("fallback", "horizon"), map(int, rest)))  # the defaults where not given
        cfg = AdaptiveConfig(estimator=estimator, robust=int(robust), **named)
        for backend in (["eager"] if args.no_compile else ["auto"] if args.no_eager else ["eager", "auto"]):
            for B in args.batches:
                worlds = [build_world(scene) for _ in range(B)]
                ctrl = AdaptiveController(worlds, lib, config=cfg, backend=backend)
                run = swim(worlds, ctrl, max_cycles=args.cycles).runs[0]
                calls = [ms * B / 1e3 for ms in run["controller_ms"]]  # each agent's share is the call over B
                escalated = run["escalated"] if "escalated" in run else [0] * len(calls)
                calm = [c for c, e in zip(calls[2:], escalated[2:]) if e == 0] or calls[2:]
                med = statistics.median(calm) * 1e3  # the cycles that did not escalate
                rollouts = [r for r, e in zip(run["rollouts"], escalated) if e == 0] or list(run["rollouts"])
                kind = ctrl.verify_step.made_with
                print(f"  {setting:13} {kind:13} batch {B:3d}: first call {calls[0]:7.1f} s, "
                      f"then {med:7.1f} ms a call, {med / B:6.1f} ms an agent, "
                      f"{rollouts[-1]:.0f} rollouts an agent; escalated {int(sum(escalated))} of {len(calls)} cycles")


if __name__ == "__main__":
    main()
