"""The swims: ``simulate`` (given strokes), ``plan`` (searched strokes), ``replay`` (an earlier
run's strokes) and ``adapt`` (the adaptive controller, or MPPI)."""
from __future__ import annotations

from .common import (StopOnSigint, adaptive_config, adaptive_defaults, backend_args, close_at_count, device,
                     device_options, horizon_help, horizon_option, library_option, names, nonneg, output_option,
                     positive, quiet_option, resolve, scene_args, scene_set, search_bars, set_option, verify_args,
                     writable_file)


def cmd_simulate(args) -> int:
    from ..config import load_scene, load_strokes
    from ..runfile import save_run
    from ..scene import build_world, simulate
    from ..summary import simulate_line

    scene = load_scene(resolve(args.scene, "scene"), args.overrides)
    out = writable_file(args.output)
    world = build_world(scene, dtype=args.dtype, device=device(args.device, scene))
    strokes = load_strokes(resolve(args.strokes, "strokes"), world.model.n_groups,
                           amplitude_limit=scene.agent.amplitude_limit)
    fields = simulate(world, strokes, record_forces=args.forces)
    save_run(out, fields)
    print(simulate_line(fields, len(strokes), world.model.body_length, out))
    return 0


def cmd_plan(args) -> int:
    from controllers.planner import plan
    from ..config import load_scene
    from ..outputs import plan_outputs
    from ..runfile import save_run
    from ..runlog import Checkpoint
    from ..agree import check_batch
    from ..scene import build_world, truth_world
    from ..summary import swim_line

    overrides = list(args.overrides) + ([f"seed={args.seed}"] if args.seed is not None else [])
    scenes = [load_scene(resolve(s, "scene"), overrides) for s in args.scene]
    outputs = plan_outputs(args.output, scenes)
    worlds = [build_world(sc, dtype=args.dtype, device=device(args.device, sc)) for sc in scenes]
    check_batch(worlds)  # before any progress bar: a refusal is the one line printed
    check_batch([truth_world(w) for w in worlds])
    progress, close = search_bars(args.quiet, scenes[0].planner.max_cycles)
    checkpoint = Checkpoint(outputs)

    with StopOnSigint("Ctrl-C: stopping after this cycle and saving what was planned (press again to abort)") as stop:
        try:
            result = plan(worlds, backend=args.backend, progress=progress, stop=stop, after_cycle=checkpoint)
        finally:
            close()
    for world, run, path in zip(worlds, result.runs, outputs):
        save_run(path, run)
        print(swim_line(world.scene.source, run, path))
    if result.interrupted:
        print("interrupted: the run files hold the cycles planned so far")
    return 0


def cmd_replay(args) -> int:
    from controllers.replay import ReplayController
    from controllers.swim import swim
    from ..config import check_replayed, load_scene
    from ..runfile import load_run, save_run
    from ..runlog import Checkpoint
    from ..scene import build_world
    from ..summary import swim_line

    scene = load_scene(resolve(args.scene, "scene"), args.overrides)
    out = writable_file(args.output)
    world = build_world(scene, dtype=args.dtype, device=device(args.device, scene))
    strokes = load_run(args.run)["strokes"]
    check_replayed(strokes, args.run, world.model.n_groups, scene.agent)
    with StopOnSigint("Ctrl-C: stopping after this cycle and saving what was swum") as stop:
        result = swim(world, ReplayController(strokes, dtype=world.dtype, device=world.device),
                      max_cycles=len(strokes), stop=stop, after_cycle=Checkpoint([out]))
    fields = result.runs[0]
    save_run(out, fields)
    print(swim_line(world.scene.source, fields, out))
    return 0


def cmd_adapt(args) -> int:
    from tqdm import tqdm

    from controllers.swim import swim
    from ..agree import check_batch
    from ..config import load_scene
    from ..outputs import plan_outputs
    from ..runfile import save_run
    from ..runlog import Checkpoint
    from ..scene import build_world, truth_world
    from ..summary import adapt_line

    scenes = [load_scene(resolve(s, "scene"), args.overrides) for s in args.scene]
    outputs = plan_outputs(args.output, scenes)
    worlds = [build_world(sc, dtype=args.dtype, device=device(args.device, sc)) for sc in scenes]
    check_batch(worlds)  # before any progress bar: a refusal is the one line printed
    check_batch([truth_world(w) for w in worlds])
    controller = _adapt_controller(args, worlds)
    bar = tqdm(total=scenes[0].planner.max_cycles, desc="cycles", unit="cycle", disable=args.quiet)

    def progress(event, info):
        if event == "cycle_end":
            bar.update(1)

    with StopOnSigint("Ctrl-C: stopping after this cycle and saving what was swum") as stop:
        try:
            result = swim(worlds, controller, tell_current=args.know_current, progress=progress, stop=stop,
                          after_cycle=Checkpoint(outputs))
        finally:
            close_at_count(bar)
    for scene, run, out in zip(scenes, result.runs, outputs):
        save_run(out, run)
        print(adapt_line(scene.source, run, out))
    return 0


CONTROLLERS = ("adaptive", "mppi")  # adapt --controller


