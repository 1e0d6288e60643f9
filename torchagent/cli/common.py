"""What the commands share: option declarations (one helper per option group), argument types,
the device choice, progress bars and Ctrl-C handling."""
from __future__ import annotations

import argparse
import importlib
import json

from ..outputs import writable_file  # noqa: F401  (the commands' output check, re-exported)
from ..shipped import resolve  # noqa: F401


def names(module: str, registry: str) -> list[str]:
    """The names of a registry (a dict of name -> implementation, or a tuple of names): the one
    list a ``choices=`` reads."""
    return list(getattr(importlib.import_module(module), registry))


# --------------------------------------------------------------------------- option groups


def set_option(p, help: str) -> None:
    """``--set KEY=VALUE`` (repeatable) into ``args.overrides``."""
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help=help)


def scene_set(what: str, example: str) -> str:
    """The help of a ``--set`` that overrides ``what`` (e.g. ``a scene value``)."""
    return f"override {what}, YAML syntax (repeatable), e.g. --set {example}"


def output_option(p, help: str) -> None:
    """``-o/--output``, required: what the command writes."""
    p.add_argument("-o", "--output", required=True, help=help)


def json_option(p) -> None:
    p.add_argument("--json", action="store_true", help="print JSON for scripts")


def quiet_option(p, bars: str = "no progress bars") -> None:
    p.add_argument("-q", "--quiet", action="store_true", help=bars)


def device_options(p, devices: str = "cpu, cuda, cuda:1") -> None:
    """``--device`` and ``--dtype``, each defaulting to the scene's ``sim`` section."""
    p.add_argument("--device", default=None, help=f"torch device ({devices}); default: the scene's sim.device")
    p.add_argument("--dtype", default=None, choices=names("torchagent.config", "DTYPES"),
                   help="default: the scene's sim.dtype")


def scene_args(p) -> None:
    """A scene, ``--set`` on it, ``--device`` and ``--dtype``: the one-scene swims."""
    p.add_argument("scene", help="scene file (YAML) or a shipped scene's name, e.g. scenes/straight.yaml or straight")
    set_option(p, scene_set("a scene value", "water.current=[0.1,0,0]"))
    device_options(p)


def backend_args(p, what: str = "the rollouts") -> None:
    """``--backend`` and its synonym ``--no-compile`` (``--backend eager``): the step backend."""
    from ..config import BACKEND_NAMES

    p.add_argument("--backend", default=None, choices=BACKEND_NAMES,
                   help=f"step backend of {what} (default: the scene's sim.backend; auto: the C step where it "
                        "builds, else torch.compile)")
    p.add_argument("--no-compile", dest="backend", action="store_const", const="eager",
                   help="step them eagerly in torch: --backend eager")


def adaptive_defaults():
    """The adaptive controller's default settings (``AdaptiveConfig()``): the options' defaults."""
    from controllers.adaptive import AdaptiveConfig

    return AdaptiveConfig()


def fallback_option(p, help: str) -> None:
    """``--fallback N``: the adaptive controller's escalation cap."""
    p.add_argument("--fallback", type=nonneg, default=adaptive_defaults().fallback, metavar="N", help=help)


def horizon_option(p, help: str, default: int | None = None) -> None:
    """``--horizon H``: the cycles each of the adaptive controller's choices looks ahead (its
    ``horizon``; out of range: one line naming ``--horizon``, from the config's check)."""
    p.add_argument("--horizon", type=int, default=default, metavar="H", help=help)


def horizon_help(what: str = "the adaptive controller's") -> str:
    """``--horizon``'s help: the setting, its range and default."""
    from ..config import MAX_HORIZON

    return (f"cycles {what} choices look ahead, 1 to {MAX_HORIZON}: each cycle a sequence of H cycles is verified "
            f"over the horizon and its first swum (default {adaptive_defaults().horizon}: one cycle; "
            "docs/adaptive.md)")


def verify_args(p) -> None:
    """The adaptive controller's verification settings (``adapt`` and ``evaluate``): the
    ``controllers.adaptive.VERIFY_OPTIONS``, read back by :func:`adaptive_config`."""
    from controllers.adaptive import POPULATION

    d = adaptive_defaults()
    p.add_argument("--no-runners-up", dest="runners_up", action="store_false",
                   help="verify only the blend and the neighbours, not the nearest entry's runners-up")
    p.add_argument("--spin-weight", type=nonneg_float, default=d.spin_weight,
                   help=f"verify by eq. (13) plus this times the squared spin (rad/cycle) a cycle leaves "
                        f"(default {d.spin_weight:g})")
    p.add_argument("--estimator", default=d.estimator, choices=names("controllers.adaptive", "ESTIMATORS"),
                   help="filter: a Kalman filter of the state, the current, a force scale and the lift's own "
                        "factor across cycles; force-scale: the same with one force scale alone; "
                        "last-cycle: the current alone from the last cycle, the observation taken as exact "
                        f"(default {d.estimator})")
    p.add_argument("--robust", type=nonneg, default=d.robust,
                   help="verify every candidate from 1 + 2N draws of the belief, scored by the mean "
                        f"(default {d.robust}; 0: from the believed mean alone)")
    fallback_option(p, "where the library does not cover the situation (lookup distance, verified penalty, "
                       "distance to the path, spin or current speed past the library's own spread), escalate to a "
                       f"warm-started search of up to N rollouts that cycle (default {d.fallback}; 0: never; "
                       f"else at least {POPULATION})")
    p.add_argument("--fallback-tail", type=nonneg, default=d.fallback_tail, metavar="T",
                   help="score each candidate of an escalated search by its cycle and the T cycles the library's "
                        "lookups would swim after it, so that the choice sets the next lookup up "
                        f"(default {d.fallback_tail}; 0: its own cycle alone; a candidate costs 1 + T rollouts; "
                        "at --horizon 1: over a horizon the sequence is searched whole)")


