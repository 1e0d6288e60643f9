"""The user guide's screenshots (tools/guide_screenshots.py): made again from short runs, written
small, and showing what the guide says they show: each body in its colour where its centre
projects (and not there once the body is hidden), each path's colour along the path, the water's
arrows in a field scene, the player's and the live player's controls. The committed PNGs are the
guide's: small, of the size the script writes, and linked from docs/guide.md."""
from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

from .conftest import ROOT
from .pixel_helpers import blueish, closest, orangeish, patch

pytest.importorskip("pyvista", reason="the viz extra is not installed")
Image = pytest.importorskip("PIL.Image", reason="Pillow (with matplotlib, the viz extra) is not installed")

sys.path.insert(0, str(ROOT / "tools"))
import guide_screenshots as gs  # noqa: E402

SIZE = (480, 360)
MAX_BYTES = 150_000
WHITE = (1.0, 1.0, 1.0)
BODY = "agent+control_points"  # the body hidden, and the control points drawn over it
HIDE = {"swim": (BODY, "path"), "player": (BODY,), "live": (BODY,), "school": (BODY, "path"), "field": (BODY, "water"),
        "horizon": (BODY, "prediction")}


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    """Every shot of two-cycle runs, written to a temporary folder: ``{name: (Shot, pixels read back, file)}``."""
    folder = tmp_path_factory.mktemp("guide")
    made = gs.shoot_all(gs.quick_runs(folder / "runs"), folder / "png", SIZE, hide=HIDE)
    return {name: (shot, np.asarray(Image.open(path).convert("RGB")), path) for name, (shot, path) in made.items()}


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a.astype(int) - b.astype(int)).sum(-1) > 60


