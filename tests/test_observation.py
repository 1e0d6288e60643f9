"""The truth apart from the belief and the sensors' noise (torchagent/observation.py, a scene's
``truth`` and ``observation_noise``): what is simulated, what is seen, and bad values as one line."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import yaml

from controllers.adaptive import AdaptiveController
from controllers.replay import ReplayController
from controllers.swim import swim
from torchagent.cli import main
from torchagent.config import ObservationNoiseConfig, load_scene
from torchagent.observation import TANGENT, difference, noise_sd, observe, perturb
from torchagent.rollout import State
from torchagent.scene import build_world, truth_world

from .adaptive_helpers import NOISE, adapt_run, lib  # noqa: F401 (lib: a fixture)
from .conftest import SCENES, random_strokes


def test_an_empty_truth_swims_as_no_truth_bit_for_bit(lib):
    over = ["water.current=[0, 0.02, 0]"]
    a = adapt_run(lib, over, 3)
    b = adapt_run(lib, over + ["truth={}", "observation_noise={seed: 3}"], 3)
    for key in ("position", "orientation", "momentum", "angular_momentum", "strokes", "current_estimate"):
        np.testing.assert_array_equal(a[key], b[key])
    assert "observed_position" not in b  # no noise: nothing else was observed


def test_the_swim_simulates_the_truth(world64):
    """Replayed strokes in a scene whose truth is denser water swim as in a scene of that water."""
    strokes = random_strokes(torch.Generator().manual_seed(1), 1, 2, world64.model.n_groups)[0].numpy()
    scenes = [load_scene(SCENES / "straight.yaml", ["sim.dtype=float64", *over])
              for over in (["truth={density: 1173, drag_scale: 1.2, current: [0, 0.03, 0]}"],
                           ["water.density=1173", "water.current=[0, 0.03, 0]"])]
    worlds = [build_world(s) for s in scenes]
    t = truth_world(worlds[0])
    assert t.water.density == 1173 and np.allclose(t.scene.agent.drag[:, 1], 1.2 * worlds[0].scene.agent.drag[:, 1])
    runs = [swim(w, ReplayController(strokes, dtype=torch.float64)).runs[0] for w in worlds]
    np.testing.assert_allclose(runs[0]["current"], runs[1]["current"])
    assert not np.allclose(runs[0]["position"], runs[1]["position"])  # the drag table differs too
    drag_only = load_scene(SCENES / "straight.yaml", ["sim.dtype=float64", "water.density=1173",
                                                      "water.current=[0, 0.03, 0]", "truth={drag_scale: 1.2}"])
    run2 = swim(build_world(drag_only), ReplayController(strokes, dtype=torch.float64)).runs[0]
    np.testing.assert_allclose(runs[0]["position"], run2["position"], rtol=0, atol=1e-12)


def test_observation_noise_has_the_stated_standard_deviations(world64):
    cfg = ObservationNoiseConfig(position=0.01, velocity=0.003, heading=2.0, spin=0.01)
    sd = noise_sd(cfg)
    B = 20000
    base = world64.start(1)
    q = torch.nn.functional.normalize(torch.tensor([[0.9, 0.1, -0.3, 0.2]], dtype=torch.float64), dim=-1)
    base = State(base.x, q, torch.tensor([[5.0, -2.0, 1.0]], dtype=torch.float64),
                 torch.tensor([[1.0, 2.0, -3.0]], dtype=torch.float64))
    states = State(*(t.expand(B, -1).contiguous() for t in base.astuple()))
    seen = observe(world64.model, states, sd, torch.Generator().manual_seed(0))
    d = difference(world64.model, seen, states)  # [B, 12]
    np.testing.assert_allclose(d.std(0).numpy(), sd.numpy(), rtol=0.03)
    assert d.mean(0).abs().max() < 4 * sd.max() / math.sqrt(B)
    assert abs(np.corrcoef(d[:, 0].numpy(), d[:, 6].numpy())[0, 1]) < 0.05  # independent
    quiet = observe(world64.model, states[:3], torch.zeros(12, dtype=torch.float64), torch.Generator())
    for a, b in zip(quiet.astuple(), states[:3].astuple()):
        assert torch.equal(a, b)


def test_perturb_and_difference_are_inverse(world64):
    g = torch.Generator().manual_seed(2)
    st = world64.start(5)
    st = State(st.x, st.q, torch.randn(5, 3, generator=g, dtype=torch.float64), torch.randn(5, 3, generator=g,
                                                                                          dtype=torch.float64))
    d = 0.1 * torch.randn(5, TANGENT, generator=g, dtype=torch.float64)
    np.testing.assert_allclose(difference(world64.model, perturb(world64.model, st, d), st).numpy(), d.numpy(),
                               atol=1e-12)


def test_the_same_noise_seed_repeats_a_swim_bit_for_bit(lib):
    a = adapt_run(lib, ["water.current=[0, 0.02, 0]", NOISE], 3)
    b = adapt_run(lib, ["water.current=[0, 0.02, 0]", NOISE], 3)
    c = adapt_run(lib, ["water.current=[0, 0.02, 0]", NOISE.replace("seed: 4", "seed: 5")], 3)
    for key in ("position", "strokes", "observed_position", "believed_position", "force_scale_estimate"):
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["observed_position"], c["observed_position"])
    cs = a["cycle_start"][:-1]
    assert not np.allclose(a["observed_position"], a["position"][cs])  # the controller saw noise
    assert np.abs(a["observed_position"] - a["position"][cs]).max() < 0.06


@pytest.mark.parametrize("setting, key", [
    ("truth.density=-3", "truth.density"),
    ("truth.drag_scale=0", "truth.drag_scale"),
    ("truth.lift_scale=abc", "truth.lift_scale"),
    ("truth.agent=missing.yaml", "truth.agent"),
    ("truth.current=[1, 2]", "truth.current"),
    ("truth.viscosity=1", "truth.viscosity"),
    ("observation_noise.position=-0.1", "observation_noise.position"),
    ("observation_noise.heading=400", "observation_noise.heading"),
    ("observation_noise.seed=1.5", "observation_noise.seed"),
    ("observation_noise.sigma=1", "observation_noise.sigma"),
])
def test_bad_truth_and_noise_values_are_one_line_errors(tmp_path, capsys, setting, key):
    rc = main(["adapt", str(SCENES / "straight.yaml"), "--set", setting, "-o", str(tmp_path / "r.npz"), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and f": {key}:" in err, err


def test_a_true_body_of_another_mass_is_seen_in_velocities(lib, tmp_path):
    """Sensors read velocities: a controller that believes 100 kg is shown the true velocity of
    a 120 kg body, not its momentum over 100 kg."""
    agent = yaml.safe_load((SCENES / "agents" / "jellyfish.yaml").read_text())
    agent["mass"] = 120.0
    (tmp_path / "heavy.yaml").write_text(yaml.safe_dump(agent))
    scene = load_scene(SCENES / "straight.yaml", [f"truth.agent={tmp_path / 'heavy.yaml'}", "planner.max_cycles=2",
                                                  "observation_noise={position: 0.0001}"])
    world = build_world(scene)
    run = swim(world, AdaptiveController(world, lib)).runs[0]
    assert run["agent"] and yaml.safe_load(str(run["agent"]))["mass"] == 120.0  # the run holds the true body
    true_v = run["momentum"][run["cycle_start"][1]] / 120.0
    np.testing.assert_allclose(run["believed_velocity"][1], true_v, atol=2e-3)
    np.testing.assert_allclose(run["observed_velocity"][1], true_v, rtol=1e-5, atol=1e-7)  # no velocity noise
