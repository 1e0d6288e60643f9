"""Every shipped scene, agent, strokes, build spec and cases file parses to exactly the config
objects it parsed to before the configuration became declarative (fixture written then, by
``python -m tests.config_snapshot``). A setting added since, while it holds its default, is
not a difference: a new field changes no old file's parse."""
from __future__ import annotations

import json
from pathlib import Path

from .config_snapshot import SCENES, digests, snapshot

FIXTURE = Path(__file__).parent / "fixtures" / "config_snapshot.json"


def test_every_shipped_file_parses_as_before():
    want = json.loads(FIXTURE.read_text())
    got = digests(snapshot(known=want.pop("@schema")))
    assert sorted(got) == sorted(want), "the shipped files changed: regenerate the fixture only on purpose"
    differ = [f"{name}: {part}" for name in want for part in sorted(set(want[name]) | set(got[name]))
              if want[name].get(part) != got[name].get(part)]
    assert not differ, "parsed differently: " + "; ".join(differ[:10])


def test_the_snapshot_sees_a_value_one_ulp_off():
    """The comparison can fail, and names the part: sim.dt one ulp larger changes only ``sim.dt``."""
    import math
    from dataclasses import replace

    from torchagent.config import load_scene

    from .config_snapshot import canon

    scene = load_scene(SCENES / "straight.yaml")
    nudged = replace(scene, sim=replace(scene.sim, dt=math.nextafter(scene.sim.dt, 1.0)))
    before, after = digests({"s": canon(scene)})["s"], digests({"s": canon(nudged)})["s"]
    assert [k for k in before if before[k] != after[k]] == ["sim.dt"]


def test_a_setting_added_since_counts_only_off_its_default():
    import dataclasses

    from torchagent.config import SimConfig, load_scene

    from .config_snapshot import canon

    @dataclasses.dataclass(frozen=True)
    class SimConfig2(SimConfig):  # SimConfig with one more field, as a later setting adds one
        backend: str = "auto"

    SimConfig2.__name__ = "SimConfig"
    scene = load_scene(SCENES / "straight.yaml")
    known = {"SimConfig": [f.name for f in dataclasses.fields(SimConfig)]}
    grown = dataclasses.replace(scene, sim=SimConfig2(**dataclasses.asdict(scene.sim)))
    assert canon(grown, known=known) == canon(scene, known=known)
    assert canon(dataclasses.replace(grown, sim=dataclasses.replace(grown.sim, backend="eager")), known=known) \
        != canon(scene, known=known)
