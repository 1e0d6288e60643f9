"""Water that varies in space: a ``water.current`` given as a field (MODEL.md section 4.1), read
and validated here, the one place (:func:`read_field`, called by the current's reader in
:mod:`torchagent.config`).

A field is a mapping with ``field:`` one of :data:`KINDS`::

    {field: uniform, velocity: [vx, vy, vz]}                                     # m/s, everywhere
    {field: shear, velocity: v0, gradient: G}                                    # v0 + G x, trace G = 0 (1/s)
    {field: vortex, center: c, axis: a, circulation: gamma, core_radius: r_c}    # Lamb-Oseen (m^2/s, m)
    {field: jet, origin: o, direction: d, speed: U, width: w}                    # U exp(-rho^2 / w^2) d (m/s, m)
    {field: grid, file: flow.vti}                                                # trilinear in a regular grid
    {field: sum, parts: [field, field, ...]}

each with an optional ``schedule: [{t: s, scale: x}, ...]`` (a factor, piecewise linear in time
and held outside its points; a part inside a scheduled ``sum`` is scaled by both) and an optional
``turbulence: {intensity: m/s, timescale: s, seed: N}`` (an Ornstein-Uhlenbeck velocity, uniform
in space, :class:`~torchagent.field.Turbulence`).

What is read is flat: a :class:`FlowConfig` holds the parts (every ``sum`` opened, uniform parts
among them) and the turbulences; each :class:`PartConfig` keeps its numbers in one tuple in the
order of :data:`LAYOUT`, which the torch step (:mod:`torchagent.field`) and the C step read alike.
"""
from __future__ import annotations

import hashlib
import zipfile
from dataclasses import dataclass, field as dc_field
from pathlib import Path

import numpy as np

from .reading import ConfigError, Section, array_of

KINDS = ("uniform", "shear", "vortex", "jet", "grid", "sum")
# Each part kind's numbers, in order: (name, count). A grid's are its box, its values apart.
LAYOUT = {
    "uniform": (("velocity", 3),),
    "shear": (("velocity", 3), ("gradient", 9)),
    "vortex": (("center", 3), ("axis", 3), ("circulation", 1), ("core_radius", 1)),
    "jet": (("origin", 3), ("direction", 3), ("speed", 1), ("width", 1)),
    "grid": (("origin", 3), ("spacing", 3), ("shape", 3)),
}
NUMBERS = 16  # numbers a part holds at most (the C step's row)
PART_CODES = {"shear": 1, "vortex": 2, "jet": 3, "grid": 4}  # the C step's numbering (uniform parts never reach it)
MIN_LENGTH = 1e-6  # m: a vortex's core radius or a jet's width at least (1 / r^2 stays finite)
MIN_TIMESCALE = 0.01  # s: a turbulence's correlation time at least (it is sampled 16 times per timescale)
TRACE_TOLERANCE = 1e-9  # |trace G| allowed, relative to the largest |G_ij| (a shear must be divergence-free)

Schedule = tuple[tuple[float, float], ...]  # (t, scale) points


@dataclass(frozen=True)
class TurbulenceConfig:
    """An Ornstein-Uhlenbeck fluctuation of the velocity, uniform in space: each component has
    standard deviation ``intensity`` (m/s) and correlation time ``timescale`` (s); ``seed`` its
    own random stream."""

    intensity: float
    timescale: float
    seed: int


@dataclass(frozen=True)
class GridValues:
    """A grid field's velocities ``values: [nx, ny, nz, 3]`` (m/s) at ``origin + (i, j, k) * spacing``,
    with the file they came from; compared by their checksum alone (one grid is one field however
    a scene names its file)."""

    file: str = dc_field(compare=False)
    values: np.ndarray = dc_field(compare=False, repr=False)
    checksum: str = ""


