"""The PyVista actors of a run, built once and updated in place per frame.

Named actors: ``agent`` (the deforming surface), ``control_points`` (actuated groups in their own
colours, as in the paper's Fig. 1), ``path`` (a tube), ``trail`` (the centre's track so far),
``prediction`` (a faint, thin line in its own colour, drawn over the body: where the controller, at
the start of the cycle shown, predicted the centre to go over its horizon, from the frame's time
on; runs with a ``sequence`` only, :mod:`torchagent.prediction`), ``current`` (an arrow, the water
felt at the centre of mass, following it as it changes), ``water`` (in a field scene: arrows of the
water's velocity on a lattice over the region of the path and the trajectory, coloured by speed;
redrawn only when the water moved noticeably, :meth:`~torchagent.viz.water.LatticeWater.changed`),
``forces`` (per-element drag plus lift glyphs), ``overlay`` (time, cycle, penalty, distance). A
stage among several in one plotter (:class:`~torchagent.viz.view.View`) adds its ``tag`` to every
name (``agent:beside``) and takes its own colours.
"""
from __future__ import annotations

import numpy as np

from .frames import Playback
from .swimmers import AGENT_COLOR, PATH_COLOR

TRAIL_COLOR = (0.1, 0.1, 0.1)
PREDICTION_COLOR = (0.8, 0.0, 0.8)  # magenta: apart from the body's, path's, trail's, water's and forces' colours
PREDICTION_OPACITY = 0.45  # faint: a guess, not the track
CURRENT_COLOR = (0.1, 0.6, 0.3)
FORCE_COLOR = (0.85, 0.1, 0.1)
WATER_CMAP = "winter"  # blue (slow) to green (fast): apart from the body's, the path's and the forces' colours
WATER_SCALE = 0.9  # the fastest water's arrow, in lattice spacings
WATER_TIMES = 200  # times of the run sampled for the fastest water (the colour scale and the arrows' length)
GROUP_COLORS = [(0.84, 0.15, 0.16), (0.17, 0.63, 0.17), (0.58, 0.4, 0.74), (0.55, 0.34, 0.29),
                (0.89, 0.47, 0.76), (0.74, 0.74, 0.13), (0.09, 0.75, 0.81), (0.12, 0.47, 0.71)]
REST_COLOR = (0.6, 0.6, 0.6)


