"""The C step in a flow field against the same step in a uniform current, side by side in one run.

    python tools/bench_fields.py [--batch 1000] [--dtypes float32 float64] [--repeat 5]

For each dtype it times one cycle (60 heun steps) of random strokes of ``--batch`` agents with the C
step, in a uniform current and in each field kind (shear, vortex, jet, grid, a sum of the three
analytic ones with a schedule and turbulence), the rounds interleaved so drift of the machine's
speed hits all alike; it prints the fastest of ``--repeat`` rounds and the ratio to the uniform
current (the target: at most 1.3 x; the grid apart). The grid is a vortex sampled every
0.25 m over the path's region and written to a temporary .npz.

``given`` is the other design the C step could have had: being given every element's water
velocity from torch instead of evaluating the field itself. Where the elements are depends on the
state inside a step, so it would need a call per integrator node; the column is the least that
would cost, torch evaluating the field (:meth:`torchagent.field.Field.velocity`) at the batch's
element centres once per node of a cycle, before any call overhead.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from torchagent.config import load_scene  # noqa: E402
from torchagent.rollout import make_step, rollout, step_nodes  # noqa: E402
from torchagent.scene import build_world  # noqa: E402

sys.path.insert(0, str(ROOT / "tools"))
from make_flow_grid import sample, write_npz  # noqa: E402

SCENE = ROOT / "scenes" / "straight.yaml"
VORTEX = "{field: vortex, center: [2, 1, 0], axis: [0, 0, 1], circulation: 0.3, core_radius: 0.5}"
FIELDS = {
    "uniform": "[0.03, 0, 0]",
    "shear": "{field: shear, velocity: [0.01, 0, 0], gradient: [[0, 0.02, 0], [0, 0, 0], [0, 0, 0]]}",
    "vortex": VORTEX,
    "jet": "{field: jet, origin: [1, -3, 0], direction: [0, 1, 0], speed: 0.06, width: 0.8}",
    "grid": "{field: grid, file: GRID}",
    "sum": "{field: sum, parts: [" + VORTEX + ", {field: jet, origin: [1, -3, 0], direction: [0, 1, 0], speed: 0.06,"
           " width: 0.8}, {field: shear, velocity: [0, 0, 0], gradient: [[0, 0.02, 0], [0, 0, 0], [0, 0, 0]]}],"
           " schedule: [{t: 0, scale: 0.5}, {t: 10, scale: 1}], turbulence: {intensity: 0.005, timescale: 3, seed: 1}}",
}


def write_grid(folder: Path) -> Path:
    """The vortex of :data:`VORTEX` sampled every 0.25 m over x in [-2, 14], y in [-4, 4], z in [-2, 2]
    (tools/make_flow_grid.py's sampling and writer)."""
    current = build_world(load_scene(SCENE, [f"water.current={VORTEX}"]), dtype="float64").current
    origin, spacing, shape = (-2.0, -4.0, -2.0), (0.25, 0.25, 0.25), (65, 33, 17)
    path = folder / "vortex_grid.npz"
    write_npz(path, origin, spacing, sample(current, origin, spacing, shape))
    return path


def case(name: str, grid: Path, dtype: str, batch: int):
    """``(run, given)``: one cycle's rollout of ``batch`` agents with the C step, and the torch field
    evaluation a cycle's nodes would need (None in a uniform current)."""
    world = build_world(load_scene(SCENE, [f"water.current={FIELDS[name].replace('GRID', str(grid))}"]), dtype=dtype)
    m, sim = world.model, world.sim
    gen = torch.Generator().manual_seed(1)
    s = torch.rand(batch, 1, m.n_groups, 2, generator=gen, dtype=m.dtype) * 0.6 + torch.tensor([0.0, 0.2], dtype=m.dtype)
    start = world.start(batch)
    step = make_step(m, world.water, sim.integrator, sim.dt, backend="native")

    def run():
        rollout(m, world.water, s, start, world.current, sim=sim, step_fn=step, record=False)

    field = world.current.field
    if field is None:
        return run, None
    nodes = sim.steps_per_cycle * step_nodes(sim.integrator)[0]
    pts = torch.randn(batch, 3, m.n_elements, generator=gen, dtype=m.dtype)
    w = torch.ones(batch, field.n_parts, dtype=m.dtype)

    def given():
        for _ in range(nodes):
            field.velocity(pts, w)

    return run, given


def best(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batch", type=int, default=1000, help="agents in the batch (default 1000)")
    ap.add_argument("--dtypes", nargs="+", default=["float32", "float64"], choices=["float32", "float64"])
    ap.add_argument("--repeat", type=int, default=5, help="rounds; the fastest is shown")
    ap.add_argument("--no-given", action="store_true", help="skip the torch field evaluation column")
    args = ap.parse_args()
    print(f"C step, one cycle, batch {args.batch}, {torch.get_num_threads()} threads; fastest of {args.repeat}")
    with tempfile.TemporaryDirectory() as tmp:
        grid = write_grid(Path(tmp))
        for dtype in args.dtypes:
            cases = {name: case(name, grid, dtype, args.batch) for name in FIELDS}
            times = {name: [] for name in FIELDS}
            for name, (run, _) in cases.items():
                run()  # warm up (the build, the caches)
            for _ in range(args.repeat):  # interleaved rounds
                for name, (run, _) in cases.items():
                    t0 = time.perf_counter()
                    run()
                    times[name].append(time.perf_counter() - t0)
            base = min(times["uniform"])
            print(f"\n{dtype}:  {'field':8s} {'ms/cycle':>9s} {'x uniform':>10s} {'given ms':>9s}")
            for name, (_, given) in cases.items():
                t = min(times[name])
                g = "" if given is None or args.no_given else f"{best(given, 2) * 1e3:9.1f}"
                print(f"{'':9s} {name:8s} {t * 1e3:9.1f} {t / base:10.2f} {g:>9s}")


if __name__ == "__main__":
    main()
