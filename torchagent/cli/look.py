"""Looking at runs and shipped files: ``play``, ``render``, ``export``, ``plot``, ``report`` and
``scenes``."""
from __future__ import annotations

from pathlib import Path

from .common import (adaptive_defaults, backend_args, checked, frame_bar, horizon_help, horizon_option, json_option,
                     library_option, output_option, print_summary, resolve, set_option, size, writable_file)
from .swim import CONTROLLERS, mppi_option


def cmd_play(args) -> int:
    from ..config import MissingExtra
    from ..runfile import load_run
    from ..viz.backend import has_display
    from ..viz.player import Player

    if args.live:
        return _play_live(args)
    runs = [load_run(r) for r in args.run]
    if not has_display():
        raise MissingExtra("play needs a display (none found: DISPLAY is unset); "
                           "use `torchagent render RUN -o out.mp4` to render off-screen")
    player = Player(runs, size=args.size, resolution=args.resolution, water=not args.no_water,
                    prediction=not args.no_prediction)
    player.set_speed(args.speed)
    player.show()
    return 0


def _play_live(args) -> int:
    from controllers.adaptive import AdaptiveConfig, AdaptiveController
    from controllers.library import load_library
    from ..config import ConfigError, MissingExtra, load_scene
    from ..scene import build_world
    from ..viz.backend import has_display
    from ..viz.live import LivePlayer

    if len(args.run) > 1:
        raise ConfigError(args.run[1], "", "play --live swims one scene: give one")
    if args.output is not None:  # before any work
        writable_file(args.output)
    scene = load_scene(resolve(args.run[0], "scene"), args.overrides)
    world = build_world(scene)
    if args.controller == "mppi":
        from controllers.mppi import MPPIController, mppi_config

        controller = MPPIController(world, config=mppi_config(args.mppi), backend=args.backend)
    else:
        config = checked(AdaptiveConfig(horizon=args.horizon), args)
        controller = AdaptiveController(world, load_library(args.library), config=config, backend=args.backend)
    if not has_display():
        raise MissingExtra("play --live needs a display (none found: DISPLAY is unset)")
    player = LivePlayer(world, controller, size=args.size, resolution=args.resolution, speed=args.speed,
                        worker=not args.no_worker, output=args.output)
    if args.no_noise:
        player.toggle_noise()
    if args.no_water:
        player.stage.set_visible("water", False)
    if args.no_prediction:
        player.stage.set_visible("prediction", False)
    player.show()
    return 0


def cmd_render(args) -> int:
    from ..config import ConfigError
    from ..runfile import load_run
    from ..viz.render import render

    writable_file(args.output)
    runs = [load_run(r) for r in args.run]
    for path, run in zip(args.run, runs):
        if args.forces and "forces" not in run:
            raise ConfigError(path, "forces", "the run holds no per-element forces (simulate with --forces)")
    out = render(runs, args.output, size=args.size, fps=args.fps, frame=args.frame, strip=args.strip,
                 every=args.every, forces=args.forces, water=not args.no_water, prediction=not args.no_prediction,
                 progress=frame_bar("render"))
    print(f"wrote {out}")
    return 0


def cmd_export(args) -> int:
    from ..config import ConfigError
    from ..runfile import load_run
    from ..viz.export import export, export_runs
    from ..viz.usd import export_usd, is_usd, require_usd

    if args.every < 1:
        raise ConfigError("--every", "", "must be >= 1")
    if args.resolution < 1:
        raise ConfigError("--resolution", "", "must be >= 1")
    if is_usd(args.output):
        require_usd()  # before any work: a missing extra is one line
        writable_file(args.output)
        out = export_usd([load_run(r) for r in args.run], args.output, every=args.every, resolution=args.resolution,
                         progress=frame_bar("export"))
        print(f"wrote {out}")
        return 0
    writable_file(Path(args.output) / "agent.pvd", "-o DIR")
    runs = [load_run(r) for r in args.run]
    if len(runs) > 1:
        files = export_runs(runs, args.output, every=args.every, progress=frame_bar("export"))
    else:
        files = export(runs[0], args.output, every=args.every, progress=frame_bar("export"))
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def cmd_plot(args) -> int:
    from ..runfile import load_run
    from ..viz.plots import plot

    writable_file(Path(args.output) / "penalty.png", "-o DIR")
    files = plot(load_run(args.run), args.output)
    print("wrote " + ", ".join(str(f) for f in files))
    return 0


def cmd_report(args) -> int:
    from ..runfile import load_run
    from ..summary import report_lines, run_summary

    print_summary(run_summary(load_run(args.run)), args.json, report_lines)
    return 0


