"""Interactive playback of a run in a PyVista window.

Keys: ``space`` play / pause, ``Right`` / ``Left`` one frame forward / back, ``Up`` / ``Down``
faster / slower, ``Home`` / ``End`` first / last frame, ``f`` camera follows the agent,
``c`` control points, ``g`` force glyphs, ``t`` trail, ``a`` the predicted trail ahead (a run
with a horizon: where the controller expected to go over its next cycles), ``o`` the water (a field scene's arrows;
``w`` is VTK's wireframe); with several runs (:class:`~torchagent.viz.view.View`) ``1`` .. ``9``
follow that run and ``0`` all of them. A slider scrubs time, another sets the playback speed;
check boxes toggle control points, forces, trail, prediction, water and the follow camera. Every control is
a method of :class:`Player`, so the tests drive them on an off-screen plotter.
"""
from __future__ import annotations

import time

import numpy as np

from ..runfile import Run
from .backend import every, require_pyvista
from .view import View

KEYS = {
    "space": "play / pause",
    "Right": "next frame",
    "Left": "previous frame",
    "Up": "faster",
    "Down": "slower",
    "Home": "first frame",
    "End": "last frame",
    "f": "camera follows the agent (toggle)",
    "c": "control points (toggle)",
    "g": "force glyphs (toggle)",
    "t": "trail (toggle)",
    "a": "the predicted next cycles, a faint trail ahead of the body (a run with a horizon; toggle)",
    "o": "the water's arrows, in a field scene (toggle)",
    "1 .. 9": "several runs: follow that run",
    "0": "several runs: follow them all",
}
SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
TICK_MS = 33


