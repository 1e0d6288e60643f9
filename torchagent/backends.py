"""Step backends: the objects a rollout steps with, one per way of running the step, and the one
place that builds them (:data:`REGISTRY`, :func:`make_step`) and decides ``auto``
(:func:`resolve_backend`).

``eager`` (the torch step as written), ``compiled`` (that step through torch.compile) and
``native`` (the C step of :mod:`torchagent.native`) take the same arguments and give the same
physics (to the last bits). Each is a :class:`Step` class with one constructor,
``make(model, water, integrator, dt, unroll)``, and ``available(dtype, device, target) -> (ok,
why)``. What differs between them is owned by the step, not by its callers: how many integrator
steps one call takes (:meth:`Step.steps_per_call`), which batches a step made for one batch size
pads or runs eagerly (:meth:`Step.batch`), the background compile of a search's first cycle
(:meth:`Step.search`), why a compile fell back (``failures``), and the name files record
(``made_with``, :attr:`Step.build`).

``auto`` is not a backend but a choice made once, before a run, by :func:`resolve_backend`: the C
step where it can be had and is the faster (a short calibration, :func:`calibration`, measured
once per C build and cached beside it), else the compiled step. Within a run nothing is chosen by
timing, so a seed repeats a run exactly. ``$TORCHAGENT_AUTO`` pins the choice (the test suite
does) so that nothing depends on a timing.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import subprocess
import time
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Iterator

import torch

from . import native
from .deform import Geometry, cycle_coefficients, geometry
from .durable import write_file
from .integrators import step_nodes
from .physics import torch_step
from .reading import ConfigError

if TYPE_CHECKING:
    from .agent import AgentModel
    from .water import Water

EAGER_BUILD = {"step": "eager", "step_target": "", "step_vec_bytes": 0}  # what files record of the eager step
COMPILE_WAIT = 900  # seconds a search waits at most for a background compile before compiling itself
AUTO_ENV = "TORCHAGENT_AUTO"  # pins auto's choice: native, compiled or eager, instead of the calibration


class Step:
    """A step: ``step(g0, z, zdot, v0, y, scale, field) -> (states, g_end)``.

    ``g0`` the geometry at the first step's start; ``z, zdot: [B, U*D, 2K]`` the stroke
    coefficients at every later node of the call's U steps (node times are multiples of ``dt / D``,
    :func:`~torchagent.integrators.step_nodes`); ``v0: [B, U*D + 1, 3 (+ P)]`` the current at all
    their nodes; ``y`` the state ``(x, q, P, L)``; ``scale: [B]`` a factor on each agent's water
    forces (None: 1), or ``[B, 2]`` with a factor on the lift alone after it; ``field`` the water
    that varies in space (None: none). ``states: [B, U, 13]`` the state after each step, x, q, P, L
    side by side; ``g_end`` the geometry at the last step's end, where the next call starts."""

    made_with = "eager"  # the step's name in files
    failures: tuple | list[Exception] = ()  # why a compile fell back (none here)
    auto = ""  # how auto chose this step ("" where it was named): run files record it

    def __init__(self, fn: Callable, unroll: int = 1):
        self.fn, self.unroll = fn, unroll

    def __call__(self, g: Geometry, z, zdot, v0, y, scale=None, field=None):
        return self.fn(g, z, zdot, v0, y, scale, field)

    @classmethod
    def make(cls, model: AgentModel, water: Water, integrator: str, dt: float, unroll: int = 1) -> "Step":
        raise NotImplementedError

    @staticmethod
    def available(dtype: torch.dtype, device: str | torch.device, target: str | None = None) -> tuple[bool, str]:
        """Whether this backend can run ``dtype`` on ``device`` (the C step: built for ``target``,
        None: ``$TORCHAGENT_MARCH``), and why not; nothing is built twice."""
        return True, ""

    def steps_per_call(self, steps_per_cycle: int, record_forces: bool = False) -> int:
        """Integrator steps one call takes in a cycle of ``steps_per_cycle``. Recording forces
        samples them at every step's start, so it needs one step a call: a step unrolled to more
        refuses (a ValueError saying how to make one that records)."""
        if record_forces and self.unroll != 1:
            raise ValueError(f"recording forces needs one integrator step a call; this {self.made_with} step "
                             f"unrolls {self.unroll}: make it with unroll=1")
        if steps_per_cycle % self.unroll:
            raise ValueError(f"the step function unrolls {self.unroll} steps, which does not divide "
                             f"steps_per_cycle = {steps_per_cycle}")
        return self.unroll

    @property
    def build(self) -> dict:
        """What made this step, as run, library and shard files record it (``step``,
        ``step_target``, ``step_vec_bytes``, and ``step_auto`` where auto chose it): a torch step
        has no C target."""
        return EAGER_BUILD | {"step": self.made_with} | ({"step_auto": self.auto} if self.auto else {})

    def batch(self, genes: torch.Tensor, width: int | None) -> tuple[torch.Tensor, "Step"]:
        """``(genes, step)`` to evaluate an optimiser's ask ``genes: [S, n, G]`` with, whose
        regular asks hold ``width`` candidates a problem at most (None: an ask made once, see
        :attr:`~controllers.base.Optimizer.width`); the first n penalties a problem are the ask's.
        This step takes any batch as it comes."""
        return genes, self

    def in_background(self, start: Callable[[], subprocess.Popen | None]) -> None:
        """Nothing to compile: ``start`` is not called (see :meth:`CompiledStep.in_background`)."""

    @contextlib.contextmanager
    def search(self) -> Iterator["Step"]:
        """The step one search (a controller's cycle) runs with: this one."""
        yield self


