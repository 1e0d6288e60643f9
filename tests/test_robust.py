"""Robust adaptation: truth apart from belief, observation noise, the belief filter."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from controllers.adaptive import AdaptiveConfig, AdaptiveController
from controllers.estimator import N, Belief, BeliefConfig
from controllers.library import load_library
from controllers.replay import ReplayController
from controllers.swim import swim
from torchagent.cli import main
import yaml

from torchagent.config import ConfigError, ObservationNoiseConfig, load_scene
from torchagent.observation import TANGENT, difference, noise_sd, observe, perturb
from torchagent.rollout import Current, State, rollout
from torchagent.scene import build_world, truth_world

from .conftest import ROOT, SCENES, random_strokes

SHIPPED = ROOT / "controllers" / "libraries" / "jellyfish.npz"
NOISE = "observation_noise={position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 4}"


@pytest.fixture(scope="module")
def lib():
    return load_library(SHIPPED)


def _adapt(lib, overrides, cycles, config=AdaptiveConfig(), dtype=None):
    world = build_world(load_scene(SCENES / "straight.yaml", list(overrides) + [f"planner.max_cycles={cycles}"]),
                        dtype=dtype)
    return swim(world, AdaptiveController(world, lib, config=config)).runs[0]


def test_an_empty_truth_swims_as_no_truth_bit_for_bit(lib):
    over = ["water.current=[0, 0.02, 0]"]
    a = _adapt(lib, over, 3)
    b = _adapt(lib, over + ["truth={}", "observation_noise={seed: 3}"], 3)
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
    a = _adapt(lib, ["water.current=[0, 0.02, 0]", NOISE], 3)
    b = _adapt(lib, ["water.current=[0, 0.02, 0]", NOISE], 3)
    c = _adapt(lib, ["water.current=[0, 0.02, 0]", NOISE.replace("seed: 4", "seed: 5")], 3)
    for key in ("position", "strokes", "observed_position", "believed_position", "force_scale_estimate"):
        np.testing.assert_array_equal(a[key], b[key])
    assert not np.array_equal(a["observed_position"], c["observed_position"])
    cs = a["cycle_start"][:-1]
    assert not np.allclose(a["observed_position"], a["position"][cs])  # the controller saw noise
    assert np.abs(a["observed_position"] - a["position"][cs]).max() < 0.06


def test_the_filter_converges_to_the_exact_current_in_a_closed_loop(lib):
    truth = np.array([0.02, -0.03, 0.01])
    run = _adapt(lib, [f"water.current={truth.tolist()}"], 8, dtype="float64")
    err = np.linalg.norm(run["current_estimate"] - truth, axis=1)
    assert np.allclose(run["current_estimate"][0], 0)
    assert err[3] < 0.1 * np.linalg.norm(truth) and err[-1] < 1e-3, err
    assert abs(run["force_scale_estimate"][-1] - 1) < 0.01 and abs(run["lift_factor_estimate"][-1] - 1) < 0.02
    std = run["current_std"][:, 0]
    assert std[0] == BeliefConfig().current_prior and std[-1] < 0.1 * std[0]  # the walk keeps it from zero


def test_a_known_density_error_is_identified(lib):
    run = _adapt(lib, ["water.current=[0, 0.02, 0]", "truth.density=1173"], 9)
    s = run["force_scale_estimate"]
    assert abs(s[-1] - 1173 / 1020) < 0.01, s
    assert abs(run["lift_factor_estimate"][-1] - 1) < 0.02, run["lift_factor_estimate"]  # a density is no lift error
    assert run["force_scale_std"][-1] < run["force_scale_std"][1]
    later = np.linalg.norm(run["current_estimate"][4:] - [0, 0.02, 0], axis=1)
    assert later.max() < 0.003, later


@pytest.mark.parametrize("truth, scale, lift", [("truth.drag_scale=1.2", 1.2, 1 / 1.2),
                                                 ("truth.lift_scale=0.85", 1.0, 0.85)])
def test_a_known_table_error_is_identified_as_a_scale_and_a_lift_factor(lib, truth, scale, lift):
    """A drag table off by 20% is a force scale of 1.2 and a lift factor of 1/1.2 (the lift table
    is right); a lift table off by 15% is a lift factor of 0.85 alone. Held at one force scale,
    the filter cannot hold either (MODEL.md section 8)."""
    run = _adapt(lib, ["water.current=[0, 0.02, 0]", truth], 9, dtype="float64")
    s, l = run["force_scale_estimate"], run["lift_factor_estimate"]
    assert abs(s[-1] - scale) < 0.03 and abs(l[-1] - lift) < 0.04, (s, l)
    assert run["lift_factor_std"][-1] < 0.5 * run["lift_factor_std"][0]
    later = np.linalg.norm(run["current_estimate"][5:] - [0, 0.02, 0], axis=1)
    assert later.max() < 0.003, later


def test_the_force_scale_estimator_holds_the_lift_factor_at_one(lib):
    over = ["water.current=[0, 0.02, 0]", "truth.lift_scale=0.85", "planner.max_cycles=3"]
    world = build_world(load_scene(SCENES / "straight.yaml", over))
    held = AdaptiveController(world, lib, config=AdaptiveConfig(estimator="force-scale", fallback=0))
    run = swim(world, held).runs[0]
    full = _adapt(lib, over[:2], 3, AdaptiveConfig(fallback=0))
    assert held.belief.forces[0, 1].item() == 1 and held.belief.cov[0, -1].abs().max().item() == 0
    assert held.belief.cov[0, :-1, :-1].diagonal().min().item() > 0
    assert "lift_factor_estimate" not in run and "lift_factor_std" not in run  # held: no estimate to record
    assert np.any(full["lift_factor_estimate"][1:] != 1)
    # one rollout fewer a cycle in the prediction (no lift column)
    assert run["rollouts"][1] == full["rollouts"][1] - 1


def test_told_the_current_the_filter_keeps_it_and_filters_the_state(lib):
    world = build_world(load_scene(SCENES / "straight.yaml", ["water.current=[0, 0.02, 0]", NOISE,
                                                              "planner.max_cycles=6"]))
    ctrl = AdaptiveController(world, lib, config=AdaptiveConfig(know_current=True))
    run = swim(world, ctrl, tell_current=True).runs[0]
    np.testing.assert_allclose(run["current_estimate"][1:], [[0, 0.02, 0]] * (len(run["strokes"]) - 1), atol=1e-7)
    assert np.all(run["current_std"][1:] == 0)
    cs = run["cycle_start"][:-1]
    belief = np.linalg.norm(run["believed_position"][2:] - run["position"][cs][2:], axis=1)
    seen = np.linalg.norm(run["observed_position"][2:] - run["position"][cs][2:], axis=1)
    assert belief.mean() < seen.mean()


def test_the_invariance_jacobian_equals_finite_differences_of_every_column(world64):
    """Translation and Galilean invariance give 6 of the 17 columns without a rollout: they must
    equal brute-force differences (a sign error in either would show here); the scale's and the
    lift factor's columns too."""
    model, water, sim = world64.model, world64.water, world64.sim
    belief = Belief(model, water, sim, 1, BeliefConfig(), torch.ones(12, dtype=torch.float64))
    g = torch.Generator().manual_seed(3)
    st = world64.start(1)
    st = State(st.x, st.q, model.mass * torch.tensor([[0.08, 0.02, -0.01]], dtype=torch.float64),
               torch.tensor([[2.0, -1.0, 0.5]], dtype=torch.float64))
    belief.reset(torch.tensor([0]), st)
    belief.current[0] = torch.tensor([0.01, 0.03, -0.005], dtype=torch.float64)
    belief.forces[0] = torch.tensor([1.1, 0.8])
    strokes = random_strokes(g, 1, 1, model.n_groups)[:, 0]
    nominal, F, spent = belief.predict(torch.tensor([0]), strokes, 0.0)
    assert spent == 12

    def end(delta: torch.Tensor) -> torch.Tensor:
        s = perturb(model, st, delta[None, :TANGENT])
        c = belief.current[0] + delta[TANGENT:TANGENT + 3]
        traj = rollout(model, water, strokes[:, None], s, Current.constant(c[None]), sim=sim, record=False,
                       force_scale=(belief.forces[0] + delta[-2:])[None])
        return difference(model, traj.final(), nominal)[0]

    h = 1e-6
    for col in range(N):
        e = torch.zeros(N, dtype=torch.float64)
        e[col] = h
        fd = (end(e) - end(-e)) / (2 * h)
        # the filter's own columns are forward differences of steps STEPS: 1% of a column's size
        np.testing.assert_allclose(F[0, :TANGENT, col].numpy(), fd.numpy(), rtol=0.02,
                                   atol=1e-2 * fd.abs().max().item() + 1e-9, err_msg=f"column {col}")