class Stage:
    def __init__(self, pv, plotter, playback: Playback, *, show_control_points=True, show_forces=False,
                 show_trail=True, show_text=True, show_water=True, show_current=True, show_prediction=True,
                 tag: str = "", color=AGENT_COLOR, path_color=PATH_COLOR):
        self.pv, self.pl, self.pb = pv, plotter, playback
        self.tag, self.color = tag, color
        self.show_current = show_current
        self.show = {"control_points": show_control_points, "forces": show_forces, "trail": show_trail,
                     "water": show_water, "prediction": show_prediction}
        self.show_text = show_text
        self.frame = 0
        self.speed: float | None = None  # shown in the overlay by the player
        self.dropped = 0  # and the frames it skipped to keep time
        pb = playback
        self.surface = pv.PolyData(pb.surface(0), pb.faces)
        self.pl.add_mesh(self.surface, color=color, smooth_shading=True, name=f"agent{tag}", ambient=0.35,
                         specular=0.2)
        ctrl = pv.PolyData(pb.control_points(0))
        colors = np.array([GROUP_COLORS[g % len(GROUP_COLORS)] if g >= 0 else REST_COLOR for g in pb.group_of_point])
        ctrl.point_data["rgb"] = (colors * 255).astype(np.uint8)
        self.ctrl = ctrl
        radius = 0.025 * pb.body_length
        self.ctrl_actor = self.pl.add_mesh(ctrl, scalars="rgb", rgb=True, render_points_as_spheres=True,
                                           point_size=max(4.0, 10.0), name=f"control_points{tag}",
                                           lighting=False)
        if pb.path_points is not None:
            tube = pv.lines_from_points(pb.path_points).tube(radius=radius * 0.6, n_sides=12)
            self.pl.add_mesh(tube, color=path_color, name=f"path{tag}", ambient=0.5, lighting=True)
        self.trail = pv.lines_from_points(np.repeat(pb.position[:1], 2, axis=0))
        self.trail_actor = self.pl.add_mesh(self.trail, color=TRAIL_COLOR, line_width=3, name=f"trail{tag}")
        self.prediction = self.prediction_actor = None
        if pb.prediction is not None:
            self.prediction = pv.lines_from_points(np.repeat(pb.position[:1], 2, axis=0))
            self.prediction_actor = self.pl.add_mesh(self.prediction, color=PREDICTION_COLOR, line_width=2,
                                                     opacity=PREDICTION_OPACITY, name=f"prediction{tag}",
                                                     lighting=False)
            # drawn over the body and the path's tube: a body advances less than its own radius in a
            # cycle, so a line behind its surface would hide; the depth of lines moved to the front
            mapper = self.prediction_actor.GetMapper()
            mapper.SetResolveCoincidentTopologyToPolygonOffset()
            mapper.SetRelativeCoincidentTopologyLineOffsetParameters(0, -66000)
        lo, hi = pb.bounds()
        # the current's arrow is centred half a body length inside the corner of the bounds that
        # the camera of fit_camera shows at the upper right: away from the overlay's text (upper
        # left) and, pointing any way, inside the picture
        self.arrow_centre = hi - 0.5 * pb.body_length
        self.arrow_scale = 0.6 * pb.body_length
        self.arrow_actor = None
        self._current_shown = None
        if pb.forces is not None:
            self.glyph_src = pv.PolyData(pb.element_centres(0))
            self.glyph_src.point_data["force"] = pb.forces[0]
            self.force_scale = 0.5 * pb.body_length / max(float(np.linalg.norm(pb.forces, axis=-1).max()), 1e-12)
            self.force_actor = None
        self.text_actor = None
        self.water_actor = None
        self.set_water()

    def set_water(self) -> None:
        """(Re)build the water's arrows from the playback's :attr:`~Playback.water` (after
        :meth:`Playback.set_water`) and show the current frame."""
        pb, pv = self.pb, self.pv
        if self.water_actor is not None:
            self.pl.remove_actor("water", render=False)
            self.pl.remove_scalar_bar("water speed (m/s)", render=False)
            self.water_actor = None
        self._water_state = None
        lw = pb.water
        if lw is not None and self.show["water"]:
            picks = np.linspace(0, pb.n_frames - 1, min(pb.n_frames, WATER_TIMES)).round().astype(int)
            times = pb.time[np.unique(picks)]
            self.water_speed = max(lw.max_speed(times), 1e-9)
            self.water_glyphs = pv.PolyData()
            self._water_arrow = pv.Arrow(tip_resolution=8, shaft_resolution=6)
            self._draw_water(lw.state(pb.time[self.frame:self.frame + 1])[0])
            self.water_actor = self.pl.add_mesh(
                self.water_glyphs, scalars="speed", cmap=WATER_CMAP, clim=[0.0, self.water_speed], name="water",
                ambient=0.3, scalar_bar_args=dict(title="water speed (m/s)", vertical=True, position_x=0.9,
                                                  position_y=0.25, height=0.3, width=0.05, color="black",
                                                  title_font_size=10, label_font_size=9, fmt="%.3f"),
                render=False)
        self.update(self.frame)

    def _draw_water(self, state: np.ndarray) -> None:
        lw = self.pb.water
        src = self.pv.PolyData(lw.points)
        v = lw.velocities(state=state)
        src.point_data["velocity"] = v
        src.point_data["speed"] = np.linalg.norm(v, axis=1)
        factor = WATER_SCALE * lw.lattice.spacing / self.water_speed
        self.water_glyphs.copy_from(src.glyph(orient="velocity", scale="velocity", factor=factor,
                                              geom=self._water_arrow))
        self._water_state = state

    # ------------------------------------------------------------------ per frame
    def update(self, frame: int, render: bool = True) -> None:
        """Show ``frame``: every actor updated in place, then one render (``render``; a caller that
        changes more, as :class:`~torchagent.viz.view.View` does, renders once itself)."""
        pb = self.pb
        frame = int(np.clip(frame, 0, pb.n_frames - 1))
        self.frame = frame
        self.surface.points[:] = pb.surface(frame)
        self.surface.Modified()
        self.ctrl.points[:] = pb.control_points(frame)
        self.ctrl.Modified()
        self.ctrl_actor.SetVisibility(self.show["control_points"])
        pts = pb.position[: frame + 1]
        if len(pts) < 2:
            pts = np.repeat(pts[:1], 2, axis=0)
        trail = self.pv.lines_from_points(pts)
        self.trail.copy_from(trail)
        self.trail_actor.SetVisibility(self.show["trail"])
        self._update_prediction(frame)
        self._update_current(frame)
        self._update_water(frame)
        self._update_forces(frame)
        if self.show_text:
            text = pb.info(frame).text(self.speed) + (f"\ndropped {self.dropped} frames" if self.dropped else "")
            self.text_actor = self.pl.add_text(text, position="upper_left", font_size=10, name="overlay",
                                               color="black", render=False)
        if render:
            self.pl.render()

    def _update_prediction(self, frame: int) -> None:
        if self.prediction_actor is None:  # the run holds no sequence
            return
        self.prediction_actor.SetVisibility(self.show["prediction"])
        if not self.show["prediction"]:
            return
        pts = self.pb.predicted(frame)
        self.prediction.copy_from(self.pv.lines_from_points(pts if len(pts) > 1 else np.repeat(pts, 2, axis=0)))

    def _update_current(self, frame: int) -> None:
        if not self.show_current:
            return
        v = self.pb.current[frame]
        key = tuple(np.round(v, 9))
        if key == self._current_shown:
            return
        self._current_shown = key
        speed = float(np.linalg.norm(v))
        if speed < 1e-12:
            if self.arrow_actor is not None:
                self.pl.remove_actor(f"current{self.tag}", render=False)
                self.arrow_actor = None
            return
        if self.arrow_actor is None:  # built once; each frame moves it (rebuilding it cost more than the render)
            self.arrow_actor = self.pl.add_mesh(self.pv.Arrow(), color=CURRENT_COLOR, name=f"current{self.tag}",
                                                render=False)
        self.arrow_actor.user_matrix = arrow_matrix(self.arrow_centre - 0.5 * self.arrow_scale * v / speed, v / speed,
                                                    self.arrow_scale)

    def _update_water(self, frame: int) -> None:
        if self.water_actor is None:  # none (no field), or never shown
            return
        self.water_actor.SetVisibility(self.show["water"])
        self.pl.scalar_bars["water speed (m/s)"].SetVisibility(self.show["water"])
        if not self.show["water"]:
            return
        lw = self.pb.water
        state = lw.state(self.pb.time[frame:frame + 1])[0]
        if lw.changed(self._water_state, state, self.water_speed):
            self._draw_water(state)

    def _update_forces(self, frame: int) -> None:
        if self.pb.forces is None:
            return
        if not self.show["forces"]:
            if self.force_actor is not None:
                self.pl.remove_actor(f"forces{self.tag}", render=False)
                self.force_actor = None
            return
        src = self.pv.PolyData(self.pb.element_centres(frame))
        src.point_data["force"] = self.pb.forces[frame]
        glyphs = src.glyph(orient="force", scale="force", factor=self.force_scale, geom=self.pv.Arrow())
        self.force_actor = self.pl.add_mesh(glyphs, color=FORCE_COLOR, name=f"forces{self.tag}", render=False)

    def set_visible(self, what: str, on: bool) -> None:
        self.show[what] = bool(on)
        if what == "water" and on and self.water_actor is None:
            self.set_water()  # built when first shown
            return
        self.update(self.frame)

    def fit_camera(self) -> None:
        fit_camera(self.pl, *self.pb.bounds())

    def follow(self, frame: int) -> None:
        cam = self.pl.camera
        offset = np.asarray(cam.position) - np.asarray(cam.focal_point)
        target = self.pb.position[frame]
        cam.focal_point = target
        cam.position = target + offset
        self.pl.reset_camera_clipping_range()


