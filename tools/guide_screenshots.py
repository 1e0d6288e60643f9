"""The user guide's screenshots (docs/guide/*.png), rendered off-screen as ``torchagent play`` and
``torchagent render`` draw a run.

    python tools/guide_screenshots.py [-o docs/guide] [--size 480x360] [--quick] [--keep DIR]

Shots (each a frame of a run; the runs are the guide's own, swum first in a temporary folder,
or in ``--keep DIR``, kept there):

- ``swim.png``: the body mid-swim, its control points in their groups' colours, the path (orange),
  the trail (black), the current's arrow and the overlay: ``adapt paper_sharp`` in a side current
  of 0.025 m/s;
- ``player.png``: the window of ``torchagent play`` on that run: the time and speed sliders and the
  check boxes at the lower left;
- ``live.png``: the window of ``torchagent play --live paper_sharp``: the current's sliders (speed,
  azimuth, elevation) and the overlay of the true and believed current, after one cycle;
- ``school.png``: the school of three through vortex_beside's water
  (``adapt scenes/school/beside.yaml scenes/school/far.yaml scenes/school/across.yaml``), the
  water's arrows coloured by speed, the legend;
- ``field.png``: ``adapt grid_vortex_pair``, the gridded field's arrows around the body;
- ``horizon.png``: ``adapt paper_sharp --controller mppi`` with a horizon of 3 cycles in the side
  current, the camera following the body: the faint magenta trail of the next cycles it predicted.

The guide's runs take about a minute on a 2-core machine. ``--quick`` simulates two cycles of the
shipped symmetric stroke in each scene instead (under a second each: what tests/test_guide.py
renders; the horizon's run holds each cycle's strokes and the next two as its ``sequence``). Each PNG is written with a palette of at most 256 colours (median cut, no dithering),
20-60 kB at 480x360.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkOSOpenGLRenderWindow")  # off-screen, no display

SIDE = "water.current=[0, 0.025, 0]"  # the guide's side current of paper_sharp
SCHOOL = ("beside", "far", "across")
SHOTS = ("swim", "player", "live", "school", "field", "horizon")
HORIZON = 3  # cycles the horizon shot's MPPI looks ahead
MPPI = ["--controller", "mppi", "--mppi", f"horizon={HORIZON}", "--mppi", "samples=32", "--set", SIDE,
        "--set", "planner.max_cycles=12"]  # the horizon shot's swim: a dozen cycles, a few seconds each
SOURCES = {"swim": "swim", "player": "swim", "live": "swim", "school": "school", "field": "field",
           "horizon": "horizon"}  # the run each shot shows
FAR = 0.8  # body lengths: path points this far from every body and trail are not hidden behind them


@dataclass
class Shot:
    """What a screenshot shows, for a reader (tests/test_guide.py) to check against its pixels:
    ``image`` ``[H, W, 3]`` as written; ``bodies`` each run's centre of mass in pixels (column, row
    from the top); ``paths`` each run's path samples ``[n, 2]`` in pixels, those at least
    :data:`FAR` body lengths from every body and trail; ``colors`` each run's ``(body, path)`` RGB
    in 0..1; ``without`` the same picture with some actors hidden (``agent``, ``path``, ``water``,
    ``agent+control_points``), palette-reduced as ``image`` is."""

    name: str
    image: np.ndarray
    bodies: list[tuple[int, int]]
    paths: list[np.ndarray]
    colors: list[tuple[tuple, tuple]]
    without: dict[str, np.ndarray] = field(default_factory=dict)


# ---------------------------------------------------------------------- the runs


def _scene(name: str) -> Path:
    return ROOT / "scenes" / (f"school/{name}.yaml" if name in SCHOOL else f"{name}.yaml")


def quick_runs(folder: Path) -> dict[str, list[Path]]:
    """Two cycles of the symmetric stroke in each shot's scene, swum with the scene's step (the C
    step on a CPU): ``{"swim": [run], "school": [3 runs], "field": [run], "horizon": [run]}``, the
    horizon's with each cycle's sequence of :data:`HORIZON` cycles (its strokes and the next ones,
    the last held)."""
    from controllers import ReplayController, swim
    from torchagent.config import load_scene, load_strokes
    from torchagent.runfile import save_run
    from torchagent.scene import build_world

    strokes = load_strokes(ROOT / "scenes" / "strokes" / "symmetric.yaml", 8)[:2]
    made = {}
    for key, names, sets in [("swim", ["paper_sharp"], [SIDE]), ("field", ["grid_vortex_pair"], []),
                             ("school", list(SCHOOL), []),  # the school in one batch, as adapt swims it
                             ("horizon", ["paper_sharp"], [SIDE])]:
        worlds = [build_world(load_scene(_scene(name), sets)) for name in names]
        made[key] = [folder / key / f"{name}.npz" for name in names]
        made[key][0].parent.mkdir(parents=True, exist_ok=True)
        for out, run in zip(made[key], swim(worlds, ReplayController([strokes] * len(worlds))).runs):
            if key == "horizon":
                ahead = np.minimum(np.arange(len(strokes))[:, None] + np.arange(HORIZON), len(strokes) - 1)
                run["sequence"] = np.asarray(strokes)[ahead]  # [C, H, K, 2]
            save_run(out, run)
    return made


def guide_runs(folder: Path, names=SHOTS) -> dict[str, list[Path]]:
    """The guide's own runs that shots ``names`` show, swum by ``torchagent adapt`` (with the shipped
    library, or MPPI for the horizon's)."""
    from torchagent.cli import main

    commands = {"swim": (["paper_sharp", "--set", SIDE], folder / "adapt.npz"),
                "field": (["grid_vortex_pair"], folder / "grid.npz"),
                "school": ([str(_scene(n)) for n in SCHOOL], folder / "school"),
                "horizon": (["paper_sharp", *MPPI], folder / "mppi.npz")}
    for key, (args, out) in commands.items():
        if key not in {SOURCES[n] for n in names}:
            continue
        if main(["adapt", *args, "-o", str(out), "-q"]) != 0:
            raise SystemExit(f"torchagent adapt {' '.join(args)} failed")
    return {"swim": [folder / "adapt.npz"], "field": [folder / "grid.npz"],
            "school": [folder / "school" / f"{n}.npz" for n in SCHOOL], "horizon": [folder / "mppi.npz"]}


