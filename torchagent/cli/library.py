"""``library build | grow | merge | info``: controller libraries."""
from __future__ import annotations


from .common import (StopOnSigint, adaptive_defaults, close_at_count, fallback_option, horizon_help, json_option,
                     output_option, print_summary, resolve, scene_set, set_option, shard_options, writable_file)


def _stoppable(args, bars: dict, run):
    """``run(stop)`` of a sharded job (``library build``, ``grow``) under Ctrl-C's stop, its progress
    ``bars`` closed after."""
    when = "after this shard" if args.engine == "local" else "now (running Ray tasks are cancelled)"
    with StopOnSigint(f"Ctrl-C: stopping {when}; finished shards are kept, rerun the same command to continue "
                      "(press again to abort at once)") as stop:
        try:
            return run(stop)
        finally:
            for bar in bars.values():
                if hasattr(bar, "close"):
                    bar.close()


def _redo_lines(tqdm, info: dict, out, step: str, verb: str) -> None:
    """Say which shards a resumed job found done and which it makes again (and why)."""
    for why, shards in info.get("redo", {}).items():
        tqdm.write(f"{len(shards)} {step}shard{'s' * (len(shards) > 1)} in {out}.parts {why}: {verb} "
                   f"{'them' if len(shards) > 1 else 'it'} again")


def _build_progress(args, bars: dict, out, spec_cycles: int):
    """``progress(event, info)`` of ``build_library``: a bar of cells, and one of a shard's cycles."""
    from tqdm import tqdm

    def progress(event, info):
        if event == "build_start":
            bars["cells"] = tqdm(total=info["cells"], desc="cells", unit="cell", disable=args.quiet)
            bars["entries"] = 0
            if info["done"]:
                tqdm.write(f"resuming: {info['done']} of {info['shards']} shards already built")
                bars["cells"].update(info["done_cells"])
            _redo_lines(tqdm, info, out, "", "building")
        elif event == "shard_done":
            bars["entries"] += info["entries"]
            bars["cells"].update(info["cells"])
            bars["cells"].set_postfix(shard=info["shard"] + 1, entries=bars["entries"])
        elif event == "cycle_start" and "cycles" not in bars and not args.quiet:
            bars["cycles"] = tqdm(total=spec_cycles, desc="  shard cycles", unit="cycle", position=1, leave=False)
        elif event == "cycle_end" and "cycles" in bars:
            bars["cycles"].update(1)
            if info["active"] == 0 or bars["cycles"].n >= spec_cycles:
                close_at_count(bars.pop("cycles"))

    return progress


def cmd_library_build(args) -> int:
    from controllers.build import build_library
    from controllers.library import load_library, summary
    from controllers.sweep import load_spec

    spec = load_spec(resolve(args.spec, "spec"), args.overrides)
    out = writable_file(args.output)
    bars: dict = {}
    progress = _build_progress(args, bars, out, spec.probe_scene().planner.max_cycles)
    result = _stoppable(args, bars, lambda stop: build_library(
        spec, out, engine=args.engine, address=args.address, backend=args.backend,
        progress=progress, stop=stop))
    if result["done"] < result["shards"]:
        print(f"interrupted: {result['done']} of {result['shards']} shards built and kept in {out}.parts; "
              "rerun the same command to continue")
        return 130
    s = summary(load_library(out))
    print(f"wrote {out}: {s['entries']} entries from {s['cells']} cells in {result['seconds']:.0f} s "
          f"({s['build_seconds']:.0f} s of shard work in all)")
    return 0


def _grow_progress(args, bars: dict, out):
    """``progress(event, info)`` of ``grow_library``: a bar of the collecting swims, then of the cells."""
    from tqdm import tqdm

    def progress(event, info):
        if event in ("collect_start", "search_start"):
            step = event.split("_")[0]
            if step == "search" and "collect" in bars:
                bars.pop("collect").close()
            unit = "swim" if step == "collect" else "cell"
            bars[step] = tqdm(total=info["cells"], desc="collect" if step == "collect" else "search", unit=unit,
                              disable=args.quiet)
            if info["done"]:
                tqdm.write(f"resuming: {info['done']} of {info['shards']} {step} shards already done")
                bars[step].update(info["done_cells"])
            _redo_lines(tqdm, info, out, f"{step} ", "making")
        elif event == "shard_done":
            bars[info["step"]].update(info["cells"])

    return progress


def cmd_library_grow(args) -> int:
    from controllers.grow import grow_library, load_job
    from controllers.library import load_library, summary
    from ..outputs import not_an_input

    out = writable_file(args.output)
    not_an_input(out, [args.library], "is the library being grown; write the grown library to a new file")
    job = load_job(args.library, resolve(args.cases, "cases"), perturbations=args.perturbations, cycles=args.cycles,
                   seed=args.seed, shard_size=args.shard_size, overrides=args.overrides, fallback=args.fallback,
                   horizon=args.horizon)
    bars: dict = {}
    progress = _grow_progress(args, bars, out)
    result = _stoppable(args, bars, lambda stop: grow_library(
        job, out, engine=args.engine, address=args.address, backend=args.backend,
        progress=progress, stop=stop))
    if result["done"] < result["shards"]:
        print(f"interrupted: {result['done']} shards done and kept in {out}.parts; rerun the same command to continue")
        return 130
    s = summary(load_library(out))
    print(f"wrote {out}: {s['entries']} entries from {s['cells']} cells; this grow added "
          f"{s['entries'] - job.library.n_entries} entries from {result['cells']} cells in {result['seconds']:.0f} s")
    return 0


