"""Rollout speed: agent-steps per second, batched against one agent at a time, in one run.

    python tools/bench_rollout.py [--device cpu] [--batches 1 40 1000 10000] [--no-compile]
                                  [--no-baseline] [--no-roofline] [--dtypes float32 float64]

For each dtype and batch size it times one cycle (60 steps) of random strokes with the eager
step, with the torch.compile'd step (``compiled``: 10 steps unrolled per call below batch 256;
compile time reported apart), with the C step (``native``, torchagent/native.py: a whole cycle
per call; its build time under ``compile s``), and with the step as it was before issue #9
(``baseline``, compiled as ``compiled`` is, from tools/baseline_step.py), so ``x base`` is a
ratio measured side by side in one run; ``loop`` simulates the same agents one at a time with
the same physics. Peak memory is
the process's peak resident set so far (CPU; it only grows, so read it down the column) or
torch's peak allocation during that run (CUDA). Batches above 1,024 run in chunks of 1,024 on
the CPU.

The roofline (CPU, float32, last): this machine's copy bandwidth (a STREAM-like copy of 256 MiB
in torch, bytes read plus written) and arithmetic rate (a 1024^3 float32 matmul, whose inner
loop is fused multiply-adds: flops / 2 = lane operations per second), against what one
compiled agent-step needs, counted from the code (see :func:`step_cost` and
:func:`native_cost`).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from torchagent.config import load_scene  # noqa: E402
from torchagent.rollout import make_step, pick_unroll, rollout  # noqa: E402
from torchagent.scene import build_world  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline_step import make_baseline_step  # noqa: E402

SCENE = Path(__file__).resolve().parents[1] / "scenes" / "straight.yaml"


def _rss_peak_mb() -> float:
    """The process's peak resident memory so far (it only grows)."""
    import resource
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _strokes(B, dtype, device, seed=0):
    g = torch.Generator().manual_seed(seed)
    a = (torch.rand(B, 1, 8, generator=g) * 2 - 1) * 0.5236
    b = 0.2 + 0.6 * torch.rand(B, 1, 8, generator=g)
    return torch.stack([a, b], -1).to(dtype=dtype, device=device)


def _time(fn, device, repeat=1):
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 40, 1000, 10000])
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"])
    ap.add_argument("--loop-agents", type=int, default=20, help="agents timed in the one-by-one loop")
    ap.add_argument("--no-compile", action="store_true", help="skip the torch.compile'd step")
    ap.add_argument("--no-baseline", action="store_true", help="skip the pre-issue-#9 compiled step")
    ap.add_argument("--no-native", action="store_true", help="skip the C step")
    ap.add_argument("--no-roofline", action="store_true")
    ap.add_argument("--no-breakdown", action="store_true")
    args = ap.parse_args()
    scene = load_scene(SCENE)
    print(f"torch {torch.__version__}, device {args.device}, threads {torch.get_num_threads()}, "
          f"resolution {scene.sim.resolution}, integrator {scene.sim.integrator}, {scene.sim.steps_per_cycle} steps")
    header = (f"{'dtype':8} {'batch':>6} {'mode':9} {'agent-steps/s':>14} {'x loop':>8} {'x base':>7} {'peak MB':>8} "
              f"{'compile s':>9}")
    print(header)
    print("-" * len(header))
    for dname in args.dtypes:
        world = build_world(scene, dtype=dname, device=args.device)
        m, w, sim = world.model, world.water, world.sim
        N = sim.steps_per_cycle
        # the straightforward baseline: one agent at a time, same physics, eager
        n_loop = args.loop_agents
        s_loop = _strokes(n_loop, m.dtype, args.device)
        one = world.start(1)
        step_eager = make_step(m, w, sim.integrator, sim.dt)

        def loop():
            for i in range(n_loop):
                rollout(m, w, s_loop[i:i + 1], one, world.current, sim=sim, step_fn=step_eager)

        rollout(m, w, s_loop[:1], one, world.current, sim=sim)  # warm up
        loop_rate = n_loop * N / _time(loop, args.device)
        print(f"{dname:8} {1:>6} {'loop':9} {loop_rate:>14,.0f} {1.0:>8.1f} {'':>7} {'':>8} {'':>9}")
        fast32 = {}
        for B in args.batches:
            s = _strokes(B, m.dtype, args.device)
            st = world.start(B)
            modes = ([("eager", "eager")] + ([] if args.no_compile else
                                             ([] if args.no_baseline else [("baseline", "compiled")]) + [("compiled", "compiled")])
                     + ([] if args.no_native or args.device != "cpu" else [("native", "native")]))
            base_rate = None
            for mode, comp in modes:
                compile_s = ""
                make = make_baseline_step if mode == "baseline" else make_step
                t = time.perf_counter()
                step = make(m, w, sim.integrator, sim.dt, backend=comp, unroll=pick_unroll(N, B) if comp != "eager" else 1)
                if mode == "native":  # built (or found in its cache) by make_step
                    compile_s = f"{time.perf_counter() - t:.1f}"
                    rollout(m, w, s, st, world.current, sim=sim, step_fn=step)
                elif comp != "eager":
                    t = time.perf_counter()
                    rollout(m, w, s, st, world.current, sim=sim, step_fn=step)
                    compile_s = f"{time.perf_counter() - t:.1f}"
                else:
                    rollout(m, w, s[:, :, :, :], st, world.current, sim=sim, step_fn=step) if B <= 1000 else None
                if args.device.startswith("cuda"):
                    torch.cuda.reset_peak_memory_stats()
                el = _time(lambda: rollout(m, w, s, st, world.current, sim=sim, step_fn=step), args.device,
                           repeat=2 if B <= 1000 else 1)
                if args.device.startswith("cuda"):
                    peak = torch.cuda.max_memory_allocated() / 2**20
                else:
                    peak = _rss_peak_mb()
                rate = B * N / el
                if mode == "baseline":
                    base_rate = rate
                ratio = f"{rate / base_rate:.2f}" if base_rate and mode != "baseline" else ""
                if mode in ("compiled", "native") and dname == "float32":
                    fast32[(B, mode)] = rate
                print(f"{dname:8} {B:>6} {mode:9} {rate:>14,.0f} {rate / loop_rate:>8.1f} {ratio:>7} {peak:>8.0f} "
                      f"{compile_s:>9}")
                sys.stdout.flush()
    if not args.no_compile and not args.no_breakdown:
        breakdown(scene, args.device)
    if not args.no_roofline and args.device == "cpu":
        world = build_world(scene, dtype="float32")
        roofline(world, fast32 if not args.no_compile and "float32" in args.dtypes else {})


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
    width = 2 * 64 // 4  # native_step.c's block W in float32
    kept = sum(block_basis(b, width)[2].numel() * width for b in (m.geom_basis, m.centre_basis))
    ops = kept + 19 * E + 2 * E * (66 + 30 + 4)
    return (4 * K + 3 + 13) * 4.0, float(ops)


