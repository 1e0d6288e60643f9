"""ParaView export: a run as VTK time series.

``DIR/agent.pvd`` over ``DIR/agent/agent_NNNNN.vtp`` (the simulation's surface elements as
quads, with cell data ``force`` (N), ``area`` (m^2) and point data ``group``-free geometry),
``DIR/control_points.pvd`` over per-frame ``.vtp`` (point data ``group``), ``DIR/trail.pvd``
(the centre's track so far), a static ``DIR/path.vtp`` and the water as VTK image data (point
data ``velocity``, m/s) on a lattice over the region of the path and the trajectory:
``DIR/water.vti`` where it stays the same along the run, else ``DIR/water.pvd`` over
``DIR/water/water_NNNNN.vti`` at the frames written. Every scene's water is written, a uniform
one too, so a ParaView pipeline (glyphs, a stream tracer) works on every run alike; a
``water.vti`` is also a grid field file (``{field: grid, file: water.vti}``). Open ``agent.pvd``
in ParaView and press play; every ``.pvd`` carries the run's times. The ``.pvd`` files and ``path.vtp`` are
written durably (:mod:`torchagent.durable`), last; the per-frame files, thousands of them, are
written by VTK directly (an fsync each would cost seconds).

Several runs (:func:`export_runs`) go to ``DIR/<run name>/``, each the series above on their
common timeline (:mod:`torchagent.viz.swimmers`: a run that ended is listed at its last frame
for the later times, so ParaView shows it there while the others go on), and ``DIR/agents.pvd``
holds every run's body as one part each: open it to see them all.
"""
from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..durable import write_file, write_text
from ..runfile import Run
from .backend import require_pyvista
from .frames import Playback
from .swimmers import swimmer_names, timeline
from .water import LatticeWater, lattice

WATER_POINTS = 32  # lattice points along the region's longest side


