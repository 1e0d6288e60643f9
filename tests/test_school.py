"""Several swimmers in one view: adapt of several scenes in one batch; play, render and export
(VTK and USD) of several runs together on one timeline, each in its own colour, with a legend."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from torchagent.cli import main
from torchagent.config import load_scene, load_strokes
from torchagent.runfile import load_run, save_run
from torchagent.scene import build_world, simulate

from .conftest import SCENES
from .pixel_helpers import direction as _direction

pv = pytest.importorskip("pyvista", reason="the viz extra is not installed")

from torchagent.viz.backend import check_offscreen  # noqa: E402
from torchagent.viz.player import Player  # noqa: E402
from torchagent.viz.render import make_view, world_to_pixel  # noqa: E402
from torchagent.viz.swimmers import swimmer_colors  # noqa: E402

OFFSETS = {"left": 1.3, "middle": 0.0, "right": -1.3}  # y of each path, m: more than a body length apart
CYCLES = {"left": 1, "middle": 2, "right": 1}  # the middle one swims on after the others ended


def _scene_file(folder, name: str, y: float):
    text = (SCENES / "straight.yaml").read_text().replace("agent: agents/", f"agent: {SCENES}/agents/")
    text = text.replace("[[0, 0, 0], [0.8, 0, 0], [1.6, 0, 0], [2.4, 0, 0]]",
                        f"[[0, {y}, 0], [0.8, {y}, 0], [1.6, {y}, 0], [2.4, {y}, 0]]")
    path = folder / f"{name}.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("school")
    strokes = load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)
    out = []
    for name, y in OFFSETS.items():
        world = build_world(load_scene(_scene_file(folder, name, y)))
        save_run(folder / f"{name}.npz", simulate(world, strokes[:CYCLES[name]]))
        out.append(load_run(folder / f"{name}.npz"))
    check_offscreen()
    return out


def test_all_three_bodies_are_drawn_each_in_its_colour(runs, tmp_path):
    pl, view = make_view(runs, (480, 360))
    try:
        assert {f"agent:{n}" for n in OFFSETS} <= set(pl.actors) and {f"path:{n}" for n in OFFSETS} <= set(pl.actors)
        legend = pl.legend
        assert legend is not None and legend.GetNumberOfEntries() == 3
        assert [legend.GetEntryString(i) for i in range(3)] == list(OFFSETS)
        view.set_visible("control_points", False)
        colors = [_direction(body) for body, _ in swimmer_colors(3)]
        for frame in (0, view.n_frames - 1):
            view.update(frame)
            img = pl.screenshot(return_img=True)
            for i, run in enumerate(runs):
                c, r = world_to_pixel(pl, view.positions(frame)[i])
                patch = img[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3].reshape(-1, 3).mean(0)
                closest = int(np.argmax([_direction(patch) @ col for col in colors]))
                assert closest == i, (frame, i, patch)
        assert "middle: cycle 2" in view.overlay_text() and "left: cycle 1" in view.overlay_text()
        assert "(ended)" in view.overlay_text()
    finally:
        pl.close()
    assert main(["render", *[str(r.source) for r in runs], "-o", str(tmp_path / "s.png"), "--size", "160x128"]) == 0
    assert (tmp_path / "s.png").stat().st_size > 0


def test_a_run_that_ended_stays_at_its_last_frame(runs):
    pl, view = make_view(runs, (160, 128))
    try:
        assert view.n_frames == runs[1].n_frames > runs[0].n_frames
        view.update(view.n_frames - 1)
        left = view.stages[0]
        assert left.frame == runs[0].n_frames - 1
        np.testing.assert_allclose(np.asarray(left.surface.points), left.pb.surface(runs[0].n_frames - 1))
    finally:
        pl.close()


def _key(player, key):
    iren = player.pl.iren.interactor
    iren.SetKeySym(key)
    iren.InvokeEvent("KeyPressEvent")


def test_the_follow_camera_frames_all_or_the_one_picked(runs):
    p = Player(runs, off_screen=True, size=(160, 128), resolution=3)
    try:
        assert p.n_frames == runs[1].n_frames
        _key(p, "2")
        p.seek(40)
        np.testing.assert_allclose(p.pl.camera.focal_point, runs[1]["position"][40], atol=1e-6)
        _key(p, "0")
        p.seek(100)
        pos = np.stack([r["position"][min(100, r.n_frames - 1)] for r in runs])
        np.testing.assert_allclose(p.pl.camera.focal_point, (pos.min(0) + pos.max(0)) / 2, atol=1e-6)
        # every swimmer is in the picture
        img_w, img_h = p.pl.window_size
        for x in pos:
            c, r = world_to_pixel(p.pl, x)
            assert 0 <= c < img_w and 0 <= r < img_h
    finally:
        p.pl.close()


def test_the_export_holds_three_meshes_vtk_and_usd(runs, tmp_path):
    files = [str(r.source) for r in runs]
    assert main(["export", *files, "-o", str(tmp_path / "vtk"), "--every", "30"]) == 0
    sets = ET.parse(tmp_path / "vtk" / "agents.pvd").getroot().findall(".//DataSet")
    assert sorted({s.get("part") for s in sets}) == ["0", "1", "2"]
    left = [s for s in sets if s.get("part") == "0"]
    middle = [s for s in sets if s.get("part") == "1"]
    assert [s.get("timestep") for s in left] == [s.get("timestep") for s in middle]  # one timeline
    assert left[-1].get("file") == left[-2].get("file") == "left/agent/agent_00060.vtp"  # held at its end
    assert (tmp_path / "vtk" / "middle" / "agent.pvd").exists()

    pxr = pytest.importorskip("pxr", reason="the usd extra is not installed")  # noqa: F841
    from pxr import Usd, UsdGeom

    assert main(["export", *files, "-o", str(tmp_path / "school.usda"), "--every", "10", "--resolution", "3"]) == 0
    stage = Usd.Stage.Open(str(tmp_path / "school.usda"))
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert [str(p.GetPath()) for p in meshes] == [f"/World/{n}/body" for n in OFFSETS]
    assert stage.GetEndTimeCode() == runs[1].n_frames - 1
    left_points = UsdGeom.Mesh(meshes[0]).GetPointsAttr()
    assert left_points.GetTimeSamples()[-1] == runs[0].n_frames - 1
    np.testing.assert_array_equal(np.asarray(left_points.Get(stage.GetEndTimeCode())),
                                  np.asarray(left_points.Get(runs[0].n_frames - 1)))  # held past its end
    colors = [tuple(UsdGeom.Mesh(m).GetDisplayColorAttr().Get()[0]) for m in meshes]
    np.testing.assert_allclose(colors, [body for body, _ in swimmer_colors(3)], atol=1e-6)


def test_adapt_swims_several_scenes_in_one_batch(tmp_path, capsys):
    scenes = [str(_scene_file(tmp_path, name, y)) for name, y in OFFSETS.items()]
    out = tmp_path / "school"
    assert main(["adapt", *scenes[:2], "-o", str(out), "--set", "planner.max_cycles=1", "--set",
                 "water.current=[0, 0.02, 0]", "--fallback", "0", "--robust", "0", "-q"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2 and all("wrote" in line for line in lines)
    a, b = load_run(out / "left.npz"), load_run(out / "middle.npz")
    assert len(a["strokes"]) == len(b["strokes"]) == 1
    np.testing.assert_allclose(a["position"][0, 1] - b["position"][0, 1], 1.3, atol=1e-6)
    assert "current_estimate" in a and not np.array_equal(a["position"][-1] - a["position"][0],
                                                          np.zeros(3))


def test_the_shipped_school_swims_as_one_batch():
    """The README's example: three scenes through vortex_beside's water that a batch accepts."""
    from torchagent.agree import check_batch

    files = sorted((SCENES / "school").glob("*.yaml"))
    assert [f.stem for f in files] == ["across", "beside", "far"]
    scenes = [load_scene(f) for f in files]
    check_batch([build_world(sc) for sc in scenes])
    vortex = load_scene(SCENES / "vortex_beside.yaml")
    assert all(sc.water == vortex.water and sc.planner == vortex.planner for sc in scenes)
    starts = np.array([sc.path[0] for sc in scenes])
    gaps = np.abs(starts[:, None, 1] - starts[None, :, 1])[np.triu_indices(3, 1)]
    assert gaps.min() > build_world(scenes[0]).model.body_length  # the bodies do not overlap
