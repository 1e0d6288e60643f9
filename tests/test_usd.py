"""USD export, read back with pxr: the stage's settings, the body's points at every time code
against the run's tessellated surface, the path, the control points, the trail and the water."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from torchagent.cli import main
from torchagent.config import load_scene, load_strokes
from torchagent.runfile import load_run, save_run
from torchagent.scene import build_world, simulate
from torchagent.viz.frames import Playback
from torchagent.viz.stage import GROUP_COLORS, REST_COLOR

from .conftest import ROOT, SCENES

pxr = pytest.importorskip("pxr", reason="the usd extra is not installed")
from pxr import Usd, UsdGeom  # noqa: E402

F32 = np.finfo(np.float32).eps
# a vortex beside the path and a uniform drift that ramps in: the water changes along the run
FIELD = ("water.current={field: sum, parts: [{field: vortex, center: [0.6, 0.4, 0], axis: [0, 0, 1], "
         "circulation: 0.3, core_radius: 0.2}, {field: uniform, velocity: [0, 0.02, 0], "
         "schedule: [{t: 0, scale: 0}, {t: 2, scale: 1}]}]}")


@pytest.fixture(scope="module")
def field_run(tmp_path_factory):
    """One cycle of the symmetric stroke in the water above."""
    world = build_world(load_scene(SCENES / "straight.yaml", [FIELD]), dtype="float64")
    path = tmp_path_factory.mktemp("usd") / "swim.npz"
    save_run(path, simulate(world, load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)[:1]))
    return load_run(path)


@pytest.fixture(scope="module")
def stage(field_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("usd_out") / "swim.usdc"
    assert main(["export", str(field_run.source), "-o", str(out)]) == 0
    return Usd.Stage.Open(str(out))


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Turn ``v: [N, 3]`` by unit quaternions ``q: [N, 4]`` (w, x, y, z)."""
    w, u = q[:, :1], q[:, 1:]
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


def test_the_stage_plays_steps_in_real_time_z_up_in_metres(stage, field_run):
    dt = float(field_run["dt"])
    assert stage.GetTimeCodesPerSecond() == pytest.approx(1 / dt, rel=1e-12) and stage.GetTimeCodesPerSecond() > 30
    assert stage.GetFramesPerSecond() == stage.GetTimeCodesPerSecond()
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, field_run.n_frames - 1)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/World"


def test_the_bodys_points_are_the_runs_surface_at_every_step(stage, field_run):
    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/swim/body"))
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    points = mesh.GetPointsAttr()
    assert points.GetTimeSamples() == list(range(field_run.n_frames))  # one sample per step
    pb = Playback(field_run)  # the display resolution, as play shows it
    corners = pb.model.tess.corners
    assert list(mesh.GetFaceVertexIndicesAttr().Get()) == corners.ravel().tolist()
    for k in (0, 17, field_run.n_frames - 1):
        got = np.asarray(points.Get(k), dtype=np.float64)
        want = pb.surface(k)
        assert got.shape == (8 * 11 * 11, 3)
        np.testing.assert_allclose(got, want, rtol=0, atol=F32 * np.abs(want).max())
        normals = np.asarray(mesh.GetNormalsAttr().Get(k))
        np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1, atol=1e-6)
        q = got[corners]  # every quad's area vector points the way its corners' normals do
        area = np.cross(q[:, 2] - q[:, 0], q[:, 3] - q[:, 1])
        big = np.linalg.norm(area, axis=1) > 1e-8
        assert ((area * normals[corners].mean(1)).sum(1)[big] > 0).all()
    between = np.asarray(points.Get(16.5))  # USD interpolates between steps
    np.testing.assert_allclose(between, (pb.surface(16) + pb.surface(17)) / 2, atol=1e-5)


def test_the_path_is_the_scenes_cubic_bezier_and_the_groups_keep_their_colours(stage, field_run):
    curve = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/swim/path"))
    assert (curve.GetTypeAttr().Get(), curve.GetBasisAttr().Get()) == (UsdGeom.Tokens.cubic, UsdGeom.Tokens.bezier)
    scene_path = load_scene(SCENES / "straight.yaml").path
    np.testing.assert_array_equal(np.asarray(curve.GetPointsAttr().Get()), np.asarray(scene_path, np.float32))
    pts = UsdGeom.Points(stage.GetPrimAtPath("/World/swim/control_points"))
    pb = Playback(field_run)
    np.testing.assert_allclose(np.asarray(pts.GetPointsAttr().Get(30)), pb.control_points(30), atol=1e-6)
    color = UsdGeom.PrimvarsAPI(pts).GetPrimvar("displayColor")
    assert color.GetInterpolation() == UsdGeom.Tokens.vertex
    want = [GROUP_COLORS[g] if g >= 0 else REST_COLOR for g in pb.group_of_point]
    np.testing.assert_allclose(np.asarray(color.Get()), want, atol=1e-6)
    trail = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/swim/trail"))
    np.testing.assert_allclose(np.asarray(trail.GetPointsAttr().Get(25)), field_run["position"][:26], atol=1e-6)


def test_the_water_is_instanced_arrows_along_its_velocity(stage, field_run):
    from torchagent.viz.water import velocity_at

    inst = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/water"))
    positions = np.asarray(inst.GetPositionsAttr().Get(), dtype=np.float64)
    times = inst.GetOrientationsAttr().GetTimeSamples()
    assert len(times) > 2 and times[0] == 0 and times[-1] == field_run.n_frames - 1  # the drift ramps in
    k = int(times[len(times) // 2])
    q = np.array([[o.GetReal(), *o.GetImaginary()] for o in inst.GetOrientationsAttr().Get(k)])
    scale = np.asarray(inst.GetScalesAttr().Get(k))[:, 0]
    pb = Playback(field_run)
    want = velocity_at(pb.water_current, positions, float(field_run["time"][k]))
    arrows = _rotate(q, np.tile([1.0, 0, 0], (len(q), 1))) * scale[:, None]
    fast = np.linalg.norm(want, axis=1) > 0.2 * np.linalg.norm(want, axis=1).max()
    cos = (arrows * want).sum(1) / np.linalg.norm(arrows, axis=1) / np.linalg.norm(want, axis=1)
    assert (cos[fast] > 0.999).all()  # half-precision quaternions
    ratio = scale / np.maximum(np.linalg.norm(want, axis=1), 1e-12)
    np.testing.assert_allclose(ratio[fast], np.median(ratio[fast]), rtol=2e-3)  # length: speed


def test_without_usd_core_export_names_the_extra(field_run, tmp_path):
    block = tmp_path / "block"
    block.mkdir()
    (block / "sitecustomize.py").write_text("import sys\nsys.modules['pxr'] = None\n")
    env = dict(os.environ, PYTHONPATH=f"{block}{os.pathsep}{ROOT}")
    r = subprocess.run([sys.executable, "-m", "torchagent.cli", "export", str(field_run.source), "-o",
                        str(tmp_path / "x.usd")], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert r.returncode == 2 and "torchagent[usd]" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.usd").exists()
