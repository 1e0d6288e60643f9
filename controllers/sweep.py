"""Library build specs: which situations (cells) a controller library is built from.

A spec (YAML, validated here, errors name the file and the key) holds the agent, water, sim,
optimizer and planner sections of a scene, and a ``sweep``: currents (still water plus speeds x
directions in 3D), path shapes (straight, turns left / right / up / down at several curvatures,
S-curves), and starts (on the path at rest; random starts off it: offset, heading, speed; and
random *cruise* starts: near the path, moving and turning as a swimmer between two strokes is,
rolled by any angle about its axis); and optionally flow ``fields`` (MODEL.md section 4.1): every
combination is swept in the uniform water and again in each field, the cell's current added to it.
Every combination is a *cell*: one scene, swum cycle by cycle with the search controller; each
cell has its own seed. Cells are grouped, in order, into fixed shards of ``shard_size`` (a
shard holds one field: a batch swims one).
"""
from __future__ import annotations

import copy
import hashlib
import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from torchagent.config import ConfigError, SceneConfig, parse_scene
from torchagent.reading import Section, load_yaml, parse_section, setting
from torchagent.runfile import agent_to_yaml
from torchagent.shipped import DEFAULT_AGENT

SHAPES = ("straight", "left", "right", "up", "down", "s_left", "s_up")
_TURN = {"left": (0.0, 1.0, 0.0), "right": (0.0, -1.0, 0.0), "up": (0.0, 0.0, 1.0), "down": (0.0, 0.0, -1.0),
         "s_left": (0.0, 1.0, 0.0), "s_up": (0.0, 0.0, 1.0)}
SCENE_KEYS = ("agent", "water", "sim", "optimizer", "planner")


@dataclass(frozen=True)
class Cell:
    """One situation: a constant ``current`` (m/s, world), a path ``shape`` label with its
    ``curvature`` (1/BL), the start (``offset`` BL, ``heading`` degrees off the tangent,
    ``speed`` m/s; all 0: on the path at rest) and its ``seed``."""

    index: int
    current: tuple[float, float, float]
    shape: str
    curvature: float
    start: str  # "on_path", "perturbed" or "cruise"
    seed: int
    field: str = ""  # the flow field the cell swims in, as YAML (flow style); "": none


@dataclass(frozen=True)
class CruiseStarts:
    """Random starts of a swimmer under way (``starts.cruise``): up to ``offset`` BL beside the
    path's start, the axis up to ``heading`` degrees off the tangent and rolled by a uniform angle
    about itself, moving along the axis at a speed drawn from ``speed`` (m/s; negative is
    backwards: at a cycle's start, after the recovery stroke, a cruising jellyfish drifts back)
    plus up to ``drift`` m/s across it, turning at up to ``spin`` rad/s about a random axis."""

    count: int = setting(1, lo=0, hi=1000)
    offset: float = setting(0.15, lo=0.0, hi=10.0)  # BL
    heading: float = setting(15.0, lo=0.0, hi=180.0)  # degrees
    speed: tuple[float, float] = setting((-0.05, -0.01), check=lambda v, earlier: _speed_range_problem(v))  # m/s
    drift: float = setting(0.02, lo=0.0, hi=10.0)  # m/s
    spin: float = setting(0.025, lo=0.0, hi=100.0)  # rad/s


def _speed_range_problem(speed: tuple[float, float]) -> str:
    if speed[1] < speed[0]:
        return f"must be [low, high] with low <= high, got {list(speed)}"
    return "must lie within +-10 m/s" if max(abs(s) for s in speed) > 10 else ""


