"""Declarative configuration: each default and bound written once, on the dataclass field, and
read by one generic section parser; the CLI's choices are the registries' names."""
from __future__ import annotations

import dataclasses
import math
import re

import pytest

from torchagent import config
from torchagent.config import ConfigError, load_scene
from torchagent.reading import Section, parse_section, setting

from .conftest import SCENES

STRAIGHT = SCENES / "straight.yaml"


@dataclasses.dataclass(frozen=True)
class _Toy:
    dt: float = setting(0.5, lo=0.0, lo_open=True, hi=1.0)
    backend: str = setting("auto", choices={"auto": 0, "native": 1, "compiled": 2, "eager": 3})  # one line
    seed: int | None = setting(None, lo=0)
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)


def _toy(data):
    return parse_section(_Toy, Section(data, "toy.yaml", "sim"))


def test_a_field_is_one_line_with_its_default_choices_and_messages():
    assert _toy({}) == _Toy()
    assert _toy({"backend": "eager", "seed": 3, "axis": [1, 0, 0]}) == _Toy(backend="eager", seed=3, axis=(1.0, 0.0, 0.0))
    for data, message in (({"backend": "fast"}, "toy.yaml: sim.backend: must be one of auto, native, compiled, eager"),
                          ({"dt": 0}, "toy.yaml: sim.dt: must be > 0"), ({"seed": -1}, "toy.yaml: sim.seed: must be >= 0"),
                          ({"axis": [1, 0]}, "toy.yaml: sim.axis: must be a 3 list of numbers"),
                          ({"bakend": "eager"}, "toy.yaml: sim.bakend: unknown key (known: axis, backend, dt, seed)")):
        with pytest.raises(ConfigError) as err:
            _toy(data)
        assert str(err.value).startswith(message), str(err.value)


SECTIONS = {"water": config.WaterConfig, "sim": config.SimConfig, "planner": config.PlannerConfig,
            "optimizer.mgg": config.MGGConfig, "optimizer.cmaes": config.CMAESConfig,
            "observation_noise": config.ObservationNoiseConfig, "truth": config.TruthConfig,
            "start": config.StartConfig}


def _bounded():
    for prefix, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            for end in ("lo", "hi"):
                if end in f.metadata:
                    yield f"{prefix}.{f.name}", end, f.metadata[end], f.metadata.get("lo_open", False)


@pytest.mark.parametrize("key,end,bound,lo_open", list(_bounded()))
def test_every_bound_written_on_a_field_is_the_one_a_scene_is_held_to(key, end, bound, lo_open):
    """A value on the bound is read (unless the bound is open), one step past it fails naming the key."""
    past = bound - max(1.0, abs(bound)) if end == "lo" else bound + max(1.0, abs(bound))
    past = int(past) if isinstance(bound, int) else past
    with pytest.raises(ConfigError, match=re.escape(f"straight.yaml: {key}: must be")):
        load_scene(STRAIGHT, [f"{key}={past}"])
    if not (end == "lo" and lo_open):
        scene = load_scene(STRAIGHT, [f"{key}={bound}"])
        section = scene
        for part in key.split("."):
            section = getattr(section, part)
        assert section == bound


def test_a_scene_that_says_nothing_but_its_path_has_the_dataclasses_defaults():
    import yaml

    data = {"agent": str(SCENES / "agents" / "jellyfish.yaml"), "path": yaml.safe_load(STRAIGHT.read_text())["path"]}
    scene = config.parse_scene(data, "bare.yaml")
    assert scene.water == config.WaterConfig() and scene.sim == config.SimConfig()
    assert scene.optimizer == config.OptimizerConfig() and scene.optimizer.bounds_a == (-math.pi / 6, math.pi / 6)
    assert scene.planner == config.PlannerConfig() and scene.start == config.StartConfig()
    assert scene.truth == config.TruthConfig() and scene.observation_noise == config.ObservationNoiseConfig()
    assert scene.seed == 0 and scene.agent.amplitude_limit == config.DEFAULT_AMPLITUDE_LIMIT


def test_the_choices_are_the_registries():
    """The sim section's and the CLI's choices are read from the registries, not copied."""
    from controllers.adaptive import ESTIMATORS
    from controllers.evaluate import METHODS
    from controllers.lookup import BLENDS
    from controllers.shards import ENGINES
    from torchagent.cli import build_parser
    from torchagent.integrators import INTEGRATORS

    meta = {f.name: f.metadata for f in dataclasses.fields(config.SimConfig)}
    assert meta["integrator"]["choices"] is INTEGRATORS and meta["dtype"]["choices"] is config.DTYPES
    assert {f.name: f for f in dataclasses.fields(config.OptimizerConfig)}["method"].metadata["choices"] \
        is config.OPTIMIZER_SECTIONS
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices

    def choices(command, dest):
        return next(a.choices for a in sub[command]._actions if a.dest == dest)

    assert choices("plan", "dtype") == choices("simulate", "dtype") == list(config.DTYPES)
    assert choices("adapt", "blend") == list(BLENDS) and choices("adapt", "estimator") == list(ESTIMATORS)
    assert choices("evaluate", "methods") == list(METHODS)
    lib = next(a for a in sub["library"]._actions if a.dest == "library_command").choices
    assert next(a.choices for a in lib["build"]._actions if a.dest == "engine") == list(ENGINES)


def test_every_shipped_yaml_file_reads_as_pyyamls_own_safe_loader_reads_it():
    """``load_yaml`` parses with libyaml where PyYAML has it; the values must be the pure-Python
    safe loader's, on every shipped scene, agent, case, spec and diagnosis file."""
    import yaml

    from torchagent.reading import load_yaml

    files = sorted([*SCENES.rglob("*.yaml"), *(SCENES.parent / "tools").rglob("*.yaml")])
    assert len(files) > 30
    for path in files:
        text = path.read_text()
        assert load_yaml(text) == yaml.load(text, Loader=yaml.SafeLoader), path


def test_bad_yaml_is_one_line_naming_the_file_and_its_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("water:\n  density: [1000,\n  current: 2\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml.*not valid YAML at line \d"):
        load_scene(bad)
