"""Rollout speed: agent-steps per second, batched against one agent at a time, in one run.

    python tools/bench_rollout.py [--device cpu] [--batches 1 40 1000 10000] [--no-compile]
                                  [--no-baseline] [--baseline REV] [--no-roofline]
                                  [--dtypes float32 float64] [--march native x86-64-v3 ...]
                                  [--widths 16 32 64] [--baseline-march x86-64-v3]

``--march`` and ``--widths`` build the C step once per target and vector width (bytes; default:
the target's own) and time each beside the others, rows ``native@TARGET/WIDTH``; on an AVX-512
machine, run with ``ATEN_CPU_CAPABILITY=avx2 MKL_ENABLE_INSTRUCTIONS=AVX2`` and ``--march
x86-64-v3`` to see what an AVX2 user gets (torch's kernels and its matmul then run AVX2 too: the
roofline's matmul rate falls; the header prints both settings). ``--baseline-march`` patches the
baseline worktree's ``-march=native`` to that target (its vectors as they were written), so a
baseline from before ``$TORCHAGENT_MARCH`` is measured for the same target.

For each dtype and batch size it times one cycle (60 steps) of random strokes with the eager
step, with the torch.compile'd step (``compiled``: 10 steps unrolled per call below batch 256;
compile time reported apart), with the C step (``native``, torchagent/native.py: a whole cycle
per call; its build time under ``compile s``), and with the toolkit as it was at the git
revision ``--baseline`` (``baseline``; by default the last commit before the C step, whose step
was compiled as ``compiled`` is: tools/baseline.py checks it out in a temporary worktree and
measures its step of ``--baseline-backend`` (default ``compiled``; ``native`` for a revision with
the C step) there, in a subprocess, the same way), so ``x base`` is
a ratio measured side by side in one run; ``loop`` simulates the same agents one at a time
with the same physics. Below the planner's small-search batch (512, ``SMALL_SEARCH``), each C
step is timed a second time as a search calls it (``native+search``: inside
``NativeStep.search``, torch on one thread and the C step over the threads torch had); its
``x base`` is against the baseline's row, which is how that revision's searches called its step.
Up to batch 1,000 a figure is the median of the cycles that fill half a second. Peak memory is
the process's peak resident set so far (CPU; it only grows, so read it down the column; the
baseline's is its own process's) or torch's peak allocation during that run (CUDA). Batches
above 1,024 run in chunks of 1,024 on the CPU.

The roofline (CPU, float32, last): this machine's copy bandwidth (a STREAM-like copy of 256 MiB
in torch, bytes read plus written) and arithmetic rate (a 1024^3 float32 matmul, whose inner
loop is fused multiply-adds: flops / 2 = lane operations per second), against what one
compiled agent-step needs, counted from the code (see :func:`step_cost` and
:func:`native_cost`).
"""
from __future__ import annotations

import argparse
import os
import sys
from contextlib import contextmanager, nullcontext
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from torchagent.backends import SMALL_SEARCH  # noqa: E402
from torchagent.config import load_scene  # noqa: E402
from torchagent.native import MARCH_ENV, VEC_BYTES, VEC_ENV  # noqa: E402
from torchagent.rollout import make_step, pick_unroll, rollout  # noqa: E402
from torchagent.scene import build_world  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
from baseline import add_baseline_argument, checkout, measure_at, measure_rollout, strokes, timed  # noqa: E402

