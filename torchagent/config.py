"""Scenes and agent files: frozen dataclasses read from YAML and validated in this one place.

Every problem with a file is raised as :class:`ConfigError`, whose message names the file and
the key (``scenes/x.yaml: water.density: must be > 0, got -1``); the CLI prints that one line
and exits with status 2. Defaults are the paper's numbers (MODEL.md sections 5 and 7).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .shipped import DEFAULT_AGENT


class ConfigError(ValueError):
    """A bad scene, agent, strokes or run file. ``str(err)`` is one line: file, key, problem."""

    def __init__(self, source: str, key: str, problem: str):
        self.source, self.key, self.problem = str(source), key, problem
        where = f"{self.source}: {key}: " if key else f"{self.source}: "
        super().__init__(where + problem)


class MissingExtra(RuntimeError):
    """An optional part is missing: the ``viz`` extra is not installed, or no off-screen GL works."""


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class GroupConfig:
    """One actuated group: control points that swing together about ``axis`` through the CoM."""

    name: str
    axis: tuple[float, float, float]
    points: tuple[tuple[int, int, int], ...]  # (patch, i, j)


@dataclass(frozen=True)
class AgentConfig:
    """An agent file (MODEL.md section 1)."""

    source: str
    name: str
    mass: float
    axis: tuple[float, float, float]
    patches: np.ndarray  # [F, 4, 4, 3]
    groups: tuple[GroupConfig, ...]
    drag: np.ndarray  # [R, 2] (degrees in [0, 90], c_d), extended as an even function
    lift: np.ndarray  # [R, 2] (degrees in [0, 90], c_l), extended as an odd function
    amplitude_limit: float = math.pi / 2  # rad: no stroke may have |a| past it
    symmetries: tuple = ()  # torchagent.symmetry.Symmetry: maps of the body onto itself (identity left out)

    def checksum(self) -> str:
        """SHA-256 (16 hex digits) of what makes the agent swim as it does: mass, axis, control
        net, groups and the coefficient tables (not where the file lies)."""
        import hashlib

        h = hashlib.sha256()
        for arr in (np.float64(self.mass), np.asarray(self.axis, np.float64), self.patches, self.drag, self.lift):
            h.update(np.round(np.asarray(arr, np.float64), 9).tobytes())
        for g in self.groups:
            h.update(np.round(np.asarray(g.axis, np.float64), 9).tobytes())
            h.update(np.asarray(g.points, np.int64).tobytes())
        return h.hexdigest()[:16]


@dataclass(frozen=True)
class CurrentConfig:
    """Water velocity: a schedule of ``(time, velocity)`` points, linearly interpolated,
    held constant before the first and after the last point. A constant current is one point."""

    times: tuple[float, ...]
    velocities: tuple[tuple[float, float, float], ...]

    def at(self, t: np.ndarray) -> np.ndarray:
        """``t: [T]`` -> ``[T, 3]``."""
        tt = np.asarray(self.times, dtype=np.float64)
        vv = np.asarray(self.velocities, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        return np.stack([np.interp(t, tt, vv[:, c]) for c in range(3)], axis=-1)


@dataclass(frozen=True)
class WaterConfig:
    density: float = 1020.0
    current: CurrentConfig = CurrentConfig((0.0,), ((0.0, 0.0, 0.0),))
    facing_only: bool = False


@dataclass(frozen=True)
class SimConfig:
    """The ``sim`` section. These defaults are the only ones: ``rollout.SimParams`` takes its own from them."""

    dt: float = 0.0333
    steps_per_cycle: int = 60
    resolution: int = 4
    integrator: str = "heun"
    dtype: str = "float32"
    device: str = "cpu"
    backend: str = "auto"  # the step backend (torchagent/backends.py); auto: the C step where it builds


@dataclass(frozen=True)
class MGGConfig:
    """The paper's real-coded GA (MODEL.md section 5, Table 1). ``generations`` counts MGG steps;
    ``families`` disjoint parent pairs are drawn per round and evaluated in one batch; up to
    ``lookahead`` rounds whose parents are disjoint from every earlier pending round's are
    evaluated together, which gives the same search as one round at a time, bit for bit."""

    population: int = 50
    children: int = 40
    generations: int = 500
    crossover_rate: float = 0.85
    mutation_rate: float = 0.05
    alpha: float = 0.1
    families: int = 1
    lookahead: int = 8  # rounds evaluated in one batch at most, the same search exactly (controllers/ga.py)

    @property
    def rollouts(self) -> int:
        return self.population + self.generations * self.children


@dataclass(frozen=True)
class CMAESConfig:
    """CMA-ES: ``generations`` of ``population`` (lambda) candidates; ``sigma0`` the initial step
    in the unit box. The default budget (1,000 rollouts) reaches a lower penalty than the paper
    GA's 20,050 (README, ``tools/bench_optimizers.py``)."""

    population: int = 40
    generations: int = 25
    sigma0: float = 0.3

    @property
    def rollouts(self) -> int:
        return self.population * self.generations