def cmd_scenes(args) -> int:
    from .. import shipped

    if args.copy:
        writable_file(Path(args.copy) / shipped.files()[0], "--copy DIR")
        copied = shipped.copy_to(args.copy)
        print(f"copied {len(copied)} files to {args.copy}; e.g. torchagent plan "
              f"{Path(args.copy) / 'paper_sharp.yaml'} -o r.npz")
        return 0
    print(f"shipped with torchagent, in {shipped.root()}; give a name wherever a file is asked for "
          "(torchagent plan paper_sharp -o r.npz), or copy them to edit (torchagent scenes --copy DIR):")
    for kind, what in shipped.WHAT.items():
        found = shipped.names(kind)
        print(f"{what}:")
        width = max(map(len, found), default=0)
        for name, path in found.items():
            print(f"  {name:<{width}}  {shipped.summary(path)}".rstrip())
    return 0


def add_report_and_scenes(sub) -> None:
    p = sub.add_parser("report", help="summarise a run file",
                       description="Reached or not, cycles, mean and max distance to the path in body lengths, "
                                   "penalty per cycle; the horizon (1 without a sequence) and, with one, how far "
                                   "each look-ahead's predicted cycle end lay from where the body really was.")
    p.add_argument("run", help="run file (.npz)")
    json_option(p)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("scenes", help="list the shipped scenes, cases, library specs and strokes, or copy them",
                       description="List what is shipped with torchagent: scenes, evaluation cases, library build "
                                   "specs, strokes and agents. Any command takes a shipped name where it wants a file "
                                   "(torchagent plan paper_sharp -o r.npz). --copy DIR copies them all, with the "
                                   "folders they refer to each other by, to edit.")
    p.add_argument("--copy", metavar="DIR", default=None, help="copy every shipped file into DIR (nothing is overwritten)")
    p.set_defaults(func=cmd_scenes)


def add_play(sub) -> None:
    from ..viz.player import keys_help

    p = sub.add_parser("play", help="interactive PyVista playback of a run",
                       description="Open a window showing the run: the deforming body, its control points "
                                   "(actuated groups in colour), the path, the trail, the water felt at the centre "
                                   "of mass (an arrow), in a field scene the water around (arrows on a lattice, "
                                   "coloured by speed), for a run with a horizon (a sequence: plan with "
                                   "planner.horizon >= 2, MPPI) the predicted next cycles as a faint magenta trail "
                                   "ahead of the body and, if the run stored them (simulate --forces), force "
                                   "glyphs. A slider scrubs time, another sets the speed; check boxes toggle control "
                                   "points, forces, trail, prediction, water and the follow camera. Several runs play "
                                   "together on one timeline (they must share sim.dt; the swimmers do not "
                                   "interact): each body and path in its own colour, a legend naming them, a run "
                                   "that ended stays at its last frame, the follow camera frames them all or the "
                                   "one picked with keys 1-9. " + keys_help() +
                                   ". Needs a display; use render for files.",
                       epilog=keys_help())
    p.add_argument("run", nargs="+", help="run file(s) (.npz), several shown together; with --live, one scene "
                                         "file (YAML)")
    p.add_argument("--size", type=size, default=(1024, 768), help="window size, e.g. 1280x720")
    p.add_argument("--resolution", type=int, default=10, help="display tessellation per patch (default 10)")
    p.add_argument("--live", action="store_true",
                   help="swim the scene live with the adaptive controller, the next cycle in a worker while one is "
                        "shown; sliders set the current's speed, azimuth and elevation from the next cycle swum on "
                        "(in a field scene: the uniform part, added to the scene's field, which stays); space "
                        "pauses, Right shows the next cycle at once")
    p.add_argument("--no-water", action="store_true",
                   help="start with a field scene's water arrows hidden (key o or the water box shows them)")
    p.add_argument("--no-prediction", action="store_true",
                   help="start with the predicted trail hidden (key a or the predicted box shows it)")
    p.add_argument("--controller", choices=CONTROLLERS, default="adaptive",
                   help="with --live: adaptive (the library controller, default) or mppi (MPPI over stroke cycles, "
                        "--mppi sets it)")
    mppi_option(p)
    horizon_option(p, "with --live and the adaptive controller: " + horizon_help(), adaptive_defaults().horizon)
    p.add_argument("--speed", type=float, default=1.0,
                   help="playback speed, simulated seconds per wall-clock second (default 1, 0.25 to 8; keys Up / "
                        "Down); where drawing cannot keep up, frames are dropped and counted in the overlay")
    p.add_argument("-o", "--output", default=None,
                   help="with --live: write the swim's run file (.npz) here, after every cycle")
    p.add_argument("--no-worker", action="store_true",
                   help="with --live: swim each cycle when the picture reaches its end (the picture stalls "
                        "meanwhile) instead of in a worker thread while the cycle before is shown")
    library_option(p, "with --live: the library (default: the shipped one)")
    set_option(p, "with --live: override a scene value, e.g. --set truth.density=1173 (repeatable)")
    p.add_argument("--no-noise", action="store_true",
                   help="with --live: start with the scene's observation noise off (key n switches it)")
    backend_args(p, "with --live: the rollouts")
    p.set_defaults(func=cmd_play)


