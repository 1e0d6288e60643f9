"""The rollout step as C on the CPU: ``native_step.c``, built by the system C compiler.

The torch step (:func:`torchagent.physics.derivative`, :mod:`torchagent.water`, the integrators)
is the reference; the C step mirrors it (tests/test_native.py: within 1e-12 in float64),
computed one agent at a time through a whole cycle: an agent's element data (10 planes of E numbers, a few kB) stays in
the L1 cache from step to step, where a torch step, compiled or not, writes every intermediate
plane of the whole batch to memory and reads it back. Built in about a second (once per dtype
and machine; the library is kept in a cache directory, see :func:`cache_dir`) and loaded with
ctypes, whose calls release the GIL, so a batch is split over ``torch.get_num_threads()``
threads (or the count :attr:`CKernel.split` holds while torch runs on one, see
:meth:`~torchagent.backends.NativeStep.search`). A whole cycle's call (:attr:`CKernel.cycle`)
takes the strokes and makes the modal coefficients of every node (eq. (2), with a vectorised
sin and cos within 2 units in the last place) and the first geometry in C. The tables are read at ``|theta|`` from a vectorised ``atan2`` (an octant reduction and
an odd series; within 4 units in the last place of ``atan2``), the same tables as the eager step's. The geometry's
bases are kept by blocks of outputs with only the modes that move each block
(:func:`block_basis`): a group swings only some patches, so three quarters of the paper
agent's basis is zero and skipped.

It is built for a :class:`Target` (:func:`resolve_target`): ``$TORCHAGENT_MARCH`` (``native``, this
CPU, by default; or a compiler target such as ``x86-64-v3``), with vectors as wide as that target's
registers as the compiler's predefined macros give them (64 bytes with AVX-512, 32 with AVX, 16
else), or ``$TORCHAGENT_VEC_BYTES``. A target this CPU cannot run is refused, never loaded.

The boundary is one structure, :class:`Args` (sizes, the model's arrays, the batch's buffers),
declared here and as ``Args`` in the C file (its size is checked when the library is loaded);
the constants the two steps share come from the torch side as ``-D`` flags (:func:`defines`),
and the water's parameters by name (:func:`water_args`). The library is cached under a
hash of the source, the compiler and its version, the flags (the target and the constants with
them), the structure and, for ``native``, the processor (:func:`build_key`), so a changed source,
constant or target is never loaded from an old build.

:func:`native_step` returns None with a reason where no C compiler is found or the build fails;
``make_step`` then goes on with torch.compile (the ``auto`` backend).
"""
from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import os
import platform
import re
import shlex
import shutil
import signal
import stat
import subprocess
import tempfile
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import torch

from .reading import ConfigError, env_seconds
from .deform import Geometry
from .durable import write_file
from .field import Field
from .flowconfig import NUMBERS, PART_CODES
from .integrators import step_nodes
from . import water as water_model
from .water import Water

if TYPE_CHECKING:
    from .agent import AgentModel

SOURCE = Path(__file__).with_name("native_step.c")
INTEGRATORS = {"euler": 0, "heun": 1, "rk4": 2}  # the C code's numbering (TA_EULER ...), passed to it as -D flags
REALS = {torch.float32: "float", torch.float64: "double"}
FLAGS = ["-O3", "-std=gnu11", "-fPIC", "-shared", "-fno-math-errno", "-fno-trapping-math", "-fopenmp-simd"]
MIN_PER_THREAD = 4  # agents a thread gets at least (below that one thread steps them all)

_I, _D, _P = ctypes.c_int, ctypes.c_double, ctypes.c_void_p


class Args(ctypes.Structure):
    """``ta_steps``' one argument, native_step.c's ``Args`` field for field (the library's
    ``ta_args_size`` is checked against this one when it is loaded): sizes, the model's arrays
    (:func:`_model_args`) and the batch's buffers (:func:`_batch_args`); pointers to real numbers
    point to the dtype the library was built for."""

    _fields_ = [*((name, _I) for name in ("U", "integrator", "D", "E", "K2", "R", "facing_only")),
                *((name, _D) for name in ("dt", "mass", "half_rho", "step")),
                *((name, _P) for name in ("Iinv", "rest", "table")),
                ("g_blocks", _I), *((name, _P) for name in ("g_start", "g_mode", "g_data")),
                ("c_blocks", _I), *((name, _P) for name in ("c_start", "c_mode", "c_data")),
                *((name, _P) for name in ("g0", "z", "zdot", "v0", "y0", "scale")), ("scale_cols", _I),
                *((name, _P) for name in ("states", "g_end")),
                ("P", _I), *((name, _P) for name in ("part_info", "part_numbers", "grid_data")),
                ("strokes", _P), ("repeats", _I), ("duration", _D), ("v0_shared", _I)]