OPTIMIZER_SECTIONS = {"mgg": MGGConfig, "cmaes": CMAESConfig}


@dataclass(frozen=True)
class OptimizerConfig:
    """``method`` picks the optimiser; each has its own section (``mgg``, ``cmaes``)."""

    method: str = "mgg"
    bounds_a: tuple[float, float] = (-math.pi / 6, math.pi / 6)
    bounds_b: tuple[float, float] = (0.2, 0.8)
    mgg: MGGConfig = MGGConfig()
    cmaes: CMAESConfig = CMAESConfig()

    @property
    def settings(self) -> MGGConfig | CMAESConfig:
        """The chosen method's section."""
        return getattr(self, self.method)


@dataclass(frozen=True)
class StartConfig:
    """Where a swim starts (MODEL.md section 7 by default: at rest at the path's start, principal
    axis along the start tangent). ``None`` fields take that default."""

    position: tuple[float, float, float] | None = None
    heading: tuple[float, float, float] | None = None  # principal-axis direction (unit)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m/s
    roll: float = 0.0  # degrees about the principal axis, after the heading is set
    spin: tuple[float, float, float] = (0.0, 0.0, 0.0)  # angular velocity, rad/s, world axes
    # an exact state, as a swim or a run file holds it (a grown library's cells start so):
    orientation: tuple[float, float, float, float] | None = None  # unit quaternion (w, x, y, z), instead of heading, roll
    momentum: tuple[float, float, float] | None = None  # kg m/s, world axes, instead of velocity
    angular_momentum: tuple[float, float, float] | None = None  # kg m^2/s, world axes, instead of spin


@dataclass(frozen=True)
class PlannerConfig:
    weights: tuple[float, float, float, float] = (0.3, 0.3, 0.1, 0.3)
    max_cycles: int = 40
    end_distance: float = 0.5  # body lengths from the path's end that count as reached
    return_band: float = 0.1  # body lengths: inside it the return-to-path direction fades to 0


@dataclass(frozen=True)
class TruthConfig:
    """How the real water and body differ from what the scene (the controllers' belief) says
    (MODEL.md section 8). ``None`` and 1.0 fields differ in nothing: an empty section swims as
    no section, bit for bit."""

    density: float | None = None  # kg/m^3, instead of water.density
    drag_scale: float = 1.0  # factor on the agent's c_d table
    lift_scale: float = 1.0  # factor on the agent's c_l table
    agent: AgentConfig | None = None  # another agent file (same number of groups)
    current: CurrentConfig | None = None  # as water.current

    @property
    def empty(self) -> bool:
        return self == TruthConfig()


