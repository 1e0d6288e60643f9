"""USD export: one run, or several side by side, as a USD stage for animation packages (Blender,
Houdini, Maya, Omniverse, usdview). Needs the ``usd`` extra (``usd-core``); PyVista is not needed.

The stage (``.usd`` and ``.usdc`` binary, ``.usda`` text) holds, under the default prim ``/World``:

- per run ``/World/<run name>`` (an Xform; its ``doc`` names the run file), with
  - ``body``: a ``Mesh`` of the display surface (quads, ``subdivisionScheme`` none: the points
    are the surface, not a cage), its ``points`` and ``normals`` (per vertex, outward, smooth
    across the patches' seams) time-sampled at every frame written, ``displayColor`` the run's colour;
  - ``control_points``: ``Points`` time-sampled, ``displayColor`` per point the actuated group's
    colour (grey: not actuated, as the player draws them), primvar ``group`` (-1: none);
  - ``path``: a cubic Bezier ``BasisCurves`` whose four points are the scene's path control points;
  - ``trail``: a linear ``BasisCurves`` of the centre's track so far, time-sampled;
- in a field scene ``/World/water``: a ``PointInstancer`` of arrows (prototype ``arrow``, a
  mesh along +x from its tail) on a lattice over the region of every path and trajectory, each
  arrow turned along the water's velocity and scaled by its speed (the fastest 0.9 lattice
  spacings long), time-sampled where the water changed noticeably (as the player redraws it).

Time codes are the simulation's steps (frame ``k`` at time code ``k``), ``timeCodesPerSecond`` and
``framesPerSecond`` are ``1 / dt`` (30.03 at the default 0.0333 s) so that a package plays the
swim in real time, start and end time codes are the first and last frame. ``metersPerUnit`` is 1
and ``upAxis`` is ``Z``: the toolkit's world (+z up, the player's camera up). Several runs share
one timeline (:mod:`torchagent.viz.swimmers`); a run that ended holds its last sample, as USD
holds any attribute past its last time sample.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import MissingExtra
from ..durable import write_file
from ..runfile import Run
from .frames import Playback
from .stage import GROUP_COLORS, REST_COLOR, TRAIL_COLOR, WATER_SCALE, WATER_TIMES
from .swimmers import identifier, swimmer_colors, swimmer_names, timeline, union_bounds
from .water import LatticeWater, lattice

SUFFIXES = (".usd", ".usda", ".usdc")
INSTALL_USD = "pip install 'torchagent[usd]' (usd-core)"
WATER_COLOR = (0.1, 0.45, 0.75)
CONTROL_WIDTH = 0.04  # the control points' spheres, body lengths across
PATH_WIDTH = 0.03  # the path's and the trail's widths, body lengths
TRAIL_WIDTH = 0.012
ARROW_SIDES = 8


def is_usd(path: str | Path) -> bool:
    """Whether ``path`` names a USD file (by its suffix, :data:`SUFFIXES`)."""
    return Path(path).suffix.lower() in SUFFIXES


def require_usd():
    """Import and return ``(Usd, UsdGeom, Sdf, Vt, Gf)``, or raise MissingExtra naming the extra."""
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError:
        raise MissingExtra(f"USD export needs usd-core, which is not installed: {INSTALL_USD}") from None
    return Usd, UsdGeom, Sdf, Vt, Gf


def export_usd(runs: Run | list[Run], out: str | Path, *, every: int = 1, resolution: int = 10,
               progress=None) -> Path:
    """Write the stage of ``runs`` (see the module) to ``out`` (its suffix picks the format), every
    ``every``-th frame and the last, the body tessellated ``resolution`` x ``resolution`` per patch."""
    Usd, UsdGeom, Sdf, Vt, Gf = require_usd()
    runs = [runs] if isinstance(runs, Run) else list(runs)
    line = timeline(runs)
    frames = list(range(0, line.n_frames, every))
    if frames[-1] != line.n_frames - 1:
        frames.append(line.n_frames - 1)
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(line.n_frames - 1)
    stage.SetTimeCodesPerSecond(1.0 / line.dt)
    stage.SetFramesPerSecond(1.0 / line.dt)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    pbs = [Playback(run, resolution=resolution) for run in runs]
    names = swimmer_names(runs)
    taken: set[str] = set()
    total = len(frames) * len(runs)
    for i, (pb, name, (body, path)) in enumerate(zip(pbs, names, swimmer_colors(len(runs)))):
        own = sorted({line.frame_of(i, f) for f in frames})  # a run that ended: its frames up to its end
        prim = identifier(name)
        while prim in taken or prim == "water":
            prim += "_"
        taken.add(prim)
        root = f"/World/{prim}"
        xf = UsdGeom.Xform.Define(stage, root)
        xf.GetPrim().SetDocumentation(f"run {name}: {getattr(pb.run, 'source', '')}")
        _body(UsdGeom, Vt, stage, f"{root}/body", pb, own, body,
              done=lambda n, i=i: progress and progress(i * len(frames) + n, total))
        _control_points(UsdGeom, Vt, Sdf, stage, f"{root}/control_points", pb, own)
        if pb.path is not None:
            _path(UsdGeom, Vt, stage, f"{root}/path", pb, path)
        _trail(UsdGeom, Vt, stage, f"{root}/trail", pb, own)
        if progress:
            progress((i + 1) * len(frames), total)
    longest = pbs[line.longest]
    if longest.water is not None:
        _water(UsdGeom, Vt, stage, "/World/water", longest, union_bounds([pb.bounds() for pb in pbs]), frames)
    return write_file(out, lambda tmp: stage.GetRootLayer().Export(str(tmp)))


def _vec3f(Vt, a: np.ndarray):
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(a, dtype=np.float32))


def _extent(Vt, pts: np.ndarray):
    return _vec3f(Vt, np.stack([pts.min(0), pts.max(0)]))


def _color(Vt, rgb) -> object:
    return _vec3f(Vt, np.asarray([rgb], dtype=np.float32))


CHUNK = 256  # frames tessellated at once


def _body(UsdGeom, Vt, stage, where: str, pb: Playback, frames: list[int], rgb, done) -> None:
    mesh = UsdGeom.Mesh.Define(stage, where)
    corners = pb.model.tess.corners
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(corners), 4, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(corners.astype(np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    mesh.CreateDisplayColorAttr(_color(Vt, rgb))
    points, normals, extent = mesh.CreatePointsAttr(), mesh.CreateNormalsAttr(), mesh.CreateExtentAttr()
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    for start in range(0, len(frames), CHUNK):
        chunk = frames[start:start + CHUNK]
        nodes = pb.surfaces(chunk)
        normal = pb.normals(nodes)
        for f, p, n in zip(chunk, nodes, normal):
            points.Set(_vec3f(Vt, p), f)
            normals.Set(_vec3f(Vt, n), f)
            extent.Set(_extent(Vt, p), f)
        done(start + len(chunk))


def _control_points(UsdGeom, Vt, Sdf, stage, where: str, pb: Playback, frames: list[int]) -> None:
    pts = UsdGeom.Points.Define(stage, where)
    group = pb.group_of_point
    colors = np.array([GROUP_COLORS[g % len(GROUP_COLORS)] if g >= 0 else REST_COLOR for g in group])
    pts.CreateDisplayColorPrimvar(UsdGeom.Tokens.vertex).Set(_vec3f(Vt, colors))
    UsdGeom.PrimvarsAPI(pts).CreatePrimvar("group", Sdf.ValueTypeNames.IntArray, UsdGeom.Tokens.vertex).Set(
        Vt.IntArray.FromNumpy(group.astype(np.int32)))
    pts.CreateWidthsAttr(Vt.FloatArray([CONTROL_WIDTH * pb.body_length]))
    pts.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    points, extent = pts.CreatePointsAttr(), pts.CreateExtentAttr()
    for start in range(0, len(frames), CHUNK):
        chunk = frames[start:start + CHUNK]
        for f, p in zip(chunk, pb.control_points_at(chunk)):
            points.Set(_vec3f(Vt, p), f)
            extent.Set(_extent(Vt, p), f)


def _path(UsdGeom, Vt, stage, where: str, pb: Playback, rgb) -> None:
    curve = UsdGeom.BasisCurves.Define(stage, where)
    curve.CreateTypeAttr(UsdGeom.Tokens.cubic)
    curve.CreateBasisAttr(UsdGeom.Tokens.bezier)
    curve.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    curve.CreateCurveVertexCountsAttr(Vt.IntArray([len(pb.path)]))
    curve.CreatePointsAttr(_vec3f(Vt, pb.path))
    curve.CreateExtentAttr(_extent(Vt, pb.path_points))
    curve.CreateWidthsAttr(Vt.FloatArray([PATH_WIDTH * pb.body_length]))
    curve.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curve.CreateDisplayColorAttr(_color(Vt, rgb))


def _trail(UsdGeom, Vt, stage, where: str, pb: Playback, frames: list[int]) -> None:
    curve = UsdGeom.BasisCurves.Define(stage, where)
    curve.CreateTypeAttr(UsdGeom.Tokens.linear)
    curve.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    curve.CreateWidthsAttr(Vt.FloatArray([TRAIL_WIDTH * pb.body_length]))
    curve.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curve.CreateDisplayColorAttr(_color(Vt, TRAIL_COLOR))
    counts, points, extent = curve.CreateCurveVertexCountsAttr(), curve.CreatePointsAttr(), curve.CreateExtentAttr()
    for f in frames:
        pts = pb.position[: f + 1] if f > 0 else np.repeat(pb.position[:1], 2, axis=0)
        counts.Set(Vt.IntArray([len(pts)]), f)
        points.Set(_vec3f(Vt, pts), f)
        extent.Set(_extent(Vt, pts), f)


def arrow_mesh(sides: int = ARROW_SIDES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A unit arrow along +x from the origin (its tail): a shaft of radius 0.05 to x = 0.7 and a cone
    of radius 0.12 to the tip at x = 1. -> ``(points [V, 3], face vertex counts [F], indices)``."""
    a = 2 * np.pi * np.arange(sides) / sides
    ring = lambda x, r: np.stack([np.full(sides, x), r * np.cos(a), r * np.sin(a)], -1)  # noqa: E731
    pts = np.concatenate([ring(0.0, 0.05), ring(0.7, 0.05), ring(0.7, 0.12), [[0.0, 0, 0], [1.0, 0, 0]]])
    tail, tip = 3 * sides, 3 * sides + 1
    counts, idx = [], []
    for k in range(sides):
        n = (k + 1) % sides
        faces = [[k, n, sides + n, sides + k],  # the shaft (outward, counter-clockwise)
                 [sides + k, sides + n, 2 * sides + n, 2 * sides + k],  # the cone's base, shaft to rim
                 [2 * sides + k, 2 * sides + n, tip],  # the cone
                 [tail, n, k]]  # the tail's cap
        for face in faces:
            counts.append(len(face))
            idx += face
    return pts, np.asarray(counts), np.asarray(idx)