@dataclass(frozen=True)
class PartConfig:
    """One part of a field: ``kind`` (not ``sum``), its ``numbers`` in :data:`LAYOUT` order, the
    schedules that scale it (its own and every enclosing sum's; their product), a grid's values."""

    kind: str
    numbers: tuple[float, ...]
    schedules: tuple[Schedule, ...] = ()
    grid: GridValues | None = None

    def value(self, name: str) -> np.ndarray:
        """The named numbers of :data:`LAYOUT` (``part.value("center")``)."""
        i = 0
        for n, count in LAYOUT[self.kind]:
            if n == name:
                return np.asarray(self.numbers[i:i + count], dtype=np.float64)
            i += count
        raise KeyError(f"a {self.kind} part has no {name!r}")


@dataclass(frozen=True)
class FlowConfig:
    """The spatial parts of a ``water.current`` and its turbulences (both may be empty)."""

    parts: tuple[PartConfig, ...] = ()
    turbulence: tuple[TurbulenceConfig, ...] = ()

    @property
    def empty(self) -> bool:
        return not self.parts and not self.turbulence

    def describe(self) -> str:
        """The flow in one line, every number kept (``"none"`` when empty): two flows are the same
        exactly when their descriptions are."""
        if self.empty:
            return "none"
        parts = [f"{p.kind} {list(p.numbers)}" + (f" grid {p.grid.checksum}" if p.grid else "")
                 + "".join(f" x schedule {list(s)}" for s in p.schedules) for p in self.parts]
        turb = [f"turbulence {t.intensity} m/s {t.timescale} s seed {t.seed}" for t in self.turbulence]
        return " + ".join(parts + turb)


def is_field(raw) -> bool:
    """A ``water.current`` value that is a field mapping (``{field: ...}``), not a vector or schedule."""
    return isinstance(raw, dict)


def read_field(raw: dict, source: str, key: str, base_dir: Path | None = None) -> FlowConfig:
    """A field mapping (see the module) -> :class:`FlowConfig`; every problem a one-line
    ConfigError naming ``source`` and the key (``water.current.parts[1].core_radius``); a grid's
    relative file is read relative to ``base_dir`` (the scene's folder; None: the working one)."""
    parts, turbulence = [], []
    _read(raw, source, key, (), parts, turbulence, base_dir)
    return FlowConfig(tuple(parts), tuple(turbulence))


def _read(raw, source: str, key: str, schedules: tuple, parts: list, turbulence: list, base_dir=None) -> None:
    sec = Section(raw, source, key, base_dir)
    kind = sec.choice("field", None, KINDS) if sec.has("field") else sec.fail("field", f"is required (one of {', '.join(KINDS)})")
    own = _schedule(sec) if sec.has("schedule") else None
    scheds = schedules + ((own,) if own is not None else ())
    if sec.has("turbulence"):
        turbulence.append(_turbulence(sec.section("turbulence")))
    if kind == "sum":
        items = sec.raw("parts")
        if not isinstance(items, list) or not items:
            sec.fail("parts", "must be a non-empty list of fields")
        for n, item in enumerate(items):
            if not isinstance(item, dict):
                raise ConfigError(source, f"{sec.key('parts')}[{n}]", "must be a field mapping ({field: ...})")
            _read(item, source, f"{sec.key('parts')}[{n}]", scheds, parts, turbulence, base_dir)
    elif kind == "grid":
        parts.append(_grid(sec, scheds))
    else:
        parts.append(PartConfig(kind, READERS[kind](sec), scheds))
    sec.used.update({"schedule", "turbulence"})  # known to every kind: an unknown key's message lists them
    sec.finish()


def _schedule(sec: Section) -> Schedule:
    raw = sec.raw("schedule")
    if not isinstance(raw, list) or not raw:
        sec.fail("schedule", "must be a non-empty list of {t, scale}")
    points = []
    for n, item in enumerate(raw):
        s = Section(item, sec.source, f"{sec.key('schedule')}[{n}]")
        points.append((s.number("t", lo=0.0), s.number("scale", lo=-1e3, hi=1e3)))
        s.finish()
    if any(b[0] <= a[0] for a, b in zip(points, points[1:])):
        sec.fail("schedule", "times must increase")
    return tuple(points)