@dataclass(frozen=True)
class ObservationNoiseConfig:
    """Standard deviations of the independent Gaussian noise on the state a controller is shown
    at each cycle's start (per component, world axes): ``position`` (m), ``velocity`` (m/s),
    ``heading`` (degrees: each component of a small rotation vector turning the orientation),
    ``spin`` (rad/s, the angular velocity); ``seed`` of its own random stream."""

    position: float = 0.0
    velocity: float = 0.0
    heading: float = 0.0
    spin: float = 0.0
    seed: int | None = None  # None: the scene's seed

    @property
    def empty(self) -> bool:
        return not (self.position or self.velocity or self.heading or self.spin)


@dataclass(frozen=True)
class SceneConfig:
    source: str
    text: str  # the scene as YAML, after overrides, stored in run files
    agent: AgentConfig
    water: WaterConfig
    path: np.ndarray  # [4, 3]
    sim: SimConfig
    optimizer: OptimizerConfig
    planner: PlannerConfig
    seed: int = 0
    start: StartConfig = StartConfig()
    truth: TruthConfig = TruthConfig()
    observation_noise: ObservationNoiseConfig = ObservationNoiseConfig()


def true_scene(scene: SceneConfig) -> SceneConfig:
    """The scene as the real world is (its ``truth`` applied): what a swim simulates, and what a
    controller told the truth (re-optimisation) believes. Keeps ``observation_noise``; the scene
    itself when ``truth`` is empty."""
    from dataclasses import replace

    t = scene.truth
    if t.empty:
        return scene
    agent = t.agent or scene.agent
    if t.drag_scale != 1.0 or t.lift_scale != 1.0:
        agent = replace(agent, drag=agent.drag * np.array([1.0, t.drag_scale]),
                        lift=agent.lift * np.array([1.0, t.lift_scale]))
    water = replace(scene.water, density=scene.water.density if t.density is None else t.density,
                    current=scene.water.current if t.current is None else t.current)
    return replace(scene, agent=agent, water=water, truth=TruthConfig())


INTEGRATOR_NAMES = ("euler", "heun", "rk4")
DTYPES = ("float32", "float64")
BACKEND_NAMES = ("auto", "native", "compiled", "eager")


# --------------------------------------------------------------------------- reading helpers


