"""Scenes and agent files: frozen dataclasses read from YAML and validated in this one place.

Each setting's default and bounds are written once, on its dataclass field
(:func:`~torchagent.reading.setting`); :func:`~torchagent.reading.parse_section` reads a section
by them, and the few readers by hand below (an agent, the current, the path, the bounds) say what
a field's type cannot. Every problem with a file is raised as :class:`ConfigError`, whose message
names the file and the key (``scenes/x.yaml: water.density: must be > 0, got -1``); the CLI prints
that one line and exits with status 2. Defaults are the paper's numbers (MODEL.md sections 5 and 7).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from .backends import BACKEND_NAMES
from .flowconfig import FlowConfig, fold_uniform, is_field, read_field, with_absolute_files
from .integrators import INTEGRATORS
from .reading import (ConfigError, Section, apply_override, array_of, default_of, parse_section, read_mapping,
                      read_setting, read_yaml, setting)
from .shipped import DEFAULT_AGENT


class MissingExtra(RuntimeError):
    """An optional part is missing: the ``viz`` extra is not installed, or no off-screen GL works."""


DTYPES = {"float32": torch.float32, "float64": torch.float64}  # sim.dtype: the names and their torch dtypes
# Past a quarter turn a group swings its control points through the body (MODEL.md section 2).
DEFAULT_AMPLITUDE_LIMIT = math.pi / 2


# --------------------------------------------------------------------------- readers a type cannot say


def _current(sec: Section, name: str, default: "CurrentConfig | None" = None) -> "CurrentConfig":
    """``water.current`` (or ``truth.current``): a velocity ``[3]``, a schedule of ``{t, velocity}``,
    or a field mapping (:func:`torchagent.flowconfig.read_field`)."""
    raw = sec.raw(name, None if default is None else list(default.velocities[0]))
    key = sec.key(name)
    if is_field(raw):
        vel, flow = fold_uniform(read_field(raw, sec.source, key, sec.base_dir))
        return CurrentConfig((0.0,), (tuple(vel.tolist()),), flow)
    if isinstance(raw, list) and raw and isinstance(raw[0], dict):
        times, vels = [], []
        for n, item in enumerate(raw):
            s = Section(item, sec.source, f"{key}[{n}]")
            times.append(s.number("t", lo=0.0))
            vels.append(tuple(s.array("velocity", (3,))))
            s.finish()
        if any(b <= a for a, b in zip(times, times[1:])):
            raise ConfigError(sec.source, key, "schedule times must increase")
        return CurrentConfig(tuple(times), tuple(vels))
    vel = array_of(raw, (3,), sec.source, key)
    return CurrentConfig((0.0,), (tuple(vel),))


def _vector(sec: Section, name: str, default: tuple | None) -> tuple:
    """A 3-vector kept as the numpy scalars it is read as (as a start section always was)."""
    return tuple(sec.array(name, (3,), None if default is None else list(default)))


def _direction(sec: Section, name: str, default: tuple | None) -> tuple:
    """A non-zero 3-vector, scaled to unit length."""
    return tuple(_unit(sec.array(name, (3,), default), sec, name))


def _unit(vec: np.ndarray, sec: Section, name: str) -> np.ndarray:
    n = float(np.linalg.norm(vec))
    if n < 1e-12:
        sec.fail(name, "must be a non-zero vector")
    return vec / n


def _weights_problem(weights: tuple, earlier: dict) -> str:
    w = np.asarray(weights)
    return "must be >= 0 and not all zero" if np.any(w < 0) or w.sum() <= 0 else ""


def _terminal_problem(weights: tuple, earlier: dict) -> str:
    return "must be two weights >= 0 (distance, heading)" if len(weights) != 2 or min(weights) < 0 else ""


MAX_HORIZON = 8  # cycles a search may look ahead: each costs a cycle's rollouts per candidate


def _families_problem(families: int, earlier: dict) -> str:
    population = earlier["population"]
    return (f"each family takes two parents: needs 2 * families <= population ({population}), got {families}"
            if 2 * families > population else "")


def _quaternion_problem(q: tuple | None, earlier: dict) -> str:
    norm = float(np.linalg.norm(q)) if q is not None else 1.0
    return f"must be a unit quaternion [w, x, y, z], got norm {norm:.6g}" if abs(norm - 1.0) > 1e-6 else ""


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
    amplitude_limit: float = setting(DEFAULT_AMPLITUDE_LIMIT, lo=0.0, lo_open=True, hi=math.pi)  # rad: no stroke
    # may have |a| past it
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
    held constant before the first and after the last point. A constant current is one point.
    ``flow``: what varies in space (a field's parts) or is scheduled by part, and turbulence
    (:mod:`torchagent.flowconfig`), added to it; empty for a vector or a schedule."""

    times: tuple[float, ...]
    velocities: tuple[tuple[float, float, float], ...]
    flow: FlowConfig = FlowConfig()

    def at(self, t: np.ndarray) -> np.ndarray:
        """``t: [T]`` -> ``[T, 3]``."""
        tt = np.asarray(self.times, dtype=np.float64)
        vv = np.asarray(self.velocities, dtype=np.float64)
        t = np.asarray(t, dtype=np.float64)
        return np.stack([np.interp(t, tt, vv[:, c]) for c in range(3)], axis=-1)


