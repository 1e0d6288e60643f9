"""Live playback: the agent swims in the window while sliders set the current.

The swim runs cycle by cycle (:class:`controllers.swim.Swim`) with the given controller (the
adaptive one from ``torchagent play --live``). In a field scene the sliders set the water's
uniform part (in place of the scene's) and the field stays: its parts, schedules and turbulence
are the scene's, drawn as arrows as :class:`~torchagent.viz.stage.Stage` draws them. The overlay
shows the true current, the controller's estimate of it (``current_estimate``, with its standard
deviation and the force scale where the filter runs) and the distance to the path. Keys:
``space`` pause / go on, ``Right`` one cycle at once, ``Up`` / ``Down`` faster / slower, ``n`` the
scene's observation noise off and on again, ``o`` the water's arrows, ``a`` the predicted trail
(a controller with a horizon, MPPI: its ``Choice.record`` holds the ``sequence``, and each cycle's
prediction, one rollout of H cycles, is made as the cycle is taken in, :mod:`torchagent.prediction`). Every control is a method,
so the tests drive it on an off-screen plotter.

**Keeping time.** The swim is shown at the chosen speed in wall-clock time: each timer tick
moves on by the wall time since the last one (:attr:`LivePlayer.clock`), and where drawing
took longer than a frame the frames in between are skipped and counted (``dropped`` in the
overlay); drawing never slows the swim. **The worker.** While a cycle is shown, the next one is
swum in a worker thread (torch and the C step release the GIL, and so does VTK's render), so the
controller's time does not stall the picture; only where the controller is slower than the
clock does the picture wait at the last frame swum (``waited`` in the overlay). The worker swims
exactly what the window would have: the same cycles, bit for bit, and the same run file. Each
cycle takes the sliders and the noise switch as they are when it starts, which with the worker
is when the cycle before it starts to be shown: a change shows from the cycle after the one
being swum.
"""
from __future__ import annotations

import math
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..rollout import Current
from ..runfile import Run, escalation_text
from .backend import every, require_pyvista, software_gl
from .frames import Playback
from .stage import Stage

TICK_MS = 33
SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


@dataclass(frozen=True)
class _Cycle:
    """One cycle's settings as it started (the sliders' water, the noise switch) and, once swum,
    whether it went, the run so far and whether the swim is over."""

    current: np.ndarray
    water: Current
    noisy: bool
    went: bool = False
    run: Run | None = None
    over: bool = False