def defines() -> list[str]:
    """The constants native_step.c shares with the torch step, as -D flags: their one source is
    :mod:`torchagent.water` (``TINY``, ``LIFT_CUTOFF``), :data:`INTEGRATORS`, and the field's
    :data:`~torchagent.flowconfig.NUMBERS` and :data:`~torchagent.flowconfig.PART_CODES`."""
    shared = {"TA_TINY": water_model.TINY, "TA_LIFT_CUTOFF": water_model.LIFT_CUTOFF,
              "TA_NUMBERS": NUMBERS}
    shared |= {f"TA_{name.upper()}": code for name, code in INTEGRATORS.items()}
    shared |= {f"TA_{name.upper()}": code for name, code in PART_CODES.items()}
    return [f"-D{name}={value!r}" for name, value in shared.items()]


def cache_dir() -> Path:
    """Where built libraries are kept: ``$TORCHAGENT_CACHE``, else ``$XDG_CACHE_HOME/torchagent``
    (``~/.cache/torchagent``); where there is no home, :func:`temporary_cache`."""
    if os.environ.get("TORCHAGENT_CACHE"):
        return Path(os.environ["TORCHAGENT_CACHE"])
    try:
        return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "torchagent"
    except RuntimeError:  # no home directory to be found
        return temporary_cache()


def temporary_cache() -> Path:
    """The cache where :func:`cache_dir` cannot be used: this user's folder in the temporary
    directory, ``torchagent-<uid>``."""
    return Path(tempfile.gettempdir()) / f"torchagent-{_uid()}"


def _uid() -> int:
    return os.geteuid() if hasattr(os, "geteuid") else 0


def _not_private(path: Path, what: str) -> str:
    """Why ``path`` (a ``what``: "folder" or "file") must not be trusted with code to load: it
    belongs to another user, or its group or others may write it ("" if neither). Another local
    user who made the folder first, or can write into it, could plant a library there; a link
    another user made could lead anywhere."""
    link = path.lstat()
    if stat.S_ISLNK(link.st_mode) and hasattr(os, "geteuid") and link.st_uid != os.geteuid():
        return f"the {what} {path} is a link made by uid {link.st_uid}, not by this user (uid {os.geteuid()})"
    st = path.stat()
    if not (stat.S_ISDIR(st.st_mode) if what == "folder" else stat.S_ISREG(st.st_mode)):
        return f"{path} is not a {what}"
    if hasattr(os, "geteuid") and st.st_uid != os.geteuid():
        return f"the {what} {path} belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()})"
    if st.st_mode & 0o022:
        return f"the {what} {path} may be written by its group or others (mode {stat.S_IMODE(st.st_mode):o})"
    return ""


def _private_folder(place: Path) -> tuple[str, bool]:
    """Make ``place`` (mode 0700) if it is not there. ``("", False)`` if it is a folder this user
    alone may write; else why not, and whether it is there but not private (to be warned about:
    someone may have planted it), not merely out of reach (an unwritable home)."""
    try:
        if not place.exists():
            place.parent.mkdir(parents=True, exist_ok=True)
            try:
                place.mkdir(mode=0o700)
                os.chmod(place, 0o700)  # whatever the umask
            except FileExistsError:  # made meanwhile, by another process of ours or by someone else
                pass
        why = _not_private(place, "folder")
        return why, bool(why)
    except OSError as err:
        return f"cannot use {place}: {err}", False


def _compiler() -> list[str] | None:
    """The C compiler's command: ``$CC`` (which may carry arguments, e.g. ``ccache gcc``), else
    ``cc``, ``gcc`` or ``clang`` on the PATH."""
    if os.environ.get("CC"):
        return shlex.split(os.environ["CC"])
    found = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    return [found] if found else None


BUILD_SECONDS = 60.0  # the whole build's time limit, all attempts together ($TORCHAGENT_CC_TIMEOUT)
MARCH_ENV, VEC_ENV = "TORCHAGENT_MARCH", "TORCHAGENT_VEC_BYTES"
VEC_BYTES = (16, 32, 64)  # the widths native_step.c takes (TA_VEC_BYTES)


@dataclasses.dataclass(frozen=True)
class Target:
    """What the C step is built for: ``march`` (``$TORCHAGENT_MARCH``: ``native``, this CPU; a
    compiler target such as ``x86-64-v3``; or ``default``, the compiler's own, where it knows no
    ``native``), the vector width in bytes (the target's own, from the compiler's predefined
    macros: 64 with AVX-512, 32 with AVX, 16 else; or ``$TORCHAGENT_VEC_BYTES``), the flags that
    pick the target, the compiler's version and, for ``native``, the processor (whose code it is).
    ``unfit``: why this CPU cannot run the target's code ("" if it can, or if that cannot be told)."""

    march: str
    vec_bytes: int
    forced: bool  # the width given, not the target's own
    arch: tuple[str, ...]
    x86: bool
    compiler: str
    cpu: str
    unfit: str = ""

    def flags(self) -> list[str]:
        """The target's compiler flags: ``-march``, ``-mprefer-vector-width`` at the width (x86:
        the loops GCC vectorises by itself take it too) and ``-DTA_VEC_BYTES``."""
        prefer = [f"-mprefer-vector-width={8 * self.vec_bytes}"] if self.x86 else []
        return [*self.arch, *prefer, f"-DTA_VEC_BYTES={self.vec_bytes}"]

    def describe(self) -> str:
        """One line: ``x86-64-v3, 32-byte vectors``."""
        return f"{self.name}, {self.vec_bytes}-byte vectors" + (" (set)" if self.forced else "")

    @property
    def name(self) -> str:
        """The target as files record it: ``native`` with the processor's name and a digest of its
        instruction sets (``native (AMD EPYC; 1a2b3c4d)``), else the target."""
        return f"native ({self.cpu})" if self.march == "native" else self.march