def test_robust_verification_spends_its_draws_and_zero_is_the_point_choice(lib):
    over = ["water.current=[0, 0.02, 0]"]
    robust = _adapt(lib, over, 2, AdaptiveConfig(robust=1))
    point = _adapt(lib, over, 2, AdaptiveConfig(robust=0))
    assert robust["rollouts"][1] == 12 + 3 * 9 and point["rollouts"][1] == 12 + 9  # 12: the prediction's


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


def test_a_diverged_prediction_restarts_the_belief_from_the_observation(world64):
    b = Belief(world64.model, world64.water, world64.sim, 1, BeliefConfig(), torch.ones(12, dtype=torch.float64))
    rows = torch.tensor([0])
    seen = world64.start(1)
    b.reset(rows, seen)
    b.current[0] = torch.tensor([0.01, 0.0, 0.0], dtype=torch.float64)
    nan = State(*(torch.full_like(t, float("nan")) for t in seen.astuple()))
    b.update(rows, nan, torch.full((1, N, N), float("nan"), dtype=torch.float64), seen)
    assert bool(b.changed[0]) and torch.isfinite(b.cov).all() and torch.isfinite(b.state.x).all()
    np.testing.assert_allclose(b.state.x.numpy(), seen.x.numpy())
    assert abs(float(b.current[0, 0]) - 0.01) < 1e-9