@dataclass(frozen=True)
class WaterConfig:
    density: float = setting(1020.0, lo=0.0, lo_open=True, hi=1e5)  # kg/m^3
    current: CurrentConfig = setting(CurrentConfig((0.0,), ((0.0, 0.0, 0.0),)), read=_current)
    facing_only: bool = False


@dataclass(frozen=True)
class SimConfig:
    """The ``sim`` section. These defaults are the only ones: ``rollout.SimParams`` takes its own from them."""

    dt: float = setting(0.0333, lo=0.0, lo_open=True, hi=1.0)  # s
    steps_per_cycle: int = setting(60, lo=2, hi=100000)
    resolution: int = setting(4, lo=1, hi=64)
    integrator: str = setting("heun", choices=INTEGRATORS)
    dtype: str = setting("float32", choices=DTYPES)
    device: str = "cpu"
    backend: str = setting("auto", choices=BACKEND_NAMES)  # the step (torchagent/backends.py); auto: the C step where it builds


@dataclass(frozen=True)
class MGGConfig:
    """The paper's real-coded GA (MODEL.md section 5, Table 1). ``generations`` counts MGG steps;
    ``families`` disjoint parent pairs are drawn per round and evaluated in one batch; up to
    ``lookahead`` rounds whose parents are disjoint from every earlier pending round's are
    evaluated together, which gives the same search as one round at a time, bit for bit."""

    population: int = setting(50, lo=2)
    children: int = setting(40, lo=1)
    generations: int = setting(500, lo=1)
    crossover_rate: float = setting(0.85, lo=0.0, hi=1.0)
    mutation_rate: float = setting(0.05, lo=0.0, hi=1.0)
    alpha: float = setting(0.1, lo=0.0, hi=10.0)
    families: int = setting(1, lo=1, check=_families_problem)
    lookahead: int = setting(8, lo=1, hi=64)  # rounds evaluated in one batch at most, the same search exactly (controllers/ga.py)

    @property
    def rollouts(self) -> int:
        return self.population + self.generations * self.children


@dataclass(frozen=True)
class CMAESConfig:
    """CMA-ES: ``generations`` of ``population`` (lambda) candidates; ``sigma0`` the initial step
    in the unit box. The default budget (1,000 rollouts) reaches a lower penalty than the paper
    GA's 20,050 (docs/benchmarks/planner.md, "GA against CMA-ES"; ``tools/bench_optimizers.py``)."""

    population: int = setting(40, lo=4)
    generations: int = setting(25, lo=1)
    sigma0: float = setting(0.3, lo=0.0, lo_open=True, hi=1.0)

    @property
    def rollouts(self) -> int:
        return self.population * self.generations