@dataclass(frozen=True)
class LibrarySpec:
    source: str
    text: str  # the spec as YAML, its agent inline: all a worker needs
    base: dict  # the scene part (agent inline), for every cell's scene
    speeds: tuple[float, ...]
    directions: tuple[tuple[float, float, float], ...]
    shapes: tuple[str, ...]
    curvatures: tuple[float, ...]
    length: float  # body lengths
    perturbed: int
    max_offset: float  # BL
    max_heading: float  # degrees
    max_speed: float  # m/s
    sample: int
    seed: int
    shard_size: int
    compile: bool
    on_path: bool = True
    cruise: "CruiseStarts | None" = None
    fields: tuple[str, ...] = ()  # sweep.fields, each as YAML (flow style, grid files by absolute path)

    @property
    def digest(self) -> str:
        """A checksum of the spec's text: shards of another spec are never mixed in."""
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    def cells(self) -> list[Cell]:
        """Every cell, in a fixed order (a ``sample`` draws that many, in order, with the seed)."""
        currents = [(0.0, 0.0, 0.0)] + [tuple(float(s * d) for d in dirn) for s in self.speeds for dirn in self.directions]
        paths = [("straight", 0.0)] if "straight" in self.shapes else []
        paths += [(s, k) for s in self.shapes if s != "straight" for k in self.curvatures]
        n_cruise = self.cruise.count if self.cruise else 0
        starts = ["on_path"] * self.on_path + ["perturbed"] * self.perturbed + ["cruise"] * n_cruise
        combos = [(f, *c) for f in ("",) + self.fields for c in itertools.product(currents, paths, starts)]
        if self.sample:
            keep = np.sort(np.random.default_rng(self.seed).choice(len(combos), self.sample, replace=False))
            combos = [combos[i] for i in keep]
        return [Cell(n, cur, shape, k, start, self.seed + n, f) for n, (f, cur, (shape, k), start) in enumerate(combos)]

    def shards(self) -> list[list[Cell]]:
        """The cells in order, ``shard_size`` a shard, a new shard where the field changes."""
        out: list[list[Cell]] = []
        for cell in self.cells():
            if not out or len(out[-1]) == self.shard_size or out[-1][-1].field != cell.field:
                out.append([])
            out[-1].append(cell)
        return out

    def probe_scene(self) -> SceneConfig:
        """The spec's scene sections on a placeholder path (their settings, validated)."""
        return parse_scene(copy.deepcopy(self.base) | {"path": {"control_points": [[0, 0, 0], [1, 0, 0], [2, 0, 0],
                                                                                  [3, 0, 0]]}}, self.source)

    def scene(self, cell: Cell, body_length: float) -> SceneConfig:
        """The cell as a scene."""
        data = copy.deepcopy(self.base)
        ctrl = path_shape(cell.shape, cell.curvature, self.length, body_length)
        data.setdefault("water", {})["current"] = list(cell.current) if not cell.field else \
            {"field": "sum", "parts": [load_yaml(cell.field), {"field": "uniform", "velocity": list(cell.current)}]}
        data["path"] = {"control_points": ctrl.tolist()}
        data["seed"] = int(cell.seed)
        if cell.start == "perturbed":
            data["start"] = perturbed_start(ctrl, body_length, np.random.default_rng(cell.seed),
                                            self.max_offset, self.max_heading, self.max_speed)
        elif cell.start == "cruise":
            data["start"] = cruise_start(ctrl, body_length, np.random.default_rng(cell.seed), self.cruise)
        return parse_scene(data, f"{self.source} (cell {cell.index})")


def path_shape(shape: str, curvature: float, length: float, body_length: float) -> np.ndarray:
    """Control points ``[4, 3]`` of a path from the origin along +x, ``length`` body lengths
    long: straight; a circular-arc turn of ``curvature`` (1/BL) toward +y (left), -y, +z (up) or
    -z; or an S-curve that swings out that way and back across (curvature about that at its ends)."""
    L = length * body_length
    if shape == "straight" or curvature == 0:
        return np.array([[0, 0, 0], [L / 3, 0, 0], [2 * L / 3, 0, 0], [L, 0, 0]], dtype=np.float64)
    side = np.array(_TURN[shape])
    ex = np.array([1.0, 0.0, 0.0])
    if shape.startswith("s_"):  # kappa(0) ~ 2 w / a^2 for handles a along x and offsets +-w
        a = L / 3
        w = 0.5 * (curvature / body_length) * a * a
        return np.array([0 * ex, a * ex + w * side, 2 * a * ex - w * side, 3 * a * ex])
    r = body_length / curvature
    theta = min(L / r, 0.95 * math.pi)  # the arc's angle; a cubic holds up to about 180 degrees
    end = r * math.sin(theta) * ex + r * (1 - math.cos(theta)) * side
    t1 = math.cos(theta) * ex + math.sin(theta) * side
    h = 4.0 / 3.0 * math.tan(theta / 4) * r
    return np.array([0 * ex, h * ex, end - h * t1, end])


