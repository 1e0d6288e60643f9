"""One or several runs in one plotter, on one timeline (:mod:`torchagent.viz.swimmers`).

One run is its :class:`~torchagent.viz.stage.Stage` as it always was. Several: a stage each,
tagged with the run's name (``agent:beside``), each body in its own colour and its path in a
darker shade of it, a legend naming the runs (lower right), one overlay (the time, and per run
its cycle and distance to its path, or that it ended); a run that ended stays at its last frame
while the others go on. The water of a field scene is drawn once, by the run that lasts longest,
over the region of every path and trajectory; the arrow of the water felt at the centre is left
out (there would be one per run). The swimmers do not interact: each swam on its own.

The camera frames every run (:meth:`View.fit_camera`); following (:meth:`View.follow`) it keeps
all the swimmers in view, or follows one of them.
"""
from __future__ import annotations

import numpy as np

from ..runfile import Run
from .frames import Playback
from .stage import CAMERA_DIRECTION, CAMERA_MARGIN, Stage, fit_camera
from .swimmers import swimmer_colors, swimmer_names, timeline, union_bounds


class View:
    def __init__(self, pv, plotter, runs: Run | list[Run], *, resolution: int = 10, show_forces=False,
                 show_water=True, show_text=True, show_prediction=True):
        runs = [runs] if isinstance(runs, Run) else list(runs)
        self.pv, self.pl = pv, plotter
        self.timeline = timeline(runs)
        self.names = swimmer_names(runs)
        self.colors = swimmer_colors(len(runs))
        pbs = [Playback(run, resolution=resolution) for run in runs]
        self.bounds = union_bounds([pb.bounds() for pb in pbs])
        self.several = len(runs) > 1
        self.water_run = self.timeline.longest
        if self.several:
            for i, pb in enumerate(pbs):
                pb.set_water(pb.water_current if i == self.water_run else None, self.bounds)
        self.stages = [Stage(pv, plotter, pb, show_forces=show_forces, show_water=show_water and i == self.water_run,
                             show_prediction=show_prediction,
                             show_text=show_text and not self.several, show_current=not self.several,
                             tag=f":{name}" if self.several else "", color=body, path_color=path)
                       for i, (pb, name, (body, path)) in enumerate(zip(pbs, self.names, self.colors))]
        self.show_text = show_text
        self.frame = 0
        self.speed: float | None = None
        self.dropped = 0  # frames the player skipped to keep time
        self.followed: int | None = None  # None: all
        if self.several:
            plotter.add_legend(labels=[[n, c[0]] for n, c in zip(self.names, self.colors)], bcolor="white",
                               face="rectangle", loc="lower right", size=(0.22, 0.045 * len(runs)), name="legend")
        self.update(0)

    # ------------------------------------------------------------------ what the stages share
    @property
    def n_frames(self) -> int:
        return self.timeline.n_frames

    @property
    def water_stage(self) -> Stage:
        return self.stages[self.water_run]

    @property
    def show(self) -> dict:
        return self.stages[0].show | {"water": self.water_stage.show["water"]}

    @property
    def has_prediction(self) -> bool:
        """Whether a run shown holds a ``sequence`` (its predicted trail can be drawn)."""
        return any(st.prediction_actor is not None for st in self.stages)

    @property
    def has_forces(self) -> bool:
        return any(st.pb.forces is not None for st in self.stages)

    def update(self, frame: int) -> None:
        """Show timeline frame ``frame`` (each run its own frame, or its last once it ended), in one
        render."""
        self.frame = int(np.clip(frame, 0, self.n_frames - 1))
        for i, st in enumerate(self.stages):
            st.speed, st.dropped = self.speed, self.dropped
            st.update(self.timeline.frame_of(i, self.frame), render=False)
        if self.several and self.show_text:
            self.pl.add_text(self.overlay_text(), position="upper_left", font_size=10, name="overlay", color="black",
                             render=False)
        self.pl.render()

    def overlay_text(self) -> str:
        """Several runs: the time, and per run its cycle and distance to its path, or that it ended."""
        lines = [f"t = {float(self.timeline.time[self.frame]):6.2f} s"]
        for i, (st, name) in enumerate(zip(self.stages, self.names)):
            info = st.pb.info(st.frame)
            where = f"distance to path {info.distance:.3f} m" if info.distance is not None else ""
            ended = self.frame >= self.timeline.lengths[i] - 1 and self.frame > 0
            end = (" (reached the end)" if bool(st.pb.run.get("reached", False)) else " (ended)") if ended else ""
            lines.append(f"{name}: cycle {info.cycle}, {where}{end}".rstrip(", "))
        if self.followed is not None:
            lines.append(f"following {self.names[self.followed]}")
        if self.speed is not None:
            lines.append(f"speed x{self.speed:g}")
        if self.dropped:
            lines.append(f"dropped {self.dropped} frames")
        return "\n".join(lines)

    def set_visible(self, what: str, on: bool) -> None:
        if what == "water":
            self.water_stage.set_visible("water", on)
        else:
            for st in self.stages:
                st.show[what] = bool(on)
        self.update(self.frame)

    def set_water(self) -> None:
        self.water_stage.set_water()

    # ------------------------------------------------------------------ the camera
    def fit_camera(self) -> None:
        fit_camera(self.pl, *self.bounds)

    def positions(self, frame: int) -> np.ndarray:
        """Every run's centre at timeline frame ``frame``. -> ``[R, 3]``."""
        return np.stack([st.pb.position[self.timeline.frame_of(i, frame)] for i, st in enumerate(self.stages)])

    def follow(self, frame: int, which: int | None = None) -> None:
        """Aim the camera at run ``which``'s centre (None: all of them: the centre of their box, from
        far enough that the box and a body length around it are in view), keeping its direction."""
        cam = self.pl.camera
        offset = np.asarray(cam.position) - np.asarray(cam.focal_point)
        pts = self.positions(frame)
        if which is not None or not self.several:
            target = pts[0 if which is None else which]
        else:
            lo, hi = pts.min(0), pts.max(0)
            target = (lo + hi) / 2
            bl = max(st.pb.body_length for st in self.stages)
            span = float(np.linalg.norm(hi - lo)) + 2 * bl
            offset = offset / max(np.linalg.norm(offset), 1e-12) * span * CAMERA_MARGIN * np.linalg.norm(CAMERA_DIRECTION)
        cam.focal_point = target
        cam.position = target + offset
        self.pl.reset_camera_clipping_range()
