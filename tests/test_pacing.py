"""Playback that keeps time: a frame shown is rendered once, and the player keeps to the wall
clock, skipping (and counting) the frames that drawing could not keep up with."""
from __future__ import annotations

import pytest

from torchagent.config import load_scene, load_strokes
from torchagent.runfile import load_run, save_run
from torchagent.scene import build_world, simulate

from .conftest import SCENES

pytest.importorskip("pyvista", reason="the viz extra is not installed")

from torchagent.viz.backend import check_offscreen  # noqa: E402
from torchagent.viz.player import Player  # noqa: E402
from torchagent.viz.render import make_view  # noqa: E402


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("pacing")
    strokes = load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)
    out = []
    for name, y in (("a", 0.0), ("b", 1.5)):
        world = build_world(load_scene(SCENES / "straight.yaml", [f"path.control_points=[[0,{y},0],[1,{y},0],"
                                                                   f"[2,{y},0],[3,{y},0]]"]))
        save_run(folder / f"{name}.npz", simulate(world, strokes[:1]))
        out.append(load_run(folder / f"{name}.npz"))
    check_offscreen()
    return out


def _count_renders(pl) -> list[int]:
    """Renders of ``pl``'s window from now on (after its first, which PyVista makes at the first
    screenshot or show: until then ``render()`` does nothing)."""
    pl.screenshot(return_img=True)
    count = [0]
    pl.ren_win.AddObserver("StartEvent", lambda *_: count.__setitem__(0, count[0] + 1))
    return count


@pytest.mark.parametrize("several", [False, True], ids=["one run", "two runs"])
def test_a_frame_is_rendered_once(runs, several):
    pl, view = make_view(runs if several else runs[0], (160, 128))
    try:
        count = _count_renders(pl)
        for k in (1, 2, 30):
            before = count[0]
            view.update(k)
            assert count[0] - before == 1, k
    finally:
        pl.close()


def test_the_player_keeps_to_the_clock_and_counts_what_it_dropped(runs):
    p = Player(runs[0], off_screen=True, size=(160, 128), resolution=3)
    try:
        count = _count_renders(p.pl)
        p.toggle_play()
        p.tick(p.sim_dt * 1.01)  # drawing kept up: the next frame, none dropped
        assert p.frame == 1 and p.dropped == 0 and count[0] == 1
        p.tick(p.sim_dt * 10.01)  # drawing took ten frames' time: on to where the clock is
        assert p.frame == 11 and p.dropped == 9 and count[0] == 2
        assert "dropped 9 frames" in _text(p)
        p.set_speed(2.0)
        p.tick(p.sim_dt)  # twice the speed: two frames in one frame's time, one of them not shown
        assert p.frame == 13 and p.dropped == 10
        p.tick(100.0)  # past the end: the last frame, and it stops
        assert p.frame == p.n_frames - 1 and not p.playing
        p.toggle_play()
        assert p.dropped == 0 and p.frame == 0  # counted afresh from each start
    finally:
        p.pl.close()


def _text(player) -> str:
    actor = player.pl.actors["overlay"]
    return actor.GetText(2) if hasattr(actor, "GetText") else actor.GetInput()  # upper left
