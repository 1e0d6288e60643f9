"""The simulate command, scene validation and run files, through the CLI as a user runs them."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import yaml

from torchagent.cli import main
from torchagent.config import ConfigError, load_scene
from torchagent.runfile import load_run, save_run

from .cli_helpers import STROKES, _run, _scene_with
from .conftest import ROOT, SCENES


def test_simulate_writes_a_documented_run_file(tmp_path, capsys):
    out = tmp_path / "run.npz"
    code, stdout, _ = _run(["simulate", SCENES / "straight.yaml", "--strokes", STROKES, "-o", out, "--forces"], capsys)
    assert code == 0 and "body lengths" in stdout
    with np.load(out, allow_pickle=False) as data:
        T = 3 * 60 + 1
        assert data["time"].shape == (T,)
        assert data["position"].shape == (T, 3)
        assert data["orientation"].shape == (T, 4)
        assert data["strokes"].shape == (3, 8, 2)
        assert data["current"].shape == (T, 3)
        assert data["forces"].shape == (T, 128, 3) and data["elements"].shape == (T, 128, 3)
        # the element centres surround the centre of mass, within a body length
        off = np.linalg.norm(data["elements"] - data["position"][:, None], axis=-1)
        assert off.max() < 0.84 and off.min() > 0.01
        assert yaml.safe_load(str(data["scene"]))["path"]["control_points"][3] == [2.4, 0, 0]
        np.testing.assert_allclose(np.linalg.norm(data["orientation"], axis=1), 1.0, atol=1e-6)
        assert data["position"][-1, 0] > 0.3  # the symmetric stroke swims forward along +x
        assert str(data["step"]) == "eager" and str(data["step_target"]) == "" and int(data["step_vec_bytes"]) == 0
    run = load_run(out)
    assert run.agent_config().patches.shape == (8, 4, 4, 3)


def test_set_overrides_a_scene_value(tmp_path, capsys):
    out = tmp_path / "run.npz"
    code, _, _ = _run(["simulate", SCENES / "straight.yaml", "--strokes", STROKES, "-o", out,
                       "--set", "water.current=[0, 0.2, 0]"], capsys)
    assert code == 0
    run = load_run(out)
    np.testing.assert_allclose(run["current"][-1], [0, 0.2, 0])
    assert run["position"][-1, 1] > 0.1


@pytest.mark.parametrize("changes,message", [
    ({"water__density": -5}, "water.density: must be > 0"),
    ({"water__densty": 5}, "water.densty: unknown key"),
    ({"sim__dt": "fast"}, "sim.dt: must be a number"),
    ({"sim__dt": float("nan")}, "sim.dt: must be finite"),
    ({"sim__steps_per_cycle": 1.5}, "sim.steps_per_cycle: must be an integer"),
    ({"sim__integrator": "leapfrog"}, "sim.integrator: must be one of euler, heun, rk4"),
    ({"path__control_points": [[0, 0, 0], [1, 0, 0]]}, "path.control_points: must be a 4x3 list"),
    ({"water__current": [0, float("inf"), 0]}, "water.current: must hold finite numbers"),
    ({"agent": "missing.yaml"}, "agent: agent file"),
    ({"water__current": [{"t": 0, "velocity": [0, 0, 0]}, {"t": 0, "velocity": [1, 0, 0]}]}, "schedule times must increase"),
])
def test_bad_scenes_fail_with_one_clear_line(tmp_path, capsys, changes, message):
    scene = _scene_with(tmp_path, **changes)
    code, _, err = _run(["simulate", scene, "--strokes", STROKES, "-o", tmp_path / "r.npz"], capsys)
    assert code == 2
    assert message in err and str(scene) in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "r.npz").exists()


def test_bad_agent_file_names_file_and_key(tmp_path, capsys):
    agent = yaml.safe_load((SCENES / "agents" / "jellyfish.yaml").read_text())
    agent["groups"][2]["points"][0] = [9, 0, 0]
    apath = tmp_path / "agent.yaml"
    apath.write_text(yaml.safe_dump(agent))
    scene = _scene_with(tmp_path, agent=str(apath))
    code, _, err = _run(["simulate", scene, "--strokes", STROKES, "-o", tmp_path / "r.npz"], capsys)
    assert code == 2 and f"{apath}: groups[2].points: [9, 0, 0] is out of range" in err


def test_bad_strokes_and_yaml(tmp_path, capsys):
    bad = tmp_path / "s.yaml"
    bad.write_text("strokes: [[[0.1, 1.5]]]\n")
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", bad, "-o", tmp_path / "r.npz"], capsys)
    assert code == 2 and "strokes: must be a Nx8x2 list" in err
    bad.write_text("strokes: [" + ",".join(["[" + ",".join(["[0.1, 1.5]"] * 8) + "]"]) + "]\n")
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", bad, "-o", tmp_path / "r.npz"], capsys)
    assert code == 2 and "b must lie in (0, 1)" in err
    bad.write_text("strokes: [[[0.1, 0.5]]\n  - oops: {\n")
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", bad, "-o", tmp_path / "r.npz"], capsys)
    assert code == 2 and "not valid YAML" in err


def test_bad_override(tmp_path, capsys):
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", STROKES, "-o", tmp_path / "r.npz",
                         "--set", "sim.dt"], capsys)
    assert code == 2 and "key=value" in err
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", STROKES, "-o", tmp_path / "r.npz",
                         "--set", "seed.x=1"], capsys)
    assert code == 2 and "seed: is not a section" in err


def test_unavailable_device_is_a_clear_error(tmp_path, capsys):
    import torch
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", STROKES, "-o", tmp_path / "r.npz",
                         "--device", "cuda"], capsys)
    assert code == 2 and "CUDA is not available" in err


def test_corrupt_run_files_are_rejected(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="not a readable .npz"):
        load_run(bad)
    save_run(tmp_path / "short.npz", {"time": np.zeros(3)})
    with pytest.raises(ConfigError, match="position: missing"):
        load_run(tmp_path / "short.npz")


def test_every_command_has_help(capsys):
    """Every command's --help, in this process (a process each took most of a minute and a half on
    a busy 2-core machine); one of them as its own process too, through the module's entry point."""
    from torchagent.cli import build_parser
    ap = build_parser()
    sub = next(a for a in ap._actions if a.__class__.__name__ == "_SubParsersAction")
    assert "simulate" in sub.choices
    for name in sub.choices:
        with pytest.raises(SystemExit) as done:
            main([name, "--help"])
        assert done.value.code == 0 and f"usage: torchagent {name}" in capsys.readouterr().out, name
    r = subprocess.run([sys.executable, "-m", "torchagent.cli", "plan", "--help"], capture_output=True, text=True,
                       cwd=ROOT)
    assert r.returncode == 0 and "usage: torchagent plan" in r.stdout