def _turbulence(sec: Section) -> TurbulenceConfig:
    t = TurbulenceConfig(sec.number("intensity", lo=0.0, hi=10.0), sec.number("timescale", lo=MIN_TIMESCALE, hi=1e6),
                         sec.integer("seed", 0, lo=0, hi=2**63 - 1))
    sec.finish()
    return t


def _unit(sec: Section, name: str) -> np.ndarray:
    v = sec.array(name, (3,))
    big = float(np.abs(v).max())
    if big < 1e-12:
        sec.fail(name, "must not be zero (it gives a direction)")
    v = v / big  # then no square overflows
    return v / float(np.linalg.norm(v))


def _uniform(sec: Section) -> tuple:
    return tuple(sec.array("velocity", (3,)).tolist())


def _shear(sec: Section) -> tuple:
    v0 = sec.array("velocity", (3,), [0.0, 0.0, 0.0])
    G = sec.array("gradient", (3, 3))
    if abs(float(np.trace(G))) > TRACE_TOLERANCE * max(1.0, float(np.abs(G).max())):
        sec.fail("gradient", f"must have trace 0 (a divergence-free flow), got {float(np.trace(G)):g} 1/s")
    return tuple(v0.tolist() + G.reshape(-1).tolist())


def _vortex(sec: Section) -> tuple:
    c, a = sec.array("center", (3,)), _unit(sec, "axis")
    gamma = sec.number("circulation", lo=-100.0, hi=100.0)
    r = sec.number("core_radius", lo=MIN_LENGTH, hi=1e4)
    return tuple(c.tolist() + a.tolist() + [gamma, r])


def _jet(sec: Section) -> tuple:
    o, d = sec.array("origin", (3,)), _unit(sec, "direction")
    return tuple(o.tolist() + d.tolist() + [sec.number("speed", lo=-100.0, hi=100.0),
                                            sec.number("width", lo=MIN_LENGTH, hi=1e4)])


READERS = {"uniform": _uniform, "shear": _shear, "vortex": _vortex, "jet": _jet}


def _grid(sec: Section, schedules: tuple) -> PartConfig:
    raw = sec.raw("file")
    if not isinstance(raw, str) or not raw:
        sec.fail("file", "must be the path of a .vti or .npz grid file")
    path = Path(raw)
    if not path.is_absolute():
        path = (sec.base_dir if sec.base_dir is not None else Path(".")) / path  # relative to the scene file
    origin, spacing, values = load_grid(path, sec.source, sec.key("file"))
    numbers = tuple(origin.tolist() + spacing.tolist() + [float(n) for n in values.shape[:3]])
    digest = hashlib.sha256(np.ascontiguousarray(values, np.float64).tobytes() + np.asarray(numbers).tobytes()).hexdigest()[:16]
    return PartConfig("grid", numbers, schedules, GridValues(str(path), values, digest))


