"""Off-screen rendering of a run: ``.mp4`` / ``.gif`` videos and ``.png`` frames or strips.

The actors are built once and their points updated in place per frame (PyVista's movie
example), so a frame costs one render. Video sizes are rounded to multiples of 16, which the
H.264 encoder needs, with a note, never a broken file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..durable import write_file
from ..runfile import Run
from .backend import check_offscreen, require_imageio, require_pyvista
from .frames import Playback
from .stage import Stage
from .view import View

FORMATS = (".mp4", ".gif", ".png")


def round_size(size: tuple[int, int], multiple: int = 16) -> tuple[int, int]:
    """Nearest size whose sides are multiples of ``multiple`` (at least one multiple)."""
    return tuple(max(multiple, int(round(s / multiple)) * multiple) for s in size)  # type: ignore[return-value]


def make_stage(run: Run, size: tuple[int, int], *, forces: bool = False, resolution: int = 10, water: bool = True,
               prediction: bool = True):
    pv = require_pyvista()
    check_offscreen()
    pl = pv.Plotter(off_screen=True, window_size=list(size))
    pl.set_background("white")
    stage = Stage(pv, pl, Playback(run, resolution=resolution), show_forces=forces, show_water=water,
                  show_prediction=prediction)
    stage.fit_camera()
    return pl, stage


def make_view(runs: Run | list[Run], size: tuple[int, int], *, forces: bool = False, resolution: int = 10,
              water: bool = True, prediction: bool = True):
    """An off-screen plotter and the :class:`~torchagent.viz.view.View` of ``runs`` in it (one run:
    what :func:`make_stage` shows)."""
    pv = require_pyvista()
    check_offscreen()
    pl = pv.Plotter(off_screen=True, window_size=list(size))
    pl.set_background("white")
    view = View(pv, pl, runs, resolution=resolution, show_forces=forces, show_water=water, show_prediction=prediction)
    view.fit_camera()
    return pl, view


def frame_list(n_frames: int, fps: float, sim_rate: float, every: int | None) -> list[int]:
    """Frames to write: every ``every``-th, or by default as many as play the run in real time at ``fps``."""
    if every is None:
        every = max(1, int(round(sim_rate / fps)))
    frames = list(range(0, n_frames, every))
    if frames[-1] != n_frames - 1:
        frames.append(n_frames - 1)
    return frames


def render(runs: Run | list[Run], out: str | Path, *, size=(640, 480), fps: float = 30.0, frame: int | None = None,
           strip: int = 0, every: int | None = None, forces: bool = False, water: bool = True,
           prediction: bool = True, progress=None, note=print) -> Path:
    """Write ``out`` by its suffix. ``runs``: one run, or several shown together on one timeline
    (:class:`~torchagent.viz.view.View`). ``frame`` picks the frame of a ``.png`` (default the
    last); ``strip > 1`` overlays that many snapshots on one ``.png`` (as the paper's Fig. 7);
    ``water``: a field scene's water as arrows; ``prediction``: a run with a horizon's predicted
    trail ahead of the body (:class:`~torchagent.viz.stage.Stage`)."""
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise ConfigError(str(out), "", f"unknown output format {out.suffix!r}: use one of {', '.join(FORMATS)}")
    runs = [runs] if isinstance(runs, Run) else list(runs)
    n = max(r.n_frames for r in runs)
    if frame is not None and not (-n <= frame < n):
        raise ConfigError("--frame", "", f"frame {frame} is out of range: the run has frames 0..{n - 1}")
    size = (int(size[0]), int(size[1]))
    if out.suffix.lower() == ".mp4":
        fixed = round_size(size)
        if fixed != size:
            note(f"note: {size[0]}x{size[1]} rounded to {fixed[0]}x{fixed[1]} (the video codec needs multiples of 16)")
            size = fixed
    out.parent.mkdir(parents=True, exist_ok=True)
    pl, view = make_view(runs, size, forces=forces, water=water, prediction=prediction)
    if water and view.water_stage.pb.water_note:
        note(f"note: {view.water_stage.pb.water_note}")
    for stage in view.stages:
        if prediction and stage.pb.prediction_note:
            note(f"note: {stage.pb.prediction_note}")
    try:
        if out.suffix.lower() == ".png":
            if strip and strip > 1:
                _strip(pl, view, strip)
            else:
                view.update(frame % n if frame is not None else n - 1)
            return write_file(out, lambda tmp: pl.screenshot(str(tmp)))
        imageio = require_imageio()
        dt = view.timeline.dt if n > 1 else 1.0
        frames = frame_list(n, fps, 1.0 / dt, every)

        def video(tmp: Path) -> None:  # the temporary name keeps the suffix, which picks the format
            if out.suffix.lower() == ".mp4":
                writer = imageio.get_writer(str(tmp), fps=fps, codec="libx264", quality=7, macro_block_size=16)
            else:
                writer = imageio.get_writer(str(tmp), mode="I", duration=1.0 / fps, loop=0)
            try:
                for i, f in enumerate(frames):
                    view.update(f)  # one render
                    writer.append_data(pl.screenshot(return_img=True))
                    if progress:
                        progress(i + 1, len(frames))
            finally:
                writer.close()

        return write_file(out, video)
    finally:
        pl.close()


def _strip(pl, view: View, count: int) -> None:
    """Snapshots of every agent at ``count`` evenly spaced times, the trails of the whole runs."""
    picks = np.linspace(0, view.n_frames - 1, count).round().astype(int)
    for i, stage in enumerate(view.stages):
        pb = stage.pb
        for k, f in enumerate(picks):
            mesh = view.pv.PolyData(pb.surface(view.timeline.frame_of(i, int(f))), pb.faces)
            pl.add_mesh(mesh, color=stage.color, opacity=0.35 + 0.65 * (k + 1) / count, smooth_shading=True,
                        name=f"snapshot_{k}{stage.tag}")
    view.update(view.n_frames - 1)
    for stage in view.stages:
        pl.remove_actor(f"agent{stage.tag}")


def world_to_pixel(pl, point) -> tuple[int, int]:
    """Pixel (column, row from the top) where a world point lands in ``pl``'s last image."""
    ren = pl.renderer
    ren.SetWorldPoint(float(point[0]), float(point[1]), float(point[2]), 1.0)
    ren.WorldToDisplay()
    x, y, _ = ren.GetDisplayPoint()
    h = pl.window_size[1]
    return int(round(x)), int(round(h - 1 - y))