def test_shipped_scenes_load():
    for path in SCENES.glob("*.yaml"):
        load_scene(path)


def test_a_diverging_simulation_is_an_error_not_nans(tmp_path, capsys):
    out = tmp_path / "r.npz"
    code, _, err = _run(["simulate", SCENES / "straight.yaml", "--strokes", STROKES, "-o", out,
                         "--set", "sim.dt=0.5", "--set", "sim.steps_per_cycle=4", "--set", "water.density=100000"],
                        capsys)
    assert code == 2 and "sim.dt: the simulation diverged at step" in err
    assert not out.exists()


def test_sim_defaults_have_one_source():
    """A scene without a ``sim`` section, ``SimParams()`` and ``rollout``'s default all give
    ``SimConfig()``'s values (so changing one default there changes it everywhere)."""
    import inspect
    from dataclasses import asdict

    from torchagent.config import SimConfig, parse_scene
    from torchagent.rollout import SimParams, rollout
    data = yaml.safe_load((SCENES / "straight.yaml").read_text())
    data.pop("sim", None)
    assert parse_scene(data, "scene.yaml", base_dir=SCENES).sim == SimConfig()
    assert inspect.signature(rollout).parameters["sim"].default == SimParams() == SimParams.of(SimConfig())
    assert set(asdict(SimParams())) <= set(asdict(SimConfig()))