SCENE = ROOT / "scenes" / "straight.yaml"
SEARCH = "+search"  # a C-step row timed as a search calls the step (NativeStep.search), at batches below SMALL_SEARCH


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 40, 1000, 10000])
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    ap.add_argument("--loop-agents", type=int, default=20, help="agents timed in the one-by-one loop")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile'd step")
    ap.add_argument("--no-baseline", action="store_true", help="skip the baseline revision's compiled step")
    add_baseline_argument(ap)
    ap.add_argument("--no-native", action="store_true", help="skip the C step")
    ap.add_argument("--no-roofline", action="store_true")
    ap.add_argument("--no-breakdown", action="store_true")
    ap.add_argument("--march", nargs="+", default=None, metavar="TARGET",
                    help="the C step's compiler targets to time side by side (default: $TORCHAGENT_MARCH or native)")
    ap.add_argument("--widths", nargs="+", type=int, default=None, choices=VEC_BYTES, metavar="BYTES",
                    help="the C step's vector widths in bytes, 16 32 64 (default: each target's own)")
    ap.add_argument("--baseline-march", default=None, metavar="TARGET",
                    help="build the baseline's C step for TARGET instead of its -march=native")
    args = ap.parse_args()
    scene = load_scene(SCENE)
    print(f"torch {torch.__version__}, device {args.device}, threads {torch.get_num_threads()}, "
          f"resolution {scene.sim.resolution}, integrator {scene.sim.integrator}, {scene.sim.steps_per_cycle} steps")
    print(f"CPU {cpu_name()}; torch's kernels {torch.backends.cpu.get_cpu_capability()} "
          f"(ATEN_CPU_CAPABILITY={os.environ.get('ATEN_CPU_CAPABILITY', '')!s}, "
          f"MKL_ENABLE_INSTRUCTIONS={os.environ.get('MKL_ENABLE_INSTRUCTIONS', '')!s})")
    base = not args.no_baseline and not (args.no_compile and args.baseline_backend == "compiled")
    natives = [] if args.no_native or args.device != "cpu" else native_modes(args.march, args.widths)
    built = {mode: describe_native(mode) for mode in natives}  # each built once here; one that cannot is left out
    natives = [mode for mode in natives if not built[mode].startswith("cannot")]
    modes = (["eager"] + (["baseline"] if base else []) + ([] if args.no_compile else ["compiled"]) + natives)
    with checkout(args.baseline) if "baseline" in modes else nullcontext() as tree:
        if tree is not None:
            if args.baseline_march:
                patch_march(tree, args.baseline_march)
            print(f"baseline: {args.baseline} (a worktree at {tree})"
                  + (f", its -march=native patched to -march={args.baseline_march}" if args.baseline_march else ""))
        for mode, what in built.items():
            print(f"{mode}: {what}")
        header = (f"{'dtype':8} {'batch':>6} {'mode':27} {'agent-steps/s':>14} {'x loop':>8} {'x base':>7} "
                  f"{'peak MB':>8} {'compile s':>9}")
        print(header)
        print("-" * len(header))
        fast32 = {}
        for dname in args.dtypes:
            fast32 |= bench_dtype(args, scene, dname, modes, tree)
    if not args.no_compile and not args.no_breakdown:
        breakdown(scene, args.device)
    if not args.no_roofline and args.device == "cpu":
        world = build_world(scene, dtype="float32")
        roofline(world, fast32 if "float32" in args.dtypes else {})


def cpu_name() -> str:
    from torchagent.native import _cpu_name
    return _cpu_name()


def native_modes(marches: list[str] | None, widths: list[int] | None) -> list[str]:
    """The C step's rows: ``native`` alone (the environment's target and width), else
    ``native@TARGET/WIDTH`` (``/own``: the target's own width) for every choice."""
    if marches is None and widths is None:
        return ["native"]
    return [f"native@{m}/{w or 'own'}" for m in (marches or [None]) for w in (widths or [None])]


@contextmanager
def native_target(mode: str):
    """``$TORCHAGENT_MARCH`` and ``$TORCHAGENT_VEC_BYTES`` set for ``mode``'s C step while it is
    made (the build reads them), as they were afterwards."""
    keep = {k: os.environ.get(k) for k in (MARCH_ENV, VEC_ENV)}
    if "@" in mode:
        march, width = mode.split("@", 1)[1].split("/")
        if march != "None":
            os.environ[MARCH_ENV] = march
        if width != "own":
            os.environ[VEC_ENV] = width
        else:
            os.environ.pop(VEC_ENV, None)  # the target's own, whatever the shell set
    try:
        yield
    finally:
        for k, v in keep.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def describe_native(mode: str) -> str:
    """What ``mode``'s C step is built for, or why it cannot be (a target this CPU cannot run)."""
    from torchagent.native import build

    with native_target(mode):
        lib, why = build(torch.float32)
    return f"{lib.target.describe()}, build key {lib.key}" if lib is not None else f"cannot be built: {why}"


def patch_march(tree: Path, march: str) -> None:
    """The baseline worktree's C step built for ``march``: its native.py's ``-march=native``
    replaced (the rest, its vectors included, as they were)."""
    path = tree / "torchagent" / "native.py"
    text = path.read_text()
    if '"-march=native"' not in text:
        raise SystemExit(f"--baseline-march: {path} has no -march=native to patch")
    path.write_text(text.replace('"-march=native"', f'"-march={march}"'))