OPTIMIZER_SECTIONS = {"mgg": MGGConfig, "cmaes": CMAESConfig}  # optimizer.method: its names and sections


@dataclass(frozen=True)
class OptimizerConfig:
    """``method`` picks the optimiser; each has its own section (``mgg``, ``cmaes``). The bounds
    are read from ``bounds: {a: [low, high], b: [low, high]}``."""

    method: str = setting("mgg", choices=OPTIMIZER_SECTIONS)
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

    position: tuple[float, float, float] | None = setting(None, read=_vector)
    heading: tuple[float, float, float] | None = setting(None, read=_direction)  # principal-axis direction (unit)
    velocity: tuple[float, float, float] = setting((0.0, 0.0, 0.0), read=_vector)  # m/s
    roll: float = setting(0.0, lo=-360.0, hi=360.0)  # degrees about the principal axis, after the heading is set
    spin: tuple[float, float, float] = setting((0.0, 0.0, 0.0), read=_vector)  # angular velocity, rad/s, world axes
    # an exact state, as a swim or a run file holds it (a grown library's cells start so):
    orientation: tuple[float, float, float, float] | None = setting(None, check=_quaternion_problem)  # unit quaternion
    # (w, x, y, z), kept as given, bit for bit (not normalised), instead of heading, roll
    momentum: tuple[float, float, float] | None = None  # kg m/s, world axes, instead of velocity
    angular_momentum: tuple[float, float, float] | None = None  # kg m^2/s, world axes, instead of spin

    EXCLUSIVE = (("orientation", "heading"), ("orientation", "roll"), ("momentum", "velocity"),
                 ("angular_momentum", "spin"))  # (exact, what it sets instead): give one of each pair


@dataclass(frozen=True)
class PlannerConfig:
    weights: tuple[float, float, float, float] = setting((0.3, 0.3, 0.1, 0.3), check=_weights_problem)  # eq. (13)
    max_cycles: int = setting(40, lo=1, hi=100000)
    end_distance: float = setting(0.5, lo=0.0, lo_open=True)  # body lengths from the path's end that count as reached
    return_band: float = setting(0.1, lo=0.0)  # body lengths: inside it the return-to-path direction fades to 0
    horizon: int = setting(1, lo=1, hi=MAX_HORIZON)  # cycles a search optimises together; the first is swum
    terminal_weights: tuple[float, float] = setting((0.3, 0.1), check=_terminal_problem)  # w1 e1 + w3 e3 at the
    # horizon's end (horizon >= 2): eq. (13)'s distance and heading terms of the last cycle's end once more


@dataclass(frozen=True)
class TruthConfig:
    """How the real water and body differ from what the scene (the controllers' belief) says
    (MODEL.md section 8). ``None`` and 1.0 fields differ in nothing: an empty section swims as
    no section, bit for bit."""

    density: float | None = setting(None, lo=0.0, lo_open=True, hi=1e5)  # kg/m^3, instead of water.density
    drag_scale: float = setting(1.0, lo=0.0, lo_open=True, hi=100.0)  # factor on the agent's c_d table
    lift_scale: float = setting(1.0, lo=0.0, hi=100.0)  # factor on the agent's c_l table
    agent: AgentConfig | None = None  # another agent file (same number of groups)
    current: CurrentConfig | None = setting(None, read=_current)  # as water.current

    @property
    def empty(self) -> bool:
        return self == TruthConfig()


