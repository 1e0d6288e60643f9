"""Sample an analytic field on a regular lattice and write it as a grid file (MODEL.md section 4.1).

The field is a YAML file holding either a field mapping (``{field: vortex, ...}``, as a scene's
``water.current`` takes it) or a scene (its ``water.current`` is sampled). It is evaluated with
:mod:`torchagent.field` (the formulas the step feels) in float64 on the CPU at the points
``origin + (i, j, k) * spacing`` and at one time ``--time`` (schedules and turbulence are taken
at that time: a grid is a snapshot), so the same arguments give the same numbers.

Outputs, by suffix (one or more ``-o``):

- ``.npz``: ``origin [3]``, ``spacing [3]``, ``velocity [nx, ny, nz, 3]`` (m/s); needs numpy only.
- ``.vti``: VTK image data with the point array ``velocity``, x fastest (needs pyvista).

A scene reads either back with ``water.current: {field: grid, file: NAME}``. The shipped
``scenes/fields/vortex_pair.npz`` is::

    python tools/make_flow_grid.py scenes/fields/vortex_pair.yaml --origin -0.4 -1.2 -0.4 \\
        --spacing 0.2 0.2 0.4 --shape 23 13 3 -o scenes/fields/vortex_pair.npz
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from torchagent.config import ConfigError, load_scene  # noqa: E402
from torchagent.flowconfig import fold_uniform, read_field  # noqa: E402
from torchagent.scene import make_current  # noqa: E402

MAX_POINTS = 10_000_000  # a lattice larger than this is surely a typo


def read_source(path: Path):
    """The :class:`~torchagent.rollout.Current` (float64, CPU) a YAML file describes: a field
    mapping, or a scene's ``water.current``."""
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(path, "", f"not readable as YAML ({type(err).__name__})") from None
    if isinstance(raw, dict) and "field" in raw:
        vel, flow = fold_uniform(read_field(raw, str(path), "", path.parent))
        return make_current([0.0], [vel], flow=flow)
    if isinstance(raw, dict) and "water" in raw:
        c = load_scene(path).water.current
        return make_current(c.times, c.velocities, flow=c.flow)
    raise ConfigError(path, "", "must hold a field mapping ({field: ...}) or a scene (with water.current)")


def sample(current, origin, spacing, shape, t: float = 0.0) -> np.ndarray:
    """The water velocity at the lattice ``origin + (i, j, k) * spacing``, ``shape = (nx, ny,
    nz)``, at time ``t`` -> ``[nx, ny, nz, 3]`` float64 (m/s)."""
    axes = [origin[a] + spacing[a] * np.arange(shape[a], dtype=np.float64) for a in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 1, 3)
    v = current.velocity_at(torch.as_tensor(pts), torch.tensor([float(t)], dtype=torch.float64))
    return v[:, 0].numpy().reshape(*shape, 3)


def write_npz(path: Path, origin, spacing, velocity) -> None:
    np.savez_compressed(path, origin=np.asarray(origin, np.float64), spacing=np.asarray(spacing, np.float64),
                        velocity=np.asarray(velocity, np.float64))


def write_vti(path: Path, origin, spacing, velocity) -> None:
    """VTK image data: point ``(i, j, k)`` is number ``i + nx (j + ny k)`` (x fastest)."""
    try:
        import pyvista as pv
    except ImportError:
        raise ConfigError(path, "", "writing a .vti grid needs pyvista (pip install 'torchagent[viz]'); "
                                    "an .npz needs numpy only") from None
    nx, ny, nz, _ = velocity.shape
    grid = pv.ImageData(dimensions=(nx, ny, nz), spacing=tuple(map(float, spacing)), origin=tuple(map(float, origin)))
    grid.point_data["velocity"] = np.ascontiguousarray(velocity.transpose(2, 1, 0, 3).reshape(-1, 3))
    grid.save(str(path))


WRITERS = {".npz": write_npz, ".vti": write_vti}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="Example:\n  python tools/make_flow_grid.py scenes/fields/vortex_pair.yaml "
                                        "--origin -0.4 -1.2 -0.4 --spacing 0.2 0.2 0.4 --shape 23 13 3 "
                                        "-o flow.npz -o flow.vti")
    ap.add_argument("source", type=Path, help="a YAML field mapping ({field: ...}) or a scene (its water.current)")
    ap.add_argument("--origin", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"),
                    help="the lattice's first point (m)")
    ap.add_argument("--spacing", type=float, nargs=3, required=True, metavar=("DX", "DY", "DZ"),
                    help="the distance between points along x, y, z (m, > 0)")
    ap.add_argument("--shape", type=int, nargs=3, required=True, metavar=("NX", "NY", "NZ"),
                    help="points along x, y, z (each >= 2)")
    ap.add_argument("--time", type=float, default=0.0, help="the time sampled (s; schedules, turbulence), default 0")
    ap.add_argument("-o", "--output", type=Path, action="append", required=True,
                    help="a .npz or .vti file to write (repeat for both)")
    args = ap.parse_args(argv)
    try:
        if not all(s > 0 and np.isfinite(s) for s in args.spacing) or not all(np.isfinite(args.origin)):
            raise ConfigError("--spacing", "", f"must be positive and finite (origin finite), got {args.spacing}")
        if min(args.shape) < 2 or int(np.prod(args.shape)) > MAX_POINTS:
            raise ConfigError("--shape", "", f"needs at least 2 points per axis and at most {MAX_POINTS} in all, "
                                             f"got {args.shape}")
        bad = [str(p) for p in args.output if p.suffix not in WRITERS]
        if bad:
            raise ConfigError(bad[0], "", "a grid file must be .npz or .vti")
        velocity = sample(read_source(args.source), args.origin, args.spacing, args.shape, args.time)
        for out in args.output:
            WRITERS[out.suffix](out, args.origin, args.spacing, velocity)
            print(f"wrote {out}: {args.shape[0]} x {args.shape[1]} x {args.shape[2]} points, "
                  f"speed up to {np.linalg.norm(velocity, axis=-1).max():.4f} m/s")
    except ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
