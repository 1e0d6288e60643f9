"""Playback, rendering, export and plots, off-screen, looking at real pixels."""
from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from torchagent.cli import main
from torchagent.config import load_scene, load_strokes
from torchagent.runfile import load_run, save_run
from torchagent.scene import build_world, simulate

from .conftest import ROOT, SCENES

pv = pytest.importorskip("pyvista", reason="the viz extra is not installed")

from torchagent.viz.backend import check_offscreen  # noqa: E402
from torchagent.viz.player import Player  # noqa: E402
from torchagent.viz.render import make_stage, render, round_size, world_to_pixel  # noqa: E402


@pytest.fixture(scope="module")
def run_file(tmp_path_factory):
    """Two cycles of the symmetric stroke along a path, with a side current and forces."""
    scene = load_scene(SCENES / "straight.yaml", ["water.current=[{t: 0, velocity: [0, 0, 0]}, {t: 4, velocity: [0, 0.05, 0]}]"])
    world = build_world(scene, dtype="float64")
    strokes = load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)[:2]
    path = tmp_path_factory.mktemp("viz") / "run.npz"
    save_run(path, simulate(world, strokes, record_forces=True))
    return path


@pytest.fixture(scope="module")
def run(run_file):
    check_offscreen()
    return load_run(run_file)


def _blueish(px):
    r, g, b = (int(c) for c in px[:3])
    return b > r + 40 and b > 90


def _orangeish(px):
    r, g, b = (int(c) for c in px[:3])
    return r > 150 and b < 110 and r > g


def test_offscreen_backend_works():
    assert "OpenGL" in check_offscreen() or "Window" in check_offscreen()


def test_agent_appears_where_its_position_says(run):
    pl, stage = make_stage(run, (480, 360))
    try:
        for frame in (0, run.n_frames - 1):
            stage.update(frame)
            img = pl.screenshot(return_img=True)
            # the centre of mass lies inside the bell: look at the pixels around its projection
            c, r = world_to_pixel(pl, run["position"][frame])
            patch = img[max(r - 4, 0):r + 5, max(c - 4, 0):c + 5].reshape(-1, 3)
            assert np.mean([_blueish(p) for p in patch]) > 0.5, (frame, c, r)
            # and far from it, the background is white
            assert (img[5:15, -15:-5] > 240).all()
    finally:
        pl.close()


def test_the_path_colour_lies_along_the_path(run):
    pl, stage = make_stage(run, (480, 360))
    try:
        stage.set_visible("control_points", False)
        stage.update(0)
        img = pl.screenshot(return_img=True)
        pts = stage.pb.path_points
        far = pts[np.linalg.norm(pts - run["position"][0], axis=1) > 0.6 * stage.pb.body_length]
        hits = 0
        for p in far[::10]:
            c, r = world_to_pixel(pl, p)
            patch = img[max(r - 2, 0):r + 3, max(c - 2, 0):c + 3].reshape(-1, 3)
            hits += any(_orangeish(px) for px in patch)
        assert hits >= 0.8 * len(far[::10])
    finally:
        pl.close()


def test_playback_element_centres_match_the_simulation(run):
    from torchagent.viz.frames import Playback
    pb = Playback(run, resolution=4)
    for f in (0, 77, run.n_frames - 1):
        np.testing.assert_allclose(pb.element_centres(f), run["elements"][f], atol=1e-9)


def test_consecutive_frames_of_a_moving_agent_differ(run):
    pl, stage = make_stage(run, (320, 240))
    try:
        stage.update(30)
        a = pl.screenshot(return_img=True).astype(int)
        stage.update(31)
        b = pl.screenshot(return_img=True).astype(int)
        stage.update(31)
        c = pl.screenshot(return_img=True).astype(int)
    finally:
        pl.close()
    assert np.abs(a - b).sum() > 1000
    assert np.array_equal(b, c)


def test_mp4_reads_back_with_the_right_frame_count(run, tmp_path, capsys):
    imageio = pytest.importorskip("imageio.v2")
    out = tmp_path / "run.mp4"
    code = main(["render", str(run.source), "-o", str(out), "--size", "330x250", "--every", "6"])
    assert code == 0
    assert "rounded to 336x256" in capsys.readouterr().out
    reader = imageio.get_reader(str(out), format="FFMPEG")
    count = reader.count_frames()
    first, last = reader.get_data(0), reader.get_data(count - 1)
    reader.close()
    expect = len(range(0, run.n_frames, 6)) + (0 if (run.n_frames - 1) % 6 == 0 else 1)
    assert count == expect
    assert first.shape == (256, 336, 3)
    assert np.abs(first.astype(int) - last.astype(int)).sum() > 1000