class EagerStep(Step):
    """The torch step, ``unroll`` integrator steps a call. Takes any batch size."""

    @classmethod
    def make(cls, model: AgentModel, water: Water, integrator: str, dt: float, unroll: int = 1) -> "EagerStep":
        return cls(torch_step(model, water, integrator, dt, unroll), unroll)


class CompiledStep(Step):
    """The torch step through torch.compile, ``unroll`` steps a call, made for one batch size:
    a regular ask is padded to its width (one graph serves every ask), an ask made once runs on
    ``eager`` (no graph for a size that does not come again). If compiling fails (no C compiler,
    an unsupported device) it warns once and goes on eagerly: ``failures`` holds the error."""

    made_with = "torch.compile"

    def __init__(self, fn: Callable, unroll: int, eager: EagerStep):
        super().__init__(fn, unroll)
        self.eager, self.failures = eager, []
        self.compiled = _compile(fn)
        self._compiling: subprocess.Popen | None = None
        self._eager_first = False

    @classmethod
    def make(cls, model: AgentModel, water: Water, integrator: str, dt: float, unroll: int = 1) -> "CompiledStep":
        return cls(torch_step(model, water, integrator, dt, unroll), unroll,
                   eager=EagerStep.make(model, water, integrator, dt))

    def __call__(self, g, z, zdot, v0, y, scale=None, field=None):
        if not self.failures:
            try:
                return self.compiled(g, z, zdot, v0, y, scale, field)
            except Exception as err:  # noqa: BLE001 - any compiler failure falls back to eager
                self.failures.append(err)
                warnings.warn(f"torch.compile failed ({type(err).__name__}: {str(err)[:200]}); "
                              "continuing with the eager step", RuntimeWarning)
        return self.fn(g, z, zdot, v0, y, scale, field)

    def batch(self, genes: torch.Tensor, width: int | None) -> tuple[torch.Tensor, Step]:
        if width is None:
            return genes, self.eager
        pad = width - genes.shape[1]
        return (torch.cat([genes, genes[:, :1].expand(-1, pad, -1)], 1) if pad > 0 else genes), self

    def in_background(self, start: Callable[[], subprocess.Popen | None]) -> None:
        """Compile in another process (``start()``, :func:`~torchagent.rollout.compile_in_background`)
        while the first search runs eagerly on one thread; the second waits for that process and
        compiles from its cache, so the first result comes without waiting for the compiler and
        a seed still repeats a run exactly (the switch is always at the second search)."""
        self._compiling, self._eager_first = start(), True

    @contextlib.contextmanager
    def search(self) -> Iterator[Step]:
        threads = torch.get_num_threads()
        if self._eager_first:
            self._eager_first = False
            torch.set_num_threads(1)  # beside the compiling process: more threads would spin against it
            step: Step = self.eager
        else:
            step = self
            if self._compiling is not None:
                try:
                    self._compiling.wait(timeout=COMPILE_WAIT)  # then compile here, from its cache if it finished
                except subprocess.TimeoutExpired:
                    self._compiling.kill()
                self._compiling = None
        try:
            yield step
        finally:
            torch.set_num_threads(threads)


SMALL_SEARCH = 512  # search batches below which torch runs on one thread beside the C step (NativeStep.search)


