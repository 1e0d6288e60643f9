"""The live player: an adaptive swim played as it is computed, its current slider and its overlay."""
from __future__ import annotations

import numpy as np
import pytest

from controllers.library import load_library
from torchagent.config import load_scene
from torchagent.scene import build_world

from .conftest import FAST_STEP, SCENES


class FakeClock:
    """Wall-clock seconds that move only when a test moves them."""

    def __init__(self):
        self.t = 100.0

    def __call__(self) -> float:
        return self.t

pytest.importorskip("pyvista", reason="the viz extra is not installed")

from torchagent.viz.backend import check_offscreen  # noqa: E402


def test_live_playback_reacts_to_the_current_slider(small_library):
    pytest.importorskip("pyvista")
    from controllers.adaptive import AdaptiveConfig, AdaptiveController
    from torchagent.viz.live import LivePlayer

    _, lib_path = small_library
    lib = load_library(lib_path)
    world = build_world(load_scene(SCENES / "straight.yaml"))

    def player():
        # a small escalation cap: 0.06 m/s is past the small library's currents;
        # no worker: each cycle is swum when the picture reaches its end, in the sliders' water then
        p = LivePlayer(world, AdaptiveController(world, lib, backend=FAST_STEP, config=AdaptiveConfig(fallback=40)),
                       off_screen=True, size=(320, 240), resolution=3, worker=False, clock=FakeClock())
        p.tick()  # the clock starts
        return p

    calm, windy = player(), player()
    slider = windy.sliders["speed"]
    slider.GetRepresentation().SetValue(0.06)
    slider.InvokeEvent("EndInteractionEvent")
    az = windy.sliders["azimuth"]
    az.GetRepresentation().SetValue(90.0)
    az.InvokeEvent("EndInteractionEvent")
    np.testing.assert_allclose(windy.current, [0.0, 0.06, 0.0], atol=1e-9)
    for p in (calm, windy):
        for _ in range(9):  # 20 frames' time a tick, 3 ticks a cycle: into the third cycle
            p.clock.t += 20.01 * p.sim_dt
            p.tick()
        assert p.swim.n_cycles == 3 and p.frame > 120
    assert np.allclose(windy.run["current"][:61], 0) and np.allclose(windy.run["current"][61:], [0, 0.06, 0])
    assert np.abs(windy.run["position"][-1] - calm.run["position"][-1]).max() > 0.01  # the trajectory changed
    assert np.allclose(windy.run["position"][:61], calm.run["position"][:61])  # ... from the change on
    est = windy.run["current_estimate"]
    assert np.allclose(est[:2], 0, atol=1e-6) and est[2, 1] > 0.04  # it sensed the new current after one cycle in it
    text = windy.overlay_text()
    assert "true current (+0.000, +0.060, +0.000)" in text and "estimate" in text and "distance to path" in text
    for p in (calm, windy):
        p.pl.close()


def test_the_live_players_current_arrow_keeps_off_the_overlays_text():
    """Pixels the arrow paints and pixels the text paints (each found by hiding it) do not meet."""
    from controllers.adaptive import AdaptiveController
    from controllers.library import SHIPPED, load_library
    from torchagent.viz.live import LivePlayer

    check_offscreen()
    world = build_world(load_scene(SCENES / "paper_sharp.yaml"))
    p = LivePlayer(world, AdaptiveController(world, load_library(SHIPPED)), off_screen=True, size=(640, 480),
                   resolution=3, worker=False)  # the slider's current from the next cycle on
    try:
        p.set_current(speed=0.05, azimuth=90.0, elevation=30.0)
        p.next_cycle()
        p.show_frame(90)  # in the second cycle, swum in that current

        def shot():
            p.pl.render()
            return p.pl.screenshot(return_img=True).astype(int)

        both = shot()
        p.stage.arrow_actor.SetVisibility(False)
        arrow = np.abs(both - shot()).sum(-1) > 0
        p.stage.arrow_actor.SetVisibility(True)
        p.pl.actors["overlay"].SetVisibility(False)
        text = np.abs(both - shot()).sum(-1) > 0
    finally:
        p.pl.close()
    assert arrow.sum() > 50 and text.sum() > 50
    rows, cols = np.nonzero(text)
    near_text = np.zeros_like(text)
    near_text[max(rows.min() - 4, 0):rows.max() + 5, max(cols.min() - 4, 0):cols.max() + 5] = True  # its box, and a margin
    assert not (arrow & near_text).any()
    r, c = np.nonzero(arrow)
    assert r.min() > 0 and c.max() < arrow.shape[1] - 1  # the whole arrow in the picture, not cut by its edge