def _tried(march: str) -> tuple[str, ...]:
    """The targets a build of ``march`` tries, in order: ``native``, else the compiler's own
    (``default``, for a compiler that knows no ``native``); a target given by name alone."""
    return (march, "default") if march == "native" else (march,)


def target_from_environment() -> tuple[str, int | None]:
    """``($TORCHAGENT_MARCH or "native", $TORCHAGENT_VEC_BYTES or None)``; anything but a
    compiler target's name, or a width of 16, 32 or 64, is a ConfigError naming the variable."""
    march = os.environ.get(MARCH_ENV, "").strip() or "native"
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._+-]*", march):
        raise ConfigError(f"${MARCH_ENV}", "", f"must be a compiler target such as native or x86-64-v3, got {march!r}")
    text = os.environ.get(VEC_ENV, "").strip()
    if not text:
        return march, None
    if text not in {str(b) for b in VEC_BYTES}:
        raise ConfigError(f"${VEC_ENV}", "", f"must be one of {', '.join(map(str, VEC_BYTES))} (bytes), got {text!r}")
    return march, int(text)


def _arch_flags(march: str) -> list[str]:
    """The flags that pick ``march``: ``-march=`` (``native`` off x86: ``-mcpu=native``), none
    for ``default``."""
    if march == "default":
        return []
    if march == "native" and platform.machine().lower() not in ("x86_64", "amd64"):
        return ["-mcpu=native"]
    return [f"-march={march}"]


def _macros(cc: tuple[str, ...], arch: tuple[str, ...], deadline: float, seconds: float) -> dict[str, str]:
    """The compiler's predefined macros for ``arch`` (``cc -dM -E``): what it targets."""
    out = _run_compiler([*cc, *arch, "-dM", "-E", "-x", "c", os.devnull], deadline, seconds)
    return dict(line.split(" ", 2)[1:3] for line in out.splitlines() if line.count(" ") >= 2)


_known: dict[tuple, dict[str, str]] = {}  # (cc, arch) -> macros: a fact of the compiler, asked once a process


def _macros_once(cc, arch, deadline, seconds) -> dict[str, str]:
    key = (tuple(cc), tuple(arch))
    if key not in _known:
        _known[key] = _macros(tuple(cc), tuple(arch), deadline, seconds)
    return _known[key]


def _features(macros: dict[str, str]) -> set[str]:
    """The instruction sets the macros say the target has (``__AVX2__``, ``__ARM_NEON``, ...)."""
    return {k.strip("_") for k, v in macros.items() if v == "1" and re.fullmatch(r"__[A-Z][A-Z0-9_]*", k)
            and not k.startswith(("__STDC", "__GCC", "__ELF", "__LP64", "__OPTIMIZE", "__NO_INLINE", "__CHAR"))}


def resolve_target(march: str | None = None, vec_bytes: int | None = None, *, cc: list[str] | None = None,
                   deadline: float | None = None, seconds: float = BUILD_SECONDS) -> Target:
    """The :class:`Target` of ``march`` and ``vec_bytes`` (default :func:`target_from_environment`)
    as the compiler ``cc`` sees it, asking it for its macros (once a process). Raises
    :class:`_Failed` where the compiler cannot be run or does not know the target."""
    if march is None or vec_bytes is None:
        env_march, env_bytes = target_from_environment()
        march, vec_bytes = march or env_march, vec_bytes or env_bytes
    if vec_bytes is not None and vec_bytes not in VEC_BYTES:
        raise ValueError(f"the C step's vectors are {', '.join(map(str, VEC_BYTES))} bytes wide, not {vec_bytes}")
    cc = cc or _compiler()
    if not cc:
        raise _Failed("no C compiler (cc, gcc or clang; or set CC)", "missing")
    deadline = time.monotonic() + seconds if deadline is None else deadline
    arch = tuple(_arch_flags(march))
    macros = _macros_once(cc, arch, deadline, seconds)
    own = 64 if "__AVX512F__" in macros else 32 if "__AVX__" in macros else 16
    x86 = "__x86_64__" in macros or "__i386__" in macros
    unfit = ""
    if march not in ("native", "default"):
        try:
            here = _features(_macros_once(cc, tuple(_arch_flags("native")), deadline, seconds))
        except _Failed as failed:
            if failed.fault != "failed":
                raise
            here = None  # a compiler that knows no native cannot tell what this CPU has
        lacks = sorted(_features(macros) - here) if here is not None else []
        if here is None:
            unfit = f"{' '.join(cc)} knows no native target, so whether this CPU runs {march} cannot be told"
        elif lacks:
            unfit = f"this CPU lacks {', '.join(lacks)}"
    cpu = ""
    if march == "native":  # its name and a digest of what it has: two CPUs of one name may differ
        cpu = f"{_cpu_name()}; {hashlib.sha256(' '.join(sorted(_features(macros))).encode()).hexdigest()[:8]}"
    return Target(march, vec_bytes or own, vec_bytes is not None, arch, x86,
                  macros.get("__VERSION__", "").strip('"'), cpu, unfit)