class NativeStep(Step):
    """The C step (:func:`torchagent.native.native_step`): any number of steps a call (a rollout
    gives it a whole cycle), any batch; ``unroll`` is not its business and is ignored. ``held``:
    the tables its kernel reads through pointers, kept alive with it."""

    made_with = "native"

    def __init__(self, kernel: native.CKernel):
        super().__init__(kernel.fn, 1)
        self.held, self.target, self.key, self.folder = kernel.held, kernel.lib.target, kernel.lib.key, kernel.lib.folder
        self.split, self.cycle = kernel.split, kernel.cycle
        self.search_batch = 0  # the batch its searches evaluate (step_for's); 0: not known

    @contextlib.contextmanager
    def search(self) -> Iterator[Step]:
        """This step, with torch on one thread for a search of small batches (below
        :data:`SMALL_SEARCH`) while the C step splits each batch over the threads torch had: at
        batches of 40-320 torch's parallel regions cost more than they save, and its idle
        OpenMP workers spin beside the C step's threads (the paper's GA: x 1.2-1.7 a rollout,
        docs/benchmarks/step.md)."""
        threads = torch.get_num_threads()
        if not 0 < self.search_batch < SMALL_SEARCH or threads == 1:
            yield self
            return
        torch.set_num_threads(1)
        self.split["threads"] = threads
        try:
            yield self
        finally:
            self.split["threads"] = 0
            torch.set_num_threads(threads)

    @classmethod
    def make(cls, model: AgentModel, water: Water, integrator: str, dt: float, unroll: int = 1) -> "NativeStep":
        kernel, why = native.native_step(model, water, integrator, dt)
        if kernel is None:
            raise RuntimeError(f"the C step cannot be had: {why}")
        return cls(kernel)

    @staticmethod
    def available(dtype: torch.dtype, device: str | torch.device, target: str | None = None) -> tuple[bool, str]:
        if torch.device(device).type != "cpu":
            return False, f"the C step runs on the CPU, not {torch.device(device).type}"
        lib, why = native.build(dtype, march=target)
        return lib is not None, why

    def steps_per_call(self, steps_per_cycle: int, record_forces: bool = False) -> int:
        """A whole cycle a call; one step a call to record forces at every step's start."""
        return 1 if record_forces else steps_per_cycle

    @property
    def build(self) -> dict:
        """What made this step, as files record it (:func:`c_step_build`)."""
        return c_step_build(self.target) | ({"step_auto": self.auto} if self.auto else {})


REGISTRY: dict[str, type[Step]] = {"native": NativeStep, "compiled": CompiledStep, "eager": EagerStep}
BACKEND_NAMES = ("auto", *REGISTRY)  # sim.backend's choices


def c_step_build(target) -> dict:
    """What files record of a C step built for ``target`` (a :class:`torchagent.native.Target`):
    ``native``, its target (``native (its CPU; ...)`` or a compiler target such as
    ``x86-64-v3``) and its vector width in bytes."""
    return {"step": NativeStep.made_with, "step_target": target.name, "step_vec_bytes": target.vec_bytes}


def check_backend(name: str) -> str:
    """``name`` if it is one of :data:`BACKEND_NAMES`, else a ValueError."""
    if name not in BACKEND_NAMES:
        raise ValueError(f"the step backend must be one of {', '.join(BACKEND_NAMES)}, got {name!r}")
    return name


def make_step(model: AgentModel, water: Water, integrator: str, dt: float, backend: str = "eager",
              unroll: int = 1) -> Step:
    """The step of ``backend`` (:data:`BACKEND_NAMES`) for this model and water, ``unroll``
    integrator steps a call where it is a torch step (the C step takes a whole cycle): ``native``
    is an error where the C step cannot be had, ``auto`` is what :func:`resolve_backend` decides.
    Unrolling several steps into one compiled call removes most of the per-step overhead at small
    batches (:func:`~torchagent.rollout.pick_unroll`)."""
    choice = resolve_choice(backend, model, water, integrator)
    step = REGISTRY[choice.name].make(model, water, integrator, dt, unroll)
    step.auto = choice.why if backend == "auto" else ""
    return step


@dataclasses.dataclass(frozen=True)
class Choice:
    """What a backend name stands for here: ``name`` (a :data:`REGISTRY` key) and, for ``auto``,
    ``why`` (the calibration's figures, the pin, or why the C step cannot be had)."""

    name: str
    why: str = ""


def resolve_backend(backend: str, model: AgentModel, water: Water, integrator: str, dt: float = 0.0) -> str:
    """The backend ``backend`` stands for with this model and water (:func:`resolve_choice`)."""
    return resolve_choice(backend, model, water, integrator).name