def _adapt_controller(args, worlds):
    """The controller ``adapt --controller`` names, with its options."""
    if args.controller == "mppi":
        from controllers.mppi import MPPIController, mppi_config

        return MPPIController(worlds, config=mppi_config(args.mppi), know_current=args.know_current,
                              backend=args.backend)
    from controllers.adaptive import AdaptiveController
    from controllers.library import load_library

    cfg = adaptive_config(args, k=args.k, blend=args.blend, refine=args.refine, know_current=args.know_current,
                          horizon=args.horizon)
    return AdaptiveController(worlds, load_library(args.library), config=cfg, backend=args.backend)


def mppi_option(p) -> None:
    """``--mppi KEY=VALUE``: MPPI's settings (adapt's and evaluate's)."""
    p.add_argument("--mppi", action="append", default=[], metavar="KEY=VALUE",
                   help="an MPPI setting (repeatable): samples, iterations, temperature (lambda), sigma, horizon, "
                        "e.g. --mppi samples=256 (docs/mppi.md)")


def add_simulate(sub) -> None:
    p = sub.add_parser("simulate", help="simulate given strokes from the path's start",
                       description="Simulate the scene's agent from the path's start with the strokes of a "
                                   "strokes file (strokes: [[[a1, b1], ..., [aK, bK]], ...], one entry per cycle) "
                                   "and write a run file (.npz).")
    scene_args(p)
    p.add_argument("--strokes", required=True, help="strokes file (YAML) or a shipped one's name, e.g. symmetric")
    output_option(p, "run file to write (.npz)")
    p.add_argument("--forces", action="store_true", help="also store per-element forces (for playback glyphs)")
    p.set_defaults(func=cmd_simulate)


def add_plan(sub) -> None:
    p = sub.add_parser("plan", help="search strokes cycle by cycle so the agent follows the path",
                       description="Plan the scene's motion: each cycle's strokes are searched by the optimiser of "
                                   "the scene's optimizer section (MGG GA by default, the paper's settings), each "
                                   "population evaluated as one batched rollout; the best is simulated and the next "
                                   "cycle searched from there, until the path's end is reached or planner.max_cycles. "
                                   "Ctrl-C stops after the current cycle and saves what was planned.")
    p.add_argument("scene", nargs="+", help="scene file(s) or shipped scene names; several are planned together in one batch")
    output_option(p, "run file (.npz), or a folder for several scenes")
    set_option(p, scene_set("a scene value", "optimizer.mgg.families=25"))
    device_options(p, "cpu, cuda")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scene's seed)")
    backend_args(p)
    quiet_option(p)
    p.set_defaults(func=cmd_plan)


def add_replay(sub) -> None:
    p = sub.add_parser("replay", help="swim a scene with the strokes of an earlier run, cycle by cycle",
                       description="Swim the scene (its water, its start) with the strokes of RUN, cycle by cycle, "
                                   "whatever the water does: the paper's failure case of strokes planned in one "
                                   "current replayed in another. Writes a run file with the distance to the path.")
    scene_args(p)
    p.add_argument("--run", required=True, help="run file (.npz) whose strokes are replayed")
    output_option(p, "run file to write (.npz)")
    p.set_defaults(func=cmd_replay)


def add_adapt(sub) -> None:
    d = adaptive_defaults()
    p = sub.add_parser("adapt", help="swim a scene with the adaptive controller (library lookup, sensed current)",
                       description="Swim the scene choosing each cycle's strokes from a controller library: estimate "
                                   "the state and the current from what the agent observes (a Kalman filter across "
                                   "cycles, by default; --estimator), look the situation up, verify the blend and the "
                                   "neighbours by simulation, escalate to a search where the library falls short, "
                                   "optionally refine with a short search. The controller is not told the current "
                                   "unless --know-current. Writes a run file with current_estimate, rollouts and "
                                   "controller_ms per cycle. Several scenes (sharing the agent, water, sim and "
                                   "planner settings, as plan's) swim together in one batch, each its own swimmer "
                                   "(they do not interact), into DIR/<scene name>.npz.")
    p.add_argument("scene", nargs="+", help="scene file(s) or shipped scene names; several swim together in one batch")
    set_option(p, scene_set("a scene value", "water.current=[0.1,0,0]"))
    device_options(p)
    library_option(p)
    output_option(p, "run file (.npz), or a folder for several scenes")
    p.add_argument("--refine", type=nonneg, default=d.refine,
                   help=f"rollouts of a warm-started search per cycle (default {d.refine})")
    p.add_argument("--controller", choices=CONTROLLERS, default="adaptive",
                   help="adaptive: the library controller (default); mppi: MPPI over stroke cycles from the same "
                        "belief (--mppi sets it; the library options are not used)")
    mppi_option(p)
    p.add_argument("--know-current", action="store_true", help="give the controller the true current")
    p.add_argument("--k", type=positive, default=d.k, help=f"neighbours looked up and verified (default {d.k})")
    p.add_argument("--blend", default=d.blend, choices=names("controllers.lookup", "BLENDS"),
                   help=f"how neighbours are blended (default {d.blend})")
    horizon_option(p, horizon_help(), d.horizon)
    verify_args(p)
    backend_args(p, "the verification rollouts")
    quiet_option(p, "no progress bar")
    p.set_defaults(func=cmd_adapt)


def add_commands(sub) -> None:
    add_simulate(sub)
    add_plan(sub)
    add_replay(sub)
    add_adapt(sub)