def test_a_told_current_stays_told_through_a_change(world64):
    b = Belief(world64.model, world64.water, world64.sim, 1, BeliefConfig(), torch.full((12,), 1e-4, dtype=torch.float64))
    rows = torch.tensor([0])
    seen = world64.start(1)
    b.reset(rows, seen)
    b.pin_current(rows, torch.tensor([[0.0, 0.02, 0.0]], dtype=torch.float64))
    far = State(seen.x + 0.5, seen.q, seen.P, seen.L)  # a huge innovation: a change is detected
    F = torch.eye(N, dtype=torch.float64)[None].clone()
    F[0, :TANGENT, TANGENT:TANGENT + 3] = 1.0  # the current moves the state: it would take a gain
    b.update(rows, seen, F, far)
    assert bool(b.changed[0])
    np.testing.assert_allclose(b.current[0].numpy(), [0.0, 0.02, 0.0], atol=1e-12)
    assert torch.linalg.eigvalsh(b.cov[0]).min() > -1e-12  # still a covariance


def test_report_and_the_overlay_show_the_lift_factor(tmp_path, capsys):
    from torchagent.runfile import load_run
    from torchagent.viz.frames import Playback

    out = tmp_path / "a.npz"
    assert main(["adapt", str(SCENES / "straight.yaml"), "-o", str(out), "--set", "water.current=[0, 0.02, 0]",
                 "--set", "truth.lift_scale=0.85", "--set", "planner.max_cycles=3", "--fallback", "0", "-q"]) == 0
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    run = load_run(out)
    last = run["lift_factor_estimate"][-1]
    assert f"lift factor believed (on the lift, on top of the force scale): {last:.3f} +- " in text
    assert "the truth differed from the scene: lift_scale 0.85" in text
    last_cycle = int(run["cycle_start"][-2])  # a frame of the last cycle
    assert f"lift factor {last:.3f} +- " in Playback(run, resolution=3).info(last_cycle + 1).text()