@dataclass(frozen=True)
class ObservationNoiseConfig:
    """Standard deviations of the independent Gaussian noise on the state a controller is shown
    at each cycle's start (per component, world axes): ``position`` (m), ``velocity`` (m/s),
    ``heading`` (degrees: each component of a small rotation vector turning the orientation),
    ``spin`` (rad/s, the angular velocity); ``seed`` of its own random stream."""

    position: float = setting(0.0, lo=0.0, hi=10.0)
    velocity: float = setting(0.0, lo=0.0, hi=10.0)
    heading: float = setting(0.0, lo=0.0, hi=30.0)  # past that a rotation vector wraps round
    spin: float = setting(0.0, lo=0.0, hi=10.0)
    seed: int | None = setting(None, lo=0, hi=2**63 - 1)  # None: the scene's seed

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
    seed: int = setting(0, lo=0, hi=2**63 - 1)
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


# --------------------------------------------------------------------------- agent files


def load_agent(path: str | Path) -> AgentConfig:
    """Read and validate an agent file."""
    path = Path(path)
    return parse_agent(read_yaml(path, "agent"), str(path))


def parse_agent(data: Any, source: str, prefix: str = "") -> AgentConfig:
    sec = Section(data, source, prefix)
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
        gs = Section(item, source, sec.key(f"groups[{g}]"))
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
    limit = read_setting(AgentConfig, "amplitude_limit", sec)
    symmetries = _symmetries(sec, patches, groups, axis)
    sec.finish()
    return AgentConfig(source, name, mass, tuple(float(v) for v in axis), patches, tuple(groups), drag, lift, limit,
                       symmetries)


def _symmetries(sec: Section, patches: np.ndarray, groups: list, axis: np.ndarray) -> tuple:
    """``symmetries``: a list of 3x3 orthogonal body-frame matrices that map the control net and
    its groups onto themselves (see :mod:`torchagent.symmetry`)."""
    from .symmetry import find_symmetry

    out = []
    for n, item in enumerate(sec.items("symmetries", "3x3 matrices")):
        key = f"symmetries[{n}]"
        T = array_of(item, (3, 3), sec.source, sec.key(key))
        try:
            out.append(find_symmetry(T, patches, groups, axis))
        except ValueError as err:
            sec.fail(key, str(err))
    return tuple(out)


def _table(sec: Section, name: str, default: list, *, even: bool) -> np.ndarray:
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


# --------------------------------------------------------------------------- scenes


