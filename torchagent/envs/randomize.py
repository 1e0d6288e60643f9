"""Domain randomisation of the swimming environment: what each episode draws, and from what ranges.

``randomize=`` (an env argument, a mapping or a YAML file holding one; never a scene key) names
the parts of the scene that change from episode to episode; what it leaves out is the scene's.
Each range is ``[low, high]``, drawn uniformly; a list (``shapes``, ``curvatures``) is drawn
from with equal odds. The sections and their defaults (docs/rl.md "Randomisation"):

- ``current``: ``water.current``, what the scene believes (the observation's ``water`` block
  sees it) and, unless the scene's ``truth.current`` says otherwise, the real water: a
  ``speed`` (m/s), an ``azimuth`` (degrees about +z from +x) and an ``elevation`` (degrees above
  the x-y plane); with ``switch: [low, high]`` (whole cycles) it turns, from a cycle drawn there,
  to a second draw of the same ranges, linearly over ``ramp`` cycles (a schedule). A field
  scene keeps its field: the draw replaces its uniform part.
- ``truth_current``: the same, for ``truth.current`` alone: the real water, which the
  observation does not see.
- ``force_scale``, ``lift_factor``: the real water's forces times the first (a density, or the
  drag and lift tables off by one factor), the lift times the second besides (MODEL.md section
  8; the factors the filter of :mod:`controllers.estimator` estimates), on top of the scene's
  ``truth``.
- ``observation_noise``: its four standard deviations (``position`` m, ``velocity`` m/s,
  ``heading`` degrees, ``spin`` rad/s).
- ``path``: a ``shape`` among ``shapes`` at a ``curvature`` among ``curvatures`` (1/BL),
  ``length`` body lengths long (:func:`controllers.sweep.path_shape`; each defaults to the
  shipped library sweep's, ``scenes/library/jellyfish.yaml``); the shape ``scene`` is the scene's
  own path. ``jitter`` (BL) then moves each control point but the first by up to that along
  each axis.

Every episode draws every number in the same order whatever the values, from its env's own
stream, so a seed repeats the draws and one section's range does not move another's draws.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
import numpy as np

from torchagent.config import CurrentConfig, SceneConfig
from torchagent.reading import Section, parse_section, read_yaml, setting

SCENE_SHAPE = "scene"  # the shape that keeps the scene's own path


def span(default, lo: float, hi: float, unit: str):
    """A ``[low, high]`` field within ``[lo, hi]`` (``unit`` for the message)."""
    def problem(value, earlier) -> str:
        if value is None:
            return ""
        a, b = value
        if a > b:
            return f"must be [low, high] with low <= high, got [{a:g}, {b:g}]"
        if a < lo or b > hi:
            return f"must lie within [{lo:g}, {hi:g}] {unit}, got [{a:g}, {b:g}]"
        return ""

    return setting(default, check=problem)


def _whole(value, earlier) -> str:
    if value is None:
        return ""
    a, b = value
    if a != int(a) or b != int(b) or a < 0 or a > b:
        return f"must be whole cycles [low, high] with 0 <= low <= high, got [{a:g}, {b:g}]"
    return ""


@dataclass(frozen=True)
class CurrentRange:
    """A current drawn per episode (``current`` and ``truth_current``)."""

    speed: tuple[float, float] = span((0.0, 0.055), 0.0, 10.0, "m/s")  # the shipped library's currents
    azimuth: tuple[float, float] = span((-180.0, 180.0), -360.0, 360.0, "degrees")  # about +z from +x
    elevation: tuple[float, float] = span((0.0, 0.0), -90.0, 90.0, "degrees")  # above the x-y plane
    switch: tuple[float, float] | None = setting(None, check=_whole)  # cycles: when it turns to a second draw
    ramp: int = setting(1, lo=1, hi=10000)  # cycles the turn takes

    def draw(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
        """``(first [3], second [3], switch cycle)`` m/s; both and the cycle drawn always (the
        second is the first and the cycle 0 without ``switch``)."""
        first, second = self._velocity(rng), self._velocity(rng)
        cycle = int(rng.integers(int(self.switch[0]), int(self.switch[1]) + 1)) if self.switch else 0
        return first, (second if self.switch else first), cycle

    def _velocity(self, rng: np.random.Generator) -> np.ndarray:
        speed, az, el = (uniform(rng, r) for r in (self.speed, self.azimuth, self.elevation))
        a, e = math.radians(az), math.radians(el)
        return speed * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])

    def schedule(self, first: np.ndarray, second: np.ndarray, cycle: int, grid: np.ndarray) -> np.ndarray:
        """The drawn current at the cycle boundaries ``grid: [G]`` (cycles) -> ``[G, 3]``: the
        first until ``cycle``, then linearly to the second over ``ramp`` cycles."""
        w = np.clip((grid - cycle) / self.ramp, 0.0, 1.0)[:, None] if self.switch else np.zeros((len(grid), 1))
        return first[None] + w * (second - first)[None]


@dataclass(frozen=True)
class NoiseRange:
    """``observation_noise``'s standard deviations drawn per episode."""

    position: tuple[float, float] = span((0.0, 0.0), 0.0, 10.0, "m")
    velocity: tuple[float, float] = span((0.0, 0.0), 0.0, 10.0, "m/s")
    heading: tuple[float, float] = span((0.0, 0.0), 0.0, 30.0, "degrees")
    spin: tuple[float, float] = span((0.0, 0.0), 0.0, 10.0, "rad/s")


def _shapes(sec: Section, name: str, default) -> tuple[str, ...]:
    from controllers.sweep import SHAPES

    raw = sec.raw(name)
    known = SHAPES + (SCENE_SHAPE,)
    if not isinstance(raw, list) or not raw or any(s not in known for s in raw):
        sec.fail(name, f"must be a non-empty list of {', '.join(known)}, got {raw!r}")
    return tuple(raw)


