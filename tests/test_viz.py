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
from .pixel_helpers import blueish as _blueish, orangeish as _orangeish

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


def _check(player, what: str, on: bool):
    """Tick (or clear) the player's check box ``what`` as a click does."""
    box = player.checkboxes[what]
    box.GetRepresentation().SetState(int(on))
    box.InvokeEvent("StateChangedEvent")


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
    # the uniform current changes along the run: a water frame per frame written, everywhere the current
    water = ET.parse(out / "water.pvd").getroot().findall(".//DataSet")
    assert [float(s.get("timestep")) for s in water] == times
    img = pv.read(out / water[3].get("file"))
    f = int(water[3].get("file")[-9:-4])
    np.testing.assert_allclose(img.point_data["velocity"], np.broadcast_to(run["current"][f], (img.n_points, 3)),
                               atol=1e-12)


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


def test_plot_of_a_simulated_run_shows_the_water_it_felt_or_says_what_is_missing(run, tmp_path, capsys):
    assert main(["plot", str(run.source), "-o", str(tmp_path / "p")]) == 0  # a current: the water panel alone
    assert sorted(p.name for p in (tmp_path / "p").iterdir()) == ["water.png"]
    still = tmp_path / "still.npz"
    save_run(still, dict(run, current=np.zeros_like(run["current"])))
    assert main(["plot", str(still), "-o", str(tmp_path / "q")]) == 2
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


# ---------------------------------------------------------------- the water of a field scene

VORTEX = dict(center=[1.2, 0.5, 0.0], circulation=0.3, core_radius=0.2)
DRIFT = [0.0, 0.01, 0.0]  # a uniform part that ramps in over the first 3 s
FIELD = ("water.current={field: sum, parts: [{field: vortex, center: [1.2, 0.5, 0], axis: [0, 0, 1], "
         "circulation: 0.3, core_radius: 0.2}, {field: uniform, velocity: [0, 0.01, 0], "
         "schedule: [{t: 0, scale: 0}, {t: 3, scale: 1}]}]}")


def _vortex_speed(rho):
    g, rc = VORTEX["circulation"], VORTEX["core_radius"]
    return g / (2 * np.pi * rho) * (1 - np.exp(-rho ** 2 / rc ** 2))


@pytest.fixture(scope="module")
def field_run(tmp_path_factory):
    """Two cycles in a Lamb-Oseen vortex beside the path, plus a uniform drift ramping in."""
    world = build_world(load_scene(SCENES / "straight.yaml", [FIELD]), dtype="float64")
    path = tmp_path_factory.mktemp("viz_field") / "field.npz"
    save_run(path, simulate(world, load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)[:2]))
    return load_run(path)


def test_the_lattice_samples_the_fields_formula(field_run):
    from torchagent.viz.water import lattice, run_water, sample

    lo, hi = np.array([0.0, -0.5, -0.3]), np.array([2.4, 1.0, 0.3])
    lat = lattice(lo, hi, 13)
    assert lat.shape == (13, 8, 4) and lat.spacing == pytest.approx(0.2)  # 1.5 m across: 7 spacings, centred
    pts, v = sample(run_water(field_run), lo, hi, 13, t=1.5)  # the drift at half its scale
    np.testing.assert_allclose(pts[1] - pts[0], [0.2, 0, 0], atol=1e-12)  # x fastest (VTK's order)
    np.testing.assert_allclose(pts[13] - pts[0], [0, 0.2, 0], atol=1e-12)
    assert pts.min(0) == pytest.approx(lo + [0, 0.05, 0]) and pts.max(0) == pytest.approx(hi - [0, 0.05, 0])
    r = pts[:, :2] - VORTEX["center"][:2]
    rho = np.linalg.norm(r, axis=1)
    ok = rho > 1e-6
    swirl = v[:, :2] - 0.5 * np.array(DRIFT[:2])
    tangential = (swirl[:, 1] * r[:, 0] - swirl[:, 0] * r[:, 1])[ok] / rho[ok]  # counter-clockwise about +z
    radial = (swirl[:, 0] * r[:, 0] + swirl[:, 1] * r[:, 1])[ok] / rho[ok]
    np.testing.assert_allclose(tangential, _vortex_speed(rho[ok]), atol=1e-12)
    assert np.abs(radial).max() < 1e-12 and np.abs(v[:, 2]).max() < 1e-12
    assert tangential.max() > 0.1  # near the core, not a field of zeros


