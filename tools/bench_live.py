"""The pace of ``play --live``: simulated seconds per wall-clock second, and frames shown a second,
of a field scene swum live with the adaptive controller at its default settings, in a window
under Xvfb with software GL (Mesa's llvmpipe), with the water drawn and without it.

    python tools/bench_live.py [SCENE] [--set k=v ...] [--seconds 60] [--water both|on|off]
        [--size 1024x768] [--resolution 10] [--no-worker] [--speed 1] [--json FILE]

Each case runs in a fresh process: the window that ``torchagent play --live SCENE`` opens (the
same :class:`~torchagent.viz.live.LivePlayer`, controller and defaults; ``--water off`` is
``--no-water``), for ``--seconds`` of wall-clock time from its first tick, or until the swim
ends. The default scene is ``scenes/vortex_beside.yaml`` with its path stretched to 6.4 m
(``--set`` replaces that), so that the swim lasts longer than the minute measured (the shipped
3.2 m take about 38 simulated seconds). The figures: the simulated seconds shown over that time
(1.0 is real time at speed 1), frames drawn a second, frames dropped (the clock passed them
while a frame was drawn), seconds the picture waited at the last frame swum for the controller,
cycles swum, and the start-up time (the controller's set-up and the first cycle, before the
window opens). Where ``DISPLAY`` is unset an Xvfb server is started for the run (``apt-get
install xvfb``). The CPU, its cores and the load average before and after are printed with the
figures: other work on the machine slows both.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DEFAULT_SCENE = ROOT / "scenes" / "vortex_beside.yaml"
DEFAULT_SETS = ["path.control_points=[[0,0,0],[2.13,0,0],[4.27,0,0],[6.4,0,0]]"]  # the minute's swim


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown"


def load_average() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "n/a"


def child(args) -> None:
    """One case: the live window for ``args.seconds``; prints its figures as one JSON line."""
    start = time.perf_counter()
    from controllers.adaptive import AdaptiveController
    from controllers.library import SHIPPED, load_library
    from torchagent.config import load_scene
    from torchagent.scene import build_world
    from torchagent.viz.backend import software_gl
    from torchagent.viz.live import LivePlayer

    world = build_world(load_scene(args.scene, args.overrides))
    controller = AdaptiveController(world, load_library(args.library or SHIPPED))
    player = LivePlayer(world, controller, size=args.size, resolution=args.resolution, speed=args.speed,
                        worker=not args.no_worker)
    if args.water == "off":
        player.stage.set_visible("water", False)
    startup = time.perf_counter() - start
    spent = {"swim_cpu_s": 0.0, "swim_wall_s": 0.0, "tick_cpu_s": 0.0, "tick_wall_s": 0.0}
    player._swim_cycle = _timed(player._swim_cycle, spent, "swim")  # the worker's cycles
    player.tick = _timed(player.tick, spent, "tick")  # the window's ticks: drawing, and taking in cycles
    cpu = time.process_time()
    player.show(seconds=args.seconds)
    spent["process_cpu_s"] = time.process_time() - cpu  # every thread's: GL's too
    software = software_gl(player.pl)
    caps = player.pl.ren_win.ReportCapabilities() if player.pl.ren_win is not None else ""
    renderer = next((line.split(":", 1)[1].strip() for line in (caps or "").splitlines()
                     if "renderer string" in line.lower()), type(player.pl.ren_win).__name__)
    s = player.stats()
    player.close()
    print(json.dumps(s | spent | {"water": args.water, "startup_s": startup, "gl": renderer,
                          "software_gl": software, "worker": not args.no_worker}))


def _timed(fn, spent: dict, name: str):
    """``fn``, adding its calls, its thread's CPU seconds and its wall seconds to ``spent``, and the
    longest wall time between the end of one call and the start of the next."""
    last = [None]

    def timed(*a, **k):
        c, w = time.thread_time(), time.perf_counter()
        if last[0] is not None:
            spent[f"{name}_gap_max_s"] = max(spent.get(f"{name}_gap_max_s", 0.0), w - last[0])
        try:
            return fn(*a, **k)
        finally:
            spent[f"{name}_calls"] = spent.get(f"{name}_calls", 0) + 1
            spent[f"{name}_cpu_s"] += time.thread_time() - c
            last[0] = time.perf_counter()
            spent[f"{name}_wall_s"] += last[0] - w
    return timed


def start_xvfb() -> subprocess.Popen | None:
    if os.environ.get("DISPLAY"):
        return None
    if shutil.which("Xvfb") is None:
        sys.exit("bench_live: no DISPLAY and no Xvfb (apt-get install xvfb)")
    for n in range(99, 120):
        if not Path(f"/tmp/.X{n}-lock").exists():
            break
    proc = subprocess.Popen(["Xvfb", f":{n}", "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    time.sleep(1.5)
    os.environ["DISPLAY"] = f":{n}"
    return proc


def report(info: dict, args) -> None:
    """Print the figures of every case: the pace, the frames, the load, and where the time went."""
    print(f"{info['scene']} {' '.join('--set ' + o for o in args.overrides)}  {info['cpu']} ({info['cores']} cores)  {args.size[0]}x{args.size[1]}  "
          f"GL: {info['cases'][0]['gl']}")
    print(f"{'water':6} {'wall s':>7} {'sim s':>6} {'sim/wall':>8} {'fps':>5} {'dropped':>7} {'waited s':>8} "
          f"{'cycles':>6} {'start s':>7}  load avg before / after  (* the swim ended)")
    for c in info["cases"]:
        wall = max(c["wall_s"], 1e-9)
        c["sim_per_wall"], c["fps"] = c["simulated_s"] / wall, c["frames_shown"] / wall
        print(f"{c['water']:6} {c['wall_s']:7.1f} {c['simulated_s']:6.1f} {c['sim_per_wall']:8.2f} {c['fps']:5.1f} "
              f"{c['dropped']:7d} {c['waited_s']:8.1f} {c['cycles']:6d}{'*' if c['finished'] else ' '}"
              f"{c['startup_s']:6.1f}  "
              f"{c['load_before']} / {c['load_after']}")
    print("time spent (s): the cycles swum (thread CPU / wall), the window's ticks (main thread CPU / wall), "
          "the process's CPU (every thread)")
    for c in info["cases"]:
        print(f"{c['water']:6} cycles {c['swim_cpu_s']:6.1f} / {c['swim_wall_s']:6.1f}   {c['tick_calls']} ticks "
              f"{c['tick_cpu_s']:6.1f} / {c['tick_wall_s']:6.1f} (longest gap {c.get('tick_gap_max_s', 0):.2f})   "
              f"process {c['process_cpu_s']:6.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__.split("\n\n", 2)[2])
    ap.add_argument("scene", nargs="?", default=str(DEFAULT_SCENE), help="a field scene (default vortex_beside.yaml)")
    ap.add_argument("--set", dest="overrides", action="append", default=None,
                    help="override a scene value (repeatable; default, for the default scene: its path 6.4 m long)")
    ap.add_argument("--seconds", type=float, default=60.0, help="wall-clock seconds of each case (default 60)")
    ap.add_argument("--water", choices=("both", "on", "off"), default="both",
                    help="the water's arrows drawn, hidden, or one case of each (default both)")
    ap.add_argument("--size", type=lambda v: tuple(int(x) for x in v.lower().split("x")), default=(1024, 768),
                    help="window size (default 1024x768, play's)")
    ap.add_argument("--resolution", type=int, default=10, help="display tessellation per patch (default 10, play's)")
    ap.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1)")
    ap.add_argument("--library", default=None, help="library file (default: the shipped one)")
    ap.add_argument("--no-worker", action="store_true", help="swim each cycle when the picture reaches its end")
    ap.add_argument("--json", default=None, help="also write the figures here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.overrides is None:
        args.overrides = DEFAULT_SETS if Path(args.scene).resolve() == DEFAULT_SCENE.resolve() else []
    if args.child:
        child(args)
        return
    xvfb = start_xvfb()
    env = {k: v for k, v in os.environ.items() if k != "VTK_DEFAULT_OPENGL_WINDOW"}  # the X window, not OSMesa
    cases = ("on", "off") if args.water == "both" else (args.water,)
    info = {"cpu": cpu_name(), "cores": os.cpu_count(), "scene": str(args.scene), "sets": args.overrides,
            "seconds": args.seconds,
            "size": list(args.size), "command": " ".join([Path(sys.executable).name, *sys.argv]), "cases": []}
    try:
        for water in cases:
            before = load_average()
            cmd = [sys.executable, __file__, "--child", args.scene, "--water", water, "--seconds", str(args.seconds),
                   "--size", "x".join(map(str, args.size)), "--resolution", str(args.resolution),
                   "--speed", str(args.speed)] + [f"--set={o}" for o in args.overrides] + (["--library", args.library] if args.library else []) + \
                  (["--no-worker"] if args.no_worker else [])
            r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
            if r.returncode != 0:
                sys.exit(f"bench_live: the {water} case failed:\n{r.stderr[-2000:]}")
            case = json.loads(r.stdout.strip().splitlines()[-1]) | {"load_before": before, "load_after": load_average()}
            info["cases"].append(case)
    finally:
        if xvfb is not None:
            xvfb.terminate()
    report(info, args)
    if args.json:
        Path(args.json).write_text(json.dumps(info, indent=2) + "\n")


if __name__ == "__main__":
    main()
