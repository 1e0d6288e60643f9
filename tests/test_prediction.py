"""The predicted next cycles (torchagent/prediction.py): each cycle's chosen sequence rolled out
again from the state the controller chose from, in the water it believed; and ``report``'s horizon
and prediction errors."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from torchagent.cli import main
from torchagent.config import load_scene, load_strokes
from torchagent.observation import world_inertia
from torchagent.prediction import Prediction, predict, prediction_errors, prediction_step, steady
from torchagent.rollout import Current, State, rollout
from torchagent.runfile import load_run, save_run
from torchagent.scene import build_world, simulate

from .conftest import SCENES

PLAN = ["path.control_points=[[0,0,0],[0.15,0.02,0],[0.3,-0.02,0],[0.45,0,0]]", "planner.end_distance=0.2",
        "planner.max_cycles=3", "optimizer.mgg.generations=8", "optimizer.mgg.families=3",
        "optimizer.mgg.population=12", "optimizer.mgg.children=4", "planner.horizon=2", "sim.dtype=float64"]


@pytest.fixture(scope="module")
def plan_run(tmp_path_factory):
    """Three cycles planned with a horizon of two (the search is told the truth and starts each
    cycle from the true state)."""
    path = tmp_path_factory.mktemp("prediction") / "plan.npz"
    sets = [arg for s in PLAN for arg in ("--set", s)]
    assert main(["plan", str(SCENES / "straight.yaml"), "-o", str(path), "-q", *sets]) == 0
    return load_run(path)


def _state(run, c: int) -> State:
    s = int(run["cycle_start"][c])
    return State(*(torch.as_tensor(run[k][s:s + 1]) for k in ("position", "orientation", "momentum", "angular_momentum")))


def test_the_first_predicted_cycle_of_a_plan_is_the_cycle_it_swam(plan_run):
    """A plan chooses from the true state in the true water, so its prediction of the cycle it swims
    is that cycle: with the swim's own step bit for bit at every step, with the C step to 1e-10 m."""
    N, starts = int(plan_run["steps_per_cycle"]), plan_run["cycle_start"]
    C = len(plan_run["strokes"])
    eager = predict(plan_run, samples_per_cycle=N, backend="eager")
    assert eager.centres.shape == (C, 2 * N + 1, 3) and eager.horizon == 2
    swum = np.stack([plan_run["position"][starts[c]:starts[c] + N + 1] for c in range(C)])
    np.testing.assert_array_equal(eager.centres[:, :N + 1], swum)
    fast = predict(plan_run)  # a few samples a cycle, the C step
    np.testing.assert_allclose(fast.ends()[:, 0], plan_run["position"][starts[1:]], rtol=0, atol=1e-10)
    assert np.abs(fast.ends()[:-1, 1] - plan_run["position"][starts[2:]]).max() > 1e-4  # it re-planned