def test_lattice_water_is_the_sample_at_every_time_and_knows_when_it_changed(field_run):
    from torchagent.viz.water import LatticeWater, lattice, run_water, sample

    c = run_water(field_run)
    lo, hi = np.array([0.0, -0.5, -0.3]), np.array([2.4, 1.0, 0.3])
    lw = LatticeWater(c, lattice(lo, hi, 9))
    for t in (0.0, 1.0, 2.9, 4.0):
        np.testing.assert_allclose(lw.velocities(t), sample(c, lo, hi, 9, t)[1], atol=1e-14)
    s = lw.state(np.array([0.0, 1.0, 3.0, 4.0]))
    assert not lw.changed(s[2], s[3], 0.15)  # the ramp is over: the same water
    assert lw.changed(s[0], s[1], 0.15)  # a third of 0.01 m/s: over 2 % of 0.15
    assert not lw.changed(s[0], s[1], 1.0)  # ... but under 2 % of 1 m/s


def test_the_run_shows_the_water_it_felt_the_scenes_or_the_truths(field_run, tmp_path):
    import yaml

    from torchagent.viz.water import run_water

    scene = field_run.scene_dict()
    vortex = scene["water"]["current"]
    felt = run_water(field_run)
    assert felt.field is not None and felt.field.kinds == ("vortex",)
    # simulate swims the scene's water: a truth.current in the scene is not what it felt
    with_truth = dict(scene, truth={"current": [0.0, 0.0, 0.0]})
    a = tmp_path / "a.npz"
    save_run(a, dict(field_run, scene=yaml.safe_dump(with_truth)))
    assert run_water(load_run(a)).field is not None
    # a swim swims the truth: the field in truth.current, still water believed
    swapped = dict(scene, water={"current": [0.0, 0.0, 0.0]}, truth={"current": vortex})
    b = tmp_path / "b.npz"
    save_run(b, dict(field_run, scene=yaml.safe_dump(swapped)))
    assert run_water(load_run(b)).field is not None
    save_run(b, dict(field_run, scene=yaml.safe_dump(dict(scene, water={"current": [0.0, 0.0, 0.0]}))))
    assert run_water(load_run(b)).field is None


def test_render_draws_the_field_as_arrows_redrawn_only_when_it_changes(field_run, run):
    check_offscreen()
    pl, stage = make_stage(field_run, (480, 360))
    try:
        lw = stage.pb.water
        assert "water" in pl.actors and lw.points.shape == (lw.lattice.n_points, 3)
        glyphs = stage.water_glyphs
        arrow = stage._water_arrow.n_points
        assert glyphs.n_points == lw.lattice.n_points * arrow
        speed = np.linalg.norm(lw.velocities(0.0), axis=1)
        np.testing.assert_allclose(glyphs.point_data["speed"][::arrow], speed, atol=1e-12)
        last = field_run.n_frames - 1
        stage.update(100)  # t = 3.3 s: the drift has ramped in
        drawn = stage._water_state
        np.testing.assert_allclose(np.linalg.norm(lw.velocities(3.3), axis=1), glyphs.point_data["speed"][::arrow],
                                   atol=1e-12)
        stage.update(last)
        assert stage._water_state is drawn  # steady since: not redrawn
        stage.update(30)
        assert stage._water_state is not drawn
        img = pl.screenshot(return_img=True).astype(int)
        stage.set_visible("water", False)
        pl.render()
        hidden = pl.screenshot(return_img=True).astype(int)
        assert (np.abs(img - hidden).sum(-1) > 0).sum() > 500  # the arrows cover pixels
    finally:
        pl.close()
    pl, stage = make_stage(field_run, (160, 120), water=False)
    pl2, stage2 = make_stage(run, (160, 120))
    try:
        assert "water" not in pl.actors and "water" not in pl2.actors  # hidden; a uniform current: its arrow alone
    finally:
        pl.close()
        pl2.close()