def roofline(world, rates: dict[tuple[int, str], float]) -> None:
    """Measured copy bandwidth and arithmetic rate, the step's need, and the fraction reached."""
    n = 64 * 2**20  # floats: 256 MiB per buffer
    src, dst = torch.rand(n), torch.empty(n)
    copy_s = _time(lambda: dst.copy_(src), "cpu", repeat=5)
    bandwidth = 2 * n * 4 / copy_s  # read + write
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    mm_s = _time(lambda: a @ b, "cpu", repeat=5)
    flops = 2 * 1024**3 / mm_s
    lane_ops = flops / 2  # one fused multiply-add per lane and instruction
    print(f"\nroofline (float32, {world.model.n_elements} elements, {torch.get_num_threads()} thread(s)): "
          f"copy {bandwidth / 1e9:.1f} GB/s, matmul {flops / 1e9:.1f} GFLOP/s = {lane_ops / 1e9:.1f} G lane-ops/s")
    for mode, cost in (("compiled", step_cost), ("native", native_cost)):
        nbytes, ops = cost(world)
        mem_limit, ops_limit = bandwidth / nbytes, lane_ops / ops
        limit = min(mem_limit, ops_limit)
        print(f"one {mode} agent-step: {nbytes / 1e3:.2f} kB moved, {ops / 1e3:.1f} k lane-ops "
              f"({ops / nbytes:.1f} per byte); limits {mem_limit:,.0f} agent-steps/s by memory, "
              f"{ops_limit:,.0f} by arithmetic")
        for (B, m), rate in sorted(rates.items()):
            if m == mode:
                print(f"  batch {B:>6} {mode:8}: {rate:>10,.0f} agent-steps/s = {rate / limit:.0%} of the roofline "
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
    t_geo = _time(lambda: [geometry(m, z, zd) for _ in range(n)], device) / n
    t_der = _time(lambda: [derivative(m, w, gm, y, v0) for _ in range(n)], device) / n
    total = t_geo + 2 * t_der
    print(f"\nwhere an eager Heun step goes (float32, batch {B}, {m.n_elements} elements): geometry "
          f"{t_geo * 1e3:.2f} ms ({t_geo / total:.0%}), 2 x forces + rigid-body derivative "
          f"{2 * t_der * 1e3:.2f} ms ({2 * t_der / total:.0%}); sum {total * 1e3:.2f} ms")


if __name__ == "__main__":
    main()
