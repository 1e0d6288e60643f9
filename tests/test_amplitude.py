"""The stroke amplitude limit (issue 10, item 2): strokes, the agent file's limit, the run file and the
optimizer's bounds."""
from __future__ import annotations

import pytest
import yaml

from torchagent.runfile import load_run

from .cli_helpers import STROKES, _run, _scene_with
from .conftest import SCENES


def _strokes_file(tmp_path, a, cycles=2, bad=(1, 2)):
    s = [[[0.3, 0.3] for _ in range(8)] for _ in range(cycles)]
    s[bad[0]][bad[1]][0] = a
    path = tmp_path / "strokes.yaml"
    path.write_text(yaml.safe_dump({"strokes": s}))
    return path


def _one_line_error(code, err):
    assert code == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize("a", [5.0, -1.6])
def test_strokes_past_the_default_amplitude_limit_are_rejected(tmp_path, capsys, a):
    strokes = _strokes_file(tmp_path, a)
    out = tmp_path / "r.npz"
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", strokes, "-o", out], capsys)
    err = _one_line_error(code, err)
    assert f"{strokes}: strokes: cycle 1, group 2: |a| must be <= 1.5708 rad" in err and f"got {a:g}" in err
    assert not out.exists()


def test_strokes_at_the_amplitude_limit_are_simulated(tmp_path, capsys):
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", _strokes_file(tmp_path, -1.5707, cycles=1,
                                                                                          bad=(0, 2)),
                         "-o", tmp_path / "r.npz"], capsys)
    assert code == 0, err


def _agent_file(tmp_path, **changes):
    agent = yaml.safe_load((SCENES / "agents" / "jellyfish.yaml").read_text())
    agent.update(changes)
    apath = tmp_path / "agent.yaml"
    apath.write_text(yaml.safe_dump(agent))
    return apath


def test_the_agent_files_amplitude_limit_applies_to_strokes(tmp_path, capsys):
    apath = _agent_file(tmp_path, amplitude_limit=0.4)
    scene = _scene_with(tmp_path, agent=str(apath), optimizer={"bounds": {"a": [-0.4, 0.4]}})
    code, _, err = _run(["simulate", scene, "--strokes", STROKES, "-o", tmp_path / "r.npz"], capsys)
    err = _one_line_error(code, err)  # the symmetric stroke has a = 0.5236 on every group
    assert f"{STROKES}: strokes: cycle 0, group 0: |a| must be <= 0.4 rad (the agent's amplitude_limit)" in err


def test_the_amplitude_limit_travels_in_the_run_file(tmp_path, capsys):
    scene = _scene_with(tmp_path, agent=str(_agent_file(tmp_path, amplitude_limit=1.0)))
    out = tmp_path / "r.npz"
    code, _, err = _run(["simulate", scene, "--strokes", STROKES, "-o", out, "--set", "sim.steps_per_cycle=6"], capsys)
    assert code == 0, err
    assert load_run(out).agent_config().amplitude_limit == 1.0


@pytest.mark.parametrize("value,message", [(0, "must be > 0"), (-0.5, "must be > 0"), (3.5, "must be <= 3.14159"),
                                           ("wide", "must be a number")])
def test_a_bad_amplitude_limit_names_the_agent_file_and_key(tmp_path, capsys, value, message):
    apath = _agent_file(tmp_path, amplitude_limit=value)
    code, _, err = _run(["simulate", _scene_with(tmp_path, agent=str(apath)), "--strokes", STROKES,
                         "-o", tmp_path / "r.npz"], capsys)
    assert f"{apath}: amplitude_limit: {message}" in _one_line_error(code, err)


@pytest.mark.parametrize("bounds", [[-2.0, 0.5], [-0.5, 1.6]])
def test_optimizer_bounds_past_the_amplitude_limit_are_rejected(tmp_path, capsys, bounds):
    scene = _scene_with(tmp_path, optimizer={"bounds": {"a": bounds}})
    code, _, err = _run(["simulate", scene, "--strokes", STROKES, "-o", tmp_path / "r.npz"], capsys)
    err = _one_line_error(code, err)
    assert f"{scene}: optimizer.bounds.a: must lie within +-1.5708 rad" in err and str(bounds) in err