def perturbed_start(ctrl: np.ndarray, body_length: float, rng: np.random.Generator, max_offset: float,
                    max_heading: float, max_speed: float) -> dict:
    """A ``start`` section off the path: up to ``max_offset`` BL beside its start, the heading up
    to ``max_heading`` degrees from the tangent, moving at up to ``max_speed`` m/s in a random
    direction."""
    t = _start_tangent(ctrl)
    aside = _perpendicular(t, rng)
    position = ctrl[0] + rng.uniform(0, max_offset) * body_length * aside
    heading = _tilted(t, max_heading, rng)
    velocity = _random_vector(max_speed, rng)
    return {"position": position.tolist(), "heading": heading.tolist(), "velocity": velocity.tolist()}


def cruise_start(ctrl: np.ndarray, body_length: float, rng: np.random.Generator, c: CruiseStarts) -> dict:
    """A ``start`` section of a swimmer under way (see :class:`CruiseStarts`)."""
    t = _start_tangent(ctrl)
    position = ctrl[0] + rng.uniform(0, c.offset) * body_length * _perpendicular(t, rng)
    heading = _tilted(t, c.heading, rng)
    velocity = rng.uniform(*c.speed) * heading + rng.uniform(0, c.drift) * _perpendicular(heading, rng)
    spin = _random_vector(c.spin, rng)
    return {"position": position.tolist(), "heading": heading.tolist(), "velocity": velocity.tolist(),
            "roll": float(rng.uniform(0.0, 360.0)), "spin": spin.tolist()}


def _start_tangent(ctrl: np.ndarray) -> np.ndarray:
    t = ctrl[1] - ctrl[0]
    return t / np.linalg.norm(t)


