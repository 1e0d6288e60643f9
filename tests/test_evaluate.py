"""Evaluation (controllers/evaluate.py): cases files and the tables ``evaluate`` writes."""
from __future__ import annotations

import json

import pytest
import yaml

from torchagent.cli import main
from torchagent.config import ConfigError

from .conftest import FAST_STEP, SCENES


def test_a_cases_file_takes_truth_and_noise(tmp_path):
    from controllers.evaluate import case_scene, load_cases, told_truth

    cases = load_cases(SCENES / "cases" / "robust.yaml")
    by = {c.name: c for c in cases.cases}
    sc = case_scene(cases, by["side_drag_noise"])
    assert sc.truth.drag_scale == 1.2 and sc.observation_noise.position == 0.01
    told = told_truth(sc)
    assert told.truth.empty and told.observation_noise.empty and told.agent.drag[-1, 1] == 1.2 * sc.agent.drag[-1, 1]
    assert case_scene(cases, by["side_drag_noise"], still=True).truth.empty
    (tmp_path / "c.yaml").write_text(f"cases: [{{scene: {SCENES / 'straight.yaml'}, truth: {{density: 0}}}}]\n")
    with pytest.raises(ConfigError, match=r"c.yaml: cases\[0\].truth.density: must be > 0"):
        load_cases(tmp_path / "c.yaml")
    assert "truth" not in yaml.safe_load(told.text) and told.text.startswith("# told the truth")


def test_evaluate_writes_both_tables_with_every_column(tmp_path, small_library, capsys):
    from controllers.evaluate import COLUMNS

    _, lib_path = small_library
    cases = tmp_path / "cases.yaml"
    cases.write_text(yaml.safe_dump({
        "plan": {"optimizer": {"method": "cmaes", "cmaes": {"population": 6, "generations": 2}}},
        "reoptimize": {"optimizer": {"method": "cmaes", "cmaes": {"population": 6, "generations": 2}}},
        "refine": 8,
        "cases": [{"name": "side", "scene": str(SCENES / "straight.yaml"), "current": [0.0, 0.03, 0.0]},
                  {"name": "switch", "scene": str(SCENES / "straight.yaml"), "held_out": True,
                   "current": [{"t": 0, "velocity": [0, 0.03, 0]}, {"t": 2, "velocity": [0, 0.03, 0]},
                               {"t": 2.5, "velocity": [0, -0.03, 0]}]}]}))
    # a small escalation cap: the test stays quick
    code = main(["evaluate", str(cases), "--library", str(lib_path), "-o", str(tmp_path / "ev"), "--backend", FAST_STEP,
                 "-q", "--set", "planner.max_cycles=3", "--fallback", "40"])
    assert code == 0, capsys.readouterr().err
    table = json.loads((tmp_path / "ev" / "table.json").read_text())["rows"]
    assert len(table) == 8 and {r["method"] for r in table} == {"replay", "adaptive", "adaptive+refine", "reoptimize"}
    for r in table:
        assert set(COLUMNS) <= set(r)
        assert r["cycles"] == 3 and r["max_distance_bl"] >= r["mean_distance_bl"] > 0
    md = (tmp_path / "ev" / "table.md").read_text().splitlines()
    assert md[0] == "| " + " | ".join(COLUMNS) + " |" and len(md) == 2 + 8
    by = {(r["case"], r["method"]): r for r in table}
    assert by[("side", "replay")]["rollouts_per_cycle"] == 0 and by[("side", "reoptimize")]["rollouts_per_cycle"] == 12
    assert by[("side", "adaptive")]["estimate_error_m_s"] < 0.005  # it sensed the side current
    assert by[("switch", "adaptive")]["recovery_cycles"] is not None  # the switch is seen and measured
    assert by[("side", "adaptive+refine")]["rollouts_per_cycle"] > by[("side", "adaptive")]["rollouts_per_cycle"]
    assert len(list((tmp_path / "ev" / "runs").glob("*.npz"))) == 8
