"""The live player keeps time: it shows the swim at the chosen speed in wall-clock time (a fake
clock here, not timing), drops and counts the frames that drawing could not keep up with, waits
at the last frame swum for a controller that is slower than the clock, and swims the next cycle in
a worker while a cycle is shown, exactly as it would without the worker."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from torchagent.config import load_scene, load_strokes
from torchagent.scene import build_world

from .conftest import SCENES

pytest.importorskip("pyvista", reason="the viz extra is not installed")

from torchagent.viz.backend import check_offscreen  # noqa: E402


class FakeClock:
    def __init__(self):
        self.t = 50.0

    def __call__(self) -> float:
        return self.t


def _gated_replay(strokes):
    """A replay controller whose every cycle waits for the test's go (``gate.release()``): a
    controller slower than the picture, on demand."""
    from controllers.replay import ReplayController

    class Gated(ReplayController):
        gate = threading.Semaphore(0)

        def choose(self, obs):
            assert self.gate.acquire(timeout=60), "the test gave no go"
            return super().choose(obs)

    return Gated(strokes)


@pytest.fixture()
def player():
    from torchagent.viz.live import LivePlayer

    check_offscreen()
    world = build_world(load_scene(SCENES / "straight.yaml"))
    ctrl = _gated_replay(load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)[:2])
    ctrl.gate.release()  # the first cycle, swum at once
    p = LivePlayer(world, ctrl, off_screen=True, size=(160, 128), resolution=3, clock=FakeClock())
    p.gate = ctrl.gate
    yield p
    for _ in range(3):
        ctrl.gate.release()  # whatever the worker still waits for
    p.close()


def _text(p) -> str:
    return p.overlay_text()


def test_the_live_player_keeps_to_the_clock_and_waits_for_a_slow_controller(player):
    p, dt, clock = player, player.sim_dt, player.clock
    assert p.pb.n_frames == 61 and p.slider_cycle == 3  # the second cycle is being swum, waiting for its go
    p.tick()  # the clock starts
    assert p.frame == 0
    clock.t += 1.01 * dt
    p.tick()  # drawing kept up: the next frame
    assert p.frame == 1 and p.dropped == 0
    clock.t += 10.01 * dt
    p.tick()  # ten frames' time since: on to where the clock is, nine not shown
    assert p.frame == 11 and p.dropped == 9 and "dropped 9 frames" in _text(p)
    p.set_speed(2.0)
    clock.t += 1.0 * dt
    p.tick()  # twice the speed: two frames in one frame's time
    assert p.frame == 13 and p.dropped == 10
    p.toggle_play()
    clock.t += 30.0
    p.tick()
    p.toggle_play()  # a pause: not the clock's
    clock.t += 0.51 * dt
    p.tick()
    assert p.frame == 13
    clock.t += 0.51 * dt
    p.tick()
    assert p.frame == 14 and p.dropped == 10
    clock.t += 100 * dt
    p.tick()  # far past the cycle swum: the picture holds at its last frame, waiting for the controller
    assert p.frame == 60 and p.dropped == 10 + 45
    assert p.waited == pytest.approx((200 - 46) * dt / 2, rel=1e-6)
    assert "waited 2.6 s for the controller" in _text(p)
    p.gate.release()  # the second cycle is chosen and swum
    p.wait()
    clock.t += 0.51 * dt
    p.tick()  # taken in; the clock goes on from the last frame, not from where it had run ahead
    assert p.pb.n_frames == 121 and p.frame == 61 and p.dropped == 55
    assert p.slider_cycle == 4  # the worker swims a third cycle once the second is shown ...
    p.gate.release()
    p.wait()  # ... and finds no strokes left: the swim is over
    clock.t += 100 * dt
    p.tick()  # the end: held at the last frame, stopped, not waiting
    assert p.finished and not p.playing and p.frame == 120 and p.waited == pytest.approx(154 * dt / 2, rel=1e-6)
    assert "stopped" in _text(p)


def test_the_live_player_drops_and_counts_frames_when_drawing_is_slow(player):
    p, dt, clock = player, player.sim_dt, player.clock
    render = p.pl.render
    renders = []

    def slow_render():  # drawing a frame takes 0.2 s of the clock: six frames' time
        renders.append(clock.t)
        clock.t += 0.2
        render()

    p.pl.render = slow_render
    p.tick()  # the clock starts
    clock.t += 1.01 * dt
    for _ in range(8):
        p.tick()
    assert len(renders) == 8  # each tick drew one frame, rendered once
    # the first frame a frame's time on, then each 0.2 s later: six frames on a tick, five of them dropped
    assert p.frame == 1 + 7 * 6 and p.dropped == 7 * 5
    assert p.stats()["simulated_s"] == pytest.approx(43 * dt) and p.stats()["frames_shown"] == 8
    assert p.pb.time[p.frame] == pytest.approx((clock.t - 0.2 - renders[0] + 1.01 * dt) * p.speed, abs=dt)
    assert "dropped 35 frames" in _text(p)


def test_the_worker_swims_the_same_run_as_without_it(tmp_path):
    """The adaptive controller in a field scene with observation noise, the sliders and the noise
    switch moved at the third cycle: the run (and its file) with the worker swimming while
    frames are shown is the run without it, bit for bit."""
    from controllers.adaptive import AdaptiveController
    from controllers.library import SHIPPED, load_library
    from torchagent.viz.live import LivePlayer

    check_offscreen()
    sets = ["planner.max_cycles=3", "observation_noise={position: 0.01, velocity: 0.003, heading: 2, spin: 0.01}"]
    lib = load_library(SHIPPED)
    runs, files = {}, {}
    for worker in (True, False):
        world = build_world(load_scene(SCENES / "vortex_beside.yaml", sets))
        controller = AdaptiveController(world, lib)
        out = tmp_path / f"{worker}.npz"
        p = LivePlayer(world, controller, off_screen=True, size=(160, 128), resolution=3, worker=worker,
                       output=out, clock=FakeClock())
        try:
            if not worker:
                p.next_cycle()  # the second cycle, in the sliders' first water (the worker swims it already)
            assert p.slider_cycle == 3
            p.set_current(speed=0.02, azimuth=60.0, elevation=10.0)
            p.toggle_noise()
            p.tick()
            while not p.finished:
                for _ in range(5):  # frames shown while the worker swims
                    p.clock.t += 7.01 * p.sim_dt
                    p.tick()
                p.next_cycle()
            runs[worker] = p.swim.runs[0].fields()
        finally:
            p.close()
        files[worker] = dict(np.load(out))
    assert len(runs[True]["strokes"]) == 3 and not files[True]["interrupted"]
    for got in (runs, files):
        assert got[True].keys() == got[False].keys()
        for key, value in got[False].items():
            if key.endswith("_ms"):
                continue  # the controller's wall time
            mine, theirs = np.asarray(got[True][key]), np.asarray(value)
            assert mine.dtype == theirs.dtype and mine.tobytes() == theirs.tobytes(), key
    cur = runs[True]["current"]
    assert np.abs(cur[121:] - cur[:1]).max() > 0.01  # the sliders' water from the third cycle on


def _count_renders(pl) -> list[int]:
    pl.screenshot(return_img=True)  # the first render (until then render() does nothing)
    count = [0]
    pl.ren_win.AddObserver("StartEvent", lambda *_: count.__setitem__(0, count[0] + 1))
    return count


def test_a_timer_tick_renders_only_the_frame_it_shows(player):
    """The window's timer (not PyVista's add_timer_event, which renders again after every call)."""
    p, dt = player, player.sim_dt
    count = _count_renders(p.pl)
    p.start_timer()

    def fire():
        p.pl.iren.interactor.InvokeEvent("TimerEvent")

    fire()  # the clock starts: nothing new to show
    p.clock.t += 0.5 * dt
    fire()  # less than a frame's time: nothing drawn
    assert count[0] == 0 and p.frame == 0
    p.clock.t += 0.6 * dt
    fire()
    assert count[0] == 1 and p.frame == 1
