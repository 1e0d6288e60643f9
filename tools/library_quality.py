"""How good a library's entries are, and whether the agent's symmetries help a lookup.

    python tools/library_quality.py [LIB.npz] [--sample 8] [--lookups 200] [--no-paper]

1. Entry quality: for ``--sample`` entries drawn at random, the paper GA with its full budget
   (MGG, population 50, 40 children, 500 MGG steps, one family per step: 20,050 rollouts) is run
   from the entry's own situation (state, path, water); its best penalty is printed beside the
   entry's (found by the library's own search, e.g. CMA-ES with 1,000 rollouts).
2. Lookup with and without symmetries: for ``--lookups`` entries, the nearest entries of *other*
   cells (z-scored context space) are looked up in the plain library and in the library folded
   out by the agent's symmetries (every entry's images, strokes permuted); their strokes are
   simulated from the held-out entry's situation and their penalty compared with the entry's own.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controllers.base import minimize  # noqa: E402
from controllers.context import map_context  # noqa: E402
from controllers.cycle import Windows, cycle_problem  # noqa: E402
from controllers.library import load_library  # noqa: E402
from controllers.search import cycle_evaluator, make_optimizer  # noqa: E402
from torchagent.config import OptimizerConfig, parse_scene  # noqa: E402
from torchagent.path import CubicPath  # noqa: E402
from torchagent.rollout import Current, State, make_step, step_for  # noqa: E402
from torchagent.scene import build_world  # noqa: E402
from torchagent.symmetry import map_strokes  # noqa: E402
from controllers.library import specs  # noqa: E402


def world_of(lib):
    spec = specs(lib)[0]  # the scene sections (a merged library's halves share them)
    base = {k: spec[k] for k in ("agent", "water", "sim", "optimizer", "planner") if k in spec}
    base["path"] = {"control_points": lib["cell_path"][0].tolist()}
    return build_world(parse_scene(base, lib.source))


def situations(lib, world, idx: np.ndarray):
    """State, problem, current and start time of entries ``idx`` (one row each)."""
    opts = dict(dtype=world.dtype, device=world.device)
    t = lambda key: torch.tensor(lib[key][idx], **opts)  # noqa: E731
    state = State(t("position"), t("orientation"), t("momentum"), t("angular_momentum"))
    path = CubicPath(torch.tensor(lib["cell_path"][lib["cell"][idx]], **opts))
    windows = Windows.for_paths(path, world.model.body_length)
    problem = cycle_problem(path, state, t("progress"), windows)
    current = Current(torch.zeros(1, **opts), t("water")[:, None, :])
    return state, problem, current, float(lib["time"][idx[0]])


def penalties(lib, world, idx, strokes: np.ndarray, step) -> np.ndarray:
    """Penalty of strokes ``[B, n, K, 2]`` swum from each entry's situation -> ``[B, n]``
    (entries grouped by their cycle start time, which the current schedule needs)."""
    out = np.empty(strokes.shape[:2])
    for t0 in np.unique(lib["time"][idx]):
        sel = np.nonzero(lib["time"][idx] == t0)[0]
        state, problem, current, _ = situations(lib, world, idx[sel])
        ev = cycle_evaluator(world.model, world.water, world.sim, problem, state, current, t0=float(t0), step_fn=step,
                             weights=world.scene.planner.weights,
                             band=world.scene.planner.return_band * world.model.body_length)
        genes = torch.tensor(strokes[sel], dtype=world.dtype).reshape(len(sel), strokes.shape[1], -1)
        out[sel] = ev(genes).double().numpy()
    return out


def paper_quality(lib, world, sample: int, rng) -> None:
    idx = np.sort(rng.choice(lib.n_entries, sample, replace=False))
    m = world.model
    paper = OptimizerConfig(method="mgg")
    print(f"entry quality: {sample} entries, the paper GA (MGG, {paper.mgg.rollouts:,} rollouts, one family per "
          f"step) from each entry's situation")
    step = step_for(m, world.water, world.sim, world.scene.sim.backend, sample * paper.mgg.children)
    t = time.perf_counter()
    best = np.empty(sample)
    for t0 in np.unique(lib["time"][idx]):
        sel = np.nonzero(lib["time"][idx] == t0)[0]
        state, problem, current, _ = situations(lib, world, idx[sel])
        opt = make_optimizer(paper, m.n_groups, len(sel), [torch.Generator().manual_seed(int(i)) for i in idx[sel]],
                             dtype=m.dtype, device=m.device)
        ev = cycle_evaluator(m, world.water, world.sim, problem, state, current, t0=float(t0), step_fn=step,
                             weights=world.scene.planner.weights,
                             band=world.scene.planner.return_band * m.body_length)
        minimize(opt, ev, step=step)
        best[sel] = opt.best_penalty.double().numpy()
    mine = lib["penalty"][idx]
    print(f"{'entry':>6} {'cell':>5} {'cycle':>5} {'library E':>10} {'paper GA E':>10}")
    for i, a, b in zip(idx, mine, best):
        print(f"{i:>6} {lib['cell'][i]:>5} {lib['cycle'][i]:>5} {a:>10.4f} {b:>10.4f}")
    print(f"mean   library {mine.mean():.4f}   paper GA {best.mean():.4f}   (library lower in "
          f"{int((mine <= best + 1e-6).sum())} of {sample}; {time.perf_counter() - t:.0f} s)\n")


def folded(lib, syms):
    """Contexts, strokes and cells of every entry and of its images under the symmetries."""
    ctx, strokes, cell = [lib["context"]], [lib["strokes"]], [lib["cell"]]
    for s in syms:
        ctx.append(map_context(lib["context"], s.matrix))
        strokes.append(map_strokes(lib["strokes"], s))
        cell.append(lib["cell"])
    return np.concatenate(ctx), np.concatenate(strokes), np.concatenate(cell)


def lookup_quality(lib, world, lookups: int, rng, k: int = 5) -> None:
    syms = world.scene.agent.symmetries
    idx = np.sort(rng.choice(lib.n_entries, min(lookups, lib.n_entries), replace=False))
    scale = lib["context"].std(0) + 1e-6
    step = make_step(world.model, world.water, world.sim.integrator, world.sim.dt)
    print(f"lookup: {len(idx)} held-out entries, nearest {k} entries of other cells (z-scored contexts); "
          f"penalty of their strokes from the held-out situation minus the entry's own")
    print(f"{'library':>24} {'entries':>8} {'nn distance':>12} {'nearest: excess E':>18} {f'best of {k}: excess E':>20}")
    for name, (ctx, strokes, cell) in (("plain", (lib["context"], lib["strokes"], lib["cell"])),
                                       (f"folded ({len(syms)} symmetries)", folded(lib, syms))):
        d = (((lib["context"][idx, None, :] - ctx[None]) / scale) ** 2).sum(-1)
        d[lib["cell"][idx][:, None] == cell[None]] = np.inf  # leave the entry's own cell out
        near = np.argsort(d, 1)[:, :k]
        e = penalties(lib, world, idx, strokes[near], step)
        excess = e - lib["penalty"][idx, None]
        print(f"{name:>24} {len(ctx):>8} {np.sqrt(d[np.arange(len(idx)), near[:, 0]]).mean():>12.3f} "
              f"{excess[:, 0].mean():>18.4f} {excess.min(1).mean():>20.4f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("library", nargs="?", default=str(ROOT / "controllers" / "libraries" / "jellyfish.npz"))
    ap.add_argument("--sample", type=int, default=8, help="entries searched again with the paper GA")
    ap.add_argument("--lookups", type=int, default=200, help="held-out entries for the lookup measure")
    ap.add_argument("--no-paper", action="store_true", help="skip the (slow) paper-GA comparison")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    lib = load_library(args.library)
    world = world_of(lib)
    rng = np.random.default_rng(args.seed)
    print(f"{lib.source}: {lib.n_entries} entries, {lib.n_cells} cells; {torch.get_num_threads()} threads")
    if not args.no_paper:
        paper_quality(lib, world, args.sample, rng)
    lookup_quality(lib, world, args.lookups, rng)


if __name__ == "__main__":
    main()