def bench_dtype(args, scene, dname: str, modes: list[str], tree: Path | None) -> dict[tuple[int, str], float]:
    """The rows of one dtype: the one-by-one loop, then every mode at every batch. -> the
    float32 rates of the compiled and C steps by ``(batch, mode)``, for the roofline."""
    world = build_world(scene, dtype=dname, device=args.device)
    m, w, sim = world.model, world.water, world.sim
    N = sim.steps_per_cycle
    # the straightforward baseline: one agent at a time, same physics, eager
    n_loop = args.loop_agents
    s_loop = strokes(n_loop, m.dtype, args.device)
    one = world.start(1)
    step_eager = make_step(m, w, sim.integrator, sim.dt)

    def loop():
        for i in range(n_loop):
            rollout(m, w, s_loop[i:i + 1], one, world.current, sim=sim, step_fn=step_eager)

    rollout(m, w, s_loop[:1], one, world.current, sim=sim)  # warm up
    loop_rate = n_loop * N / timed(loop, args.device)
    print(f"{dname:8} {1:>6} {'loop':9} {loop_rate:>14,.0f} {1.0:>8.1f} {'':>7} {'':>8} {'':>9}")
    fast32 = {}
    for B in args.batches:
        base_rate = None
        searched = [f"{mode}{SEARCH}" for mode in modes if mode.startswith("native")] if B < SMALL_SEARCH else []
        for mode in modes + searched:
            plain = mode.removesuffix(SEARCH)
            backend = args.baseline_backend if mode == "baseline" else plain.split("@")[0]
            at = dict(dtype=dname, device=args.device, batch=B, backend=backend,
                      unroll=pick_unroll(N, B) if backend != "eager" else 1)
            if mode == "baseline":
                row = measure_at(tree, "measure_rollout", scene=str(tree / SCENE.relative_to(ROOT)), **at)
                base_rate = row["rate"]
            else:
                with native_target(plain):
                    row = measure_rollout(str(SCENE), world=world, search=mode != plain, **at)
            rate = row["rate"]
            ratio = f"{rate / base_rate:.2f}" if base_rate and mode != "baseline" else ""
            if (mode == "compiled" or backend == "native") and dname == "float32":
                fast32[(B, mode)] = rate
            compile_s = "" if row["compile"] is None else f"{row['compile']:.1f}"
            print(f"{dname:8} {B:>6} {mode:27} {rate:>14,.0f} {rate / loop_rate:>8.1f} {ratio:>7} {row['peak']:>8.0f} "
                  f"{compile_s:>9}")
            sys.stdout.flush()
    return fast32


def step_cost(world) -> tuple[float, float]:
    """``(bytes, lane operations)`` one compiled Heun agent-step of today's step needs, counted
    from the code (float32, E elements, K groups; an operation is one add, multiply, fused
    multiply-add, compare, select, division or square root on one lane of a vector).

    Bytes: the geometry's matmul writes 9 planes of E (centres and the two quad diagonals) and
    the velocities' 3; the area pass reads the 9 and writes 4 (s n and s); each of the two force
    passes reads 10 (centres, s n, s, velocities); per-agent numbers are negligible. That is
    45 E floats, with no cache reuse across passes (a chunk of 1,024 agents is 8 MB of
    planes, more than this machine's L2). Operations: the two matmuls 2K x 12E multiply-adds,
    the area pass about 18 E, and per element and force pass 66 plus the table lookup's
    select chain (one compare and six selects per cell boundary) and its atan series (26).
    """
    m, c = world.model, world.water.coefficients
    E, K = m.n_elements, m.n_groups
    cells = len(c.cells) if c.cells is not None else 0
    per_element_pass = 66 + 7 * max(cells - 1, 0) + 26
    ops = 2 * K * 12 * E + 18 * E + 2 * E * per_element_pass
    return 45 * E * 4.0, float(ops)


