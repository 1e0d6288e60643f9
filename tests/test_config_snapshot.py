"""Every shipped scene, agent, strokes, build spec and cases file parses to exactly the config
objects it parsed to before the configuration became declarative (fixture written then, by
``python -m tests.config_snapshot``)."""
from __future__ import annotations

import json
from pathlib import Path

from .config_snapshot import SCENES, digests, snapshot

FIXTURE = Path(__file__).parent / "fixtures" / "config_snapshot.json"


def test_every_shipped_file_parses_as_before():
    want = json.loads(FIXTURE.read_text())
    got = digests(snapshot())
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