class Player:
    def __init__(self, runs: Run | list[Run], *, off_screen: bool = False, size=(1024, 768), resolution: int = 10,
                 water: bool = True, prediction: bool = True):
        """``runs``: one run, or several shown together on one timeline."""
        pv = require_pyvista()
        self.pv = pv
        self.pl = pv.Plotter(off_screen=off_screen, window_size=list(size), title="torchagent play")
        self.pl.set_background("white")
        self.view = View(pv, self.pl, runs, resolution=resolution, show_water=water, show_prediction=prediction)
        self.stage, self.pb = self.view.stages[0], self.view.stages[0].pb  # the first run's
        self.view.fit_camera()
        self.n_frames = self.view.n_frames
        self.playing = False
        self.speed = 1.0
        self.following = False
        self._accum = 0.0
        self.dropped = 0  # frames skipped to keep to the wall clock (shown in the overlay)
        times = self.view.timeline.time
        self.sim_dt = float(times[1] - times[0]) if self.n_frames > 1 else TICK_MS / 1000
        self._build_controls()

    # ------------------------------------------------------------------ state changes
    @property
    def frame(self) -> int:
        return self.view.frame

    def seek(self, frame: int) -> None:
        self.view.speed, self.view.dropped = self.speed, self.dropped
        self.view.update(int(np.clip(int(round(frame)), 0, self.n_frames - 1)))
        if self.following:
            self.view.follow(self.frame, self.view.followed)
        if self.time_slider is not None:
            self.time_slider.GetRepresentation().SetValue(self.frame)

    def toggle_play(self) -> None:
        self.playing = not self.playing
        if self.playing:
            self.dropped = 0  # counted from each start
        if self.playing and self.frame >= self.n_frames - 1:
            self.seek(0)

    def step(self, delta: int) -> None:
        self.playing = False
        self.seek(self.frame + delta)

    def set_speed(self, speed: float) -> None:
        self.speed = float(np.clip(speed, SPEEDS[0], SPEEDS[-1]))
        if self.speed_slider is not None:
            self.speed_slider.GetRepresentation().SetValue(self.speed)
        self.seek(self.frame)

    def faster(self) -> None:
        self.set_speed(next((s for s in SPEEDS if s > self.speed), SPEEDS[-1]))

    def slower(self) -> None:
        self.set_speed(next((s for s in reversed(SPEEDS) if s < self.speed), SPEEDS[0]))

    def toggle(self, what: str, on: bool | None = None) -> None:
        if what == "follow":
            self.following = (not self.following) if on is None else bool(on)
            self.seek(self.frame)
            return
        self.view.set_visible(what, (not self.view.show[what]) if on is None else on)

    def follow_run(self, which: int | None) -> None:
        """Follow run ``which`` (its index among the runs; None: all of them) from now on."""
        if which is not None and not 0 <= which < len(self.view.stages):
            return
        self.view.followed = which
        self.following = True
        self.seek(self.frame)

    def tick(self, elapsed_s: float = TICK_MS / 1000) -> None:
        """Advance playback by ``elapsed_s`` of wall time (the window's timer passes the time since
        its last tick): the swim keeps to the clock at the chosen speed, and where drawing cannot
        keep up the frames in between are skipped and counted in :attr:`dropped`."""
        if not self.playing:
            return
        self._accum += elapsed_s * self.speed / self.sim_dt
        whole = int(self._accum)
        if whole:
            self._accum -= whole
            nxt = self.frame + whole
            self.dropped += max(min(whole, self.n_frames - 1 - self.frame) - 1, 0)
            if nxt >= self.n_frames - 1:
                nxt, self.playing = self.n_frames - 1, False
            self.seek(nxt)

    # ------------------------------------------------------------------ widgets
    def _build_controls(self) -> None:
        pl = self.pl
        self.time_slider = None
        self.speed_slider = None
        self.time_slider = pl.add_slider_widget(lambda v: self.seek(int(round(v))), [0, self.n_frames - 1],
                                                value=0, title="frame", pointa=(0.35, 0.08), pointb=(0.95, 0.08),
                                                fmt="%.0f", style="modern")
        self.speed_slider = pl.add_slider_widget(lambda v: self.set_speed(v), [SPEEDS[0], SPEEDS[-1]], value=1.0,
                                                 title="speed", pointa=(0.35, 0.2), pointb=(0.6, 0.2), fmt="%.2f",
                                                 style="modern")
        self.checkboxes = {}
        boxes = [("control_points", "control points", True), ("forces", "forces", False), ("trail", "trail", True),
                 ("prediction", "predicted", self.view.show["prediction"]), ("water", "water", self.view.show["water"]),
                 ("follow", "follow", False)]
        boxes = [b for b in boxes if not (b[0] == "forces" and not self.view.has_forces)
                 and not (b[0] == "prediction" and not self.view.has_prediction)
                 and not (b[0] == "water" and self.view.water_stage.pb.water is None)]
        for i, (what, label, on) in enumerate(boxes):
            y = 10 + i * 45
            self.checkboxes[what] = pl.add_checkbox_button_widget(
                lambda state, w=what: self.toggle(w, bool(state)), value=on, position=(10, y), size=35)
            pl.add_text(label, position=(52, y + 8), font_size=9, color="black", name=f"label_{what}")
        keymap = {"space": self.toggle_play, "Right": lambda: self.step(1), "Left": lambda: self.step(-1),
                  "Up": self.faster, "Down": self.slower, "Home": lambda: self.seek(0),
                  "End": lambda: self.seek(self.n_frames - 1), "f": lambda: self.toggle("follow"),
                  "c": lambda: self.toggle("control_points"), "g": lambda: self.toggle("forces"),
                  "t": lambda: self.toggle("trail"), "a": lambda: self.toggle("prediction"),
                  "o": lambda: self.toggle("water")}
        if self.view.several:
            keymap["0"] = lambda: self.follow_run(None)
            for i in range(min(len(self.view.stages), 9)):
                keymap[str(i + 1)] = lambda i=i: self.follow_run(i)
        for key, fn in keymap.items():
            pl.add_key_event(key, fn)

    def show(self) -> None:
        clock = {"last": time.perf_counter()}

        def on_timer(_step) -> None:  # the wall time since the last tick, however long drawing took
            now = time.perf_counter()
            elapsed, clock["last"] = now - clock["last"], now
            self.tick(elapsed)  # a frame shown renders once

        every(self.pl, TICK_MS, lambda: on_timer(None))  # no render of its own: a frame shown renders once
        self.pl.show()


def keys_help() -> str:
    return "keys: " + "; ".join(f"{k}: {v}" for k, v in KEYS.items())