def native_cost(world) -> tuple[float, float]:
    """``(bytes, lane operations)`` of one agent-step of the C step (float32, Heun), counted as
    :func:`step_cost` counts. Bytes: what comes from or goes to memory, the stroke coefficients
    (2 x 2K), the current (3) and the state (13) of every step; the element planes (11 E a
    node) stay in the L1 cache and the bases in the L2. Operations: the bases' multiply-adds
    over the blocks they keep (:func:`torchagent.native.block_basis`, zeros skipped), the area
    pass (18 E) and the inverse areas (E), and per element and force pass 66 plus the lookup's
    atan (about 30: the octant's compares and selects, one division, a degree-9 series) and its
    four gathers."""
    from torchagent.native import block_basis

    m = world.model
    E, K = m.n_elements, m.n_groups
    width = 32  # the block W of native_step.c at 8afb1af in float32: fixed, so that fractions compare across widths
    kept = sum(block_basis(b, width)[2].numel() * width for b in (m.geom_basis, m.centre_basis))
    ops = kept + 19 * E + 2 * E * (66 + 30 + 4)
    return (4 * K + 3 + 13) * 4.0, float(ops)


def roofline(world, rates: dict[tuple[int, str], float]) -> None:
    """Measured copy bandwidth and arithmetic rate, the step's need, and the fraction reached."""
    n = 64 * 2**20  # floats: 256 MiB per buffer
    src, dst = torch.rand(n), torch.empty(n)
    copy_s = timed(lambda: dst.copy_(src), "cpu", repeat=5)
    bandwidth = 2 * n * 4 / copy_s  # read + write
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    mm_s = timed(lambda: a @ b, "cpu", repeat=20)  # the best of many: the rate a quiet moment gives
    flops = 2 * 1024**3 / mm_s
    lane_ops = flops / 2  # one fused multiply-add per lane and instruction
    print(f"\nroofline (float32, {world.model.n_elements} elements, {torch.get_num_threads()} thread(s)): "
          f"copy {bandwidth / 1e9:.1f} GB/s, matmul {flops / 1e9:.1f} GFLOP/s = {lane_ops / 1e9:.1f} G lane-ops/s")
    natives = sorted({m for _, m in rates if m.startswith("native")})
    for mode, cost in [("compiled", step_cost)] + [(m, native_cost) for m in natives or ["native"]]:
        nbytes, ops = cost(world)
        mem_limit, ops_limit = bandwidth / nbytes, lane_ops / ops
        limit = min(mem_limit, ops_limit)
        print(f"one {mode} agent-step: {nbytes / 1e3:.2f} kB moved, {ops / 1e3:.1f} k lane-ops "
              f"({ops / nbytes:.1f} per byte); limits {mem_limit:,.0f} agent-steps/s by memory, "
              f"{ops_limit:,.0f} by arithmetic")
        for (B, m), rate in sorted(rates.items()):
            if m == mode:
                print(f"  batch {B:>6} {mode:27}: {rate:>10,.0f} agent-steps/s = {rate / limit:.0%} of the roofline "
                      f"({rate * nbytes / 1e9:.2f} GB/s, {rate * ops / 1e9:.1f} G lane-ops/s)")


def breakdown(scene, device, B: int = 1000) -> None:
    """Where a Heun step's time goes, by phase, eager (separately compiled phases could not fuse
    with each other, so they would not add up to the compiled step), float32."""
    from torchagent.deform import geometry
    from torchagent.rollout import derivative

    world = build_world(scene, dtype="float32", device=device)
    m, w = world.model, world.water
    g = torch.Generator().manual_seed(0)
    z = (torch.rand(B, 2 * m.n_groups, generator=g) * 0.2).to(device)
    zd = torch.rand(B, 2 * m.n_groups, generator=g).to(device)
    st = world.start(B)
    y = (st.x, st.q, torch.randn(B, 3, generator=g).to(device), torch.randn(B, 3, generator=g).to(device))
    v0 = torch.zeros(B, 3, device=device)
    gm = geometry(m, z, zd)
    n = 30
    t_geo = timed(lambda: [geometry(m, z, zd) for _ in range(n)], device) / n
    t_der = timed(lambda: [derivative(m, w, gm, y, v0) for _ in range(n)], device) / n
    total = t_geo + 2 * t_der
    print(f"\nwhere an eager Heun step goes (float32, batch {B}, {m.n_elements} elements): geometry "
          f"{t_geo * 1e3:.2f} ms ({t_geo / total:.0%}), 2 x forces + rigid-body derivative "
          f"{2 * t_der * 1e3:.2f} ms ({2 * t_der / total:.0%}); sum {total * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
