"""The benchmarks' ``baseline`` rows: the toolkit as it was at another git revision, measured
beside today's in one run.

    with checkout("388ea5f") as tree:
        row = measure_at(tree, "measure_rollout", scene=..., dtype="float32", batch=40, ...)

:func:`checkout` makes a temporary ``git worktree`` of the revision beside this clone (removed
afterwards); :func:`measure_at` runs one of this file's measuring functions there, in a Python
subprocess whose ``torchagent`` and ``controllers`` are that revision's, and returns what it
returns. The measuring functions import the toolkit only when they run, so the same function
measures today's tree in-process and the revision's in the subprocess: the same measurement
on both sides. A row measured so is the whole revision (its step, its rollout, its optimiser),
which is what "before" means.

:data:`BASELINE` is the last commit before the C step and the fused compiled step: its
step sums stacked per-element forces and reads the coefficient tables by ``take``. This file
imports nothing of the toolkit at its top, so that the subprocess imports the revision's.
"""
from __future__ import annotations

import json
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager, nullcontext
from dataclasses import replace
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "388ea5f"  # "search_bars returns only what its one caller uses": the step before the C step


def add_baseline_argument(ap) -> None:
    """``--baseline REV`` on a benchmark's parser."""
    ap.add_argument("--baseline", metavar="REV", default=BASELINE,
                    help=f"the git revision the baseline rows are measured at (default {BASELINE}, before the C step)")
    ap.add_argument("--baseline-backend", default="compiled", choices=["eager", "compiled", "native"],
                    help="the step the baseline rows run at that revision (default compiled, as before the C step; "
                         "native for a revision that has the C step)")


@contextmanager
def checkout(rev: str):
    """A temporary ``git worktree`` of ``rev`` (a path), removed with its folder afterwards (also
    on Ctrl-C or SIGTERM). A revision git cannot check out is a one-line error (SystemExit)."""
    folder = Path(tempfile.mkdtemp(prefix="torchagent-baseline-"))
    tree = folder / "tree"
    made = subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", str(tree), rev],
                          capture_output=True, text=True)
    if made.returncode != 0:
        shutil.rmtree(folder, ignore_errors=True)
        raise SystemExit(f"--baseline {rev}: git cannot check it out beside {ROOT}: "
                         f"{made.stderr.strip().splitlines()[-1] if made.stderr.strip() else made.returncode}")
    ended = signal.signal(signal.SIGTERM, _ended)  # a benchmark killed so still removes its worktree
    try:
        yield tree
    finally:
        signal.signal(signal.SIGTERM, ended)
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True)
        shutil.rmtree(folder, ignore_errors=True)


def _ended(signum, frame):
    raise SystemExit(128 + signum)


_AT = """import json, sys
tree, name, kwargs = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
sys.path[:0] = [tree, {tools!r}]
import baseline, torchagent
assert torchagent.__file__.startswith(tree), torchagent.__file__
print(json.dumps(getattr(baseline, name)(**kwargs)))
"""