def resolve_choice(backend: str, model: AgentModel, water: Water, integrator: str) -> Choice:
    """The one place ``auto`` is decided: every caller (make_step, the planner, a library build,
    grow, the shards) asks here. ``auto`` is the C step where it can be had (the CPU, a C compiler,
    the integrator and every water parameter in C) unless its calibration (:func:`calibration`,
    cached once per build) found it slower than the eager step, or ``$TORCHAGENT_AUTO`` pins
    another; else the compiled step, with a warning saying why on the CPU. Any other name is itself."""
    if check_backend(backend) != "auto":
        return Choice(backend)
    pinned = os.environ.get(AUTO_ENV, "").strip()
    if pinned and pinned not in REGISTRY:
        raise ConfigError(f"${AUTO_ENV}", "", f"must be one of {', '.join(REGISTRY)}, got {pinned!r}")
    if pinned in ("eager", "compiled"):
        return Choice(pinned, f"pinned by ${AUTO_ENV}={pinned}")
    ok, why = NativeStep.available(model.dtype, model.device)
    why = why or native.step_problem(model, water, integrator)
    if not ok or why:
        if model.device.type == "cpu":
            warnings.warn(f"the C step cannot be had ({why}); using torch.compile", RuntimeWarning)
        return Choice("compiled", f"the C step cannot be had: {why}")
    if pinned:
        return Choice("native", f"pinned by ${AUTO_ENV}=native")
    cal = calibration(model, water, integrator)
    if cal.faster == "native":
        return Choice("native", cal.describe())
    warnings.warn(f"auto: {cal.describe()}; using the eager step", RuntimeWarning)
    return Choice("eager", cal.describe())


CALIBRATION_BATCH, CALIBRATION_STEPS, CALIBRATION_REPEATS = 64, 10, 2  # the GA evaluates 40-320 rollouts a batch


@dataclasses.dataclass(frozen=True)
class Calibration:
    """The C step against the eager step on one cycle of ``steps`` steps at ``batch`` agents,
    best of ``repeats``, in seconds: measured once per C build (:func:`calibration`)."""

    native_s: float
    eager_s: float
    batch: int = CALIBRATION_BATCH
    steps: int = CALIBRATION_STEPS
    cpu: str = ""

    @property
    def faster(self) -> str:
        return "native" if self.native_s <= self.eager_s else "eager"

    def describe(self) -> str:
        return (f"calibrated on {self.cpu or 'this CPU'}: the C step {1e3 * self.native_s:.2f} ms, the eager step "
                f"{1e3 * self.eager_s:.2f} ms for {self.steps} steps of {self.batch} agents "
                f"(x{self.eager_s / max(self.native_s, 1e-12):.1f})")


def calibration_file(dtype: torch.dtype, key: str, folder: Path) -> Path:
    """Where the calibration of the C build ``key`` for ``dtype`` is cached: beside its library."""
    return Path(folder) / f"calibration_{native.REALS[dtype]}_{key}.json"


def cached_calibration(dtype: torch.dtype = torch.float32, key: str | None = None) -> Calibration | None:
    """The cached calibration of the C build ``key`` (None: the one ``$TORCHAGENT_MARCH`` picks,
    :func:`~torchagent.native.describe_here`), if there is one; builds and measures nothing
    (``torchagent --version`` asks it)."""
    key = key or native.describe_here(dtype)["key"]
    for folder in (native.cache_dir(), native.temporary_cache()):
        path = calibration_file(dtype, key, folder) if key else None
        if path is None or not path.is_file():
            continue
        try:
            data = json.loads(path.read_text())
            return Calibration(**{f.name: data[f.name] for f in dataclasses.fields(Calibration)})
        except (OSError, ValueError, KeyError, TypeError):
            return None  # a corrupt cache is measured again
    return None


def calibration(model: AgentModel, water: Water, integrator: str) -> Calibration:
    """The cached calibration of this C build, else measured now with this model and water (about
    a second) and cached: the C step and the eager step on the same cycle of strokes."""
    kernel, _ = native.native_step(model, water, integrator, 0.0333)
    found = cached_calibration(model.dtype, kernel.lib.key)
    if found is not None:
        return found
    eager = torch_step(model, water, integrator, 0.0333, 1)
    args = _calibration_inputs(model, integrator)
    D = step_nodes(integrator)[0]

    def run_eager():
        g, z, zdot, v0, y = args
        for n in range(CALIBRATION_STEPS):
            states, g = eager(g, z[:, n * D:(n + 1) * D], zdot[:, n * D:(n + 1) * D], v0[:, n * D:(n + 1) * D + 1],
                              y, None, None)
            y = tuple(states[:, -1, a:b] for a, b in ((0, 3), (3, 7), (7, 10), (10, 13)))

    cal = Calibration(_best(lambda: kernel.fn(*args, None, None)), _best(run_eager), cpu=native._cpu_name())
    if kernel.lib.folder is not None:  # else a folder removed once loaded: measured again next time
        path = calibration_file(model.dtype, kernel.lib.key, kernel.lib.folder)
        try:
            write_file(path, lambda tmp: tmp.write_text(json.dumps(dataclasses.asdict(cal))))
        except OSError:
            pass  # measured again by the next process
    return cal