def build_flags(dtype: torch.dtype, target: Target) -> list[str]:
    """Every flag the C step of ``dtype`` is compiled with for ``target``."""
    return FLAGS + target.flags() + [f"-DREAL={REALS[dtype]}"] + defines()


def build_key(dtype: torch.dtype, target: Target, cc: list[str], src: bytes) -> str:
    """The build's cache key: a hash of the source, the compiler (its command and version), every
    flag (the target and the shared constants with them), :class:`Args` and, for ``native``, the
    processor, so that a changed source, constant or target is never loaded from an old build and
    a library built for another processor (a shared home directory) is never loaded here; a
    common target (``x86-64-v3``) has one key on every machine with the same compiler."""
    parts = [src, " ".join(cc).encode(), target.compiler.encode(), " ".join(build_flags(dtype, target)).encode(),
             repr(Args._fields_).encode()] + ([_cpu().encode()] if target.march == "native" else [])
    return hashlib.sha256(b"\0".join(parts)).hexdigest()[:16]


def build(dtype: torch.dtype, seconds: float | None = None, *, march: str | None = None,
          vec_bytes: int | None = None) -> tuple[ctypes.CDLL | None, str]:
    """``(library, "")`` for ``dtype`` and the target ``march`` with vectors of ``vec_bytes``
    (defaults: :func:`target_from_environment`; the library's ``target`` is its :class:`Target`),
    or ``(None, why)``. A target this CPU cannot run (an AVX2 build on a CPU without AVX2) is
    refused, never loaded. ``native`` falls back to the compiler's default target where the
    compiler knows no ``native``; a target given by name does not. The library is loaded from (or
    first built in) :func:`cache_dir`, else :func:`temporary_cache`, whichever can be written and
    is private (this user's, writable by no one else: :func:`_not_private`; a cache that is not
    private is warned about), else a fresh private temporary folder, removed once it is loaded.
    The compiler gets ``seconds`` in all (default ``$TORCHAGENT_CC_TIMEOUT``, else
    :data:`BUILD_SECONDS`), however many attempts it takes (its macros asked included), so a
    compiler that hangs costs that long and no more."""
    if dtype not in REALS:
        return None, f"no C step for {dtype}"
    cc = _compiler()
    if not cc:
        return None, "no C compiler (cc, gcc or clang; or set CC)"
    try:
        src = SOURCE.read_bytes()
    except OSError as err:
        return None, f"cannot read {SOURCE}: {err}"
    if seconds is None:
        seconds = env_seconds("TORCHAGENT_CC_TIMEOUT", BUILD_SECONDS)
    named = f"{march} (given)" if march else None
    march = march or target_from_environment()[0]
    named = named or f"{march} ({MARCH_ENV})"
    deadline = time.monotonic() + seconds
    fresh: list[Path] = []  # the last resort, made only if it comes to that
    why = ""
    try:
        for arch in _tried(march):
            try:
                target = resolve_target(arch, vec_bytes, cc=cc, deadline=deadline, seconds=seconds)
            except _Failed as failed:
                why = (f"{' '.join(cc)} does not know the target {named}: {str(failed).splitlines()[0]}"
                       if failed.fault == "failed" and arch != "native" else str(failed))
                if failed.fault in ("missing", "late"):
                    break
                continue
            if target.unfit:
                return None, f"the C step's target {named} cannot run here: {target.unfit}"
            flags = build_flags(dtype, target)
            key = build_key(dtype, target, cc, src)
            for place in _places(fresh):
                lib, why, fault = _built(place / f"native_step_{REALS[dtype]}_{key}.so", cc, flags, deadline,
                                         seconds)
                if lib is not None:
                    lib.target, lib.key = target, key
                    lib.folder = None if fresh and place == fresh[0] else place  # None: removed once loaded
                    return lib, ""
                if fault:
                    break  # the compiler's: another place will not help
            if fault in ("missing", "late"):
                break  # nor will other flags
    finally:
        for folder in fresh:  # a loaded library stays mapped when its file is gone
            shutil.rmtree(folder, ignore_errors=True)
    return None, why