def test_report_gives_the_horizon_and_how_far_each_look_ahead_was_off(plan_run, capsys):
    """h = 1: the swum cycle (0); h = 2: the second cycle of cycle c's sequence, simulated here from
    the true start of cycle c, against the true end of cycle c + 1: pairs c = 0, 1 of the 3 cycles."""
    assert main(["report", plan_run.source, "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["horizon"] == 2
    one, two = got["prediction_error"]
    assert (one["ahead"], one["pairs"], two["ahead"], two["pairs"]) == (1, 3, 2, 2)
    assert one["max_bl"] < 1e-9
    world = build_world(load_scene(SCENES / "straight.yaml", PLAN))
    bl, starts = world.model.body_length, plan_run["cycle_start"]
    d = []
    for c in range(2):
        traj = rollout(world.model, world.water, torch.as_tensor(plan_run["sequence"][c:c + 1]), _state(plan_run, c),
                       world.current, sim=world.sim, t0=float(plan_run["time"][starts[c]]), record=False)
        d.append(np.linalg.norm(traj.x[0, -1].numpy() - plan_run["position"][starts[c + 2]]) / bl)
    assert two["mean_bl"] == pytest.approx(np.mean(d), rel=1e-6) and two["max_bl"] == pytest.approx(max(d), rel=1e-6)
    assert main(["report", plan_run.source]) == 0
    text = capsys.readouterr().out
    assert "horizon: 2 cycles" in text and f"2 ahead {np.mean(d):.4f} / {max(d):.4f} (2)" in text


def test_a_run_without_a_sequence_reports_a_horizon_of_one(plan_run, tmp_path, capsys):
    greedy = tmp_path / "greedy.npz"
    save_run(greedy, {k: v for k, v in plan_run.items() if k != "sequence"})
    assert predict(load_run(greedy)) is None
    assert main(["report", str(greedy), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["horizon"] == 1 and "prediction_error" not in got
    assert main(["report", str(greedy)]) == 0
    assert "horizon: 1 cycle" in capsys.readouterr().out


def test_a_belief_is_predicted_from_the_believed_state_in_the_believed_water(plan_run, tmp_path):
    """Where a run records what its controller believed (the filter's fields), the prediction starts
    from the believed state, in the believed current with the believed force scale and lift factor."""
    C, starts = len(plan_run["strokes"]), plan_run["cycle_start"][:-1]
    world = build_world(load_scene(SCENES / "straight.yaml", PLAN))
    m = world.model
    x = plan_run["position"][starts] + [0.0, 0.05, 0.0]
    q = plan_run["orientation"][starts]
    v = plan_run["momentum"][starts] / m.mass + [0.01, 0.0, 0.0]
    w = np.tile([0.0, 0.0, 0.05], (C, 1))
    belief = {"believed_position": x, "believed_orientation": q, "believed_velocity": v, "believed_spin": w,
              "current_estimate": np.tile([0.0, 0.04, 0.0], (C, 1)), "force_scale_estimate": np.full(C, 1.2),
              "lift_factor_estimate": np.full(C, 0.9)}
    path = tmp_path / "believed.npz"
    save_run(path, dict(plan_run) | belief)
    got = predict(load_run(path))
    qt = torch.as_tensor(q)
    inertia, _ = world_inertia(m, qt)
    start = State(torch.as_tensor(x), qt, m.mass * torch.as_tensor(v), (inertia @ torch.as_tensor(w)[..., None])[..., 0])
    traj = rollout(m, world.water, torch.as_tensor(plan_run["sequence"]), start,
                   Current.constant(torch.tensor([[0.0, 0.04, 0.0]] * C, dtype=torch.float64)), sim=world.sim,
                   force_scale=torch.tensor([[1.2, 0.9]] * C, dtype=torch.float64), step_fn=prediction_step(world))
    N = world.sim.steps_per_cycle
    np.testing.assert_allclose(got.ends(), traj.x[:, [N, 2 * N]].numpy(), rtol=0, atol=1e-10)
    assert np.linalg.norm(got.ends()[:, 0] - plan_run["position"][plan_run["cycle_start"][1:]], axis=-1).min() > 0.01


def test_in_water_that_changes_each_cycle_is_predicted_from_its_own_start_time(tmp_path):
    """A current that grows over the run: each cycle's rollout starts at its own time (not all at 0),
    so the first predicted cycle is the swum one in every cycle."""
    scene = load_scene(SCENES / "straight.yaml", ["sim.dtype=float64",
                                                  "water.current=[{t: 0, velocity: [0, 0, 0]}, {t: 4, velocity: [0, 0.3, 0]}]"])
    world = build_world(scene)
    assert not steady(world.current)
    strokes = load_strokes(SCENES / "strokes" / "symmetric.yaml", 8)[:2]
    fields = simulate(world, strokes)
    fields["sequence"] = np.stack([strokes, strokes[::-1]], 1)  # [C, 2, K, 2]
    path = tmp_path / "sim.npz"
    save_run(path, fields)
    got = predict(load_run(path))
    N = world.sim.steps_per_cycle
    np.testing.assert_allclose(got.ends()[:, 0], fields["position"][[N, 2 * N]], rtol=0, atol=1e-10)


def test_prediction_errors_pair_only_cycles_inside_the_run():
    """Cycle c's look-ahead h is compared with the true end of cycle c + h - 1 while that exists."""
    ends = np.arange(4, dtype=float)[:, None] * [1.0, 0.0, 0.0]  # true cycle ends x = 1, 2, 3 (cycle_start 0..3)
    run = {"position": np.concatenate([[[0.0, 0, 0]], ends[1:]]), "cycle_start": np.arange(4)}
    centres = np.zeros((3, 7, 3))  # H = 3, S = 2: the ends at samples 2, 4, 6
    centres[:, 2::2, 0] = np.array([[1.5, 2.0, 3.0], [2.0, 3.0, 9.0], [3.0, 9.0, 9.0]])
    errors = prediction_errors(run, Prediction(centres, np.arange(7.0), 2), body_length=0.5)
    assert [(e["ahead"], e["pairs"]) for e in errors] == [(1, 3), (2, 2), (3, 1)]
    assert errors[0]["mean_bl"] == pytest.approx(1.0 / 3) and errors[0]["max_bl"] == pytest.approx(1.0)
    assert errors[1]["max_bl"] == 0.0 and errors[2]["max_bl"] == 0.0


@pytest.mark.parametrize("bad, message", [
    (lambda seq: seq[:, :, :3], "has shape [3, 2, 3, 2], expected [3, H, 8, 2]"),
    (lambda seq: seq[:2], "has shape [2, 2, 8, 2], expected [3, H, 8, 2]"),
    (lambda seq: np.where(np.arange(2)[None, :, None, None] == 1, np.nan, seq), "holds non-finite values"),
])
def test_a_bad_sequence_is_one_line_naming_the_field(plan_run, tmp_path, capsys, bad, message):
    path = tmp_path / "bad.npz"
    save_run(path, dict(plan_run, sequence=bad(plan_run["sequence"])))
    assert main(["report", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path}: sequence: {message}" in err and len(err.strip().splitlines()) == 1, err


def test_a_scene_that_cannot_be_read_again_is_reported_not_predicted(plan_run, tmp_path, capsys):
    """The rest of the report stands; the prediction line says why there is none."""
    path = tmp_path / "unreadable.npz"
    save_run(path, dict(plan_run, scene=str(plan_run["scene"]) + "bogus: 1\n"))
    assert main(["report", str(path), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["horizon"] == 2 and "prediction_error" not in got
    assert got["prediction_note"].startswith("not predicted: ") and "bogus" in got["prediction_note"]