def test_the_player_toggles_the_water(field_run, run):
    p = Player(field_run, off_screen=True, size=(480, 360), resolution=4)
    q = Player(run, off_screen=True, size=(320, 240), resolution=4)
    try:
        assert p.stage.water_actor.GetVisibility() and "water" in p.checkboxes and "water" not in q.checkboxes
        _key(p, "o")
        assert not p.stage.water_actor.GetVisibility()
        _check(p, "water", True)
        assert p.stage.water_actor.GetVisibility()
    finally:
        p.pl.close()
        q.pl.close()


def test_export_writes_the_field_as_image_data(field_run, tmp_path):
    from torchagent.flowconfig import load_grid
    from torchagent.viz.water import run_water, velocity_at

    out = tmp_path / "pv"
    assert main(["export", str(field_run.source), "-o", str(out), "--every", "40"]) == 0
    sets = ET.parse(out / "water.pvd").getroot().findall(".//DataSet")
    assert len(sets) == len(range(0, field_run.n_frames, 40)) + ((field_run.n_frames - 1) % 40 != 0)
    name = sets[-1].get("file")
    img = pv.read(out / name)
    assert img.dimensions[0] == 32 and img.spacing[0] == img.spacing[1] == img.spacing[2]
    assert img.point_data["velocity"].shape == (img.n_points, 3)
    lo, hi = img.bounds[::2], img.bounds[1::2]
    assert lo[0] < field_run["position"][:, 0].min() and hi[0] > 2.4  # the path and the trajectory inside
    t = float(field_run["time"][int(name[-9:-4])])
    k = img.n_points // 2 + 5
    point = img.points[k]
    np.testing.assert_allclose(img.point_data["velocity"][k], velocity_at(run_water(field_run), point[None], t)[0],
                               atol=1e-12)
    origin, spacing, values = load_grid(out / name, "x", "water")  # a grid field's file, read as one
    assert values.shape == tuple(img.dimensions) + (3,)


def test_plot_shows_the_water_felt_along_the_trajectory(field_run, tmp_path):
    imageio = pytest.importorskip("imageio.v2")
    assert main(["plot", str(field_run.source), "-o", str(tmp_path / "p")]) == 0
    img = imageio.imread(str(tmp_path / "p" / "water.png"))
    assert img.shape[0] > 100 and img.std() > 5


# ---------------------------------------------------------------- the predicted trail of a run with a horizon


@pytest.fixture(scope="module")
def horizon_run(tmp_path_factory):
    """Two cycles in a fast side current with a sequence of two cycles a cycle (as a horizon's run
    holds it): the predicted trail reaches a body length and more beside the body."""
    world = build_world(load_scene(SCENES / "straight.yaml", ["water.current=[0, 0.6, 0]"]), dtype="float64")
    strokes = load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)[:2]
    fields = simulate(world, strokes)
    fields["sequence"] = np.stack([strokes, strokes], 1)  # [C, H = 2, K, 2]
    path = tmp_path_factory.mktemp("horizon") / "horizon.npz"
    save_run(path, fields)
    check_offscreen()
    return load_run(path)


def _far_predicted(stage, frame):
    """The predicted points at ``frame`` more than 0.7 body lengths from the body's centre."""
    pts = stage.pb.predicted(frame)
    return pts[np.linalg.norm(pts - stage.pb.position[frame], axis=1) > 0.7 * stage.pb.body_length]