def add_files(sub) -> None:
    """``render``, ``export`` and ``plot``: a run into pictures, films or VTK files."""
    p = sub.add_parser("render", help="render a run off-screen to .mp4, .gif or .png",
                       description="Render off-screen (no display needed). .mp4 and .gif play the run; .png "
                                   "writes one frame (--frame, default the last) or, with --strip N, N snapshots "
                                   "of the body along its path in one picture, like the paper's Fig. 7. In a field "
                                   "scene the water is drawn as arrows on a lattice over the region, coloured by "
                                   "speed (--no-water: not). A run with a horizon (a sequence) shows the predicted "
                                   "next cycles as a faint magenta trail ahead of the body (--no-prediction: not). "
                                   "Several runs are drawn together on one timeline, each "
                                   "in its own colour, with a legend naming them; a run that ended stays at its "
                                   "last frame.")
    p.add_argument("run", nargs="+", help="run file(s) (.npz), several drawn together")
    output_option(p, "output file: .mp4, .gif or .png")
    p.add_argument("--size", type=size, default=(640, 480), help="image size, e.g. 640x480 (.mp4: multiples of 16)")
    p.add_argument("--fps", type=float, default=30.0, help="video frame rate (default 30)")
    p.add_argument("--frame", type=int, default=None,
                   help="frame index for a .png (default: the last; negative: from the end)")
    p.add_argument("--strip", type=int, default=0, help=".png: overlay this many snapshots along the run")
    p.add_argument("--every", type=int, default=None,
                   help="video: write every N-th simulation step (default: real time at --fps)")
    p.add_argument("--forces", action="store_true", help="draw force glyphs (the run must hold forces)")
    p.add_argument("--no-water", action="store_true", help="do not draw a field scene's water arrows")
    p.add_argument("--no-prediction", action="store_true",
                   help="do not draw the predicted trail of a run with a horizon")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("export", help="export a run as a USD stage (Blender, Houdini, Maya, Omniverse) or a VTK "
                                      "time series for ParaView",
                       description="-o FILE.usd, .usda or .usdc (the suffix picks USD; needs the usd extra): one "
                                   "USD stage with the body as a mesh (points and normals time-sampled at every "
                                   "step, at the display resolution), the control points (displayColor: each "
                                   "actuated group's colour), the path as a cubic Bezier curve, the trail and, in a "
                                   "field scene, the water as instanced arrows; time codes are steps, played at "
                                   "1/dt a second, Z up, metres. -o DIR (anything else): DIR/agent.pvd (surface "
                                   "elements with cell data force and area), "
                                   "DIR/control_points.pvd (point data group), DIR/trail.pvd, DIR/path.vtp and the "
                                   "water as VTK image data (point data velocity) over the region of the path and "
                                   "the trajectory: DIR/water.vti where it is steady, else DIR/water.pvd over "
                                   "per-frame .vti files. Open agent.pvd in ParaView and press play. Several runs: "
                                   "in USD a prim each under /World, named by its file; in VTK DIR/<run name>/ each "
                                   "and DIR/agents.pvd over all their bodies; on one timeline, a run that ended "
                                   "held at its last frame.")
    p.add_argument("run", nargs="+", help="run file(s) (.npz), several exported together")
    output_option(p, "output: a .usd, .usda or .usdc file, or a folder for the VTK series")
    p.add_argument("--every", type=int, default=1, help="write every N-th frame (default 1) and the last")
    p.add_argument("--resolution", type=int, default=10,
                   help="USD: the body's tessellation per patch (default 10, as play shows it; the VTK series "
                        "writes the simulation's elements)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("plot", help="plot penalty histories, distance to the path and the water felt (PNG)",
                       description="Write DIR/penalty.png (each cycle's best-penalty history) and "
                                   "DIR/distance.png (distance to the path over time) for a planned run, and "
                                   "DIR/water.png (the water felt at the centre of mass: its components and "
                                   "speed over time) for any run that met water that is not still.")
    p.add_argument("run", help="run file (.npz), e.g. from torchagent plan")
    output_option(p, "output folder")
    p.set_defaults(func=cmd_plot)