def cmd_library_merge(args) -> int:
    from controllers.library import load_library, merge_libraries, save_library, summary
    from ..outputs import not_an_input

    out = writable_file(args.output)
    libs = [load_library(p) for p in args.libraries]
    not_an_input(out, args.libraries, "is one of the libraries being merged; write the merge to a new file")
    save_library(out, merge_libraries(libs))
    s = summary(load_library(out))
    print(f"wrote {out}: {s['entries']} entries from {s['cells']} cells of {len(libs)} libraries")
    return 0


def cmd_library_info(args) -> int:
    from controllers.library import info_lines, load_library, summary

    print_summary(summary(load_library(args.library)), args.json, info_lines)
    return 0


def _add_build(lsub) -> None:
    p = lsub.add_parser("build", help="build a library from a spec",
                        description="Swim every cell of the spec's sweep (currents x path shapes x starts) with the "
                                    "search controller, one batch per shard, and store every cycle as an entry. "
                                    "Each finished shard is saved at once in OUT.parts/; rerunning the same command "
                                    "after a kill continues where it stopped. Ctrl-C stops after the current shard.")
    p.add_argument("spec", help="build spec (YAML) or a shipped one's name, e.g. scenes/library/jellyfish.yaml or jellyfish")
    output_option(p, "library file to write (.npz)")
    set_option(p, scene_set("a spec value", "sweep.shard_size=8"))
    shard_options(p)
    p.set_defaults(func=cmd_library_build)


def _add_merge(lsub) -> None:
    p = lsub.add_parser("merge", help="join libraries built for the same agent and settings",
                        description="Write one library holding every entry and cell of the given libraries, e.g. "
                                    "sweeps built on different machines, or the start and cruise halves of the "
                                    "shipped library. They must share the agent and the settings.")
    p.add_argument("libraries", nargs="+", help="library files (.npz), two or more")
    output_option(p, "library file to write (.npz)")
    p.set_defaults(func=cmd_library_merge)


def _add_grow(lsub) -> None:
    p = lsub.add_parser("grow", help="grow a library from the situations its adaptive controller visits",
                        description="Swim every case of CASES (and --perturbations seeded variants of each) with the "
                                    "adaptive controller, collect the cycles where it escalated or began more than "
                                    "0.1 BL off the path, search each as a new cell from exactly that state for "
                                    "--cycles cycles (as 'library build' searches its cells) and write LIB with the "
                                    "grown entries added. Finished shards are saved at once in OUT.parts/; rerunning "
                                    "the same command after a kill continues where it stopped (docs/library.md, 'Growing a "
                                    "library'). Ctrl-C stops after the current shard.")
    p.add_argument("library", help="library file (.npz) to grow")
    p.add_argument("cases", help="cases file (YAML, as for evaluate) or a shipped one's name, e.g. grow: the swims "
                                 "to collect situations from")
    output_option(p, "library file to write (.npz)")
    p.add_argument("--perturbations", type=int, default=2,
                   help="seeded variants of each case: current and start perturbed (default 2)")
    p.add_argument("--cycles", type=int, default=4,
                   help="cycles searched per grown cell, each an entry (default 4, as a built cell)")
    p.add_argument("--seed", type=int, default=0, help="seed of the perturbations and the grown cells' searches")
    p.add_argument("--shard-size", type=int, default=None,
                   help="grown cells searched together as one batch (default: the library spec's shard_size)")
    fallback_option(p, "the escalation cap of the adaptive controller that swims the cases (default "
                       f"{adaptive_defaults().fallback}, as adapt's; 0: it never escalates and only the cycles off "
                       "the band are collected)")
    p.add_argument("--horizon", type=int, default=adaptive_defaults().horizon, metavar="H",
                   help=horizon_help("the collecting adaptive controller's"))
    set_option(p, scene_set("a value of every case's scene", "planner.max_cycles=20"))
    shard_options(p)
    p.set_defaults(func=cmd_library_grow)


def _add_info(lsub) -> None:
    p = lsub.add_parser("info", help="what a library holds",
                        description="Entries, cells, currents and path shapes covered, settings, build time.")
    p.add_argument("library", help="library file (.npz)")
    json_option(p)
    p.set_defaults(func=cmd_library_info)


def add_commands(sub) -> None:
    lib = sub.add_parser("library", help="build and inspect controller libraries",
                         description="Controller libraries: precomputed optimal cycles for many currents, path "
                                     "shapes and starts (docs/library.md).")
    lsub = lib.add_subparsers(dest="library_command", metavar="SUBCOMMAND")
    lsub.required = True
    _add_build(lsub)
    _add_merge(lsub)
    _add_grow(lsub)
    _add_info(lsub)