def _curvatures(value, earlier) -> str:
    if value is None:
        return ""
    if not value or any(k <= 0 or k > 2 for k in value):
        return f"must be a non-empty list within (0, 2] (1 / body length), got {list(value)}"
    return ""


@dataclass(frozen=True)
class PathRange:
    """A path drawn per episode; None fields take the shipped library sweep's."""

    shapes: tuple[str, ...] | None = setting(None, read=_shapes)
    curvatures: tuple[float, ...] | None = setting(None, check=_curvatures)  # 1/BL
    length: float | None = setting(None, lo=0.5, hi=100.0)  # body lengths
    jitter: float = setting(0.0, lo=0.0, hi=10.0)  # body lengths, per axis, control points 1-3

    def resolved(self) -> "PathRange":
        """The None fields filled in from the shipped library spec's sweep."""
        if None not in (self.shapes, self.curvatures, self.length):
            return self
        from controllers.sweep import load_spec
        from torchagent.shipped import resolve

        spec = load_spec(resolve("jellyfish", "spec"))
        return replace(self, shapes=self.shapes or spec.shapes, curvatures=self.curvatures or spec.curvatures,
                       length=self.length or spec.length)


@dataclass(frozen=True)
class Randomize:
    """What each episode draws (see the module docstring); None: the scene's."""

    current: CurrentRange | None = None
    truth_current: CurrentRange | None = None
    force_scale: tuple[float, float] | None = span(None, 0.05, 20.0, "")
    lift_factor: tuple[float, float] | None = span(None, 0.0, 20.0, "")
    observation_noise: NoiseRange | None = None
    path: PathRange | None = None

    @property
    def empty(self) -> bool:
        return self == Randomize()


def load_randomize(spec: "Randomize | dict | str | Path | None") -> Randomize:
    """A :class:`Randomize` from a mapping, a YAML file holding one, or None (nothing drawn);
    a bad key or value is a ConfigError naming it (``randomize: current.speed: ...``)."""
    if spec is None:
        return Randomize()
    if isinstance(spec, Randomize):
        return spec
    if isinstance(spec, (str, Path)):
        path = Path(spec)
        data, source = read_yaml(path, "randomize"), str(path)
    else:
        data, source = spec, "randomize"
    out = parse_section(Randomize, Section(data, source))
    return replace(out, path=out.path.resolved()) if out.path is not None else out


def uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    """One uniform draw in ``[low, high]`` (exactly ``low`` where they are equal)."""
    lo, hi = bounds
    return float(min(max(lo + (hi - lo) * rng.random(), lo), hi))


@dataclass(frozen=True)
class Draw:
    """One episode's draws: the scene it swims (``scene``: the base with its ``water.current``,
    ``truth`` and ``observation_noise`` as drawn, and its path) and the extra factors on the real
    water's forces (``forces``: ``(force scale, lift factor)``, None: none drawn). ``believed``,
    ``true``: the drawn currents at the cycle boundaries ``[G, 3]`` (None: the scene's)."""

    scene: SceneConfig
    forces: tuple[float, float] | None
    believed: np.ndarray | None
    true: np.ndarray | None


def draw(spec: Randomize, base: SceneConfig, rng: np.random.Generator, body_length: float,
         grid: np.ndarray) -> Draw:
    """The next episode of an env whose stream is ``rng`` (``grid``: cycle boundaries, as
    :class:`CurrentRange.schedule` takes them)."""
    scene, believed, true = base, None, None
    if spec.current is not None:
        believed = spec.current.schedule(*spec.current.draw(rng), grid)
        scene = _with_current(scene, believed[0])
        true = None if base.truth.current is not None else believed
    if spec.truth_current is not None:
        true = spec.truth_current.schedule(*spec.truth_current.draw(rng), grid)
        scene = replace(scene, truth=replace(scene.truth, current=CurrentConfig((0.0,), (tuple(true[0]),))))
    forces = None
    if spec.force_scale is not None or spec.lift_factor is not None:
        forces = (uniform(rng, spec.force_scale or (1.0, 1.0)), uniform(rng, spec.lift_factor or (1.0, 1.0)))
    if spec.observation_noise is not None:
        n = spec.observation_noise
        noise = {k: uniform(rng, getattr(n, k)) for k in ("position", "velocity", "heading", "spin")}
        scene = replace(scene, observation_noise=replace(base.observation_noise, **noise))
    if spec.path is not None:
        scene = replace(scene, path=_path(spec.path, base.path, rng, body_length))
    return Draw(scene, forces, believed, true)


def _with_current(scene: SceneConfig, velocity: np.ndarray) -> SceneConfig:
    """``scene`` whose ``water.current`` has the uniform part ``velocity`` (its field kept)."""
    c = scene.water.current
    return replace(scene, water=replace(scene.water, current=CurrentConfig((0.0,), (tuple(velocity),), c.flow)))


def _path(p: PathRange, own: np.ndarray, rng: np.random.Generator, body_length: float) -> np.ndarray:
    """A path ``[4, 3]``: a shape, a curvature and the jitter, each drawn always."""
    from controllers.sweep import path_shape

    shape = p.shapes[int(rng.integers(len(p.shapes)))]
    curvature = p.curvatures[int(rng.integers(len(p.curvatures)))]
    jitter = rng.uniform(-1.0, 1.0, size=(3, 3)) * p.jitter * body_length
    ctrl = np.array(own, dtype=np.float64) if shape == SCENE_SHAPE else path_shape(shape, curvature, p.length,
                                                                                   body_length)
    if p.jitter:
        ctrl = ctrl.copy()
        ctrl[1:] += jitter
    return ctrl