def arrow_matrix(start: np.ndarray, direction: np.ndarray, scale: float) -> np.ndarray:
    """The ``[4, 4]`` transform that makes PyVista's unit arrow (``pv.Arrow()``) the arrow of
    ``pv.Arrow(start, direction, scale)``: scaled, turned as PyVista turns it, moved to ``start``."""
    x = np.asarray(direction, float) / np.linalg.norm(direction)
    y0 = [-1.0, 0.0, 0.0] if np.allclose(x, [0, 1, 0]) else [1.0, 0.0, 0.0] if np.allclose(x, [0, -1, 0]) else [0, 1, 0]
    z = np.cross(x, y0)
    z /= np.linalg.norm(z)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1) * scale
    m[:3, 3] = start
    return m


CAMERA_DIRECTION = np.array([0.0, -0.8, 1.0])  # from the focal point, times the span seen and CAMERA_MARGIN
CAMERA_MARGIN = 1.1


def fit_camera(pl, lo: np.ndarray, hi: np.ndarray) -> None:
    """Point ``pl``'s camera at the box ``lo .. hi`` (``[3]`` each, m) from above and behind, all of it in view."""
    centre = (lo + hi) / 2
    span = float(np.linalg.norm(hi - lo))
    pl.camera.focal_point = centre
    pl.camera.position = centre + CAMERA_DIRECTION * span * CAMERA_MARGIN
    pl.camera.up = (0.0, 0.0, 1.0)
    pl.reset_camera_clipping_range()