def test_the_predicted_trail_is_drawn_faint_where_the_prediction_goes_and_toggles_off(horizon_run):
    """Beyond the body, the faint magenta on the white; over it, the body's colour shifted to magenta."""
    from .pixel_helpers import magentaish, patch
    pl, stage = make_stage(horizon_run, (480, 360))
    try:
        assert stage.show["prediction"] and "prediction" in pl.actors
        stage.set_visible("control_points", False)
        stage.update(0)
        far = _far_predicted(stage, 0)
        pts = stage.pb.predicted(0)
        over = pts[(np.linalg.norm(pts - stage.pb.position[0], axis=1) < 0.3 * stage.pb.body_length)][1:]
        assert len(far) >= 4 and len(over) >= 1
        on = pl.screenshot(return_img=True)
        px, px_over = [world_to_pixel(pl, p) for p in far], [world_to_pixel(pl, p) for p in over]
        stage.set_visible("prediction", False)
        off = pl.screenshot(return_img=True)
    finally:
        pl.close()
    # over the body too (drawn in front of it): there the body's blue turns towards magenta
    for cr in px_over:
        d = patch(on, *cr, half=1).astype(int) - patch(off, *cr, half=1).astype(int)
        assert (d[:, 0] - d[:, 1] > 30).any(), cr
    hits_on = [any(magentaish(c) for c in patch(on, *cr)) for cr in px]
    hits_off = [any(magentaish(c) for c in patch(off, *cr)) for cr in px]
    assert np.mean(hits_on) >= 0.8 and not any(hits_off)
    assert all(not (patch(on, *cr) < 60).all() for cr in px)  # faint: no dark pixel where it is alone
    changed = np.abs(on.astype(int) - off.astype(int)).sum(-1) > 30
    rows, cols = np.nonzero(changed)
    assert changed.sum() > 20 and all(np.hypot(*(np.array([cols, rows]).T - cr).T).min() < 40 for cr in px)


def test_a_run_without_a_sequence_renders_as_before(run, tmp_path):
    pl, stage = make_stage(run, (320, 240))
    try:
        assert stage.pb.prediction is None and stage.prediction_actor is None and "prediction" not in pl.actors
    finally:
        pl.close()
    assert main(["render", str(run.source), "-o", str(tmp_path / "a.png"), "--size", "320x240"]) == 0
    assert main(["render", str(run.source), "-o", str(tmp_path / "b.png"), "--size", "320x240", "--no-prediction"]) == 0
    import imageio.v2 as imageio
    np.testing.assert_array_equal(imageio.imread(str(tmp_path / "a.png")), imageio.imread(str(tmp_path / "b.png")))


def test_the_player_moves_the_predicted_trail_with_the_frame_and_toggles_it(horizon_run, run):
    p = Player(horizon_run, off_screen=True, size=(320, 240), resolution=4)
    try:
        assert "prediction" in p.checkboxes
        first = np.array(p.stage.prediction.points)
        np.testing.assert_allclose(first, p.pb.predicted(0))
        p.seek(90)  # cycle 2, half way: its own prediction, from the frame's time on
        now = np.array(p.stage.prediction.points)
        np.testing.assert_allclose(now, p.pb.predicted(90))
        np.testing.assert_allclose(now[-1], p.pb.prediction.centres[1, -1])
        assert len(now) < len(first) and np.abs(now[-1] - first[-1]).max() > 0.1
        _key(p, "Right")
        np.testing.assert_allclose(np.array(p.stage.prediction.points), p.pb.predicted(91))
        _key(p, "a")
        assert not p.stage.prediction_actor.GetVisibility()
        _check(p, "prediction", True)
        assert p.stage.prediction_actor.GetVisibility()
    finally:
        p.pl.close()
    q = Player(run, off_screen=True, size=(320, 240), resolution=4)
    try:
        assert "prediction" not in q.checkboxes
        _key(q, "a")  # nothing to toggle: no error
    finally:
        q.pl.close()