def describe_here(dtype: torch.dtype = torch.float32) -> dict:
    """What ``torchagent --version`` says of the C step of ``dtype``, without building it (the
    compiler is asked for its macros, a few milliseconds): ``target`` (:meth:`Target.describe`),
    ``key`` (:func:`build_key`), ``built`` (the library is in :func:`cache_dir` or
    :func:`temporary_cache`) and ``why`` it cannot be had ("" if it can: then ``auto`` picks it).
    ``native`` falls back to the compiler's default target as :func:`build` does."""
    out = {"target": "", "key": "", "built": False, "why": ""}
    cc = _compiler()
    if not cc:
        return out | {"why": "no C compiler (cc, gcc or clang; or set CC)"}
    seconds = env_seconds("TORCHAGENT_CC_TIMEOUT", BUILD_SECONDS)
    target, why = None, ""
    for arch in _tried(target_from_environment()[0]):  # as build() falls back
        try:
            target = resolve_target(arch, cc=cc, seconds=seconds)
            break
        except _Failed as failed:
            why = str(failed).splitlines()[0]
            if failed.fault != "failed":  # the compiler cannot be run, or hangs: no other target helps
                break
    if target is None:
        return out | {"why": why}
    key = build_key(dtype, target, cc, SOURCE.read_bytes())
    name = f"native_step_{REALS[dtype]}_{key}.so"
    built = any((place / name).is_file() for place in (cache_dir(), temporary_cache()))
    why = f"the target {target.march} cannot run here: {target.unfit}" if target.unfit else ""
    return out | {"target": target.describe(), "key": key, "built": built, "why": why}


def _places(fresh: list[Path]):
    """The folders to build in, best first: :func:`cache_dir` and :func:`temporary_cache` where
    they are private (each made if missing; one that is there but not private is warned about),
    then a fresh private temporary folder, made once and kept in ``fresh`` for the caller to
    remove."""
    for place in dict.fromkeys([cache_dir(), temporary_cache()]):
        why, planted = _private_folder(place)
        if not why:
            yield place
        elif planted:
            warnings.warn(f"not using the C step's cache: {why}", RuntimeWarning)
    if not fresh:
        fresh.append(Path(tempfile.mkdtemp(prefix="torchagent-")))  # mode 0700
    yield fresh[0]


_loaded: dict[str, ctypes.CDLL] = {}  # path -> the library loaded from it: a build is loaded once a process


def _built(path: Path, cc: list[str], flags: list[str], deadline: float,
           seconds: float) -> tuple[ctypes.CDLL | None, str, str]:
    """The library at ``path`` in a private folder, compiled there first if it is not there yet
    or is not private itself: ``(library, "", "")``, else ``(None, why, fault)`` with ``fault``
    the compiler's (:class:`_Failed`'s) or "" (the place's: unwritable, noexec)."""
    if str(path) in _loaded and path.exists() and not _not_private(path, "file"):
        return _loaded[str(path)], "", ""
    if not path.exists() or _not_private(path, "file"):
        try:
            write_file(path, lambda tmp: _compile(cc, flags, tmp, deadline, seconds), mode=0o700)
        except _Failed as failed:
            return None, str(failed), failed.fault
        except OSError as err:
            return None, f"could not build {path} with {' '.join(cc)}: {err}", ""
    try:
        lib = ctypes.CDLL(str(path))
    except OSError as err:  # e.g. a cache on a noexec mount
        return None, f"could not load {path}: {err}", ""
    lib.ta_args_size.restype = lib.ta_block.restype = lib.ta_steps.restype = ctypes.c_int
    lib.ta_vec_bytes.restype = ctypes.c_int
    if lib.ta_args_size() != ctypes.sizeof(Args):
        return None, (f"{path} declares Args in {lib.ta_args_size()} bytes, native.py in {ctypes.sizeof(Args)}: "
                      "the two declarations differ"), "failed"
    differs = args_difference(lib)
    if differs:
        return None, f"{path} and native.py declare Args differently: {differs}", "failed"
    lib.ta_steps.argtypes = [ctypes.POINTER(Args), _I, _I]
    _loaded[str(path)] = lib
    return lib, "", ""


KINDS = {_I: "i", _D: "d", _P: "p"}  # ctypes' type -> the C side's kind (native_step.c's ta_args_field)


def args_layout(lib: ctypes.CDLL) -> list[tuple[str, int, str]]:
    """The C side's ``Args`` field by field, ``(name, offset, kind)``, kind ``i`` (int), ``d``
    (double) or ``p`` (a pointer)."""
    lib.ta_args_fields.restype = ctypes.c_int
    lib.ta_args_field.restype = ctypes.c_char_p
    lib.ta_args_field.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_int), ctypes.c_char_p]
    out = []
    for i in range(lib.ta_args_fields()):
        offset, kind = ctypes.c_int(), ctypes.create_string_buffer(1)
        name = lib.ta_args_field(i, ctypes.byref(offset), kind)
        out.append((name.decode(), offset.value, kind.raw.decode()))
    return out


def args_difference(lib: ctypes.CDLL) -> str:
    """"" if :class:`Args` and the library's ``Args`` hold the same fields in the same order, each
    of the same kind at the same offset; else the first that differs."""
    mine = [(name, getattr(Args, name).offset, KINDS[kind]) for name, kind in Args._fields_]
    theirs = args_layout(lib)
    for a, b in zip(mine, theirs):
        if a != b:
            return (f"native.py has {a[0]} ({a[2]}) at offset {a[1]}, native_step.c {b[0]} ({b[2]}) at "
                    f"offset {b[1]}")
    if len(mine) != len(theirs):
        return f"native.py declares {len(mine)} fields, native_step.c {len(theirs)}"
    return ""


