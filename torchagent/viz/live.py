"""Live playback: the agent swims in the window while sliders set the current.

The swim runs cycle by cycle (:class:`controllers.swim.Swim`) with the given controller (the
adaptive one from ``torchagent play --live``); whenever the frames of the last cycle have been
shown, the next cycle is simulated in the water the sliders set (speed, azimuth and elevation of
the current), so the controller meets the change from its next cycle on. In a field scene the
sliders set the water's uniform part (in place of the scene's) and the field stays: its parts,
schedules and turbulence are the scene's, drawn as arrows as :class:`~torchagent.viz.stage.Stage`
draws them. The overlay shows the true current, the controller's estimate of it
(``current_estimate``, with its standard deviation and the force scale where the filter runs)
and the distance to the path. Keys: ``space`` pause /
go on, ``Right`` one cycle at once, ``n`` the scene's observation noise off and on again, ``o`` the
water's arrows. Every control is a method, so the tests drive it on an off-screen plotter.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from ..rollout import Current
from ..runfile import Run, escalation_text
from .backend import require_pyvista
from .frames import Playback
from .stage import Stage

TICK_MS = 33


class LivePlayer:
    def __init__(self, world, controller, *, off_screen: bool = False, size=(1024, 768), resolution: int = 8,
                 max_speed: float = 0.1, frames_per_tick: int = 1):
        from controllers.swim import Swim

        pv = require_pyvista()
        self.world, self.swim = world, Swim(world, controller)
        self.flow = self.swim.current.flow  # the scene's field (the truth's), kept under the sliders' water
        self.speed, self.azimuth, self.elevation = 0.0, 0.0, 0.0
        self.frames_per_tick = frames_per_tick
        self.playing = True
        self._advance_cycle()
        self.pb = Playback(self.run, resolution=resolution)
        self.pb.set_water(self.water)
        self._water_drawn = self.current.copy()
        self.pl = pv.Plotter(off_screen=off_screen, window_size=list(size), title="torchagent play --live")
        self.pl.set_background("white")
        self.stage = Stage(pv, self.pl, self.pb, show_text=False)
        self.stage.fit_camera()
        self.frame = 0
        self.sliders = {
            "speed": self.pl.add_slider_widget(lambda v: self.set_current(speed=v), [0.0, max_speed], value=0.0,
                                               title="current (m/s)", pointa=(0.05, 0.1), pointb=(0.35, 0.1),
                                               fmt="%.3f", style="modern"),
            "azimuth": self.pl.add_slider_widget(lambda v: self.set_current(azimuth=v), [-180.0, 180.0], value=0.0,
                                                 title="azimuth (deg)", pointa=(0.4, 0.1), pointb=(0.65, 0.1),
                                                 fmt="%.0f", style="modern"),
            "elevation": self.pl.add_slider_widget(lambda v: self.set_current(elevation=v), [-90.0, 90.0], value=0.0,
                                                   title="elevation (deg)", pointa=(0.7, 0.1), pointb=(0.95, 0.1),
                                                   fmt="%.0f", style="modern"),
        }
        self.pl.add_key_event("space", self.toggle_play)
        self.pl.add_key_event("Right", self.next_cycle)
        self.pl.add_key_event("n", self.toggle_noise)
        self.pl.add_key_event("o", lambda: self.stage.set_visible("water", not self.stage.show["water"]))
        self.show_frame(0)

    # ------------------------------------------------------------------ the water the sliders set
    @property
    def current(self) -> np.ndarray:
        """``[3]`` m/s, world: speed along (azimuth about +z from +x, elevation above the x-y plane)."""
        az, el = math.radians(self.azimuth), math.radians(self.elevation)
        return self.speed * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    def set_current(self, speed: float | None = None, azimuth: float | None = None,
                    elevation: float | None = None) -> None:
        """Takes effect from the next cycle on."""
        self.speed = self.speed if speed is None else float(speed)
        self.azimuth = self.azimuth if azimuth is None else float(azimuth)
        self.elevation = self.elevation if elevation is None else float(elevation)
        self._overlay()

    # ------------------------------------------------------------------ swimming and showing
    def _advance_cycle(self) -> bool:
        m = self.world.model
        c = Current.constant(torch.tensor(self.current, dtype=m.dtype, device=m.device))
        self.water = Current(c.times, c.velocities, self.flow)
        self.swim.set_current(self.water)
        went = self.swim.cycle()
        run = Run(self.swim.runs[0].fields(copy=False))  # views of the growing run: no copy of what was swum
        run.source = self.world.scene.source
        self.run = run
        return went

    @property
    def finished(self) -> bool:
        return not self.swim.active or self.swim.n_cycles >= self.swim.max_cycles

    def next_cycle(self) -> bool:
        """Simulate the next cycle now and show its first frame; False when the swim is over."""
        if self.finished or not self._advance_cycle():
            return False
        self.pb.extend(self.run)
        if self.pb.water is not None and not np.array_equal(self._water_drawn, self.current):
            self.pb.set_water(self.water)  # the sliders moved: the field's arrows with the new uniform part
            self._water_drawn = self.current.copy()
            self.stage.set_water()
        self.show_frame(self.frame + 1)
        return True

    def show_frame(self, frame: int) -> None:
        self.frame = int(np.clip(frame, 0, self.pb.n_frames - 1))
        self.stage.update(self.frame, render=False)
        self._overlay()  # and the one render of the frame

    def tick(self) -> None:
        """One timer tick: the next frame(s); past the last one, the next cycle."""
        if not self.playing:
            return
        nxt = self.frame + self.frames_per_tick
        if nxt >= self.pb.n_frames:
            if not self.next_cycle():
                self.playing = False
            return
        self.show_frame(nxt)

    def toggle_play(self) -> None:
        self.playing = not self.playing

    def toggle_noise(self) -> None:
        """The scene's observation noise on or off, from the next cycle on (key ``n``)."""
        self.swim.noisy = not self.swim.noisy
        self._overlay()

    def overlay_text(self) -> str:
        f = self.frame
        run = self.run
        bl = float(run["body_length"])
        cycle = min(f // int(run["steps_per_cycle"]), len(run["strokes"]) - 1)
        est = run["current_estimate"][cycle] if "current_estimate" in run else None
        vec = lambda v: "(" + ", ".join(f"{c:+.3f}" for c in v) + ")"  # noqa: E731
        lines = [f"t = {float(run['time'][f]):6.2f} s   cycle {cycle + 1}",
                 f"true current {vec(run['current'][f])} m/s",
                 "estimate     " + (vec(est) + " m/s" if est is not None else "(not sensed)"),
                 f"next cycle   {vec(self.current)} m/s",
                 f"distance to path {float(run['distance'][f]) / bl:.3f} body lengths"]
        if "force_scale_estimate" in run:
            lines.append(f"force scale  {float(run['force_scale_estimate'][cycle]):.3f} "
                         f"+- {float(run['force_scale_std'][cycle]):.3f}")
        if "lift_factor_estimate" in run:
            lines.append(f"lift factor  {float(run['lift_factor_estimate'][cycle]):.3f} "
                         f"+- {float(run['lift_factor_std'][cycle]):.3f}")
        coverage = escalation_text(run, cycle)
        if coverage is not None:
            lines.append(coverage)
        if not self.world.scene.observation_noise.empty:
            lines.append("sensors      " + ("noisy (n: exact)" if self.swim.noisy else "exact (n: noisy)"))
        if self.finished and f >= self.pb.n_frames - 1:
            lines.append("reached the end" if bool(run["reached"]) else "stopped: planner.max_cycles")
        return "\n".join(lines)

    def _overlay(self) -> None:
        if hasattr(self, "pl"):
            self.pl.add_text(self.overlay_text(), position="upper_left", font_size=10, name="overlay", color="black",
                             render=False)
            self.pl.render()

    def show(self) -> None:
        self.pl.add_timer_event(max_steps=10**9, duration=TICK_MS, callback=lambda _step: self.tick())  # a frame shown renders
        self.pl.show()