def _pvd(path: Path, entries: list[tuple[float, str]], parts: list[int] | None = None) -> None:
    parts = parts or [0] * len(entries)
    rows = "\n".join(f'    <DataSet timestep="{t:.6g}" group="" part="{p}" file={quoteattr(f)}/>'
                     for (t, f), p in zip(entries, parts))
    write_text(path, '<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                    f"  <Collection>\n{rows}\n  </Collection>\n</VTKFile>\n")


def frame_list(n_frames: int, every: int) -> list[int]:
    """Every ``every``-th of ``n_frames`` frames, and the last."""
    frames = list(range(0, n_frames, every))
    if frames[-1] != n_frames - 1:
        frames.append(n_frames - 1)
    return frames


def export(run: Run, out_dir: str | Path, *, every: int = 1, progress=None, times: np.ndarray | None = None,
           entries: dict | None = None) -> list[Path]:
    """Write the time series; returns the ``.pvd`` / ``.vtp`` files at the top of ``out_dir``.
    ``times: [T]`` (s): a timeline longer than the run (:func:`export_runs`), whose frames past the
    run's end list its last frame; ``entries``: filled with ``{series: [(time, file)]}``."""
    pv = require_pyvista()
    out = Path(out_dir)
    for sub in ("agent", "control_points", "trail"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    pb = Playback(run, resolution=int(run["resolution"]) if "resolution" in run else 4)
    sim = pb.sim_model
    corners = sim.tess.corners
    faces = np.hstack([np.full((len(corners), 1), 4), corners]).ravel()
    times = pb.time if times is None else np.asarray(times)
    frames = sorted({f for f in frame_list(len(times), every) if f < pb.n_frames} | {pb.n_frames - 1})
    lists = {"agent": [], "control_points": [], "trail": []}
    for i, f in enumerate(frames):
        nodes = pb.to_world(f, sim.surface(pb.phi[f]).numpy())
        mesh = pv.PolyData(nodes, faces)
        if pb.forces is not None:
            mesh.cell_data["force"] = pb.forces[f]
        a = nodes[corners]
        mesh.cell_data["area"] = 0.5 * np.linalg.norm(np.cross(a[:, 2] - a[:, 0], a[:, 3] - a[:, 1]), axis=1)
        name = f"agent/agent_{f:05d}.vtp"
        mesh.save(str(out / name))
        lists["agent"].append((float(pb.time[f]), name))
        cp = pv.PolyData(pb.control_points(f))
        cp.point_data["group"] = pb.group_of_point
        name = f"control_points/control_points_{f:05d}.vtp"
        cp.save(str(out / name))
        lists["control_points"].append((float(pb.time[f]), name))
        pts = pb.position[: f + 1] if f > 0 else np.repeat(pb.position[:1], 2, axis=0)
        name = f"trail/trail_{f:05d}.vtp"
        pv.lines_from_points(pts).save(str(out / name))
        lists["trail"].append((float(pb.time[f]), name))
        if progress:
            progress(i + 1, len(frames))
    later = [f for f in frame_list(len(times), every) if f >= pb.n_frames]  # past the run's end: its last frame
    for key, rows in lists.items():
        rows += [(float(times[f]), rows[-1][1]) for f in later]
    written = _water(pv, pb, out, frames)
    for key, rows in lists.items():
        _pvd(out / f"{key}.pvd", rows)
        written.append(out / f"{key}.pvd")
    if entries is not None:
        entries.update(lists)
    if pb.path_points is not None:
        write_file(out / "path.vtp", lambda tmp: pv.lines_from_points(pb.path_points).save(str(tmp)))
        written.append(out / "path.vtp")
    return written


def _water(pv, pb: Playback, out: Path, frames: list[int]) -> list[Path]:
    """The water files (see the module), or none where the run's water cannot be read again."""
    if pb.water_current is None:
        return []
    lw = LatticeWater(pb.water_current, lattice(*pb.bounds(), WATER_POINTS))
    lat = lw.lattice
    states = lw.state(pb.time[frames])

    def image(state) -> object:
        img = pv.ImageData(dimensions=lat.shape, spacing=(lat.spacing,) * 3, origin=tuple(lat.origin))
        img.point_data["velocity"] = lw.velocities(state=state)
        return img

    if np.array_equal(states.min(0), states.max(0)):
        write_file(out / "water.vti", lambda tmp: image(states[0]).save(str(tmp)))
        return [out / "water.vti"]
    (out / "water").mkdir(exist_ok=True)
    entries = []
    for f, state in zip(frames, states):
        name = f"water/water_{f:05d}.vti"
        image(state).save(str(out / name))
        entries.append((float(pb.time[f]), name))
    _pvd(out / "water.pvd", entries)
    return [out / "water.pvd"]


def export_runs(runs: list[Run], out_dir: str | Path, *, every: int = 1, progress=None) -> list[Path]:
    """Several runs' series on their common timeline (see the module): ``DIR/<run name>/`` each and
    ``DIR/agents.pvd`` over every run's body. Returns ``agents.pvd`` and each run's folder."""
    out = Path(out_dir)
    line = timeline(runs)
    names = swimmer_names(runs)
    bodies: list[tuple[float, str]] = []
    parts: list[int] = []
    own = [len({f for f in frame_list(line.n_frames, every) if f < n} | {n - 1}) for n in line.lengths]
    total, done = sum(own), 0
    for i, (run, name) in enumerate(zip(runs, names)):
        lists: dict = {}
        step = None if progress is None else (lambda k, n, base=done: progress(base + k, total))
        export(run, out / name, every=every, progress=step, times=line.time, entries=lists)
        done += own[i]
        bodies += [(t, f"{name}/{file}") for t, file in lists["agent"]]
        parts += [i] * len(lists["agent"])
    _pvd(out / "agents.pvd", bodies, parts)
    return [out / "agents.pvd"] + [out / name for name in names]