def turn_from_x(v: np.ndarray) -> np.ndarray:
    """Unit quaternions ``[N, 4]`` (w, x, y, z) that turn +x onto the directions of ``v: [N, 3]``
    (the identity for a zero vector; a half turn about +z for -x)."""
    speed = np.linalg.norm(v, axis=-1, keepdims=True)
    d = np.where(speed > 0, v / np.maximum(speed, 1e-300), [1.0, 0.0, 0.0])
    q = np.concatenate([1.0 + d[:, :1], np.zeros_like(d[:, :1]), -d[:, 2:3], d[:, 1:2]], -1)  # x cross d
    opposite = q[:, 0] < 1e-9
    q[opposite] = [0.0, 0.0, 0.0, 1.0]
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _water(UsdGeom, Vt, stage, where: str, pb: Playback, bounds, frames: list[int]) -> None:
    lw = LatticeWater(pb.water_current, lattice(*bounds))
    picks = np.unique(np.linspace(0, pb.n_frames - 1, min(pb.n_frames, WATER_TIMES)).round().astype(int))
    fastest = max(lw.max_speed(pb.time[picks]), 1e-9)
    inst = UsdGeom.PointInstancer.Define(stage, where)
    arrow = UsdGeom.Mesh.Define(stage, f"{where}/arrow")
    pts, counts, idx = arrow_mesh()
    arrow.CreatePointsAttr(_vec3f(Vt, pts))
    arrow.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
    arrow.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(idx.astype(np.int32)))
    arrow.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    arrow.CreateExtentAttr(_extent(Vt, pts))
    arrow.CreateDisplayColorAttr(_color(Vt, WATER_COLOR))
    inst.CreatePrototypesRel().SetTargets([arrow.GetPath()])
    inst.CreateProtoIndicesAttr(Vt.IntArray.FromNumpy(np.zeros(len(lw.points), dtype=np.int32)))
    inst.CreatePositionsAttr(_vec3f(Vt, lw.points))
    orientations, scales = inst.CreateOrientationsAttr(), inst.CreateScalesAttr()
    factor = WATER_SCALE * lw.lattice.spacing / fastest
    states = lw.state(pb.time[frames])  # the longest run's times: the timeline's
    shown = None
    for k, (f, state) in enumerate(zip(frames, states)):
        if shown is not None and k < len(frames) - 1 and not lw.changed(shown, state, fastest):
            continue
        v = lw.velocities(state=state)
        q = turn_from_x(v)
        orientations.Set(Vt.QuathArray.FromNumpy(np.ascontiguousarray(q[:, [1, 2, 3, 0]], dtype=np.float16)), f)
        scales.Set(_vec3f(Vt, np.repeat(factor * np.linalg.norm(v, axis=1, keepdims=True), 3, axis=1)), f)
        shown = state