def _kill_session(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:  # all of it has ended already
        pass


class _Failed(Exception):
    """The compiler's fault, the message says which: it cannot be run ("missing"), ran out of time
    ("late") or rejected the flags ("failed")."""

    def __init__(self, message: str, fault: str):
        super().__init__(message)
        self.fault = fault


def _compile(cc: list[str], flags: list[str], out: Path, deadline: float, seconds: float) -> None:
    """Compile the C step to ``out`` before ``deadline`` (``time.monotonic``)."""
    _run_compiler([*cc, *flags, "-o", str(out), str(SOURCE), "-lm"], deadline, seconds)


def _run_compiler(command: list[str], deadline: float, seconds: float) -> str:
    """Run the compiler's ``command`` before ``deadline``: its output, else :class:`_Failed`. It
    runs in a session of its own, so that on time-out all it started (cc1, as, ld, or whatever a
    ``$CC`` script runs) is killed, not the driver alone."""
    cc = command[0]
    left = deadline - time.monotonic()
    late = _Failed(f"{cc} took longer than the {seconds:g} s the C step's build may take "
                   "($TORCHAGENT_CC_TIMEOUT)", "late")
    if left <= 0:
        raise late
    try:
        proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                start_new_session=True)
    except OSError as err:
        raise _Failed(f"could not run {cc}: {err}", "missing") from None
    try:
        out, err = proc.communicate(timeout=left)
    except subprocess.TimeoutExpired:
        _kill_session(proc)
        proc.communicate()
        raise late from None
    finally:
        if proc.poll() is None:  # interrupted (Ctrl-C): leave no compiler behind
            _kill_session(proc)
            proc.wait()
    if proc.returncode != 0:
        raise _Failed(f"{cc} failed: {err.strip()[:300]}", "failed")
    return out


def _cpu() -> str:
    """The processor's name and instruction sets, so that a library built with -march=native on
    another machine (a shared home directory on a cluster) is never loaded here."""
    try:
        lines = Path("/proc/cpuinfo").read_text().splitlines()
        seen = [next((line for line in lines if line.startswith(key)), "")
                for key in ("model name", "flags", "Features", "CPU part")]  # x86's, then ARM's
        if any(seen):
            return "\n".join(seen)
    except OSError:
        pass
    return f"{platform.machine()} {platform.processor()}"