def test_gif_and_png_strip(run, tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    gif = render(run, tmp_path / "run.gif", size=(160, 120), every=30)
    assert len(imageio.mimread(str(gif))) == len(range(0, run.n_frames, 30)) + ((run.n_frames - 1) % 30 != 0)
    strip = render(run, tmp_path / "strip.png", size=(320, 240), strip=4)
    single = render(run, tmp_path / "one.png", size=(320, 240), frame=0)
    a, b = imageio.imread(str(strip)), imageio.imread(str(single))
    count_blue = lambda img: sum(_blueish(p) for p in img[::4, ::4].reshape(-1, img.shape[-1]))
    assert count_blue(a) > 1.25 * count_blue(b)  # four (overlapping) bodies cover more than one


def test_bad_render_requests(run, tmp_path, capsys):
    assert main(["render", str(run.source), "-o", str(tmp_path / "x.avi")]) == 2
    assert "unknown output format" in capsys.readouterr().err
    assert main(["render", str(run.source), "-o", str(tmp_path / "x.png"), "--frame", "100000"]) == 2
    assert "out of range" in capsys.readouterr().err
    bad = tmp_path / "bad.npz"
    bad.write_text("nope")
    assert main(["render", str(bad), "-o", str(tmp_path / "x.png")]) == 2
    assert "not a readable .npz" in capsys.readouterr().err
    assert round_size((640, 480)) == (640, 480) and round_size((100, 9)) == (96, 16)


# ---------------------------------------------------------------- the interactive player


@pytest.fixture
def player(run):
    p = Player(run, off_screen=True, size=(480, 360), resolution=4)
    yield p
    p.pl.close()


def _key(player, key):
    iren = player.pl.iren.interactor
    iren.SetKeySym(key)
    iren.InvokeEvent("KeyPressEvent")


def test_keys_step_play_and_speed(player):
    assert player.frame == 0 and not player.playing
    _key(player, "Right")
    _key(player, "Right")
    assert player.frame == 2
    _key(player, "Left")
    assert player.frame == 1
    _key(player, "End")
    assert player.frame == player.pb.n_frames - 1
    _key(player, "Home")
    _key(player, "space")
    assert player.playing
    player.tick(10 * player.sim_dt)
    assert player.frame == 10
    _key(player, "Up")
    assert player.speed == 2.0
    player.tick(5 * player.sim_dt)
    assert player.frame == 20
    _key(player, "space")
    player.tick(1.0)
    assert player.frame == 20 and not player.playing
    _key(player, "Down")
    _key(player, "Down")
    assert player.speed == 0.5


def test_slider_scrubs_time_and_moves_the_body(player):
    before = np.array(player.stage.surface.points)
    slider = player.time_slider
    slider.GetRepresentation().SetValue(90)
    slider.InvokeEvent("EndInteractionEvent")
    assert player.frame == 90
    after = np.array(player.stage.surface.points)
    np.testing.assert_allclose(after, player.pb.surface(90))
    assert np.abs(after - before).max() > 0.01
    speed = player.speed_slider
    speed.GetRepresentation().SetValue(4.0)
    speed.InvokeEvent("EndInteractionEvent")
    assert player.speed == 4.0


def test_checkboxes_toggle_what_is_shown(player):
    box = player.checkboxes["control_points"]
    box.GetRepresentation().SetState(0)
    box.InvokeEvent("StateChangedEvent")
    assert not player.stage.show["control_points"] and not player.stage.ctrl_actor.GetVisibility()
    _key(player, "c")
    assert player.stage.ctrl_actor.GetVisibility()
    box = player.checkboxes["forces"]
    box.GetRepresentation().SetState(1)
    box.InvokeEvent("StateChangedEvent")
    assert "forces" in player.pl.actors
    _key(player, "g")
    assert "forces" not in player.pl.actors
    _key(player, "t")
    assert not player.stage.trail_actor.GetVisibility()


def test_camera_follows_the_agent(player):
    _key(player, "f")
    assert player.following
    player.seek(120)
    np.testing.assert_allclose(player.pl.camera.focal_point, player.pb.position[120], atol=1e-6)


def test_current_arrow_follows_a_changing_current(player):
    assert "current" not in player.pl.actors  # still water at t = 0
    player.seek(player.pb.n_frames - 1)
    assert "current" in player.pl.actors


# ---------------------------------------------------------------- export and plots


def test_paraview_export(run, tmp_path, capsys):
    out = tmp_path / "pv"
    assert main(["export", str(run.source), "-o", str(out), "--every", "20"]) == 0
    tree = ET.parse(out / "agent.pvd")
    sets = tree.getroot().findall(".//DataSet")
    assert len(sets) == len(range(0, run.n_frames, 20)) + ((run.n_frames - 1) % 20 != 0)
    times = [float(s.get("timestep")) for s in sets]
    assert times == sorted(times) and times[-1] == pytest.approx(run["time"][-1])
    mesh = pv.read(out / sets[3].get("file"))
    assert mesh.n_cells == 128 and mesh.cell_data["force"].shape == (128, 3)
    assert (out / "control_points.pvd").exists() and (out / "path.vtp").exists()
    cp = pv.read(out / "control_points" / "control_points_00000.vtp")
    assert set(np.unique(cp.point_data["group"])) == set(range(-1, 8))


def test_plots_of_a_planned_run(tmp_path, capsys):
    short = ["path.control_points=[[0,0,0],[0.1,0,0],[0.2,0,0],[0.3,0,0]]", "planner.max_cycles=2",
             "optimizer.mgg.generations=20", "optimizer.mgg.families=10", "optimizer.mgg.population=20", "optimizer.mgg.children=8"]
    run = tmp_path / "plan.npz"
    assert main(["plan", str(SCENES / "straight.yaml"), "-o", str(run), "--no-compile", "-q"]
                + sum((["--set", s] for s in short), [])) == 0
    assert main(["plot", str(run), "-o", str(tmp_path / "plots")]) == 0
    import imageio.v2 as imageio
    img = imageio.imread(str(tmp_path / "plots" / "penalty.png"))
    assert img.shape[0] > 100 and img.std() > 5  # a real picture, not a blank
    assert (tmp_path / "plots" / "distance.png").exists()


def test_plot_of_a_simulated_run_says_what_is_missing(run, tmp_path, capsys):
    assert main(["plot", str(run.source), "-o", str(tmp_path / "p")]) == 2
    assert "nothing to plot" in capsys.readouterr().err


# ---------------------------------------------------------------- without the extra


def test_core_runs_without_pyvista_and_viz_names_the_extra(run_file, tmp_path):
    block = tmp_path / "block"
    block.mkdir()
    (block / "sitecustomize.py").write_text(
        "import sys\nfor name in ('pyvista', 'vtk', 'vtkmodules', 'matplotlib', 'imageio'):\n    sys.modules[name] = None\n")
    env = dict(os.environ, PYTHONPATH=f"{block}{os.pathsep}{ROOT}")
    sim = subprocess.run([sys.executable, "-m", "torchagent.cli", "simulate", str(SCENES / "straight.yaml"),
                          "--strokes", str(SCENES / "strokes" / "symmetric.yaml"), "-o", str(tmp_path / "r.npz")],
                         capture_output=True, text=True, env=env, cwd=tmp_path)
    assert sim.returncode == 0, sim.stderr
    ren = subprocess.run([sys.executable, "-m", "torchagent.cli", "render", str(run_file), "-o", str(tmp_path / "x.png")],
                         capture_output=True, text=True, env=env, cwd=tmp_path)
    assert ren.returncode == 2 and "torchagent[viz]" in ren.stderr and "Traceback" not in ren.stderr


def test_play_without_a_display_points_to_render(run_file, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["play", str(run_file)]) == 2
    assert "torchagent render" in capsys.readouterr().err


def test_a_crashing_gl_backend_becomes_a_clear_message(run_file, monkeypatch, capsys):
    """VTK segfaults without a GL library; the probe runs in a subprocess, so a crash there is a message."""
    from torchagent.viz import backend
    monkeypatch.setattr(backend, "_PROBE", "import os\nos.abort()\n")
    backend.check_offscreen.cache_clear()
    try:
        assert main(["render", str(run_file), "-o", "/tmp/never.png"]) == 2
        err = capsys.readouterr().err
        assert "libosmesa6" in err and "crashed" in err and len(err.strip().splitlines()) == 1
    finally:
        backend.check_offscreen.cache_clear()