def _calibration_inputs(model: AgentModel, integrator: str):
    """One cycle's inputs at :data:`CALIBRATION_BATCH` agents: seeded strokes, still water."""
    B, N, (D, _) = CALIBRATION_BATCH, CALIBRATION_STEPS, step_nodes(integrator)
    opts = dict(dtype=model.dtype, device=model.device)
    strokes = torch.rand(B, model.n_groups, 2, generator=torch.Generator().manual_seed(0), dtype=model.dtype) - 0.5
    _, z, zdot = cycle_coefficients(strokes.to(model.device), torch.arange(N * D + 1, **opts) / (N * D), N * 0.0333)
    g = geometry(model, z[:, 0], zdot[:, 0])
    y = (torch.zeros(B, 3, **opts), torch.tensor([1.0, 0, 0, 0], **opts).expand(B, 4).contiguous(),
         torch.zeros(B, 3, **opts), torch.zeros(B, 3, **opts))
    return g, z[:, 1:].contiguous(), zdot[:, 1:].contiguous(), torch.zeros(B, N * D + 1, 3, **opts), y


def _best(run: Callable[[], object]) -> float:
    run()  # warm: first-call allocations
    times = []
    for _ in range(CALIBRATION_REPEATS):
        t = time.perf_counter()
        run()
        times.append(time.perf_counter() - t)
    return min(times)


def build_of(fields) -> dict | None:
    """The step build a file's ``fields`` record (:attr:`Step.build`), None where they record
    none (a file from before builds were recorded; a shard from before the C step says only
    whether it was compiled)."""
    if "step" not in fields:
        return {"step": "torch.compile" if bool(fields["compiled"]) else "eager", "step_target": None,
                "step_vec_bytes": None} if "compiled" in fields else None
    return {"step": str(fields["step"]),
            "step_target": str(fields["step_target"]) if "step_target" in fields else None,
            "step_vec_bytes": int(fields["step_vec_bytes"]) if "step_vec_bytes" in fields else None}


def describe_build(build: dict | None) -> str:
    """``the native step for x86-64-v3 with 32-byte vectors``, ``the eager step``, ``a step it did
    not record``."""
    if build is None:
        return "a step it did not record"
    if build["step"] != NativeStep.made_with:
        return f"the {build['step']} step"  # whether or not its (empty) target was recorded
    if build["step_target"] is None:
        return "the native step for a target it did not record"
    return f"the native step for {build['step_target']} with {build['step_vec_bytes']}-byte vectors"


def build_difference(made: dict | None, runs: dict) -> str:
    """"" if a file made by ``made`` (:func:`build_of`) holds what the step ``runs`` makes (the same
    backend and, for the C step, the same target and width), else why not: the steps differ in the
    last bits, and so does a C step built for another target or width. A file from before steps
    recorded their target (``step_target`` None) cannot say which code made it: it differs too."""
    if made is not None and made["step_target"] is None:
        return f"made with {describe_build(made)} before files recorded the step's target, this build runs " \
               f"{describe_build(runs)}"
    if made is not None and made["step"] == runs["step"] and (
            runs["step"] != NativeStep.made_with or (made["step_target"], made["step_vec_bytes"])
            == (runs["step_target"], runs["step_vec_bytes"])):
        return ""
    return f"made with {describe_build(made)}, this build runs {describe_build(runs)}"


def _compile(fn: Callable) -> Callable:
    """``torch.compile(fn)``, with room for every graph one process makes: torch's automatic
    dynamic shapes give the first batch size a specialised graph and a second one a graph for
    any batch size (as a planner's batch shrinks when scenes finish), so one process compiles at
    most twice per dtype, device and integrator."""
    _raise_dynamo_limit("recompile_limit", 64)  # torch >= 2.7
    _raise_dynamo_limit("cache_size_limit", 64)  # its name before 2.7, an alias of it since
    return torch.compile(fn)


def _raise_dynamo_limit(name: str, at_least: int) -> None:
    """Raise a torch._dynamo.config limit where this torch has it (names differ across versions)."""
    cfg = torch._dynamo.config
    if hasattr(cfg, name):
        setattr(cfg, name, max(getattr(cfg, name), at_least))
