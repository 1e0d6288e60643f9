"""Which settings must agree, and why: for scenes swum in one batch, for a library and the
scenes it serves, and for a world whose agent model and water another scene reuses.

One table (:data:`RULES`) names each setting by its scene key, says which of the three uses need
it to agree and why, and, for a library, the name it is stored under in the library's
``settings`` (docs/formats.md, "Library file"). One checker finds the first setting that differs; every
check (:func:`check_batch`, :func:`check_library`, :func:`same_world`) is that checker with its
own one-line message naming both files and the key.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

from .config import WaterConfig
from .reading import ConfigError

BATCH, LIBRARY, WORLD = "batch", "library", "world"
WATER_PARAMETERS = tuple(f.name for f in dataclasses.fields(WaterConfig) if f.name != "current")  # one water model


@dataclass(frozen=True)
class Rule:
    """A setting that must agree: ``key`` as a scene writes it; ``of(scene, dtype, device)`` its
    value (``dtype``, ``device``: those a world is built on, which may differ from the scene's);
    ``uses``: where it must agree; ``why``; ``stored``: its name in a library's settings."""

    key: str
    of: Callable[[Any, str, str], Any]
    uses: tuple[str, ...]
    why: str
    stored: str | None = None


def _water(name: str) -> Callable[[Any, str, str], Any]:
    """The rule's reader of the scene's ``water.<name>``."""
    return lambda s, dt, dev: getattr(s.water, name)


RULES = (
    Rule("agent", lambda s, dt, dev: s.agent.checksum(), (BATCH, WORLD),
         "one agent model steps them all (the agent file's checksum)"),
    Rule("sim.dt", lambda s, dt, dev: s.sim.dt, (BATCH, LIBRARY), "one step size for the whole batch", "dt"),
    Rule("sim.steps_per_cycle", lambda s, dt, dev: s.sim.steps_per_cycle, (BATCH, LIBRARY),
         "cycles of one length", "steps_per_cycle"),
    Rule("sim.resolution", lambda s, dt, dev: s.sim.resolution, (BATCH, LIBRARY, WORLD),
         "one element mesh", "resolution"),
    Rule("sim.integrator", lambda s, dt, dev: s.sim.integrator, (BATCH, LIBRARY), "one integrator steps them",
         "integrator"),
    Rule("sim.dtype", lambda s, dt, dev: dt, (BATCH, WORLD), "one dtype for the batch's tensors"),
    Rule("sim.device", lambda s, dt, dev: dev, (BATCH, WORLD), "one device for the batch's tensors"),
    *(Rule(f"water.{name}", _water(name), (BATCH, LIBRARY, WORLD), "one water model", name)
      for name in WATER_PARAMETERS),
    Rule("water.current.field", lambda s, dt, dev: s.water.current.flow.describe(), (BATCH,),
         "one field for the batch: its parts that vary in space are the step's"),
    Rule("optimizer", lambda s, dt, dev: s.optimizer, (BATCH,), "one search runs the batch"),
    Rule("planner", lambda s, dt, dev: s.planner, (BATCH,), "one planner scores and ends the cycles"),
    Rule("planner.weights", lambda s, dt, dev: list(s.planner.weights), (LIBRARY,),
         "the entries are optimal for this penalty (eq. 13)", "weights"),
    Rule("planner.return_band", lambda s, dt, dev: s.planner.return_band, (LIBRARY,),
         "the entries are optimal for this penalty", "return_band"),
)


def settings(scene, use: str, *, dtype: str | None = None, device: str | None = None) -> dict[str, Any]:
    """The values of ``scene`` that must agree for ``use``, by scene key; ``dtype`` and ``device``
    default to the scene's ``sim`` ones."""
    dt, dev = dtype or scene.sim.dtype, str(device or scene.sim.device)
    return {r.key: r.of(scene, dt, dev) for r in RULES if use in r.uses}


def world_settings(world, use: str) -> dict[str, Any]:
    """:func:`settings` of a built world: on the dtype and device it was built on."""
    from .config import DTYPES

    dtype = next(n for n, d in DTYPES.items() if d == world.dtype)
    return settings(world.scene, use, dtype=dtype, device=str(world.device))


def first_difference(a: dict, b: dict) -> tuple[str, Any, Any] | None:
    """The first key (in :data:`RULES`' order) whose values differ, descending into a section
    (a dataclass) to the field that differs: ``("optimizer.cmaes.population", 40, 8)``; None if
    they agree."""
    for key in a:
        if a[key] != b[key]:
            return _inside(key, a[key], b[key])
    return None


def _inside(key: str, a: Any, b: Any) -> tuple[str, Any, Any]:
    if dataclasses.is_dataclass(a) and type(a) is type(b):
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            if x != y:
                return _inside(f"{key}.{f.name}", x, y)
    return key, a, b


def batch_key(scene) -> tuple:
    """What scenes must share to swim in one batch, in and out of the truth (a hashable key)."""
    from .config import true_scene

    return tuple(settings(scene, BATCH).values()) + tuple(settings(true_scene(scene), BATCH).values())


def check_batch(worlds: list) -> None:
    """Worlds swum in one batch must agree in every :data:`BATCH` setting; else ConfigError naming
    the second file, the key and the first file."""
    first = world_settings(worlds[0], BATCH)
    for w in worlds[1:]:
        diff = first_difference(world_settings(w, BATCH), first)
        if diff:
            key, mine, theirs = diff
            raise ConfigError(w.scene.source, key, f"differs from {worlds[0].scene.source} ({_short(mine)} here, "
                              f"{_short(theirs)} there): scenes swum together must share it ({_why(key)})")


def library_settings(scene) -> dict[str, Any]:
    """The settings a library built from ``scene`` stores, by their stored names."""
    return {r.stored: r.of(scene, None, None) for r in RULES if LIBRARY in r.uses}


def check_library(source: str, stored: dict, checksum: str, scene) -> None:
    """A library (``source``, its ``stored`` settings and agent ``checksum``) serves ``scene`` only
    if built for its agent and with every setting it stores as the scene has it (:data:`LIBRARY`);
    else ConfigError naming the library, the key and the scene. A setting that a library from
    before a rule lacks is not checked; one it holds that no rule names never agrees."""
    mine = scene.agent.checksum()
    if mine != checksum:
        raise ConfigError(source, "agent_checksum", f"built for another agent ({checksum}); "
                          f"{scene.source} swims {scene.agent.source} ({mine})")
    want = library_settings(scene)
    for name, value in stored.items():
        if want.get(name) != value:
            rule = next((r for r in RULES if r.stored == name), None)
            why = f" ({rule.key}: {rule.why})" if rule else " (a setting this torchagent does not know)"
            raise ConfigError(source, f"settings.{name}", f"built for {value!r}, {scene.source} has "
                              f"{want.get(name)!r}{why}")


def same_world(scene, dtype: str, device: str, like) -> bool:
    """Whether a world of ``scene`` on ``dtype`` and ``device`` may reuse ``like``'s agent model
    and water: every :data:`WORLD` setting agrees."""
    return first_difference(settings(scene, WORLD, dtype=dtype, device=device), world_settings(like, WORLD)) is None


def _why(key: str) -> str:
    return next(r.why for r in RULES if key == r.key or key.startswith(r.key + "."))


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
