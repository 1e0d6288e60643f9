"""One compatibility rule: the table of settings that must agree for a batch, a library and a
reused world, and the one checker every check is."""
from __future__ import annotations

import dataclasses

import pytest

from torchagent import agree
from torchagent.config import ConfigError, load_scene
from torchagent.scene import build_world

from .conftest import SCENES

STRAIGHT = SCENES / "straight.yaml"


@pytest.fixture(scope="module")
def base():
    return build_world(load_scene(STRAIGHT))


def _world(base, over, **kw):
    return build_world(load_scene(STRAIGHT, over), like=base, **kw)


@pytest.mark.parametrize("over,key", [
    (["sim.dt=0.02"], "sim.dt"), (["sim.steps_per_cycle=30"], "sim.steps_per_cycle"),
    (["sim.resolution=3"], "sim.resolution"), (["sim.integrator=rk4"], "sim.integrator"),
    (["water.density=1000"], "water.density"), (["water.facing_only=true"], "water.facing_only"),
    (["optimizer.cmaes.population=8"], "optimizer.cmaes.population"), (["planner.max_cycles=3"], "planner.max_cycles"),
])
def test_a_batch_names_the_first_setting_that_differs(base, over, key):
    other = _world(base, over)
    with pytest.raises(ConfigError) as err:
        agree.check_batch([base, other])
    text = str(err.value)
    assert text.startswith(f"{STRAIGHT}: {key}: differs from {STRAIGHT} (") and "\n" not in text
    agree.check_batch([base, _world(base, [])])  # the same settings, another current and seed: fine
    agree.check_batch([base, _world(base, ["water.current=[0, 0.1, 0]", "seed=4", "planner.max_cycles=40"])])


def test_a_batch_on_two_dtypes_is_refused_even_when_the_files_agree(base):
    """The dtype a world is built on counts, not the one its file names (--dtype overrides it)."""
    with pytest.raises(ConfigError, match=r"sim\.dtype: differs from .*'float64' here, 'float32' there"):
        agree.check_batch([base, build_world(load_scene(STRAIGHT), dtype="float64")])
    agree.check_batch([build_world(load_scene(STRAIGHT, ["sim.dtype=float64"])),
                       build_world(load_scene(STRAIGHT), dtype="float64")])


def test_a_world_is_reused_only_when_its_world_settings_agree(base):
    assert _world(base, ["water.current=[0, 0.1, 0]", "sim.dt=0.02"]).model is base.model  # dt is not the model's
    for over, kw in ((["water.density=1000"], {}), (["sim.resolution=3"], {}), ([], {"dtype": "float64"})):
        w = _world(base, over, **kw)
        assert w.model is not base.model
        assert not agree.same_world(w.scene, kw.get("dtype", w.scene.sim.dtype), "cpu", base)


def test_a_library_names_the_stored_setting_the_scene_key_and_both_files(base):
    stored = agree.library_settings(base.scene)
    assert set(stored) == {"dt", "steps_per_cycle", "resolution", "integrator", "density", "facing_only", "weights",
                           "return_band"}
    agree.check_library("lib.npz", stored, base.scene.agent.checksum(), base.scene)
    with pytest.raises(ConfigError) as err:
        agree.check_library("lib.npz", stored | {"return_band": 0.2}, base.scene.agent.checksum(), base.scene)
    assert str(err.value).startswith(f"lib.npz: settings.return_band: built for 0.2, {STRAIGHT} has 0.1 "
                                     "(planner.return_band: ")
    old = {k: v for k, v in stored.items() if k != "return_band"}  # a library from before the setting
    agree.check_library("lib.npz", old, base.scene.agent.checksum(), load_scene(STRAIGHT, ["planner.return_band=0.3"]))
    with pytest.raises(ConfigError, match="lib.npz: agent_checksum: built for another agent"):
        agree.check_library("lib.npz", stored, "0" * 16, base.scene)


def test_a_rule_added_to_the_table_holds_in_every_check(base, monkeypatch):
    """The checks read the one table: a rule on the seed makes the batch, the library and the
    world reuse all ask for one seed."""
    rule = agree.Rule("seed", lambda s, dt, dev: s.seed, (agree.BATCH, agree.LIBRARY, agree.WORLD), "a test", "seed")
    monkeypatch.setattr(agree, "RULES", agree.RULES + (rule,))
    other = _world(base, ["seed=3"])
    assert other.model is not base.model
    with pytest.raises(ConfigError, match=r"seed: differs from .*\(a test\)"):
        agree.check_batch([base, other])
    with pytest.raises(ConfigError, match="settings.seed: built for 0"):
        agree.check_library("lib.npz", agree.library_settings(base.scene), base.scene.agent.checksum(), other.scene)
    assert agree.batch_key(base.scene) != agree.batch_key(other.scene)


def test_cases_swim_together_when_in_and_out_of_the_truth_they_agree():
    a, b = load_scene(STRAIGHT), load_scene(STRAIGHT, ["water.current=[0, 0.05, 0]"])
    assert agree.batch_key(a) == agree.batch_key(b)
    assert agree.batch_key(a) != agree.batch_key(load_scene(STRAIGHT, ["truth={density: 1100}"]))
    assert agree.batch_key(a) == agree.batch_key(load_scene(STRAIGHT, ["truth={current: [0, 0.1, 0]}"]))
    assert agree.batch_key(a) != agree.batch_key(load_scene(STRAIGHT, ["sim.dtype=float64"]))


def test_every_rule_names_a_scene_key_a_use_and_a_reason():
    from torchagent.config import SceneConfig

    sections = {f.name: f.type for f in dataclasses.fields(SceneConfig)}
    for r in agree.RULES:
        assert r.key.split(".")[0] in sections and r.uses and set(r.uses) <= {agree.BATCH, agree.LIBRARY, agree.WORLD}
        assert r.why and (r.stored is not None) == (agree.LIBRARY in r.uses)
