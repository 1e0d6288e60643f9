"""The planner's horizon (``planner.horizon``): a search optimises a sequence of H cycles, scored
by each cycle's eq. (13) plus a terminal term (controllers/cycle.py ``sequence_penalty``), and
swims the first cycle; H = 1 is the greedy search of MODEL.md section 5."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from controllers.cycle import Windows, cycle_problem, penalty_of, sequence_penalty
from controllers.penalty import cycle_penalty
from controllers.planner import plan
from controllers.search import SearchController, cycle_evaluator, sequence_evaluator
from torchagent import quaternion as quat
from torchagent.cli import build_parser, main
from torchagent.config import load_scene
from torchagent.path import CubicPath
from torchagent.rollout import Current, rollout
from torchagent.scene import build_world

from .conftest import SCENES, random_strokes, start_at_origin

F64 = torch.float64
SEARCH = ["path.control_points=[[0,0,0],[0.15,0.02,0],[0.3,-0.02,0],[0.45,0,0]]", "planner.end_distance=0.2",
          "planner.max_cycles=2", "optimizer.mgg.generations=8", "optimizer.mgg.families=3",
          "optimizer.mgg.population=12", "optimizer.mgg.children=4"]  # the scene's step (the C step where it builds)
SHORT = SEARCH + ["sim.dtype=float64", "sim.backend=eager"]


def _problem(world, start):
    path = CubicPath(world.path_tensor()[None].expand(start.x.shape[0], 4, 3))
    windows = Windows.for_paths(path, world.model.body_length)
    return cycle_problem(path, start, torch.zeros(start.x.shape[0], dtype=F64), windows), windows


def test_a_sequence_scores_each_cycle_from_where_the_last_ended_plus_the_terminal_term():
    """The score of two cycles is the first cycle's eq. (13), the second's from the problem of the
    state the first ended in (its closest point searched as the swim loop does), and w1 e1 + w3 e3
    at the end; one cycle without a terminal weight is eq. (13) itself."""
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    m, w, weights = world.model, world.water, world.scene.planner.weights
    start = start_at_origin(m, 3)
    strokes = random_strokes(torch.Generator().manual_seed(5), 3, 2, m.n_groups)
    traj = rollout(m, w, strokes, start, Current.constant(torch.tensor([0.01, 0.02, 0.0], dtype=F64)), sim=world.sim)
    N = world.sim.steps_per_cycle
    x, q = traj.x[:, ::N], traj.q[:, ::N]
    problem, windows = _problem(world, start)
    one = sequence_penalty(problem, x[:, :2], q[:, :2], m.axis, weights, (0.0, 0.0))
    first = penalty_of(problem, _state(traj, N), m.axis, weights, 1)
    torch.testing.assert_close(one, first, rtol=0, atol=0)
    # the second cycle's own problem: the closest point to where the first ended, searched around the first's u0
    second = cycle_problem(problem.path, _state(traj, N), problem.u0, windows)
    end = _state(traj, 2 * N)
    e2 = penalty_of(second, end, m.axis, weights, 1)
    cp = second.path.closest(end.x, second.u0 - windows.back, second.u0 + windows.ahead)
    _, terms = cycle_penalty(second.x0, end.x, quat.rotate(end.q, m.axis.expand_as(end.x)), second.p0, second.pdot0,
                             cp.point, cp.tangent, weights)
    two = sequence_penalty(problem, x, q, m.axis, weights, (0.7, 0.2))
    torch.testing.assert_close(two, first + e2 + 0.7 * terms[:, 0] + 0.2 * terms[:, 2], rtol=1e-12, atol=1e-12)
    assert bool((two > one).all())


def _state(traj, k):
    from torchagent.rollout import State
    return State(traj.x[:, k], traj.q[:, k], traj.P[:, k], traj.L[:, k])


def test_a_diverged_cycle_scores_inf_and_never_nan():
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    m = world.model
    start = start_at_origin(m, 2)
    problem, _ = _problem(world, start)
    x = torch.zeros(2, 3, 3, dtype=F64)
    x[:, 1, 0], x[:, 2, 0] = 0.03, 0.06
    x[1, 2] = float("nan")
    q = torch.tensor([1.0, 0, 0, 0], dtype=F64).expand(2, 3, 4)
    e = sequence_penalty(problem, x, q, m.axis, world.scene.planner.weights, (0.3, 0.1))
    assert torch.isfinite(e[0]) and e[1] == float("inf")


def test_the_sequence_evaluator_of_one_cycle_is_the_cycle_evaluator_but_its_terminal_term():
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    m, w = world.model, world.water
    start = start_at_origin(m, 2)
    problem, _ = _problem(world, start)
    cur = Current.constant(torch.zeros(2, 3, dtype=F64))
    genes = random_strokes(torch.Generator().manual_seed(1), 2 * 4, 1, m.n_groups).reshape(2, 4, -1)
    kw = dict(weights=world.scene.planner.weights)
    greedy = cycle_evaluator(m, w, world.sim, problem, start, cur, **kw)(genes)
    seq = sequence_evaluator(m, w, world.sim, problem, start, cur, horizon=1, terminal=(0.0, 0.0), **kw)(genes)
    torch.testing.assert_close(seq, greedy, rtol=0, atol=0)


@pytest.fixture(scope="module")
def horizon_two():
    world = build_world(load_scene(SCENES / "straight.yaml", SEARCH + ["planner.horizon=2"]))
    return world, plan(world)


def test_a_horizon_swims_the_first_cycle_of_the_sequence_it_found(horizon_two):
    world, result = horizon_two
    run = result.runs[0]
    K = world.model.n_groups
    assert run["sequence"].shape == (len(run["strokes"]), 2, K, 2)
    np.testing.assert_array_equal(run["sequence"][:, 0], run["strokes"])
    assert np.isfinite(run["penalty"]).all()


def test_a_horizon_counts_h_rollouts_a_candidate(horizon_two):
    world, _ = horizon_two
    greedy = build_world(load_scene(SCENES / "straight.yaml", SEARCH))
    rollouts = [int(_first_choice(w, SearchController(w)).info["rollouts"][0]) for w in (greedy, world)]
    assert rollouts[1] == 2 * rollouts[0] > 0


def _first_choice(world, ctl):
    from controllers.swim import swim
    got = []

    class Spy:
        build = ctl.build

        def choose(self, obs):
            got.append(ctl.choose(obs))
            return got[-1]

    swim(world, Spy(), tell_current=True, max_cycles=1)
    return got[0]


@pytest.mark.parametrize("setting,message", [
    ("planner.horizon=0", "planner.horizon: must be >= 1"),
    ("planner.horizon=9", "planner.horizon: must be <= 8"),
    ("planner.terminal_weights=[0.3, -1]", "planner.terminal_weights: must be two weights >= 0"),
])
def test_a_bad_horizon_is_one_line_naming_the_key(tmp_path, capsys, setting, message):
    code = main(["plan", str(SCENES / "straight.yaml"), "-o", str(tmp_path / "r.npz"), "--set", setting, "-q"])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "straight.yaml" in err and len(err.strip().splitlines()) == 1


def test_evaluate_takes_the_horizon_of_re_optimisation(tmp_path, capsys):
    args = build_parser().parse_args(["evaluate", "adaptive", "-o", "ev", "--horizon", "3"])
    assert args.horizon == 3
    # out of range: one line naming the flag, before any case is swum (the adaptive setting checks it)
    assert main(["evaluate", "adaptive", "-o", str(tmp_path / "ev"), "--horizon", "0"]) == 2
    err = capsys.readouterr().err
    assert "--horizon" in err and len(err.strip().splitlines()) == 1 and not (tmp_path / "ev").exists()


def _chain(seed, current):
    """Three agents at the origin of straight.yaml's short swim, a random first cycle ``[3, K, 2]``
    and two later ones ``[3, 2, K, 2]`` (generator ``seed``), the ``current [3]`` for every agent
    and the cycle problem: ``(world, start, first, later, current [3, 3], problem)``."""
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    start = start_at_origin(world.model, 3)
    g = torch.Generator().manual_seed(seed)
    first, later = random_strokes(g, 3, 1, world.model.n_groups)[:, 0], random_strokes(g, 3, 2, world.model.n_groups)
    return world, start, first, later, torch.tensor([current] * 3, dtype=F64), _problem(world, start)[0]


def test_a_chained_prediction_of_several_candidates_a_cycle_goes_on_from_the_best():
    """Where a lookup answers m candidates (and ``repeat`` adds the strokes before), each predicted
    cycle is the best of them: its penalty the lowest of the m one-candidate predictions', the
    next cycle goes on from the best one's end with its strokes as "the strokes before", and the
    prediction costs 1 + m rollouts a predicted cycle."""
    from controllers.sequences import chained_prediction

    world, start, first, later, current, problem = _chain(7, [0.0, 0.03, 0.0])
    m, w, weights = world.model, world.water, world.scene.planner.weights
    kw = dict(problem=problem, start=start, current=current, force_scale=None, t0=0.0, step_fn=None,
              weights=weights, band=0.0)
    alone = [chained_prediction(m, w, world.sim, first, 2, query=lambda ctx, j=j: (torch.zeros(3, dtype=torch.long),
                                                                                later[:, j]), **kw)
             for j in range(2)]
    again = chained_prediction(m, w, world.sim, first, 2, query=lambda ctx: (torch.zeros(3, dtype=torch.long),
                                                                             first), **kw)
    both = chained_prediction(m, w, world.sim, first, 2, repeat=True,
                              query=lambda ctx: (torch.zeros(3, dtype=torch.long), later), **kw)
    want = torch.minimum(torch.minimum(alone[0]["penalty"], alone[1]["penalty"]), again["penalty"])
    torch.testing.assert_close(both["penalty"], want, rtol=1e-12, atol=1e-12)
    assert both["rollouts"] == 1 + 3 and alone[0]["rollouts"] == 2
    torch.testing.assert_close(both["first"], alone[0]["first"], rtol=0, atol=0)
    # three cycles: the third starts where the second's best ended; with one candidate a cycle
    # (the best strokes, given) the chain is the same, cycle by cycle
    three = chained_prediction(m, w, world.sim, first, 3, repeat=True,
                               query=lambda ctx: (torch.zeros(3, dtype=torch.long), later), **kw)
    e = torch.stack([alone[0]["penalty"][:, 0], alone[1]["penalty"][:, 0], again["penalty"][:, 0]], 1)
    chosen = torch.stack([later[:, 0], later[:, 1], first], 1)[torch.arange(3), e.argmin(1)]  # [3, K, 2]
    answers = [chosen]

    def given(ctx):  # cycle 1: the best strokes; cycle 2: the same candidates and the best as "before"
        if answers:
            return torch.zeros(3, dtype=torch.long), answers.pop()
        return torch.zeros(3, dtype=torch.long), torch.cat([later, chosen[:, None]], 1)
    ref = chained_prediction(m, w, world.sim, first, 3, query=given, **kw)
    torch.testing.assert_close(three["penalty"], ref["penalty"], rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(three["distance"], ref["distance"], rtol=1e-12, atol=1e-12)
    assert three["rollouts"] == 1 + 3 + 3


def test_a_chained_prediction_swims_the_looked_up_cycles_from_where_each_ended():
    """The cycles predicted after a choice (controllers/sequences.py ``chained_prediction``), each
    rolled out a cycle at a time from where the one before ended, are the sequence of the choice
    and the strokes looked up, rolled out in one go: the same states, and the first cycle's eq. (13)
    plus the predicted ones' is the sequence's score; the lookups see the predicted ends' contexts."""
    from controllers.sequences import chained_prediction

    world, start, first, later, current, problem = _chain(6, [0.01, 0.02, 0.0])
    m, w, weights = world.model, world.water, world.scene.planner.weights
    seen = []

    def query(ctx):  # the c-th lookup answers the c-th cycle of `later`, key c for every agent
        seen.append(ctx)
        c = len(seen) - 1
        return torch.full((3,), c), later[:, c]

    pred = chained_prediction(m, w, world.sim, first, 3, problem=problem, start=start, current=current,
                              force_scale=None, t0=0.0, step_fn=None, query=query, weights=weights, band=0.0)
    assert pred["penalty"].shape == (3, 2) and pred["distance"].shape == (3, 2)
    assert pred["key"].tolist() == [[0, 1]] * 3 and len(seen) == 2 and seen[0].shape == (3, 22)
    genes = torch.cat([first[:, None], later], 1)  # [3, 3, K, 2]
    traj = rollout(m, w, genes, start, Current.constant(current), sim=world.sim)
    N = world.sim.steps_per_cycle
    score = sequence_penalty(problem, traj.x[:, ::N], traj.q[:, ::N], m.axis, weights, (0.0, 0.0))
    e1 = penalty_of(problem, _state(traj, N), m.axis, weights, 1)
    torch.testing.assert_close(pred["first"], e1, rtol=1e-12, atol=1e-12)  # the escalation's tail adds them up
    torch.testing.assert_close(pred["first"] + pred["penalty"].sum(1), score, rtol=1e-12, atol=1e-12)
    on = problem.path.closest(traj.x[:, N], problem.u0 - problem.windows.back, problem.u0 + problem.windows.ahead)
    torch.testing.assert_close(pred["distance"][:, 0], (traj.x[:, N] - on.point).norm(dim=-1), rtol=1e-12, atol=1e-12)