def _perpendicular(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random unit vector perpendicular to the unit vector ``v``."""
    p = np.cross(v, rng.normal(size=3))
    return p / np.linalg.norm(p)


def _tilted(t: np.ndarray, max_degrees: float, rng: np.random.Generator) -> np.ndarray:
    """The unit vector ``t`` turned by up to ``max_degrees`` about a random axis perpendicular to it."""
    axis = _perpendicular(t, rng)
    ang = math.radians(rng.uniform(0, max_degrees))
    return math.cos(ang) * t + math.sin(ang) * np.cross(axis, t)


def _random_vector(max_norm: float, rng: np.random.Generator) -> np.ndarray:
    """A vector in a random direction, its length uniform in ``[0, max_norm]``."""
    d = rng.normal(size=3)
    return rng.uniform(0, max_norm) * d / np.linalg.norm(d)


def directions(n: int) -> list[tuple[float, float, float]]:
    """6: the axis directions; 14: and the 8 cube diagonals; 26: and the 12 edge midpoints."""
    axes = [v for i in range(3) for v in (np.eye(3)[i], -np.eye(3)[i])]
    diag = [np.array(s) / math.sqrt(3) for s in itertools.product((1, -1), repeat=3)]
    edges = [np.array(v) / math.sqrt(2) for v in itertools.product((1, -1, 0), repeat=3)
             if sum(abs(c) for c in v) == 2]
    table = {6: axes, 14: axes + diag, 26: axes + diag + edges}
    return [tuple(float(c) for c in v) for v in table[n]]


def load_spec(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> LibrarySpec:
    """Read and validate a build spec file (see the module docstring); ``key=value`` overrides."""
    from torchagent.reading import read_mapping

    path = Path(path)
    return parse_spec(read_mapping(path, "library spec", overrides), str(path), base_dir=path.parent)


def parse_spec(data: dict, source: str, base_dir: str | Path = ".") -> LibrarySpec:
    """A spec from its YAML mapping; an agent given as a path is read (relative to ``base_dir``)
    and inlined, so that ``LibrarySpec.text`` alone rebuilds the spec anywhere."""
    from torchagent.config import load_agent

    top = Section(data, source)
    agent_raw = top.raw("agent", str(DEFAULT_AGENT))
    if isinstance(agent_raw, str):
        agent_path = Path(agent_raw) if Path(agent_raw).is_absolute() else Path(base_dir) / agent_raw
        if not agent_path.is_file():
            raise ConfigError(source, "agent", f"agent file {agent_path} not found")
        agent_raw = load_yaml(agent_to_yaml(load_agent(agent_path)))
    base = {"agent": agent_raw}
    for key in SCENE_KEYS[1:]:
        if top.has(key):
            base[key] = copy.deepcopy(top.raw(key))
    if isinstance(base.get("water"), dict) and "current" in base["water"]:
        raise ConfigError(source, "water.current", "is set per cell by sweep.currents")
    spec = _sweep(top.section("sweep"), source, Path(base_dir))
    top.finish()
    resolved = copy.deepcopy(data)
    resolved["agent"] = agent_raw
    out = LibrarySpec(text=yaml.safe_dump(resolved, sort_keys=True), base=base, **spec)
    out.probe_scene()  # the scene sections are checked once, with their keys named
    return out


def _fields(sw: Section, base_dir: Path) -> tuple[str, ...]:
    """``sweep.fields``: field mappings (as ``water.current`` takes them), each kept as YAML with
    its grid files by absolute path, so the spec's text alone rebuilds it."""
    from torchagent.flowconfig import read_field, with_absolute_files

    out = []
    for n, item in enumerate(sw.items("fields", "field mappings ({field: vortex, ...})")):
        key = f"{sw.key('fields')}[{n}]"
        if not isinstance(item, dict):
            raise ConfigError(sw.source, key, "must be a field mapping ({field: ...})")
        item = with_absolute_files({"water": {"current": item}}, base_dir)["water"]["current"]
        read_field(item, sw.source, key)  # validated here, with its key
        out.append(yaml.safe_dump(item, default_flow_style=True, sort_keys=True).strip())
    return tuple(out)


def _sweep(sw: Section, source: str, base_dir: Path = Path(".")) -> dict:
    cur = sw.section("currents")
    speeds = cur.array("speeds", (None,), [0.025, 0.05])
    if np.any(speeds <= 0):
        cur.fail("speeds", "must be > 0 (still water is always included)")
    dirs_raw = cur.raw("directions", 14)
    if isinstance(dirs_raw, int) and not isinstance(dirs_raw, bool):
        if dirs_raw not in (6, 14, 26):
            cur.fail("directions", f"a count must be 6, 14 or 26, got {dirs_raw}")
        dirs = directions(dirs_raw)
    else:
        arr = cur.array("directions", (None, 3))
        norms = np.linalg.norm(arr, axis=1)
        if np.any(norms < 1e-12):
            cur.fail("directions", "must be non-zero vectors")
        dirs = [tuple(float(c) for c in v / n) for v, n in zip(arr, norms)]
    cur.finish()
    ps = sw.section("paths")
    shapes = ps.raw("shapes", list(SHAPES))
    if not isinstance(shapes, list) or not shapes or any(s not in SHAPES for s in shapes):
        ps.fail("shapes", f"must be a non-empty list of {', '.join(SHAPES)}")
    curvatures = ps.array("curvatures", (None,), [0.3, 0.6])
    if np.any(curvatures <= 0) or np.any(curvatures > 2):
        ps.fail("curvatures", "must lie in (0, 2] (1 / body length)")
    length = ps.number("length", 3.0, lo=0.5, hi=100.0)
    ps.finish()
    st = sw.section("starts")
    perturbed = st.integer("perturbed", 2, lo=0, hi=1000)
    max_offset = st.number("offset", 0.5, lo=0.0, hi=10.0)
    max_heading = st.number("heading", 45.0, lo=0.0, hi=180.0)
    max_speed = st.number("speed", 0.05, lo=0.0, hi=10.0)
    on_path = st.boolean("on_path", True)
    cruise = None
    if st.has("cruise"):
        cruise = parse_section(CruiseStarts, st.section("cruise"))
    n_starts = on_path + perturbed + (cruise.count if cruise else 0)
    if n_starts == 0:
        st.fail("on_path", "no starts: on_path is false and there are no perturbed or cruise starts")
    st.finish()
    sample = sw.integer("sample", 0, lo=0)
    seed = sw.integer("seed", 0, lo=0, hi=2**62)
    shard_size = sw.integer("shard_size", 16, lo=1, hi=100000)
    compile_ = sw.boolean("compile", True)
    fields = _fields(sw, base_dir)
    sw.finish()
    n_cells = (1 + len(speeds) * len(dirs)) * (("straight" in shapes) + len([s for s in shapes if s != "straight"])
                                                * len(curvatures)) * n_starts * (1 + len(fields))
    if sample > n_cells:
        sw.fail("sample", f"asks for {sample} cells, the sweep has {n_cells}")
    return dict(source=source, speeds=tuple(float(s) for s in speeds), directions=tuple(dirs), shapes=tuple(shapes),
                curvatures=tuple(float(k) for k in curvatures), length=length, perturbed=perturbed,
                max_offset=max_offset, max_heading=max_heading, max_speed=max_speed, sample=sample, seed=seed,
                shard_size=shard_size, compile=compile_, on_path=on_path, cruise=cruise, fields=fields)
