"""Step backends: the objects a rollout steps with, one per way of running the step.

``eager`` (the torch step as written), ``compiled`` (that step through torch.compile) and
``native`` (the C step of :mod:`torchagent.native`) take the same arguments and give the same
physics (to the last bits). ``auto`` is not a backend but a choice made once: the C step where
it can be had (the CPU, a C compiler), else the compiled step. What differs between them is
owned here, not by their callers: how many integrator steps one call takes (``unroll``), which
batches a step made for one batch size pads or runs eagerly (:meth:`EagerStep.batch`), the
background compile of a search's first cycle (:meth:`EagerStep.search`), why a compile fell back
(``failures``), and the name a library or shard file records (``made_with``).

A step is made by :func:`torchagent.rollout.make_step` (or :func:`~torchagent.rollout.step_for`
for a batch size); controllers receive it as a value and call its methods, never ask its kind.
"""
from __future__ import annotations

import contextlib
import subprocess
import warnings
from typing import Callable, Iterator

import torch

from .config import BACKEND_NAMES

EAGER_BUILD = {"step": "eager", "step_target": "", "step_vec_bytes": 0}  # what files record of the eager step
COMPILE_WAIT = 900  # seconds a search waits at most for a background compile before compiling itself


class EagerStep:
    """The torch step, ``unroll`` integrator steps a call: ``step(g0, z, zdot, v0, y[, scale])
    -> (states, g_end)`` (see :func:`~torchagent.rollout.make_step`). Takes any batch size."""

    made_with = "eager"  # the step's name in library and shard files
    failures: tuple | list[Exception] = ()  # why a compile fell back (none here)

    def __init__(self, fn: Callable, unroll: int | None = 1):
        self.fn, self.unroll = fn, unroll

    def __call__(self, *args):
        return self.fn(*args)

    @property
    def build(self) -> dict:
        """What made this step, as run, library and shard files record it (``step``,
        ``step_target``, ``step_vec_bytes``): a torch step has no C target."""
        return EAGER_BUILD | {"step": self.made_with}

    def batch(self, genes: torch.Tensor, width: int | None) -> tuple[torch.Tensor, "EagerStep"]:
        """``(genes, step)`` to evaluate an optimiser's ask ``genes: [S, n, G]`` with, whose
        regular asks hold ``width`` candidates a problem at most (None: an ask made once, see
        :attr:`~controllers.base.Optimizer.width`); the first n penalties a problem are the ask's.
        This step takes any batch as it comes."""
        return genes, self

    def in_background(self, start: Callable[[], subprocess.Popen | None]) -> None:
        """Nothing to compile: ``start`` is not called (see :meth:`CompiledStep.in_background`)."""

    @contextlib.contextmanager
    def search(self) -> Iterator["EagerStep"]:
        """The step one search (a controller's cycle) runs with: this one."""
        yield self


class NativeStep(EagerStep):
    """The C step (:func:`torchagent.native.native_step`): any number of steps a call (``unroll``
    None: a rollout gives it a whole cycle), any batch. ``held``: the tables its kernel reads
    through pointers, kept alive with it."""

    made_with = "native"

    def __init__(self, fn: Callable, held: list[torch.Tensor], target=None, key: str = ""):
        super().__init__(fn, None)
        self.held, self.target, self.key = held, target, key

    @property
    def build(self) -> dict:
        """What made this step, as files record it (:func:`c_step_build`)."""
        return c_step_build(self.target)


def c_step_build(target) -> dict:
    """What files record of a C step built for ``target`` (a :class:`torchagent.native.Target`):
    ``native``, its target (``native (its CPU; ...)`` or a compiler target such as
    ``x86-64-v3``) and its vector width in bytes."""
    return {"step": NativeStep.made_with, "step_target": target.name, "step_vec_bytes": target.vec_bytes}


class CompiledStep(EagerStep):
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

    def __call__(self, *args):
        if not self.failures:
            try:
                return self.compiled(*args)
            except Exception as err:  # noqa: BLE001 - any compiler failure falls back to eager
                self.failures.append(err)
                warnings.warn(f"torch.compile failed ({type(err).__name__}: {str(err)[:200]}); "
                              "continuing with the eager step", RuntimeWarning)
        return self.fn(*args)

    def batch(self, genes: torch.Tensor, width: int | None) -> tuple[torch.Tensor, EagerStep]:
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
    def search(self) -> Iterator[EagerStep]:
        threads = torch.get_num_threads()
        if self._eager_first:
            self._eager_first = False
            torch.set_num_threads(1)  # beside the compiling process: more threads would spin against it
            step: EagerStep = self.eager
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


BACKENDS = {"eager": EagerStep, "compiled": CompiledStep, "native": NativeStep}  # BACKEND_NAMES but auto


def build_of(fields) -> dict | None:
    """The step build a file's ``fields`` record (:attr:`EagerStep.build`), None where they record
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


def check_backend(name: str) -> str:
    """``name`` if it is one of :data:`~torchagent.config.BACKEND_NAMES`, else a ValueError."""
    if name not in BACKEND_NAMES:
        raise ValueError(f"the step backend must be one of {', '.join(BACKEND_NAMES)}, got {name!r}")
    return name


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