class _Section:
    """A mapping being read: typed getters that raise ConfigError naming file and key."""

    def __init__(self, data: Any, source: str, prefix: str = ""):
        self.source, self.prefix = source, prefix
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ConfigError(source, prefix or "(top level)", f"must be a mapping, got {_kind(data)}")
        self.data = data
        self.used: set[str] = set()

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, problem: str):
        raise ConfigError(self.source, self.key(name), problem)

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = None) -> Any:
        self.used.add(name)
        return self.data.get(name, default)

    def number(self, name: str, default: float | None = None, *, lo: float | None = None,
               hi: float | None = None, lo_open: bool = False) -> float:
        value = self.raw(name, default)
        if value is None:
            self.fail(name, "is required")
        return _number(value, self.source, self.key(name), lo=lo, hi=hi, lo_open=lo_open)

    def integer(self, name: str, default: int, *, lo: int | None = None, hi: int | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(name, f"must be an integer, got {_kind(value)}")
        if lo is not None and value < lo:
            self.fail(name, f"must be >= {lo}, got {value}")
        if hi is not None and value > hi:
            self.fail(name, f"must be <= {hi}, got {value}")
        return int(value)

    def boolean(self, name: str, default: bool) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            self.fail(name, f"must be true or false, got {_kind(value)}")
        return value

    def choice(self, name: str, default: str, choices: tuple[str, ...]) -> str:
        value = self.raw(name, default)
        if value not in choices:
            self.fail(name, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def array(self, name: str, shape: tuple[int | None, ...], default: Any = None) -> np.ndarray:
        value = self.raw(name, default)
        if value is None:
            self.fail(name, "is required")
        return _array(value, shape, self.source, self.key(name))

    def section(self, name: str) -> "_Section":
        return _Section(self.raw(name, {}), self.source, self.key(name))

    def finish(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            self.fail(str(unknown[0]), f"unknown key (known: {', '.join(sorted(self.used))})")


def _kind(value: Any) -> str:
    return f"{type(value).__name__} {value!r}" if not isinstance(value, (dict, list)) else type(value).__name__


def _number(value: Any, source: str, key: str, *, lo=None, hi=None, lo_open=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(source, key, f"must be a number, got {_kind(value)}")
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(source, key, f"must be finite, got {value}")
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise ConfigError(source, key, f"must be {'>' if lo_open else '>='} {lo:g}, got {value:g}")
    if hi is not None and value > hi:
        raise ConfigError(source, key, f"must be <= {hi:g}, got {value:g}")
    return value


def _array(value: Any, shape: tuple[int | None, ...], source: str, key: str) -> np.ndarray:
    """A nested list of finite numbers of the given shape (None: any length)."""
    want = "x".join("N" if s is None else str(s) for s in shape)
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ConfigError(source, key, f"must be a {want} list of numbers") from None
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise ConfigError(source, key, f"must be a {want} list of numbers, got shape {list(arr.shape)}")
    if isinstance(value, bool) or _has_bool(value):
        raise ConfigError(source, key, "must hold numbers, not true/false")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(source, key, "must hold finite numbers (no nan or inf)")
    return arr


def _has_bool(value: Any) -> bool:
    if isinstance(value, bool):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_bool(v) for v in value)
    return False


def _read_yaml(path: Path, what: str) -> Any:
    if not path.is_file():
        raise ConfigError(path, "", f"{what} file not found")
    try:
        return yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(path, "", f"not valid YAML{where}: {getattr(err, 'problem', err)}") from None


# --------------------------------------------------------------------------- agent files


def load_agent(path: str | Path) -> AgentConfig:
    """Read and validate an agent file."""
    path = Path(path)
    return parse_agent(_read_yaml(path, "agent"), str(path))


def parse_agent(data: Any, source: str, prefix: str = "") -> AgentConfig:
    sec = _Section(data, source, prefix)
    name = str(sec.raw("name", "agent"))
    mass = sec.number("mass", 100.0, lo=0.0, lo_open=True)
    axis = _unit(sec.array("axis", (3,), [0.0, 0.0, 1.0]), sec, "axis")
    patches = sec.array("patches", (None, 4, 4, 3))
    if len(patches) == 0:
        sec.fail("patches", "needs at least one patch")
    groups = []
    raw_groups = sec.raw("groups", [])
    if not isinstance(raw_groups, list) or not raw_groups:
        sec.fail("groups", "must be a non-empty list of actuated groups")
    for g, item in enumerate(raw_groups):
        gs = _Section(item, source, sec.key(f"groups[{g}]"))
        gaxis = _unit(gs.array("axis", (3,)), gs, "axis")
        pts = gs.raw("points")
        if not isinstance(pts, list) or not pts:
            gs.fail("points", "must be a non-empty list of [patch, i, j]")
        triples = []
        for p in pts:
            if (not isinstance(p, list) or len(p) != 3
                    or not all(isinstance(v, int) and not isinstance(v, bool) for v in p)):
                gs.fail("points", f"each point must be [patch, i, j] of integers, got {p!r}")
            f, i, j = p
            if not (0 <= f < len(patches) and 0 <= i < 4 and 0 <= j < 4):
                gs.fail("points", f"[{f}, {i}, {j}] is out of range ({len(patches)} patches, i and j in 0..3)")
            triples.append((f, i, j))
        groups.append(GroupConfig(str(gs.raw("name", f"group{g}")), tuple(float(v) for v in gaxis), tuple(triples)))
        gs.finish()
    drag = _table(sec, "drag", DEFAULT_DRAG, even=True)
    lift = _table(sec, "lift", DEFAULT_LIFT, even=False)
    limit = sec.number("amplitude_limit", DEFAULT_AMPLITUDE_LIMIT, lo=0.0, lo_open=True, hi=math.pi)
    symmetries = _symmetries(sec, patches, groups, axis)
    sec.finish()
    return AgentConfig(source, name, mass, tuple(float(v) for v in axis), patches, tuple(groups), drag, lift, limit,
                       symmetries)


def _symmetries(sec: _Section, patches: np.ndarray, groups: list, axis: np.ndarray) -> tuple:
    """``symmetries``: a list of 3x3 orthogonal body-frame matrices that map the control net and
    its groups onto themselves (see :mod:`torchagent.symmetry`)."""
    from .symmetry import find_symmetry

    raw = sec.raw("symmetries", [])
    if not isinstance(raw, list):
        sec.fail("symmetries", "must be a list of 3x3 matrices")
    out = []
    for n, item in enumerate(raw):
        key = f"symmetries[{n}]"
        T = _array(item, (3, 3), sec.source, sec.key(key))
        try:
            out.append(find_symmetry(T, patches, groups, axis))
        except ValueError as err:
            sec.fail(key, str(err))
    return tuple(out)


def _unit(vec: np.ndarray, sec: _Section, name: str) -> np.ndarray:
    n = float(np.linalg.norm(vec))
    if n < 1e-12:
        sec.fail(name, "must be a non-zero vector")
    return vec / n


def _table(sec: _Section, name: str, default: list, *, even: bool) -> np.ndarray:
    """A coefficient table: rows ``[theta_degrees, value]`` from 0 to 90 degrees (MODEL.md section 4)."""
    tab = sec.array(name, (None, 2), default)
    deg = tab[:, 0]
    if len(tab) < 2 or deg[0] != 0.0 or deg[-1] != 90.0 or np.any(np.diff(deg) <= 0):
        sec.fail(name, "angles must increase from 0 to 90 degrees")
    if not even and (tab[0, 1] != 0.0 or tab[-1, 1] != 0.0):
        sec.fail(name, "c_l must be 0 at 0 degrees (it is odd) and at 90 degrees (no lift face-on)")
    if even and np.any(tab[:, 1] < 0):
        sec.fail(name, "c_d must be >= 0")
    return tab


# c_d = 0.05 + 2 sin^2(theta), tabulated every 5 degrees; c_l peaks at 1.8 at 15 degrees.
DEFAULT_DRAG = [[float(d), round(0.05 + 2.0 * math.sin(math.radians(d)) ** 2, 6)] for d in range(0, 91, 5)]
DEFAULT_LIFT = [[0.0, 0.0], [15.0, 1.8], [90.0, 0.0]]
# Past a quarter turn a group swings its control points through the body (MODEL.md section 2).
DEFAULT_AMPLITUDE_LIMIT = math.pi / 2


# --------------------------------------------------------------------------- scenes


def load_scene(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> SceneConfig:
    """Read a scene file, apply ``key=value`` overrides (values in YAML syntax), validate."""
    path = Path(path)
    data = _read_yaml(path, "scene")
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, "", "a scene must be a mapping")
    for item in overrides:
        apply_override(data, item, str(path))
    return parse_scene(data, str(path), base_dir=path.parent)


def apply_override(data: dict, item: str, source: str) -> None:
    """Set ``a.b.c=value`` in a nested mapping, the value parsed as YAML."""
    if "=" not in item:
        raise ConfigError(source, item, "an override must look like key=value (e.g. water.density=1000)")
    key, text = item.split("=", 1)
    key = key.strip()
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        raise ConfigError(source, key, f"override value {text!r} is not valid YAML") from None
    node = data
    parts = key.split(".")
    for i, part in enumerate(parts[:-1]):
        nxt = node.get(part)
        if nxt is None:
            nxt = node[part] = {}
        if not isinstance(nxt, dict):
            raise ConfigError(source, ".".join(parts[: i + 1]), "is not a section, cannot set a key inside it")
        node = nxt
    node[parts[-1]] = value


def parse_scene(data: dict, source: str, base_dir: Path | str = ".") -> SceneConfig:
    base_dir = Path(base_dir)
    top = _Section(data, source)
    text = yaml.safe_dump(data, sort_keys=False)

    agent = _agent_ref(top.raw("agent", str(DEFAULT_AGENT)), source, "agent", base_dir)

    ws = top.section("water")
    water = WaterConfig(
        density=ws.number("density", 1020.0, lo=0.0, lo_open=True, hi=1e5),
        current=_current(ws),
        facing_only=ws.boolean("facing_only", False),
    )
    ws.finish()

    ps = top.section("path")
    path = ps.array("control_points", (4, 3))
    if np.linalg.norm(path[3] - path[0]) + np.linalg.norm(path[1] - path[0]) < 1e-9:
        ps.fail("control_points", "the path has no length")
    ps.finish()

    ss = top.section("sim")
    sim = SimConfig(
        dt=ss.number("dt", 0.0333, lo=0.0, lo_open=True, hi=1.0),
        steps_per_cycle=ss.integer("steps_per_cycle", 60, lo=2, hi=100000),
        resolution=ss.integer("resolution", 4, lo=1, hi=64),
        integrator=ss.choice("integrator", "heun", INTEGRATOR_NAMES),
        dtype=ss.choice("dtype", "float32", DTYPES),
        device=str(ss.raw("device", "cpu")),
        backend=ss.choice("backend", "auto", BACKEND_NAMES),
    )
    ss.finish()

    optimizer = _optimizer(top.section("optimizer"))
    if max(abs(a) for a in optimizer.bounds_a) > agent.amplitude_limit:
        raise ConfigError(source, "optimizer.bounds.a", f"must lie within +-{agent.amplitude_limit:g} rad (the "
                          f"agent's amplitude_limit), got {list(optimizer.bounds_a)}")

    pl = top.section("planner")
    weights = pl.array("weights", (4,), [0.3, 0.3, 0.1, 0.3])
    if np.any(weights < 0) or weights.sum() <= 0:
        pl.fail("weights", "must be >= 0 and not all zero")
    planner = PlannerConfig(
        weights=tuple(float(w) for w in weights),
        max_cycles=pl.integer("max_cycles", 40, lo=1, hi=100000),
        end_distance=pl.number("end_distance", 0.5, lo=0.0, lo_open=True),
        return_band=pl.number("return_band", 0.1, lo=0.0),
    )
    pl.finish()

    start = _start(top.section("start"))
    seed = top.integer("seed", 0, lo=0, hi=2**63 - 1)
    truth = _truth(top.section("truth"), agent, base_dir)
    noise = _observation_noise(top.section("observation_noise"))
    top.finish()
    return SceneConfig(source, text, agent, water, path, sim, optimizer, planner, seed, start, truth, noise)


def _agent_ref(raw: Any, source: str, key: str, base_dir: Path) -> AgentConfig:
    """An agent given as a file path (relative to the scene) or inline."""
    if isinstance(raw, str):
        agent_path = Path(raw) if Path(raw).is_absolute() else base_dir / raw
        if not agent_path.is_file():
            raise ConfigError(source, key, f"agent file {agent_path} not found")
        return load_agent(agent_path)
    if isinstance(raw, dict):
        return parse_agent(raw, source, key)
    raise ConfigError(source, key, "must be a path to an agent file or an inline mapping")


def _truth(ts: _Section, agent: AgentConfig, base_dir: Path) -> TruthConfig:
    """The ``truth`` section (TruthConfig)."""
    density = ts.number("density", lo=0.0, lo_open=True, hi=1e5) if ts.has("density") else None
    drag = ts.number("drag_scale", 1.0, lo=0.0, lo_open=True, hi=100.0)
    lift = ts.number("lift_scale", 1.0, lo=0.0, hi=100.0)
    true_agent = None
    if ts.has("agent"):
        true_agent = _agent_ref(ts.raw("agent"), ts.source, ts.key("agent"), base_dir)
        if len(true_agent.groups) != len(agent.groups):
            ts.fail("agent", f"has {len(true_agent.groups)} groups, the scene's agent {len(agent.groups)}: "
                             "the same strokes must drive both")
    current = _current(ts) if ts.has("current") else None
    ts.finish()
    return TruthConfig(density, drag, lift, true_agent, current)


def _observation_noise(ns: _Section) -> ObservationNoiseConfig:
    """The ``observation_noise`` section (ObservationNoiseConfig)."""
    cfg = ObservationNoiseConfig(
        position=ns.number("position", 0.0, lo=0.0, hi=10.0),
        velocity=ns.number("velocity", 0.0, lo=0.0, hi=10.0),
        heading=ns.number("heading", 0.0, lo=0.0, hi=30.0),  # past that a rotation vector wraps round
        spin=ns.number("spin", 0.0, lo=0.0, hi=10.0),
        seed=ns.integer("seed", 0, lo=0, hi=2**63 - 1) if ns.has("seed") else None,
    )
    ns.finish()
    return cfg


def _start(st: _Section) -> StartConfig:
    for exact, instead in (("orientation", "heading"), ("orientation", "roll"), ("momentum", "velocity"),
                           ("angular_momentum", "spin")):
        if st.has(exact) and st.has(instead):
            st.fail(exact, f"sets what {st.key(instead)} sets: give one of them")
    position = tuple(st.array("position", (3,))) if st.has("position") else None
    heading = tuple(_unit(st.array("heading", (3,)), st, "heading")) if st.has("heading") else None
    velocity = tuple(st.array("velocity", (3,), [0.0, 0.0, 0.0]))
    roll = st.number("roll", 0.0, lo=-360.0, hi=360.0)
    spin = tuple(st.array("spin", (3,), [0.0, 0.0, 0.0]))
    exact = {key: tuple(float(v) for v in st.array(key, (n,))) if st.has(key) else None
             for key, n in (("orientation", 4), ("momentum", 3), ("angular_momentum", 3))}
    q = exact["orientation"]
    if q is not None and abs(float(np.linalg.norm(q)) - 1.0) > 1e-6:  # kept as given, bit for bit: not normalised
        st.fail("orientation", f"must be a unit quaternion [w, x, y, z], got norm {float(np.linalg.norm(q)):.6g}")
    st.finish()
    return StartConfig(position, heading, velocity, roll, spin, **exact)


def _current(ws: _Section) -> CurrentConfig:
    raw = ws.raw("current", [0.0, 0.0, 0.0])
    key = ws.key("current")
    if isinstance(raw, list) and raw and isinstance(raw[0], dict):
        times, vels = [], []
        for n, item in enumerate(raw):
            s = _Section(item, ws.source, f"{key}[{n}]")
            times.append(s.number("t", lo=0.0))
            vels.append(tuple(s.array("velocity", (3,))))
            s.finish()
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ConfigError(ws.source, key, "schedule times must increase")
        return CurrentConfig(tuple(times), tuple(vels))
    vel = _array(raw, (3,), ws.source, key)
    return CurrentConfig((0.0,), (tuple(vel),))


_MOVED_TO_MGG = ("population", "children", "generations", "crossover_rate", "mutation_rate", "alpha", "families",
                 "lookahead")


def _optimizer(os_: _Section) -> OptimizerConfig:
    d = OptimizerConfig()
    for name in _MOVED_TO_MGG:
        if os_.has(name):
            os_.fail(name, f"belongs to a method's own section now: optimizer.mgg.{name} "
                           f"(or optimizer.cmaes.population / generations)")
    bounds = os_.section("bounds")
    ba = bounds.array("a", (2,), list(d.bounds_a))
    bb = bounds.array("b", (2,), list(d.bounds_b))
    if not ba[0] < ba[1]:
        bounds.fail("a", f"needs low < high, got {ba.tolist()}")
    if not (0.0 < bb[0] < bb[1] < 1.0):
        bounds.fail("b", f"needs 0 < low < high < 1 (eq. 2 needs 0 < b < 1), got {bb.tolist()}")
    bounds.finish()
    cfg = OptimizerConfig(
        method=os_.choice("method", d.method, tuple(OPTIMIZER_SECTIONS)),
        bounds_a=(float(ba[0]), float(ba[1])),
        bounds_b=(float(bb[0]), float(bb[1])),
        mgg=_mgg(os_.section("mgg")),
        cmaes=_cmaes(os_.section("cmaes")),
    )
    os_.finish()
    return cfg


def _mgg(ms: _Section) -> MGGConfig:
    d = MGGConfig()
    population = ms.integer("population", d.population, lo=2)
    families = ms.integer("families", d.families, lo=1)
    if 2 * families > population:
        ms.fail("families", f"each family takes two parents: needs 2 * families <= population ({population}), got {families}")
    cfg = MGGConfig(
        population=population,
        children=ms.integer("children", d.children, lo=1),
        generations=ms.integer("generations", d.generations, lo=1),
        crossover_rate=ms.number("crossover_rate", d.crossover_rate, lo=0.0, hi=1.0),
        mutation_rate=ms.number("mutation_rate", d.mutation_rate, lo=0.0, hi=1.0),
        alpha=ms.number("alpha", d.alpha, lo=0.0, hi=10.0),
        families=families,
        lookahead=ms.integer("lookahead", d.lookahead, lo=1, hi=64),
    )
    ms.finish()
    return cfg


def _cmaes(cs: _Section) -> CMAESConfig:
    d = CMAESConfig()
    cfg = CMAESConfig(
        population=cs.integer("population", d.population, lo=4),
        generations=cs.integer("generations", d.generations, lo=1),
        sigma0=cs.number("sigma0", d.sigma0, lo=0.0, lo_open=True, hi=1.0),
    )
    cs.finish()
    return cfg


# --------------------------------------------------------------------------- strokes files


def load_strokes(path: str | Path, groups: int, *, amplitude_limit: float = DEFAULT_AMPLITUDE_LIMIT) -> np.ndarray:
    """A strokes file ``strokes: [[[a1, b1], ..., [aK, bK]], ...]`` -> ``[C, K, 2]``; every
    ``|a|`` at most ``amplitude_limit`` (rad, the agent's), every ``b`` in (0, 1)."""
    path = Path(path)
    data = _read_yaml(path, "strokes")
    sec = _Section(data, str(path))
    arr = sec.array("strokes", (None, groups, 2))
    if len(arr) == 0:
        sec.fail("strokes", "needs at least one cycle")
    bad = np.argwhere((arr[..., 1] <= 0) | (arr[..., 1] >= 1))
    if len(bad):
        c, k = bad[0]
        sec.fail("strokes", f"cycle {c}, group {k}: b must lie in (0, 1) (eq. 2), got {arr[c, k, 1]:g}")
    past = first_past_limit(arr, amplitude_limit)
    if past:
        c, k = past
        sec.fail("strokes", f"cycle {c}, group {k}: |a| must be <= {amplitude_limit:g} rad (the agent's "
                            f"amplitude_limit), got {arr[c, k, 0]:g}")
    sec.finish()
    return arr


def first_past_limit(strokes: np.ndarray, limit: float) -> tuple[int, int] | None:
    """``strokes: [C, K, 2]``: ``(cycle, group)`` of the first ``|a| > limit``, or None."""
    bad = np.argwhere(np.abs(strokes[..., 0]) > limit)
    return (int(bad[0][0]), int(bad[0][1])) if len(bad) else None


# --------------------------------------------------------------------------- environment


def env_seconds(name: str, default: float) -> float:
    """A time limit in seconds from the environment variable ``name`` (``default`` if unset);
    anything but a finite number > 0 is a ConfigError naming the variable."""
    import os

    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(f"${name}", "", f"must be a number of seconds > 0, got {text!r}")
    return value