def load_grid(path: Path, source: str, key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(origin [3], spacing [3], velocities [nx, ny, nz, 3])`` of a grid file: VTK image data
    (``.vti``, read with pyvista: its point vector array named ``velocity``, else its only
    3-component point array) or an ``.npz`` with ``origin``, ``spacing`` and ``velocity``
    ``[nx, ny, nz, 3]``. At least 2 points along every axis, a positive spacing, finite values."""
    def bad(problem: str):
        raise ConfigError(source, key, f"{path}: {problem}")

    if not path.is_file():
        bad("no such file")
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as f:
                data = {k: np.asarray(f[k], dtype=np.float64) for k in ("origin", "spacing", "velocity") if k in f}
        except (OSError, ValueError, zipfile.BadZipFile) as err:
            bad(f"not an .npz grid ({type(err).__name__})")
        missing = [k for k in ("origin", "spacing", "velocity") if k not in data]
        if missing:
            bad(f"not a grid: no {', '.join(missing)} array (an .npz grid holds origin, spacing, velocity)")
        origin, spacing, values = data["origin"], data["spacing"], data["velocity"]
        if origin.shape != (3,) or spacing.shape != (3,):
            bad("not a grid: origin and spacing must have 3 numbers each")
    elif path.suffix == ".vti":
        origin, spacing, values = _read_vti(path, bad)
    else:
        bad("a grid file must be .vti (VTK image data) or .npz")
    if values.ndim != 4 or values.shape[3] != 3:
        bad(f"not a vector grid: velocity must be [nx, ny, nz, 3], got shape {list(values.shape)}")
    if min(values.shape[:3]) < 2:
        bad(f"a grid needs at least 2 points along every axis, got {list(values.shape[:3])}")
    if not (np.all(np.isfinite(origin)) and np.all(np.isfinite(spacing)) and np.all(spacing > 0)):
        bad("the spacing must be positive and origin and spacing finite")
    if not np.all(np.isfinite(values)):
        bad(f"holds non-finite velocities ({int((~np.isfinite(values)).sum())} numbers are nan or inf)")
    return origin, spacing, np.ascontiguousarray(values)


def _read_vti(path: Path, bad):
    try:
        import pyvista as pv
    except ImportError:
        bad("reading a .vti grid needs pyvista (pip install 'torchagent[viz]'), or give an .npz grid")
    try:
        mesh = pv.read(str(path))
    except Exception as err:  # noqa: BLE001 - any reader failure is a bad file
        bad(f"not readable as VTK image data ({type(err).__name__})")
    if not isinstance(mesh, pv.ImageData):
        bad(f"not a grid: VTK image data expected, got {type(mesh).__name__}")
    arrays = {n: np.asarray(mesh.point_data[n]) for n in mesh.point_data.keys()}
    vectors = {n: a for n, a in arrays.items() if a.ndim == 2 and a.shape[1] == 3}
    if "velocity" in vectors:
        arr = vectors["velocity"]
    elif len(vectors) == 1:
        arr = next(iter(vectors.values()))
    else:
        bad("has no vector point array (name one 'velocity')" if not vectors else
            f"has several vector arrays ({', '.join(sorted(vectors))}): name the velocity 'velocity'")
    nx, ny, nz = mesh.dimensions
    values = np.asarray(arr, dtype=np.float64).reshape(nz, ny, nx, 3).transpose(2, 1, 0, 3)  # VTK: x fastest
    return np.asarray(mesh.origin, np.float64), np.asarray(mesh.spacing, np.float64), values


def with_absolute_files(data, base_dir: Path):
    """A copy of a scene's mapping whose grid fields (in ``water.current`` and ``truth.current``)
    name their files by absolute path, as run files keep the scene (they are read elsewhere)."""
    def walk(raw):
        if isinstance(raw, dict):
            out = {k: walk(v) for k, v in raw.items()}
            if out.get("field") == "grid" and isinstance(out.get("file"), str) and not Path(out["file"]).is_absolute():
                out["file"] = str((base_dir / out["file"]).resolve())
            return out
        return [walk(v) for v in raw] if isinstance(raw, list) else raw

    if not isinstance(data, dict):
        return data
    out = dict(data)
    for section in ("water", "truth"):
        if isinstance(out.get(section), dict) and "current" in out[section]:
            out[section] = dict(out[section], current=walk(out[section]["current"]))
    return out


def fold_uniform(flow: FlowConfig) -> tuple[np.ndarray, FlowConfig]:
    """``(velocity [3], rest)``: the sum of the unscheduled uniform parts, and the flow without
    them (what stays varies in space or time)."""
    v = np.zeros(3)
    rest = []
    for p in flow.parts:
        if p.kind == "uniform" and not p.schedules:
            v = v + np.asarray(p.numbers)
        else:
            rest.append(p)
    return v, FlowConfig(tuple(rest), flow.turbulence)


def schedule_at(schedules: tuple[Schedule, ...], t: np.ndarray) -> np.ndarray:
    """The product of the schedules at times ``t: [T]`` -> ``[T]`` (1 without any)."""
    w = np.ones_like(np.asarray(t, dtype=np.float64))
    for s in schedules:
        tt, ss = zip(*s)
        w = w * np.interp(t, tt, ss)
    return w
