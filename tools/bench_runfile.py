"""Run-file cost per cycle as a swim grows: the checkpoint (append the cycle, write the file) and
the live player's update, each against rebuilding the whole run every cycle, as both did before.

    python tools/bench_runfile.py [--cycles 5 50 500] [--repeat 3] [--dir DIR]

One scene's run (scenes/straight.yaml: 60 steps a cycle, 8 groups) grows to the largest of
``--cycles``. Its samples are random (as incompressible as a real run's float64 samples; the
costs depend on the counts, not the values), with a search history of 40 entries and a rollout
count per cycle, as a planned run holds. Every cycle is appended and checkpointed
(:class:`torchagent.runlog.GrowingRun`: ``append`` + ``write``, the file durable, fsync
included); ``new`` is the median over the ``--repeat`` cycles up to each of ``--cycles``. ``old``
is today's full rebuild at that cycle, timed in the same process: ``swim_fields`` over every
cycle so far (the closest-point pass over the whole trajectory) and ``save_run`` (the whole file
compressed again), best of ``--repeat``. The live player's update is the same contrast without the
file: ``Run(fields(copy=False))`` + ``Playback.extend`` against ``swim_fields`` +
``Playback.set_run``. ``x old`` is old / new; ``/ at first`` is new against new at the first of
``--cycles`` (1 = flat).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from torchagent.config import load_scene  # noqa: E402
from torchagent.runfile import Run, save_run, swim_fields  # noqa: E402
from torchagent.runlog import GrowingRun  # noqa: E402
from torchagent.scene import build_world  # noqa: E402
from torchagent.viz.frames import Playback  # noqa: E402

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "straight.yaml"
HISTORY = 40


def make_cycles(world, n: int, seed: int = 0) -> list[tuple]:
    """``n`` cycles as the swim appends them: (traj, strokes, penalty, record)."""
    g = torch.Generator().manual_seed(seed)
    N, G, dt = world.sim.steps_per_cycle, world.model.n_groups, world.dtype
    last = {k: torch.zeros(1, d, dtype=dt) for k, d in (("x", 3), ("q", 4), ("P", 3), ("L", 3), ("phi", G),
                                                       ("current", 3))}
    cycles = []
    for c in range(n):
        traj = {k: torch.cat([v, v + 0.01 * torch.randn(N, v.shape[1], generator=g, dtype=dt).cumsum(0)])
                for k, v in last.items()}
        traj["time"] = torch.arange(c * N, (c + 1) * N + 1, dtype=dt) * world.sim.dt
        last = {k: v[-1:] for k, v in traj.items() if k != "time"}
        record = {"history": np.sort(np.random.default_rng(c).random(HISTORY))[::-1].copy(), "rollouts": np.array(40.0)}
        cycles.append((traj, np.random.default_rng(c).random((G, 2)), float(c), record))
    return cycles


def rebuild(world, cycles: list[tuple]) -> dict:
    """Today's full rebuild of the run of ``cycles``."""
    record = {key: [c[3][key] for c in cycles] for key in cycles[0][3]}
    return swim_fields(world, [c[0] for c in cycles], [c[1] for c in cycles], [c[2] for c in cycles], record,
                       reached=False, interrupted=True)


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) * 1e3


def measure(world, cycles: list[tuple], marks: list[int], repeat: int, folder: Path) -> dict:
    """Per mark: (checkpoint new, old, live new, old) in ms."""
    run, live = GrowingRun(world), GrowingRun(world)
    pb = pb_old = None
    new_ck, new_live, out = [], [], {}
    for c, cycle in enumerate(cycles, 1):
        new_ck.append(timed(lambda: (run.append(*cycle), run.write(folder / "new.npz", interrupted=True))))
        live.append(*cycle)
        if pb is None:
            pb = Playback(Run(live.fields(copy=False)), resolution=3)
            new_live.append(0.0)
        else:
            new_live.append(timed(lambda: pb.extend(Run(live.fields(copy=False)))))
        if c in marks:
            old_ck = min(timed(lambda: save_run(folder / "old.npz", rebuild(world, cycles[:c]))) for _ in range(repeat))
            if pb_old is None:
                pb_old = Playback(Run(rebuild(world, cycles[:c])), resolution=3)
            old_live = min(timed(lambda: pb_old.set_run(Run(rebuild(world, cycles[:c])))) for _ in range(repeat))
            out[c] = (statistics.median(new_ck[-repeat:]), old_ck, statistics.median(new_live[-repeat:]), old_live,
                      (folder / "new.npz").stat().st_size / 2**20)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cycles", type=int, nargs="+", default=[5, 50, 500])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--dir", default=None, help="folder the run files are written to (default: a temporary one)")
    args = ap.parse_args()
    marks = sorted(args.cycles)
    if marks[0] < args.repeat + 1:
        ap.error(f"--cycles must be > --repeat ({args.repeat}): the first cycle has no playback to extend")
    world = build_world(load_scene(SCENE))
    cycles = make_cycles(world, marks[-1])
    with tempfile.TemporaryDirectory(dir=args.dir) as folder:
        res = measure(world, cycles, marks, args.repeat, Path(folder))
    first = res[marks[0]]
    print(f"run file per cycle, {SCENE.name} ({world.sim.steps_per_cycle} steps a cycle), ms "
          f"(new: median of {args.repeat} cycles; old: best of {args.repeat})")
    print(f"{'cycles':>7} {'file MB':>8} | {'checkpoint new':>14} {'old':>8} {'x old':>7} {'/ at first':>10} | "
          f"{'live new':>9} {'old':>8} {'x old':>7} {'/ at first':>10}")
    for c in marks:
        ck, ck_old, lv, lv_old, mb = res[c]
        print(f"{c:>7} {mb:>8.2f} | {ck:>14.2f} {ck_old:>8.1f} {ck_old / ck:>7.1f} {ck / first[0]:>10.2f} | "
              f"{lv:>9.3f} {lv_old:>8.1f} {lv_old / lv:>7.1f} {lv / first[2]:>10.2f}")


if __name__ == "__main__":
    main()