def measure_at(tree: Path, name: str, **kwargs) -> dict:
    """``name(**kwargs)`` (a measuring function of this file; arguments and result plain JSON) run
    in a fresh Python process on the toolkit of ``tree``. Its warnings pass through; a failure
    there is a one-line error here (SystemExit)."""
    done = subprocess.run([sys.executable, "-c", _AT.format(tools=str(Path(__file__).parent)), str(tree), name,
                           json.dumps(kwargs)], cwd=tree, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if done.returncode != 0:
        last = done.stderr.strip().splitlines()[-1] if done.stderr.strip() else f"exit status {done.returncode}"
        raise SystemExit(f"the baseline's {name} failed at {tree}: {last}")
    sys.stderr.write(done.stderr)
    return json.loads(done.stdout.strip().splitlines()[-1])


def strokes(B: int, dtype, device, seed: int = 0) -> torch.Tensor:
    """Random strokes ``[B, 1, 8, 2]``: amplitudes within 30 degrees, timing within [0.2, 0.8]."""
    g = torch.Generator().manual_seed(seed)
    a = (torch.rand(B, 1, 8, generator=g) * 2 - 1) * 0.5236
    b = 0.2 + 0.6 * torch.rand(B, 1, 8, generator=g)
    return torch.stack([a, b], -1).to(dtype=dtype, device=device)


def timed(fn, device: str, repeat: int = 1) -> float:
    """The best of ``repeat`` wall times of ``fn()``, seconds (CUDA synchronised)."""
    best = float("inf")
    for _ in range(repeat):
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t = time.perf_counter()
        fn()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        best = min(best, time.perf_counter() - t)
    return best


def timed_median(fn, device: str, min_s: float = 0.5, min_repeat: int = 3) -> float:
    """The median wall time of ``fn()``, seconds, over as many calls as fill ``min_s`` (at
    least ``min_repeat``): a short call timed twice is at the mercy of one thread's late
    wake-up, a median of many is not."""
    times, start = [], time.perf_counter()
    while len(times) < min_repeat or time.perf_counter() - start < min_s:
        times.append(timed(fn, device))
    return statistics.median(times)


def peak_mb(device: str) -> float:
    """The process's peak resident memory so far (CPU; it only grows), or torch's peak allocation
    since the last reset (CUDA)."""
    if device.startswith("cuda"):
        return torch.cuda.max_memory_allocated() / 2**20
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def step_of(model, water, integrator: str, dt: float, backend: str, unroll: int):
    """``make_step`` of whichever toolkit runs this, for a backend name (``eager``, ``compiled``,
    ``native``): ``backend=`` since the step backends, ``compile=`` before them (False, the
    string ``"torch"`` (a plain truth value before the C step) or ``"native"``)."""
    import inspect

    from torchagent.rollout import make_step

    if "backend" in inspect.signature(make_step).parameters:
        return make_step(model, water, integrator, dt, backend=backend, unroll=unroll)
    old = {"eager": False, "compiled": "torch", "native": "native"}[backend]
    return make_step(model, water, integrator, dt, compile=old, unroll=unroll)


def measure_rollout(scene: str, dtype: str, device: str, batch: int, backend: str, unroll: int, world=None,
                    search: bool = False) -> dict:
    """One cycle of :func:`strokes` for ``batch`` agents of ``scene`` (a path) with the step of
    ``backend`` (:func:`step_of`), as ``tools/bench_rollout.py`` times every mode: ``{"rate":
    agent-steps/s, "peak": MB, "compile": s or None}``, compile (or the C step's build) timed
    apart from the first cycle; up to batch 1,000 the median of the calls that fill half a
    second (:func:`timed_median`), above it one call. ``world``: the scene's, built already
    (in-process callers), else built here. ``search``: timed inside the step's search context
    with its search batch ``batch``, as a planner's search calls it (a step or a revision
    without one: as a rollout calls it)."""
    from torchagent.config import load_scene
    from torchagent.rollout import rollout
    from torchagent.scene import build_world

    world = world or build_world(load_scene(Path(scene)), dtype=dtype, device=device)
    m, w, sim = world.model, world.water, world.sim
    s, st = strokes(batch, m.dtype, device), world.start(batch)
    t = time.perf_counter()
    step = step_of(m, w, sim.integrator, sim.dt, backend, unroll)
    built = time.perf_counter() - t
    run = lambda: rollout(m, w, s, st, world.current, sim=sim, step_fn=step)  # noqa: E731
    compile_s = None
    if backend == "native":  # built (or found in its cache) by make_step
        compile_s = built
        run()
    elif backend == "compiled":
        compile_s = timed(run, device)
    elif batch <= 1000:
        run()  # warm up
    if device.startswith("cuda"):
        torch.cuda.reset_peak_memory_stats()
    searching = step.search() if search and hasattr(step, "search") else nullcontext()
    if search and hasattr(step, "search_batch"):
        step.search_batch = batch
    with searching:
        el = timed_median(run, device) if batch <= 1000 else timed(run, device)
    return {"rate": batch * sim.steps_per_cycle / el, "peak": peak_mb(device), "compile": compile_s}


def run_search(world, families: int, backend: str, seed: int = 0, step_fn=None, lookahead: int | None = 8):
    """One first-cycle search of ``world``'s scene with the planner's own evaluation, as the
    planner's SearchController runs it (with torch.compile the one-off initial population runs
    eager), with either toolkit's loop (:func:`_search_loop`). ``lookahead`` None: the
    optimiser's own (a revision without the setting). -> ``(optimizer, rollouts, step)``, the
    optimizer with ``batches`` and ``ga_share`` (the wall time's share outside rollouts)."""
    from controllers.cycle import Windows, cycle_problem
    from controllers.search import make_optimizer, search_batch
    from torchagent.path import CubicPath
    from torchagent.rollout import pick_unroll

    scene = world.scene
    mgg = replace(scene.optimizer.mgg, families=families)
    ocfg = replace(scene.optimizer, mgg=mgg if lookahead is None else replace(mgg, lookahead=lookahead))
    m, sim = world.model, world.sim
    path = CubicPath(world.path_tensor()[None])
    st = world.start(1)
    prob = cycle_problem(path, st, torch.zeros(1, dtype=m.dtype), Windows.for_paths(path, m.body_length))
    opt = make_optimizer(ocfg, m.n_groups, 1, torch.Generator().manual_seed(seed), dtype=m.dtype, device=m.device)
    if hasattr(opt, "fixed_batch"):  # before the step backends
        opt.fixed_batch = backend == "compiled"  # as the planner: padded for torch.compile only
    step = step_fn or step_of(m, world.water, sim.integrator, sim.dt, backend,
                              pick_unroll(sim.steps_per_cycle, search_batch(ocfg, 1)) if backend != "eager" else 1)
    if hasattr(step, "search_batch"):  # as step_for sets it (the C step's threads in a search)
        step.search_batch = search_batch(ocfg, 1)
    batches, wall, rollouts = _search_loop(world, opt, prob, st, step)
    opt.batches, opt.ga_share = batches, (wall - rollouts) / wall
    return opt, opt.evaluations, step


def _search_loop(world, opt, prob, st, step) -> tuple[int, float, float]:
    """``opt`` run to its budget on ``prob`` as the planner runs it: ``minimize`` with the step
    (since the step backends), else that revision's own loop with its eager step for one-off
    asks. -> ``(batches, wall s, s in rollouts)``."""
    import inspect

    from controllers import search

    scene, m, sim = world.scene, world.model, world.sim
    kw = dict(step_fn=step, weights=scene.planner.weights, band=scene.planner.return_band * m.body_length)
    new = "eager_step" not in inspect.signature(search.cycle_evaluator).parameters
    if not new:
        kw["eager_step"] = step_of(m, world.water, sim.integrator, sim.dt, "eager", 1)
    evaluate = search.cycle_evaluator(m, world.water, sim, prob, st, world.current, **kw)
    spent = [0, 0.0]  # batches, seconds in rollouts

    def rolled(*args, **kwargs):
        t0 = time.perf_counter()
        penalty = evaluate(*args, **kwargs)
        spent[0], spent[1] = spent[0] + 1, spent[1] + time.perf_counter() - t0
        return penalty

    t = time.perf_counter()
    if new:
        from controllers.base import minimize
        with step.search() if hasattr(step, "search") else nullcontext(step) as searching:  # as SearchController.choose
            minimize(opt, rolled, step=searching)
    else:
        while not opt.done:
            genes = opt.ask()
            opt.tell(genes, rolled(genes, one_off=opt.one_off))
    return spent[0], time.perf_counter() - t, spent[1]


def measure_search(scene: str, device: str, families: int, backend: str, lookahead: int | None, world=None) -> dict:
    """A warm-up search (seed 1; its time reported as ``warm``, None for an eager one) and the
    timed one (seed 0) of :func:`run_search`: ``{"wall", "batches", "rollouts", "ga_share",
    "best", "warm"}``. ``world``: the scene's, built already, else built here."""
    from torchagent.config import load_scene
    from torchagent.scene import build_world

    world = world or build_world(load_scene(Path(scene)), device=device)
    warm, step = None, None
    if backend != "eager":
        t = time.perf_counter()
        _, _, step = run_search(world, families, backend, seed=1, lookahead=lookahead)
        warm = time.perf_counter() - t
    t = time.perf_counter()
    opt, n, _ = run_search(world, families, backend, step_fn=step, lookahead=lookahead)
    wall = time.perf_counter() - t
    return {"wall": wall, "batches": opt.batches, "rollouts": n, "ga_share": opt.ga_share,
            "best": float(opt.best_penalty[0]), "warm": warm}