def load_scene(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> SceneConfig:
    """Read a scene file, apply ``key=value`` overrides (values in YAML syntax), validate."""
    path = Path(path)
    return parse_scene(read_mapping(path, "scene", overrides, empty=True), str(path), base_dir=path.parent)


def parse_scene(data: dict, source: str, base_dir: Path | str = ".") -> SceneConfig:
    """A scene from its YAML mapping; an agent given as a path is read relative to ``base_dir``."""
    base_dir = Path(base_dir)
    top = Section(data, source, base_dir=base_dir)
    text = yaml.safe_dump(with_absolute_files(data, base_dir), sort_keys=False)  # a run file's scene finds its grid
    agent = _agent_ref(top.raw("agent", str(DEFAULT_AGENT)), source, "agent", base_dir)
    water = parse_section(WaterConfig, top.section("water"))
    path = _path(top.section("path"))
    sim = parse_section(SimConfig, top.section("sim"))
    optimizer = _optimizer(top.section("optimizer"))
    if max(abs(a) for a in optimizer.bounds_a) > agent.amplitude_limit:
        raise ConfigError(source, "optimizer.bounds.a", f"must lie within +-{agent.amplitude_limit:g} rad (the "
                          f"agent's amplitude_limit), got {list(optimizer.bounds_a)}")
    planner = parse_section(PlannerConfig, top.section("planner"))
    start = _start(top.section("start"))
    seed = read_setting(SceneConfig, "seed", top)
    truth = _truth(top.section("truth"), agent, base_dir)
    noise = parse_section(ObservationNoiseConfig, top.section("observation_noise"))
    top.finish()
    return SceneConfig(source, text, agent, water, path, sim, optimizer, planner, seed, start, truth, noise)


def _path(ps: Section) -> np.ndarray:
    """``path.control_points``: the cubic's four control points ``[4, 3]``."""
    path = ps.array("control_points", (4, 3))
    if np.linalg.norm(path[3] - path[0]) + np.linalg.norm(path[1] - path[0]) < 1e-9:
        ps.fail("control_points", "the path has no length")
    ps.finish()
    return path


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


def _truth(ts: Section, agent: AgentConfig, base_dir: Path) -> TruthConfig:
    """The ``truth`` section (TruthConfig): its agent, if any, drives the same groups."""
    def true_agent(sec: Section, name: str, default: None) -> AgentConfig:
        other = _agent_ref(sec.raw(name), sec.source, sec.key(name), base_dir)
        if len(other.groups) != len(agent.groups):
            sec.fail(name, f"has {len(other.groups)} groups, the scene's agent {len(agent.groups)}: "
                           "the same strokes must drive both")
        return other

    return parse_section(TruthConfig, ts, readers={"agent": true_agent})


def _start(st: Section) -> StartConfig:
    """The ``start`` section (StartConfig): an exact state's field or what it replaces, not both."""
    for exact, instead in StartConfig.EXCLUSIVE:
        if st.has(exact) and st.has(instead):
            st.fail(exact, f"sets what {st.key(instead)} sets: give one of them")
    return parse_section(StartConfig, st)


# the GA's settings, once at the optimizer section's top level
_MOVED_TO_MGG = tuple(f for f in MGGConfig.__dataclass_fields__)


def _optimizer(os_: Section) -> OptimizerConfig:
    """The ``optimizer`` section: ``bounds: {a, b}`` (eq. 2 needs 0 < b < 1) and each method's own section."""
    for name in _MOVED_TO_MGG:
        if os_.has(name):
            os_.fail(name, f"belongs to a method's own section now: optimizer.mgg.{name} "
                           f"(or optimizer.cmaes.population / generations)")
    bounds = os_.section("bounds")
    ba = bounds.array("a", (2,), list(default_of(OptimizerConfig, "bounds_a")))
    bb = bounds.array("b", (2,), list(default_of(OptimizerConfig, "bounds_b")))
    if not ba[0] < ba[1]:
        bounds.fail("a", f"needs low < high, got {ba.tolist()}")
    if not (0.0 < bb[0] < bb[1] < 1.0):
        bounds.fail("b", f"needs 0 < low < high < 1 (eq. 2 needs 0 < b < 1), got {bb.tolist()}")
    bounds.finish()
    return parse_section(OptimizerConfig, os_, given={"bounds_a": (float(ba[0]), float(ba[1])),
                                                     "bounds_b": (float(bb[0]), float(bb[1]))})


# --------------------------------------------------------------------------- strokes files


def load_strokes(path: str | Path, groups: int, *, amplitude_limit: float = DEFAULT_AMPLITUDE_LIMIT) -> np.ndarray:
    """A strokes file ``strokes: [[[a1, b1], ..., [aK, bK]], ...]`` -> ``[C, K, 2]``; every
    ``|a|`` at most ``amplitude_limit`` (rad, the agent's), every ``b`` in (0, 1)."""
    path = Path(path)
    data = read_yaml(path, "strokes")
    sec = Section(data, str(path))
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


def check_replayed(strokes: np.ndarray, source: str | Path, groups: int, agent) -> None:
    """``strokes: [C, K, 2]`` of the run file ``source`` fit the agent that replays them: its
    ``groups`` and its ``amplitude_limit`` (an AgentConfig). ConfigError naming the file's
    ``strokes`` otherwise."""
    if strokes.shape[1] != groups:
        raise ConfigError(source, "strokes", f"has {strokes.shape[1]} groups, {agent.source} has {groups}")
    past = first_past_limit(strokes, agent.amplitude_limit)
    if past:
        raise ConfigError(source, "strokes", f"cycle {past[0]}, group {past[1]}: |a| must be <= "
                          f"{agent.amplitude_limit:g} rad (the agent's amplitude_limit)")