def _cpu_name() -> str:
    """The processor's name (:func:`_cpu`'s ``model name``; the machine's architecture where there
    is none)."""
    first = _cpu().split("\n", 1)[0]
    if first.startswith("model name"):
        return first.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def block_basis(basis: torch.Tensor, width: int) -> tuple[int, torch.Tensor, torch.Tensor, torch.Tensor]:
    """``basis: [K2, N]`` by blocks of ``width`` outputs, as native_step.c's ``Basis`` reads it:
    ``(blocks, start [blocks + 1] int32, mode [M] int32, data [M, width])``, for block ``j`` the
    modes ``mode[start[j]:start[j+1]]`` that move any of its outputs and their rows of the block
    (the last block zero-padded)."""
    K2, N = basis.shape
    blocks = -(-N // width)
    padded = torch.zeros(K2, blocks * width, dtype=basis.dtype)
    padded[:, :N] = basis.cpu()
    rows = padded.view(K2, blocks, width).transpose(0, 1)  # [blocks, K2, width]
    moves = rows.ne(0).any(-1)  # [blocks, K2]
    start = torch.zeros(blocks + 1, dtype=torch.int32)
    start[1:] = moves.sum(1).cumsum(0)
    mode = moves.nonzero()[:, 1].to(torch.int32)  # block-major, modes ascending
    return blocks, start, mode.contiguous(), rows[moves].contiguous()


def _check_shapes(B: int, want: dict, y) -> None:
    """The C step reads what the shapes promise: anything else is an error here, not a read past
    a buffer there. ``want``: name -> (tensor, shape); ``y`` the state (x, q, P, L) of ``B`` agents."""
    if len(y) != 4:
        raise ValueError("the C step needs a state (x, q, P, L)")
    want = want | {f"y[{i}]": (t, (B, n)) for i, (t, n) in enumerate(zip(y, (3, 4, 3, 3)))}
    for name, (t, shape) in want.items():
        if tuple(t.shape) != shape:
            raise ValueError(f"the C step needs {name} of shape {list(shape)}, got {list(t.shape)}")


DERIVED = {"density": "half_rho", "coefficients": "table"}  # Water's fields the C step takes in another form


def water_args(water: Water) -> dict:
    """The :class:`Water` fields that :class:`Args` holds under the same name (``facing_only``,
    and any water parameter added since): a new parameter needs its field in Water and in both
    declarations of Args, nothing here. ValueError where Args has no field for one."""
    names = {name for name, _ in Args._fields_}
    fields = [f.name for f in dataclasses.fields(water) if f.name not in DERIVED]
    missing = [name for name in fields if name not in names]
    if missing:
        raise ValueError(f"the C step has no Args field for the water's {', '.join(missing)} "
                         "(native.py, native_step.c)")
    return {name: getattr(water, name) for name in fields}


def _model_args(model: AgentModel, water: Water, integrator: str, dt: float, width: int) -> tuple[Args, list]:
    """The model's part of :class:`Args` (sizes, ``I0^-1``, the tables, the bases by blocks of
    ``width``), and the tensors its pointers point into, to be kept alive as long as it is used."""
    opts = dict(dtype=model.dtype, device="cpu")
    coef = water.coefficients
    g_blocks, *g_basis = block_basis(model.geom_basis.to(**opts), width)
    c_blocks, *c_basis = block_basis(model.centre_basis.to(**opts), width)
    rest = torch.zeros(g_blocks * width, **opts)
    rest[:model.geom_rest.numel()] = model.geom_rest
    held = [t.to(**opts).contiguous() for t in (model.inertia_inv, rest, coef.columns)]
    held += [t.contiguous() for t in (*g_basis, *c_basis)]  # start and mode int32, data in the step's dtype
    p = [t.data_ptr() for t in held]
    args = Args(**water_args(water), integrator=INTEGRATORS[integrator], D=step_nodes(integrator)[0],
                E=model.n_elements, K2=2 * model.n_groups, R=coef.cd0.numel(), dt=float(dt),
                mass=model.mass, half_rho=0.5 * water.density, step=coef.step, Iinv=p[0], rest=p[1], table=p[2],
                g_blocks=g_blocks, g_start=p[3], g_mode=p[4], g_data=p[5],
                c_blocks=c_blocks, c_start=p[6], c_mode=p[7], c_data=p[8])
    return args, held


def _call_args(model_args: Args, dtype: torch.dtype, B: int, U: int, v0: torch.Tensor, y,
               scale: torch.Tensor | None, field: Field | None, want: dict) -> tuple[Args, list, torch.Tensor]:
    """``model_args`` with what every call of ``B`` agents and ``U`` steps gives (the current at
    every node, the state, the force scale, the field), shapes checked with ``want`` (the call's
    own inputs: name -> (tensor, shape)): ``(args, held, states [B, U, 13])``, ``held`` the inputs
    its pointers point into; ``field``: the parts of the water that vary in space (:meth:`Field.packed`)."""
    opts = dict(dtype=dtype, device="cpu")
    shared = v0.dim() == 3 and v0.shape[0] == 1  # one current for every agent: read, not copied B times
    P = 0 if field is None else field.n_parts
    if U < 1:
        raise ValueError("the C step needs at least one step")
    _check_shapes(B, {"v0": (v0, (1 if shared else B, U * model_args.D + 1, 3 + P))} | want, y)
    if scale is not None and tuple(scale.shape) not in ((B,), (B, 2)):
        raise ValueError(f"the C step needs scale of shape [{B}] or [{B}, 2], got {list(scale.shape)}")
    held = [t.to(**opts).contiguous() for t in (v0, torch.cat(y, 1))]
    held += [] if scale is None else [scale.to(**opts).contiguous()]
    states = torch.empty(B, U, 13, **opts)
    args = Args.from_buffer_copy(model_args)
    args.U, args.v0, args.y0, args.states = U, held[0].data_ptr(), held[1].data_ptr(), states.data_ptr()
    args.v0_shared = int(shared)
    args.scale = None if scale is None else held[2].data_ptr()
    args.scale_cols = 1 if scale is None or scale.dim() == 1 else 2
    if field is not None:
        packed = field.packed(dtype)
        held += list(packed)
        args.P = P
        args.part_info, args.part_numbers, args.grid_data = (t.data_ptr() for t in packed)
    return args, held, states


def _batch_args(model_args: Args, dtype: torch.dtype, g: Geometry, z: torch.Tensor, zdot: torch.Tensor,
                v0: torch.Tensor, y, scale: torch.Tensor | None,
                field: Field | None = None) -> tuple[Args, list, torch.Tensor, torch.Tensor]:
    """:func:`_call_args` for a call given its modal coefficients and first geometry (as ``step``
    takes them): ``(args, held, states [B, U, 13], g_end [B, 10, E])``."""
    a, opts = model_args, dict(dtype=dtype, device="cpu")
    B, E, U = z.shape[0], model_args.E, z.shape[1] // model_args.D
    want = {"z": (z, (B, U * a.D, a.K2)), "zdot": (zdot, (B, U * a.D, a.K2)),
            "g.centres": (g.centres, (B, 3, E)), "g.areas": (g.areas, (B, 3, E)), "g.area": (g.area, (B, E)),
            "g.velocities": (g.velocities, (B, 3, E))}
    args, held, states = _call_args(a, dtype, B, U, v0, y, scale, field, want)
    g0 = torch.cat([g.centres, g.areas, g.area[:, None], g.velocities], 1)
    mine = [t.to(**opts).contiguous() for t in (g0, z, zdot)]
    g_end = torch.empty(B, 10, E, **opts)
    args.g0, args.z, args.zdot = (t.data_ptr() for t in mine)
    args.g_end = g_end.data_ptr()
    return args, held + mine, states, g_end


def _cycle_args(model_args: Args, dtype: torch.dtype, strokes: torch.Tensor, repeats: int, steps: int,
                duration: float, v0: torch.Tensor, y, scale: torch.Tensor | None,
                field: Field | None = None) -> tuple[Args, list, torch.Tensor]:
    """:func:`_call_args` for a whole cycle of ``steps`` given its strokes (``[B / repeats, K, 2]``,
    each row for ``repeats`` consecutive agents) in place of its modal coefficients and first
    geometry, which the C step makes itself: ``(args, held, states [B, steps, 13])``."""
    B = strokes.shape[0] * repeats
    want = {"strokes": (strokes, (B // repeats, model_args.K2 // 2, 2))}
    args, held, states = _call_args(model_args, dtype, B, steps, v0, y, scale, field, want)
    mine = strokes.to(dtype=dtype, device="cpu").contiguous()
    args.strokes, args.repeats, args.duration = mine.data_ptr(), repeats, float(duration)
    return args, held + [mine], states


@dataclasses.dataclass(frozen=True)
class CKernel:
    """A C step ready to run: ``fn(g0, z, zdot, v0, y, scale, field) -> (states [B, U, 13],
    g_end)`` for any U steps a call (:class:`~torchagent.backends.NativeStep` runs it); ``held``:
    the tables its kernel reads through pointers, kept alive with it; ``lib``: the library it runs
    (its ``target``, ``key`` and ``folder``)."""

    fn: Callable
    held: list
    lib: ctypes.CDLL
    split: dict  # {"threads": n}: the threads a call splits its batch over (0: torch.get_num_threads())
    cycle: Callable  # cycle(strokes [B/r, K, 2], r, steps, duration, v0, y, scale, field) -> states [B, steps, 13]


def step_problem(model: AgentModel, water: Water, integrator: str) -> str:
    """Why this model and water have no C step ("" if they can have one, given a library): not
    the CPU, an integrator or a water parameter the C code lacks."""
    if model.device.type != "cpu":
        return f"the C step runs on the CPU, not {model.device.type}"
    if integrator not in INTEGRATORS:
        return f"no C step for the integrator {integrator!r}"
    try:
        water_args(water)
    except ValueError as err:
        return str(err)
    return ""


def native_step(model: AgentModel, water: Water, integrator: str, dt: float, *, march: str | None = None,
                vec_bytes: int | None = None) -> tuple[CKernel | None, str]:
    """``(kernel, "")``: the C step of this model and water (:class:`CKernel`), built for
    ``march`` with vectors of ``vec_bytes`` (:func:`build`), or ``(None, why)`` where it cannot be
    had (not the CPU, another dtype, no C compiler, a target this CPU cannot run)."""
    why = step_problem(model, water, integrator)
    if why:
        return None, why
    lib, why = build(model.dtype, march=march, vec_bytes=vec_bytes)
    if lib is None:
        return None, why
    kernel = lib.ta_steps
    fixed, held = _model_args(model, water, integrator, dt, lib.ta_block())
    pool: list[tuple[ThreadPoolExecutor, int]] = []  # made at the first call that splits the batch
    split = {"threads": 0}  # the threads a call splits its batch over; 0: torch.get_num_threads()

    def run(args: Args, B: int) -> None:
        """``ta_steps`` over the batch, split over the threads (see :attr:`CKernel.split`)."""
        ref = ctypes.byref(args)
        parts = max(1, min(split["threads"] or torch.get_num_threads(), B // MIN_PER_THREAD))
        edges = [B * i // parts for i in range(parts + 1)]
        if parts == 1:
            failed = kernel(ref, 0, B)
        else:
            if not pool or pool[0][1] < parts - 1:
                if pool:
                    pool[0][0].shutdown(wait=False)
                pool[:] = [(ThreadPoolExecutor(max_workers=parts - 1, thread_name_prefix="torchagent-step"), parts - 1)]
            jobs = [pool[0][0].submit(kernel, ref, edges[i], edges[i + 1]) for i in range(1, parts)]
            failed = kernel(ref, edges[0], edges[1]) + sum(j.result() for j in jobs)
        if failed:
            raise MemoryError("the C step could not allocate its scratch space")

    def step(g: Geometry, z: torch.Tensor, zdot: torch.Tensor, v0: torch.Tensor, y, scale, field):
        args, _inputs, states, g_end = _batch_args(fixed, model.dtype, g, z, zdot, v0, y, scale, field)
        run(args, z.shape[0])
        return states, Geometry(g_end[:, 0:3], g_end[:, 3:6], g_end[:, 6], g_end[:, 7:10])

    def cycle(strokes: torch.Tensor, repeats: int, steps: int, duration: float, v0: torch.Tensor, y, scale, field):
        args, _inputs, states = _cycle_args(fixed, model.dtype, strokes, repeats, steps, duration, v0, y, scale, field)
        run(args, strokes.shape[0] * repeats)
        return states

    return CKernel(step, held, lib, split, cycle), ""