def adaptive_config(args, **kw):
    """The :class:`~controllers.adaptive.AdaptiveConfig` of the parsed options ``args``
    (:func:`~controllers.adaptive.config_of`) and the fields ``kw``, checked: a setting out of
    range is a ConfigError naming the option it came from (``fallback``: ``--fallback``), or the
    setting where no option set it."""
    from controllers.adaptive import config_of

    return checked(config_of(args, **kw), args)


def checked(cfg, args):
    """The AdaptiveConfig ``cfg`` of the parsed options ``args``, checked (:func:`adaptive_config`)."""
    from ..config import ConfigError

    try:
        cfg.check()
    except ConfigError as err:
        if err.source not in vars(args):  # a setting no option of this command sets
            raise
        raise ConfigError("--" + err.source.replace("_", "-"), err.key, err.problem) from None
    return cfg


def library_option(p, help: str | None = None) -> None:
    """``--library``, the shipped library by default."""
    from controllers.library import SHIPPED

    p.add_argument("--library", default=str(SHIPPED),
                   help=help or f"library file (default: the shipped {SHIPPED.name})")


def shard_options(p) -> None:
    """The options of a sharded library job (``library build``, ``library grow``)."""
    p.add_argument("--engine", default="local", choices=names("controllers.shards", "ENGINES"),
                   help="local: shards one after another in this process (default); ray: one Ray task per shard")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (default: start a local Ray instance on this machine's CPUs)")
    backend_args(p)
    quiet_option(p)


def print_summary(summary: dict, as_json: bool, lines) -> None:
    """A summary (``report``, ``library info``) as JSON for scripts, or as the text ``lines(summary)``."""
    print(json.dumps(summary, indent=2) if as_json else "\n".join(lines(summary)))


# --------------------------------------------------------------------------- argument types


def nonneg(text: str) -> int:
    try:
        v = int(text)
        if v < 0:
            raise ValueError
        return v
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text!r}") from None


def nonneg_float(text: str) -> float:
    try:
        v = float(text)
        if not v >= 0 or v == float("inf"):
            raise ValueError
        return v
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}") from None


def positive(text: str) -> int:
    v = nonneg(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
        if w < 16 or h < 16 or w > 8192 or h > 8192:
            raise ValueError
        return w, h
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must look like 640x480 (16..8192 each), got {text!r}") from None


# --------------------------------------------------------------------------- the device


def device(requested: str | None, scene) -> str:
    """``--device`` (or, when None, the scene's ``sim.device``), checked usable here."""
    from ..config import ConfigError

    dev = requested or scene.sim.device
    where, key = (scene.source, "sim.device") if requested is None else ("--device", "")
    if dev.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise ConfigError(where, key, f"device {dev!r} asked for, but CUDA is not available here (use cpu)")
    elif dev != "cpu":
        raise ConfigError(where, key, f"unknown device {dev!r} (cpu, cuda or cuda:N)")
    return dev


# --------------------------------------------------------------------------- progress and Ctrl-C


def search_bars(quiet: bool, total_cycles: int | None, desc: str = "cycles"):
    """tqdm bars for a swim with the search controller: cycles, and each cycle's search.
    Returns ``(progress(event, info), close())``."""
    from tqdm import tqdm

    bars = {"cycles": tqdm(total=total_cycles, desc=desc, unit="cycle", position=0, disable=quiet)}

    def progress(event, info):
        if event == "search_start":
            if "search" in bars:
                bars["search"].close()
            bars["search"] = tqdm(total=info["budget"], desc=f"cycle {info['cycle'] + 1} search", unit="step",
                                  position=1, leave=False, disable=quiet)
        elif event == "search":
            bar = bars["search"]
            bar.total = max(bar.total, info["budget"])
            bar.update(info["asks"] - bar.n)  # an ask may take several MGG steps (the GA's lookahead)
            bar.set_postfix(best=f"{float(info['best'].min()):.4f}")
        elif event == "cycle_end":
            if "search" in bars:
                bars.pop("search").close()
            bars["cycles"].update(1)
            bars["cycles"].set_postfix(active=info["active"])

    def close():
        for name, bar in bars.items():
            close_at_count(bar) if name == "cycles" else bar.close()

    return progress, close


def close_at_count(bar) -> None:
    """Close a tqdm bar at the count it reached: a swim that reaches the path's end in 16 of its
    40 cycles ends at 16/16, not 16/40."""
    if bar.total is not None and bar.n < bar.total:
        bar.total = bar.n
        bar.refresh()
    bar.close()


def frame_bar(desc: str, quiet: bool = False):
    """``progress(done, total)`` of a frame-by-frame job (render, export) as a tqdm bar."""
    from tqdm import tqdm

    state = {}

    def progress(done: int, total: int) -> None:
        if "bar" not in state:
            state["bar"] = tqdm(total=total, desc=desc, unit="frame", disable=quiet)
        state["bar"].update(done - state["bar"].n)
        if done >= total:
            state["bar"].close()

    return progress


class StopOnSigint:
    """Ctrl-C once: ask the work to stop at the next safe point; twice: abort."""

    def __init__(self, message: str):
        self.message, self.now = message, False

    def __enter__(self):
        import signal

        self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        from tqdm import tqdm

        if self.now:
            raise KeyboardInterrupt
        self.now = True
        tqdm.write(self.message)

    def __exit__(self, *exc):
        import signal

        signal.signal(signal.SIGINT, self._old)
        return False

    def __call__(self) -> bool:
        return self.now