def test_the_live_overlay_and_the_players_frame_text_say_whether_the_cycle_escalated():
    from controllers.adaptive import AdaptiveConfig, AdaptiveController
    from controllers.library import SHIPPED, load_library
    from torchagent.viz.frames import Playback
    from torchagent.viz.live import LivePlayer

    check_offscreen()
    from controllers.confidence import ConfidenceConfig

    world = build_world(load_scene(SCENES / "straight.yaml"))
    # the current read by its speed, the escalation scoring its cycle alone: 40 + 1 rollouts
    cfg = AdaptiveConfig(fallback=40, fallback_tail=0, confidence=ConfidenceConfig(lookahead=0))
    p = LivePlayer(world, AdaptiveController(world, load_library(SHIPPED), config=cfg), off_screen=True,
                   size=(320, 240), resolution=3, worker=False)
    try:
        p.set_current(speed=0.11, azimuth=90.0, elevation=0.0)  # twice the library's fastest
        for _ in range(3):
            p.next_cycle()
        p.show_frame(150)  # in the third cycle: the second has sensed the current
        text = p.overlay_text()
        run = p.run
    finally:
        p.pl.close()
    assert "escalated (" in text and "current 2." in text and "41 rollouts" in text
    assert "escalated (" in Playback(run).info(150).text()


def test_live_sliders_add_a_uniform_current_to_the_scenes_field():
    """In a field scene the sliders set the uniform part and the field stays (drawn, and felt)."""
    import torch

    from controllers.replay import ReplayController
    from torchagent.config import load_strokes
    from torchagent.rollout import Current
    from torchagent.viz.live import LivePlayer
    from torchagent.viz.water import velocity_at

    check_offscreen()
    vortex = ("water.current={field: vortex, center: [1.2, 0.5, 0], axis: [0, 0, 1], circulation: 0.3, "
              "core_radius: 0.2}")
    world = build_world(load_scene(SCENES / "straight.yaml", [vortex]))
    strokes = load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)[:3]  # the same strokes: cheap, the water apart
    p = LivePlayer(world, ReplayController(strokes), off_screen=True, size=(320, 240), resolution=3, worker=False)
    try:
        assert "water" in p.pl.actors and p.swim.current.field is not None
        p.set_current(speed=0.03, azimuth=90.0, elevation=0.0)
        p.next_cycle()
        assert p.swim.current.field is p.flow.field  # the scene's field kept under the slider's water
        lw, t = p.stage.pb.water, float(p.run["time"][-1])
        field_alone = Current.constant(torch.zeros(3, dtype=torch.float32))
        field_alone = Current(field_alone.times, field_alone.velocities, p.flow)
        drawn = lw.velocities(t) - velocity_at(field_alone, lw.points, t)
        np.testing.assert_allclose(drawn, np.broadcast_to([0.0, 0.03, 0.0], drawn.shape), atol=1e-6)
        run = p.run
        f = run.n_frames - 1  # in the second cycle: the slider's current plus the vortex at the centre
        expect = velocity_at(p.swim.current, run["position"][f][None], float(run["time"][f]))[0]
        np.testing.assert_allclose(run["current"][f], expect, atol=1e-6)
        assert abs(expect[0]) > 1e-3  # the vortex's part, not the slider's alone
        _key = p.pl.iren.interactor
        _key.SetKeySym("o")
        _key.InvokeEvent("KeyPressEvent")
        assert not p.stage.water_actor.GetVisibility()
    finally:
        p.pl.close()
