"""The belief filter (controllers/estimator.py): it identifies the current, the force scale and the
lift factor, its Jacobian, its told current, its draws and its restart; the report of its estimates."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from controllers.adaptive import AdaptiveConfig, AdaptiveController
from controllers.estimator import N, Belief, BeliefConfig
from controllers.swim import swim
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.observation import TANGENT, difference, perturb
from torchagent.rollout import Current, State, rollout
from torchagent.scene import build_world

from .adaptive_helpers import NOISE, adapt_run, lib  # noqa: F401 (lib: a fixture)
from .conftest import SCENES, random_strokes


def test_the_filter_converges_to_the_exact_current_in_a_closed_loop(lib):
    truth = np.array([0.02, -0.03, 0.01])
    run = adapt_run(lib, [f"water.current={truth.tolist()}"], 8, dtype="float64")
    err = np.linalg.norm(run["current_estimate"] - truth, axis=1)
    assert np.allclose(run["current_estimate"][0], 0)
    assert err[3] < 0.1 * np.linalg.norm(truth) and err[-1] < 1e-3, err
    assert abs(run["force_scale_estimate"][-1] - 1) < 0.01 and abs(run["lift_factor_estimate"][-1] - 1) < 0.02
    std = run["current_std"][:, 0]
    assert std[0] == BeliefConfig().current_prior and std[-1] < 0.1 * std[0]  # the walk keeps it from zero


def test_a_known_density_error_is_identified(lib):
    run = adapt_run(lib, ["water.current=[0, 0.02, 0]", "truth.density=1173"], 9)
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
    run = adapt_run(lib, ["water.current=[0, 0.02, 0]", truth], 9, dtype="float64")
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
    full = adapt_run(lib, over[:2], 3, AdaptiveConfig(fallback=0))
    assert held.estimator.belief.forces[0, 1].item() == 1 and held.estimator.belief.cov[0, -1].abs().max().item() == 0
    assert held.estimator.belief.cov[0, :-1, :-1].diagonal().min().item() > 0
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
    robust = adapt_run(lib, over, 2, AdaptiveConfig(robust=1))
    point = adapt_run(lib, over, 2, AdaptiveConfig(robust=0))
    assert robust["rollouts"][1] == 12 + 3 * 9 and point["rollouts"][1] == 12 + 9  # 12: the prediction's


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


def test_every_estimator_answers_the_same_calls_and_a_new_swim_starts_still(lib):
    from controllers.belief import ESTIMATORS, Believed

    world = build_world(load_scene(SCENES / "straight.yaml", ["water.current=[0, 0.02, 0]", "planner.max_cycles=2"]))
    controllers = {name: AdaptiveController(world, lib, config=AdaptiveConfig(estimator=name, fallback=0),
                                            backend="eager") for name in ESTIMATORS}
    records = swim(world, controllers["filter"]).records
    for name, controller in controllers.items():
        first, second = (controller.estimator.believe(r.obs) for r in records)
        assert isinstance(first, Believed) and first.spent == 0 and torch.all(first.water == 0)
        assert second.spent > 0 and second.water.shape == (1, 3) and second.changed.shape == (1,)
        assert (second.force_scale is None) == (name == "last-cycle") and ("current_std" in second.record) == (
            name != "last-cycle")
        assert controller.draws == (1 if name == "last-cycle" else 3)
        with pytest.raises(ValueError, match="know_current needs the swim to tell the current"):
            AdaptiveController(world, lib, config=AdaptiveConfig(estimator=name, know_current=True, fallback=0),
                               backend="eager").estimator.believe(records[0].obs)
    assert len({id(c.index) for c in controllers.values()}) == 1  # one index per library and settings