# ---------------------------------------------------------------------- pixels


def quantize(img: np.ndarray) -> np.ndarray:
    """``img`` reduced to a palette of at most 256 colours (median cut, no dithering), as written."""
    from PIL import Image

    pal = Image.fromarray(np.ascontiguousarray(img[..., :3])).quantize(
        colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    return np.asarray(pal.convert("RGB"))


def write_png(img: np.ndarray, path: Path) -> Path:
    """Write ``img`` (palette-reduced first where it has more than 256 colours) as a palette PNG,
    every pixel exactly as ``img`` has it."""
    from PIL import Image

    img = img[..., :3]
    colors, index = np.unique(img.reshape(-1, 3), axis=0, return_inverse=True)
    if len(colors) > 256:
        return write_png(quantize(img), path)
    pal = Image.fromarray(index.reshape(img.shape[:2]).astype(np.uint8), "P")
    pal.putpalette(colors.astype(np.uint8).ravel().tolist())
    path.parent.mkdir(parents=True, exist_ok=True)
    pal.save(path, optimize=True)
    return path


def _projections(pl, stages, frames: list[int]):
    """Each stage's centre at its frame, and its path samples far from every body and trail, in pixels."""
    from torchagent.viz.render import world_to_pixel

    near = np.concatenate([st.pb.position[:f + 1] for st, f in zip(stages, frames)])
    bodies = [world_to_pixel(pl, st.pb.position[f]) for st, f in zip(stages, frames)]
    paths = []
    w, h = pl.window_size
    for st in stages:
        pts = st.pb.path_points
        gap = np.linalg.norm(pts[:, None] - near[None], axis=-1).min(1)
        px = np.array([world_to_pixel(pl, p) for p in pts[gap > FAR * st.pb.body_length]]).reshape(-1, 2)
        paths.append(px[(px[:, 0] >= 3) & (px[:, 0] < w - 3) & (px[:, 1] >= 3) & (px[:, 1] < h - 3)])
    return bodies, paths


def _capture(name: str, pl, stages, hide: tuple[str, ...]) -> Shot:
    """The plotter's picture as it is (each stage at its frame), then again with each of ``hide``
    hidden (``agent``: every actor of that name, or of that name and a run's tag; ``agent+path``:
    both)."""
    pl.render()
    image = quantize(pl.screenshot(return_img=True))
    bodies, paths = _projections(pl, stages, [st.frame for st in stages])
    shot = Shot(name, image, bodies, paths, [(st.color, _path_color(st)) for st in stages])
    for what in hide:
        actors = [a for n, a in pl.actors.items() if n.split(":")[0] in what.split("+")]
        for a in actors:
            a.SetVisibility(False)
        pl.render()
        shot.without[what] = quantize(pl.screenshot(return_img=True))
        for a in actors:
            a.SetVisibility(True)
    pl.render()
    return shot


def _path_color(stage) -> tuple:
    actor = stage.pl.actors.get(f"path{stage.tag}")
    return tuple(actor.prop.color) if actor is not None else None


# ---------------------------------------------------------------------- the shots


def shoot(name: str, runs: list[Path], size=(480, 360), hide: tuple[str, ...] = ()) -> Shot:
    """Render shot ``name`` (one of :data:`SHOTS`) of ``runs`` (the run files it shows)."""
    from torchagent.runfile import load_run
    from torchagent.viz.backend import check_offscreen

    check_offscreen()
    if name == "live":
        return _live(size, hide)
    loaded = [load_run(r) for r in runs]
    if name == "player":
        from torchagent.viz.player import Player

        player = Player(loaded, off_screen=True, size=size, resolution=8)
        try:
            player.seek(int(0.6 * (player.n_frames - 1)))
            return _capture(name, player.pl, player.view.stages, hide)
        finally:
            player.pl.close()
    from torchagent.viz.render import make_view

    pl, view = make_view(loaded, size, resolution=8)
    try:
        if name == "school":
            view.set_visible("control_points", False)  # three bodies: their colours, not their groups'
        frame = int(0.6 * (view.n_frames - 1))
        view.update(frame)
        if name == "horizon":  # near enough to see the next cycles ahead of the body
            view.follow(frame)
            pl.camera.zoom(2.0)
        return _capture(name, pl, view.stages, hide)
    finally:
        pl.close()


def _live(size, hide: tuple[str, ...]) -> Shot:
    """``play --live paper_sharp``: a cycle in still water, then the sliders set a side current of
    0.025 m/s (azimuth 90 degrees) and the next cycle swims in it."""
    from controllers.adaptive import AdaptiveController
    from controllers.library import SHIPPED, load_library
    from torchagent.config import load_scene
    from torchagent.scene import build_world
    from torchagent.viz.live import LivePlayer

    world = build_world(load_scene(_scene("paper_sharp")))
    live = LivePlayer(world, AdaptiveController(world, load_library(SHIPPED)), off_screen=True, size=size,
                      resolution=8)
    try:
        for slider, value in (("speed", 0.025), ("azimuth", 90.0)):
            live.sliders[slider].GetRepresentation().SetValue(value)
        live.set_current(speed=0.025, azimuth=90.0)
        live.next_cycle()
        live.show_frame(live.pb.n_frames - 1)
        return _capture("live", live.pl, [live.stage], hide)
    finally:
        live.pl.close()


def shoot_all(runs: dict[str, list[Path]], out: Path, size=(480, 360), names=SHOTS,
              hide: dict[str, tuple[str, ...]] | None = None) -> dict[str, tuple[Shot, Path]]:
    """Write every shot of ``names`` into ``out`` as ``<name>.png``: ``{name: (shot, file)}``
    (``hide``: per shot, the actors to render it without as well, :attr:`Shot.without`)."""
    made = {}
    for name in names:
        shot = shoot(name, runs[SOURCES[name]], size, (hide or {}).get(name, ()))
        made[name] = (shot, write_png(shot.image, out / f"{name}.png"))
    return made


def _size(text: str) -> tuple[int, int]:
    w, _, h = text.lower().partition("x")
    return int(w), int(h)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], epilog=__doc__.split("\n\n", 2)[2],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--output", type=Path, default=ROOT / "docs" / "guide", help="folder of the PNGs")
    p.add_argument("--size", type=_size, default=(480, 360), help="picture size, WxH (default 480x360)")
    p.add_argument("--quick", action="store_true", help="two simulated cycles per scene instead of the guide's runs")
    p.add_argument("--keep", type=Path, default=None, help="swim the runs into this folder and keep them")
    p.add_argument("--only", nargs="+", choices=SHOTS, default=list(SHOTS), help="these shots alone")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        runs = quick_runs(folder) if args.quick else guide_runs(folder, args.only)
        for _, path in shoot_all(runs, args.output, args.size, args.only).values():
            print(f"wrote {path} ({path.stat().st_size / 1000:.0f} kB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