@pytest.mark.parametrize("name", gs.SHOTS)
def test_each_shot_is_a_small_png_of_what_was_rendered(shots, name):
    shot, pixels, path = shots[name]
    assert path.stat().st_size < MAX_BYTES
    assert pixels.shape == (SIZE[1], SIZE[0], 3)
    np.testing.assert_array_equal(pixels, shot.image)  # the palette loses nothing more
    assert (pixels[5:15, SIZE[0] // 2:SIZE[0] // 2 + 10] > 240).all() or name == "school"  # a white background


@pytest.mark.parametrize("name", gs.SHOTS)
def test_each_body_is_drawn_in_its_colour_where_its_centre_projects(shots, name):
    shot, pixels, _ = shots[name]
    bodies = [body for body, _ in shot.colors]
    for i, (c, r) in enumerate(shot.bodies):
        assert 0 <= c < SIZE[0] and 0 <= r < SIZE[1], (name, i, c, r)
        here = patch(pixels, c, r, 3)
        if len(bodies) == 1:
            assert np.mean([blueish(p) for p in here]) > 0.5, (name, c, r)
        else:
            assert closest(here.mean(0), bodies) == i, (name, i, here.mean(0))
        gone = patch(shot.without[BODY], c, r, 3)
        assert np.mean(_changed(here, gone)) > 0.5, (name, i)  # the body's pixels, not the water's behind it


@pytest.mark.parametrize("name", ["swim", "school"])
def test_each_paths_colour_lies_along_its_path(shots, name):
    shot, pixels, _ = shots[name]
    gone = shot.without["path"]
    bodies = [body for body, _ in shot.colors]
    for i, px in enumerate(shot.paths):
        assert len(px) >= 20, (name, i)  # enough of the path far from the bodies and in the picture
        hits = missing = 0
        for c, r in px[::5]:
            here, hidden = patch(pixels, c, r), patch(gone, c, r)
            changed = _changed(here, hidden)
            if len(bodies) == 1:
                hits += any(orangeish(p) for p in here)
                missing += any(orangeish(p) for p in hidden)
            else:
                hits += any(closest(p, bodies + [WHITE]) == i for p in here[changed])
        n = len(px[::5])
        assert hits >= 0.8 * n, (name, i, hits, n)
        assert missing <= 0.1 * n, (name, i, missing, n)


def test_the_field_shot_shows_the_water_as_arrows_coloured_by_speed(shots):
    shot, pixels, _ = shots["field"]
    arrows = _changed(pixels, shot.without["water"])
    assert arrows.sum() > 2000  # arrows over the region, not a few specks
    rgb = pixels[arrows].astype(int)
    # the winter map, blue (slow) to green (fast), the thin arrows' edges blended with the white
    # behind: far more blue or green than red, and both ends of the map
    assert (np.maximum(rgb[:, 1], rgb[:, 2]) - rgb[:, 0] > 40).mean() > 0.6
    assert (rgb[:, 2] > rgb[:, 1] + 20).mean() > 0.1 and (rgb[:, 1] > rgb[:, 2] + 20).mean() > 0.1


def test_the_horizon_shot_shows_the_faint_predicted_trail(shots):
    shot, pixels, _ = shots["horizon"]
    trail = _changed(pixels, shot.without["prediction"])
    assert trail.sum() > 30  # a line some body lengths long, not a speck
    shift = pixels[trail].astype(int) - shot.without["prediction"][trail].astype(int)
    towards = shift[:, 0] - shift[:, 1]  # towards magenta: red up against green, on the white and over the body
    assert (towards > 30).mean() > 0.6 and towards.mean() > 40
    assert np.abs(shift).max() < 0.6 * 255  # faint: what is behind it shows through (opaque magenta on white: 255)


def test_the_school_shot_shows_three_bodies_and_the_water(shots):
    shot, pixels, _ = shots["school"]
    assert len(shot.bodies) == 3 and len({tuple(b) for b, _ in shot.colors}) == 3
    speckle = pixels[60:300, 60:420].astype(int)
    assert ((speckle[..., 0] < 80) & (speckle[..., 2] > 120)).mean() > 0.01  # blue to green arrows around them


def _grey_bar(pixels: np.ndarray, row: int, x0: float, x1: float) -> float:
    """The share of the row's pixels from ``x0`` to ``x1`` (fractions of the width) that are a
    slider's grey: no hue, neither white nor black."""
    w = pixels.shape[1]
    line = pixels[row, int(x0 * w):int(x1 * w)].astype(int)
    return float(((line.max(1) - line.min(1) < 12) & (line.mean(1) > 120) & (line.mean(1) < 230)).mean())


def test_the_player_shot_shows_its_sliders_and_check_boxes(shots):
    _, pixels, _ = shots["player"]
    h = SIZE[1]
    row = h - 1 - int(round(0.08 * h))  # the time slider: from 0.35 to 0.95 of the width, 0.08 from the bottom
    assert max(_grey_bar(pixels, r, 0.4, 0.9) for r in range(row - 3, row + 4)) > 0.8
    box = patch(pixels, 10 + 17, h - 1 - (10 + 17), 8)  # the first check box, control points: on, blue
    assert ((box[:, 2] > 200) & (box[:, 0] < 60)).mean() > 0.5


def test_the_live_shot_shows_the_three_current_sliders(shots):
    _, pixels, _ = shots["live"]
    h = SIZE[1]
    row = h - 1 - int(round(0.1 * h))
    for x0, x1 in ((0.07, 0.33), (0.42, 0.63), (0.72, 0.93)):  # speed, azimuth, elevation
        assert max(_grey_bar(pixels, r, x0, x1) for r in range(row - 3, row + 4)) > 0.8, (x0, x1)


def test_the_committed_screenshots_are_small_and_in_the_guide():
    guide = (ROOT / "docs" / "guide.md").read_text()
    linked = set(re.findall(r"!\[[^\]]*\]\(guide/([\w-]+\.png)\)", guide))
    assert linked == {f"{name}.png" for name in gs.SHOTS}
    for name in gs.SHOTS:
        path = ROOT / "docs" / "guide" / f"{name}.png"
        assert path.stat().st_size < MAX_BYTES, path
        assert Image.open(path).size == SIZE


def test_the_script_has_help():
    done = subprocess.run([sys.executable, str(ROOT / "tools" / "guide_screenshots.py"), "--help"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 0 and "--quick" in done.stdout and "school.png" in done.stdout