class LivePlayer:
    def __init__(self, world, controller, *, off_screen: bool = False, size=(1024, 768), resolution: int = 8,
                 max_speed: float = 0.1, speed: float = 1.0, worker: bool = True, output: str | Path | None = None,
                 clock: Callable[[], float] = time.perf_counter):
        """``worker``: swim the next cycle in a thread while this one is shown (False: when the
        picture reaches its end, as the window waits); ``output``: write the run file there after
        every cycle; ``clock``: wall-clock seconds (the tests pass a fake one)."""
        from controllers.swim import Swim

        pv = require_pyvista()
        self.world, self.swim = world, Swim(world, controller)
        self.flow = self.swim.current.flow  # the scene's field (the truth's), kept under the sliders' water
        self.current_speed, self.azimuth, self.elevation = 0.0, 0.0, 0.0
        self.speed = float(np.clip(speed, SPEEDS[0], SPEEDS[-1]))  # simulated seconds per wall-clock second
        self.noisy = True
        self.output = None if output is None else Path(output)
        self.clock = clock
        self.playing = True
        self.over = False  # the swim has ended (no cycle will come)
        self.dropped = 0  # frames the clock passed that drawing could not show
        self.waited = 0.0  # wall seconds the picture held at the last frame swum, for the controller
        self.shown = 0  # frames drawn by the clock (the ticks that showed a new frame)
        self._last: float | None = None  # the clock at the last tick (None: not started)
        self.started: float | None = None  # the clock at the first tick
        self.ticked: float | None = None  # and at the last
        self._accum = 0.0  # frames of clock time not shown yet
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="live-swim") if worker else None
        self._job: Future | None = None
        self._waters: list[_Cycle] = []  # each cycle's water, as it was swum
        self._take(self._swim_cycle(self._settings()))
        self.sim_dt = float(self.world.sim.dt)
        self.pb = Playback(self.run, resolution=resolution, world=world)  # a horizon's predictions: in the belief
        self.pb.set_water(self.water)
        self._water_drawn = self.water_current.copy()
        self.pl = pv.Plotter(off_screen=off_screen, window_size=list(size), title="torchagent play --live")
        self.pl.set_background("white")
        self._gl_checked = False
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
        self.pl.add_key_event("Up", self.faster)
        self.pl.add_key_event("Down", self.slower)
        self.pl.add_key_event("n", self.toggle_noise)
        self.pl.add_key_event("o", lambda: self.stage.set_visible("water", not self.stage.show["water"]))
        self.pl.add_key_event("a", lambda: self.stage.set_visible("prediction", not self.stage.show["prediction"]))
        self.show_frame(0)
        self._keep_ahead()

    # ------------------------------------------------------------------ the water the sliders set
    @property
    def current(self) -> np.ndarray:
        """``[3]`` m/s, world: speed along (azimuth about +z from +x, elevation above the x-y plane)."""
        az, el = math.radians(self.azimuth), math.radians(self.elevation)
        return self.current_speed * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])

    def set_current(self, speed: float | None = None, azimuth: float | None = None,
                    elevation: float | None = None) -> None:
        """Takes effect from the next cycle that starts to be swum on."""
        self.current_speed = self.current_speed if speed is None else float(speed)
        self.azimuth = self.azimuth if azimuth is None else float(azimuth)
        self.elevation = self.elevation if elevation is None else float(elevation)
        self._overlay()

    # ------------------------------------------------------------------ swimming (here or in the worker)
    def _settings(self) -> _Cycle:
        """The next cycle's water and noise switch, as they are now."""
        m = self.world.model
        current = self.current
        c = Current.constant(torch.tensor(current, dtype=m.dtype, device=m.device))
        return _Cycle(current, Current(c.times, c.velocities, self.flow), self.noisy)

    def _swim_cycle(self, cycle: _Cycle) -> _Cycle:
        """Swim one cycle in ``cycle``'s settings (in the worker, or here); the swim is touched
        nowhere else while a cycle is being swum."""
        swim = self.swim
        swim.set_current(cycle.water)
        swim.noisy = cycle.noisy
        went = swim.cycle()
        run = Run(swim.runs[0].fields(copy=False))  # views of the growing run: no copy of what was swum
        run.source = self.world.scene.source
        over = not went or not swim.active or swim.n_cycles >= swim.max_cycles
        if self.output is not None and swim.runs[0].cycles and (went or over):
            swim.runs[0].write(self.output, interrupted=not over)  # after the last cycle: not interrupted
        return _Cycle(cycle.current, cycle.water, cycle.noisy, went, run, over)

    def _take(self, cycle: _Cycle) -> bool:
        """Show a swum cycle's frames from now on (they are added at the end of the picture)."""
        self.over = cycle.over
        if not cycle.went:
            return False
        self.run, self.water, self.water_current = cycle.run, cycle.water, cycle.current
        self._waters.append(cycle)
        if hasattr(self, "pb"):
            self.pb.extend(self.run)
        return True

    def _keep_ahead(self) -> None:
        """With the worker: once the last cycle swum starts to be shown, swim the next one."""
        if self._pool is None or self._job is not None or self.over:
            return
        if self.frame >= self._last_cycle_start:
            self._job = self._pool.submit(self._swim_cycle, self._settings())

    @property
    def _last_cycle_start(self) -> int:
        return int(self.run["cycle_start"][-2])

    def _collect(self, wait: bool) -> bool:
        """Take in the next cycle: the worker's, if it is done (``wait``: wait for it), or without
        the worker and with ``wait``, swum now. False when none came."""
        if self._job is None:
            if self._pool is not None or self.over or not wait:
                return False
            return self._take(self._swim_cycle(self._settings()))
        if not (wait or self._job.done()):
            return False
        job, self._job = self._job, None
        return self._take(job.result())

    def wait(self) -> None:
        """Wait until the cycle being swum (if any) is done; the next tick takes it in."""
        if self._job is not None:
            self._job.exception()

    @property
    def slider_cycle(self) -> int:
        """The cycle (counted from 1) that the sliders as they are now will swim in: the first not
        yet swum nor being swum."""
        return len(self.run["strokes"]) + (self._job is not None) + 1

    @property
    def finished(self) -> bool:
        """The swim has ended and every cycle swum has been taken in."""
        return self.over and self._job is None

    # ------------------------------------------------------------------ showing
    def next_cycle(self) -> bool:
        """The next cycle at once (waiting for it if it is being swum): show its first frame;
        False when the swim is over."""
        starts = self.run["cycle_start"]
        j = int(np.searchsorted(starts, max(self.frame, 1)))
        if j >= len(starts) - 1 and not self._collect(wait=True):
            return False
        self.show_frame(int(self.run["cycle_start"][j]) + 1)
        self._last = None  # the wait is not the clock's
        self._keep_ahead()
        return True

    def show_frame(self, frame: int) -> None:
        self.frame = int(np.clip(frame, 0, self.pb.n_frames - 1))
        cycle = self._waters[max(int(np.searchsorted(self.run["cycle_start"], self.frame)) - 1, 0)]
        if self.pb.water is not None and not np.array_equal(self._water_drawn, cycle.current):
            self.pb.set_water(cycle.water)  # the sliders moved: the field's arrows with the new uniform part
            self._water_drawn = cycle.current.copy()
            self.stage.set_water()
        self.stage.update(self.frame, render=False)
        self._overlay()  # and the one render of the frame

    def tick(self) -> None:
        """One timer tick: on by the wall time since the last tick, at :attr:`speed`; the frames
        the clock passed while drawing are skipped (counted in :attr:`dropped`); at the last frame
        swum, the picture waits for the next cycle (counted in :attr:`waited`)."""
        now = self.clock()
        if self._gl_checked is False:
            self._gl_checked = True
            if software_gl(self.pl):
                self.pl.disable_anti_aliasing()  # several times the render's cost in software GL
        self._collect(wait=False)
        last, self._last = self._last, now
        self.started = now if self.started is None else self.started
        self.ticked = now
        if not self.playing or last is None:
            self._keep_ahead()
            return
        elapsed = now - last
        self._accum += elapsed * self.speed / self.sim_dt
        whole = int(self._accum)
        self._accum -= whole
        room = self.pb.n_frames - 1 - self.frame
        if whole > room and self._pool is None and not self.over:
            self._collect(wait=True)  # no worker: swum now, the picture stalls meanwhile
            self._last = self.clock()
            room = self.pb.n_frames - 1 - self.frame
        if whole > room:  # past the last frame swum
            if not self.finished:
                self.waited += (whole - room) * self.sim_dt / self.speed
            self._accum = 0.0  # the clock does not run ahead of the swim
            if self.finished:
                self.playing = False
            whole = room
        if whole:
            self.dropped += whole - 1
            self.shown += 1
            self.show_frame(self.frame + whole)
        elif self.finished and not self.playing:
            self._overlay()
        self._keep_ahead()

    def toggle_play(self) -> None:
        self.playing = not self.playing
        self._last = None  # a pause is not counted

    def set_speed(self, speed: float) -> None:
        self.speed = float(np.clip(speed, SPEEDS[0], SPEEDS[-1]))
        self._overlay()

    def faster(self) -> None:
        self.set_speed(next((s for s in SPEEDS if s > self.speed), SPEEDS[-1]))

    def slower(self) -> None:
        self.set_speed(next((s for s in reversed(SPEEDS) if s < self.speed), SPEEDS[0]))

    def toggle_noise(self) -> None:
        """The scene's observation noise on or off, from the next cycle swum on (key ``n``)."""
        self.noisy = not self.noisy
        self._overlay()

    def overlay_text(self) -> str:
        f = self.frame
        run = self.run
        bl = float(run["body_length"])
        cycle = min(f // int(run["steps_per_cycle"]), len(run["strokes"]) - 1)
        est = run["current_estimate"][cycle] if "current_estimate" in run else None
        vec = lambda v: "(" + ", ".join(f"{c:+.3f}" for c in v) + ")"  # noqa: E731
        lines = [f"t = {float(run['time'][f]):6.2f} s   cycle {cycle + 1}   speed x{self.speed:g}",
                 f"true current {vec(run['current'][f])} m/s",
                 "estimate     " + (vec(est) + " m/s" if est is not None else "(not sensed)"),
                 f"sliders      {vec(self.current)} m/s from cycle {self.slider_cycle}",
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
            lines.append("sensors      " + ("noisy (n: exact)" if self.noisy else "exact (n: noisy)"))
        if self.dropped or self.waited >= 0.05:
            lines.append(f"dropped {self.dropped} frames" + (f", waited {self.waited:.1f} s for the controller"
                                                             if self.waited >= 0.05 else ""))
        if self.finished and f >= self.pb.n_frames - 1:
            lines.append("reached the end" if bool(run["reached"]) else "stopped: planner.max_cycles")
        return "\n".join(lines)

    def _overlay(self) -> None:
        if hasattr(self, "pl"):
            self.pl.add_text(self.overlay_text(), position="upper_left", font_size=10, name="overlay", color="black",
                             render=False)
            self.pl.render()

    def stats(self) -> dict:
        """What the window showed so far: the wall seconds from the first tick to the last, the
        simulated seconds shown, the frames drawn, those dropped, the seconds waited for the
        controller and the cycles swum."""
        wall = 0.0 if self.started is None else self.ticked - self.started
        return {"wall_s": wall, "simulated_s": float(self.pb.time[self.frame] - self.pb.time[0]),
                "frames_shown": self.shown, "dropped": self.dropped, "waited_s": self.waited,
                "cycles": len(self.run["strokes"]), "finished": self.finished}

    def close(self) -> None:
        """Close the window and let the cycle being swum finish (its run file written)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
        self.pl.close()

    def start_timer(self, seconds: float | None = None) -> None:
        """Tick every ``TICK_MS`` once the window is shown (``seconds``: close it after that long,
        or at the swim's end if that comes first)."""
        def on_timer() -> None:
            self.tick()  # a frame shown renders once; a tick that shows none, not at all
            if seconds is not None and (self.ticked - self.started >= seconds or not self.playing and self.finished):
                self.pl.iren.terminate_app()

        every(self.pl, TICK_MS, on_timer)

    def show(self, seconds: float | None = None) -> None:
        """The window, ticking until closed (or, ``seconds``, for that long)."""
        self.start_timer(seconds)
        try:
            self.pl.show(auto_close=False)
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