def test_output_piped_into_a_reader_that_stops_ends_without_a_traceback():
    import subprocess
    import sys

    # `true` reads nothing and exits: every line the command prints meets a closed pipe
    lib = ROOT / "controllers" / "libraries" / "jellyfish.npz"
    cmd = f"{sys.executable} -m torchagent.cli library info {lib} | true"
    done = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=120)
    assert "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr, done.stderr


def _parsers(parser, path=()):
    """Every (command path, parser) of the torchagent parser, subcommands included."""
    import argparse

    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, path + (name,))


def test_every_command_and_subcommand_has_help(capsys):
    from torchagent.cli import build_parser

    paths = [path for path, _ in _parsers(build_parser())]
    assert ("library", "grow") in paths and ("library", "info") in paths
    for path in paths:
        with pytest.raises(SystemExit) as done:
            main([*path, "--help"])
        out = capsys.readouterr().out
        assert done.value.code == 0 and out.startswith(f"usage: {' '.join(('torchagent',) + path)}"), path


def test_the_console_script_is_the_cli_main():
    import configparser
    import importlib

    cfg = configparser.ConfigParser()
    cfg.read(ROOT / "setup.cfg")
    target = dict(line.split(" = ") for line in cfg["options.entry_points"]["console_scripts"].split("\n") if line)
    module, name = target["torchagent"].split(":")
    assert getattr(importlib.import_module(module), name) is main


def test_verification_options_make_the_adaptive_config():
    from controllers.adaptive import AdaptiveConfig, config_of
    from torchagent.cli import build_parser

    ap = build_parser()
    for command in (["adapt", "straight", "-o", "r.npz"], ["evaluate", "adaptive", "-o", "out"]):
        default = config_of(ap.parse_args(command))
        assert default == AdaptiveConfig()  # the options' defaults are the config's
        set_ = config_of(ap.parse_args(command + ["--no-runners-up", "--spin-weight", "2", "--estimator",
                                                  "last-cycle", "--robust", "0", "--fallback", "0",
                                                  "--fallback-tail", "2"]))
        assert set_ == AdaptiveConfig(runners_up=False, spin_weight=2.0, estimator="last-cycle", robust=0, fallback=0,
                                      fallback_tail=2)
    with pytest.raises(ConfigError, match="--fallback-tail"):  # out of range: the option named
        from torchagent.cli.common import adaptive_config
        adaptive_config(ap.parse_args(["evaluate", "adaptive", "-o", "out", "--fallback-tail", "9"]))


def test_replayed_strokes_must_fit_the_agent_that_replays_them():
    from torchagent.config import check_replayed

    agent = load_scene(SCENES / "straight.yaml").agent
    strokes = np.zeros((2, 8, 2))
    strokes[..., 1] = 0.5
    check_replayed(strokes, "old.npz", 8, agent)
    with pytest.raises(ConfigError, match=r"old.npz: strokes: has 7 groups, .*jellyfish.yaml has 8"):
        check_replayed(strokes[:, :7], "old.npz", 8, agent)
    strokes[1, 3, 0] = -(agent.amplitude_limit + 1e-9)
    with pytest.raises(ConfigError, match=rf"cycle 1, group 3: \|a\| must be <= {agent.amplitude_limit:g} rad"):
        check_replayed(strokes, "old.npz", 8, agent)


def test_adaptive_settings_are_checked_by_the_config_and_named_by_their_option(capsys):
    from controllers.adaptive import AdaptiveConfig
    from torchagent.cli import build_parser, main

    for change, name in (({"fallback": 5}, "fallback"), ({"blend": "mean"}, "blend"), ({"k": 0}, "k"),
                         ({"fallback_sigma": 0.0}, "fallback_sigma")):
        with pytest.raises(ConfigError, match=rf"^{name}: must"):
            AdaptiveConfig(**change).check()
    args = build_parser().parse_args(["adapt", "straight", "-o", "r.npz"])
    assert (args.k, args.blend, args.refine) == (AdaptiveConfig().k, AdaptiveConfig().blend, AdaptiveConfig().refine)
    assert main(["evaluate", "adaptive", "-o", "/tmp/never", "--fallback", "5", "-q"]) != 0
    err = capsys.readouterr().err
    assert err.startswith("torchagent evaluate: error: --fallback: must be 0") and "Traceback" not in err
