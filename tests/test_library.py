"""The controller seam (swim loop, search and replay controllers), contexts, symmetries, and the
controller library: build, resume after a kill, Ray, the file format and its errors."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from controllers.build import build_library, build_shard
from controllers.context import CONTEXT_NAMES, CONTEXT_SIZE, context, map_context
from controllers.cycle import Windows, cycle_problem
from controllers.library import FORMAT, SHIPPED, load_library, save_library
from controllers.planner import plan
from controllers.replay import ReplayController
from controllers.search import SearchController
from controllers.sweep import load_spec, path_shape
from controllers.swim import swim
from torchagent import quaternion as quat
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.path import CubicPath
from torchagent.rollout import Current, State, rollout
from torchagent.runfile import load_run, save_run
from torchagent.scene import build_world
from torchagent.symmetry import map_strokes

from .conftest import ROOT, SCENES, kill_when_there

SHORT = ["path.control_points=[[0,0,0],[0.15,0,0],[0.3,0,0],[0.45,0,0]]", "planner.end_distance=0.2",
         "planner.max_cycles=3", "optimizer.mgg.generations=60", "optimizer.mgg.families=10",
         "optimizer.mgg.population=40", "optimizer.mgg.children=8"]

SPEC = {
    "agent": str(SCENES / "agents" / "jellyfish.yaml"),
    "sim": {"dt": 0.0333, "steps_per_cycle": 60, "resolution": 4},
    "optimizer": {"method": "cmaes", "cmaes": {"population": 6, "generations": 2}},
    "planner": {"max_cycles": 2},
    "sweep": {"currents": {"speeds": [0.05], "directions": [[0, 1, 0]]},
              "paths": {"shapes": ["straight", "left"], "curvatures": [0.5], "length": 2.0},
              "starts": {"perturbed": 1}, "shard_size": 2, "compile": False},
}


def _spec_file(tmp_path: Path, **changes) -> Path:
    spec = yaml.safe_load(yaml.safe_dump(SPEC))
    for key, value in changes.items():
        node = spec
        *parents, last = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[last] = value
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


# ---------------------------------------------------------------- the seam


def test_swimming_with_the_search_controller_gives_the_golden_plan():
    # recorded with the planner before the controller seam existed (same seed, same settings)
    run = plan(build_world(load_scene(SCENES / "straight.yaml", SHORT)), backend="eager").runs[0]
    golden_first = [[0.38943013548851013, 0.3904199004173279], [0.3967284560203552, 0.43326863646507263],
                    [0.23060660064220428, 0.48109355568885803], [0.41259002685546875, 0.2791730761528015],
                    [0.11797302961349487, 0.3895561099052429], [-0.46433237195014954, 0.45865947008132935],
                    [0.23504969477653503, 0.49829673767089844], [0.07848089933395386, 0.5091719627380371]]
    np.testing.assert_allclose(run["strokes"][0], golden_first, rtol=0, atol=1e-6)
    np.testing.assert_allclose(run["penalty"], [0.28535574674606323, 0.28957462310791016, 0.2819851338863373],
                               rtol=1e-5)
    np.testing.assert_allclose(run["position"][-1], [0.17977172136306763, -0.0033558676950633526,
                                                     -0.00020325003424659371], atol=1e-5)


def test_the_planner_searches_with_the_c_step_on_a_cpu_and_repeats_exactly():
    """On a CPU with a C compiler ``plan``'s default is the C step from the first cycle on, the
    GA's one-off initial population included (no compile to wait for, no padding), and a seed
    repeats the run bit for bit."""
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    started = []
    ctl = SearchController(world, background=True)
    ctl.step.in_background(lambda: started.append(1))
    assert ctl.step.made_with == "native" and started == []  # nothing to compile
    genes = torch.zeros(1, world.scene.optimizer.mgg.population, 2 * world.model.n_groups)
    for width in (None, 320):  # the one-off initial population and a regular ask: as they come, this step
        batch, ran = ctl.step.batch(genes, width)
        assert batch is genes and ran is ctl.step
    run = swim(world, ctl, tell_current=True).runs[0]
    again = plan(world).runs[0]
    assert np.array_equal(run["strokes"], again["strokes"]) and np.array_equal(run["position"], again["position"])


def test_background_compile_searches_the_first_cycle_eagerly_then_waits_for_the_compiler(monkeypatch, tmp_path):
    """background=True where the step is torch.compile's (here: no C compiler for the C step): a
    compiling process is started for the search batch, the first cycle is searched by the eager
    step on one thread (beside that process), the second waits for the process and uses the
    controller's compiled step. The compiler is faked here (it takes most of a minute): a
    stand-in process, and the eager step in the compiled step's place."""
    import controllers.search as search_mod
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    from controllers.search import search_batch
    from torchagent.rollout import pick_unroll

    events = []

    class Started:
        def wait(self, timeout=None):
            events.append("joined")

    monkeypatch.setattr(search_mod, "compile_in_background",
                        lambda model, water, batch, unroll, sim: events.append(("started", batch, unroll)) or Started())
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT + ["planner.max_cycles=2"]))
    with pytest.warns(RuntimeWarning, match="C step cannot be had"):
        ctl = SearchController(world, background=True)
    assert ctl.step.made_with == "torch.compile"
    batch = search_batch(world.scene.optimizer, 1)
    assert events == [("started", batch, pick_unroll(world.sim.steps_per_cycle, batch))]

    def counting(step, name):
        def run(*args):
            events.append((name, torch.get_num_threads()))
            return step(*args)
        return run

    from torchagent.backends import EagerStep
    eager = ctl.step.eager
    ctl.step.eager, ctl.step.compiled, ctl.step.unroll = EagerStep(counting(eager, "eager")), counting(eager, "compiled"), 1
    threads = torch.get_num_threads()
    run = swim(world, ctl, tell_current=True).runs[0]
    assert torch.get_num_threads() == threads
    joined = events.index("joined")
    assert {e for e in events[1:joined] if e != "joined"} == {("eager", 1)}  # cycle 1: eager, one thread
    assert {e[0] for e in events[joined + 1:]} == {"compiled", "eager"}  # cycle 2: compiled (and the one-off batch)
    assert ("compiled", threads) in events[joined + 1:]
    alone = plan(world, backend="eager").runs[0]  # the same numbers: every step here is the eager one
    assert np.array_equal(run["strokes"], alone["strokes"]) and np.array_equal(run["position"], alone["position"])


def test_the_background_compile_process_fills_the_compile_cache(tmp_path, monkeypatch):
    """The real process (about 40 s): it unpickles the model and water, compiles the step for the
    batch and exits cleanly, leaving the compiled code in torch's on-disk cache."""
    from torchagent.rollout import compile_in_background

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "cache"))
    world = build_world(load_scene(SCENES / "straight.yaml"))
    proc = compile_in_background(world.model, world.water, 4, 1, sim=world.sim)
    assert proc.wait(timeout=600) == 0
    assert list((tmp_path / "cache").rglob("*.so")) and list((tmp_path / "cache").rglob("*.py"))


def test_replaying_a_plan_reproduces_its_trajectory_exactly():
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    planned = plan(world, backend="eager").runs[0]
    again = swim(world, ReplayController(planned["strokes"]), max_cycles=10).runs[0]
    assert len(again["strokes"]) == len(planned["strokes"])  # the replay stops when its strokes are used up
    for key in ("position", "orientation", "momentum", "angular_momentum", "phi", "distance"):
        assert np.array_equal(again[key], planned[key]), key
    assert np.array_equal(again["penalty"], planned["penalty"])


def test_replay_cli_drifts_in_a_current_the_plan_did_not_know(tmp_path, capsys):
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    run_path = save_run(tmp_path / "still.npz", plan(world, backend="eager").runs[0])
    out = tmp_path / "side.npz"
    code = main(["replay", str(SCENES / "straight.yaml"), "--run", str(run_path), "-o", str(out),
                 "--set", "water.current=[0,0.05,0]"] + sum((["--set", s] for s in SHORT), []))
    assert code == 0 and "wrote" in capsys.readouterr().out
    side, still = load_run(out), load_run(run_path)
    assert np.array_equal(side["strokes"], still["strokes"])
    assert side["distance"].max() > 3 * still["distance"].max()  # off the path the plan kept to
    assert np.allclose(side["current"], [0, 0.05, 0]) and np.allclose(still["current"], 0)


def test_the_search_controller_must_be_told_the_current():
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    with pytest.raises(ValueError, match="tell_current"):
        swim(world, SearchController(world, backend="eager"), max_cycles=1)


def test_the_controller_sees_the_previous_cycle_as_it_happened():
    world = build_world(load_scene(SCENES / "straight.yaml"))
    seen = []

    class Spy(ReplayController):
        def choose(self, obs):
            seen.append(obs)
            return super().choose(obs)

    strokes = np.tile(np.array([[0.5, 0.25]]), (3, 8, 1))
    result = swim(world, Spy(strokes), max_cycles=3)
    assert seen[0].previous is None and seen[0].told is None
    for c in (1, 2):
        prev = seen[c].previous
        assert torch.equal(prev.end.x, seen[c].state.x) and torch.equal(prev.start.x, seen[c - 1].state.x)
        np.testing.assert_allclose(prev.strokes.numpy(), strokes[None, c - 1].astype(np.float32))
        assert prev.t0 == pytest.approx(seen[c - 1].t0)
    assert seen[2].t0 == pytest.approx(2 * world.sim.dt * world.sim.steps_per_cycle)
    assert len(result.records) == 3


def test_a_start_section_puts_the_agent_off_the_path_and_moving():
    scene = load_scene(SCENES / "straight.yaml", ["start.position=[0, 0.2, 0]", "start.heading=[1, 1, 0]",
                                                  "start.velocity=[0.01, 0, 0]"])
    st = build_world(scene, dtype="float64").start(1)
    assert torch.allclose(st.x, torch.tensor([[0.0, 0.2, 0.0]], dtype=torch.float64))
    axis = quat.rotate(st.q, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64))
    assert torch.allclose(axis, torch.tensor([[1.0, 1.0, 0.0]], dtype=torch.float64) / math.sqrt(2))
    assert torch.allclose(st.P, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))  # 100 kg x 0.01 m/s


def test_a_start_section_rolls_about_the_axis_and_spins():
    args = ["start.heading=[0, 1, 0]", "start.spin=[0.05, 0, -0.2]"]
    plain = build_world(load_scene(SCENES / "straight.yaml", args), dtype="float64").start(1)
    rolled = build_world(load_scene(SCENES / "straight.yaml", args + ["start.roll=90"]), dtype="float64")
    st = rolled.start(1)
    h = torch.tensor([[0.0, 1.0, 0.0]], dtype=torch.float64)
    ex = torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64)
    assert torch.allclose(quat.rotate(st.q, torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)), h)  # axis kept
    # +90 degrees about the heading, right-handed: the body x axis goes to h x (its unrolled image)
    assert torch.allclose(quat.rotate(st.q, ex), torch.cross(h, quat.rotate(plain.q, ex), dim=-1), atol=1e-12)
    m = rolled.model
    R = quat.to_matrix(st.q)
    omega = (R @ (m.inertia_inv @ (R.transpose(1, 2) @ st.L[..., None])))[..., 0]  # eq. (5)
    assert torch.allclose(omega, torch.tensor([[0.05, 0.0, -0.2]], dtype=torch.float64))


@pytest.mark.parametrize("setting,message", [
    ("start.heading=[0, 0, 0]", "start.heading: must be a non-zero vector"),
    ("start.velocity=[1, 2]", "start.velocity: must be a 3 list of numbers"),
    ("start.spin=[0, 1]", "start.spin: must be a 3 list of numbers"),
    ("start.roll=400", "start.roll: must be <= 360"),
    ("start.omega=[0, 0, 1]", "start.omega: unknown key"),
    ("start={orientation: [1, 0, 0, 0.5]}", "start.orientation: must be a unit quaternion"),
    ("start={orientation: [1, 0, 0, 0], heading: [1, 0, 0]}", "start.orientation: sets what start.heading sets"),
    ("start={momentum: [0, 0, 0], velocity: [0, 0, 0]}", "start.momentum: sets what start.velocity sets"),
    ("start={angular_momentum: [0, 0]}", "start.angular_momentum: must be a 3 list of numbers"),
    ("optimizer.families=3", "optimizer.families: belongs to a method's own section now: optimizer.mgg.families"),
    ("optimizer.cmaes.sigma0=0", "optimizer.cmaes.sigma0: must be > 0"),
    ("optimizer.cmaes.crossover_rate=0.5", "optimizer.cmaes.crossover_rate: unknown key"),
])
def test_bad_start_and_optimizer_sections_fail_with_one_line(tmp_path, capsys, setting, message):
    code = main(["plan", str(SCENES / "straight.yaml"), "-o", str(tmp_path / "r.npz"), "--set", setting])
    err = capsys.readouterr().err
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1


def test_warm_starts_seed_both_optimisers():
    from controllers.cmaes import CMAES
    from controllers.ga import MGG

    low, high = -torch.ones(4, dtype=torch.float64), torch.ones(4, dtype=torch.float64)
    centre = torch.tensor([0.7, -0.3, 0.2, 0.9], dtype=torch.float64)
    sphere = lambda x: ((x - centre) ** 2).sum(-1)  # noqa: E731
    g = torch.Generator().manual_seed(0)
    mgg = MGG(low, high, 1, generator=g, population=10, children=4, generations=1, init=centre[None, None])
    pop = mgg.ask()
    assert torch.equal(pop[0, 0], centre)
    mgg.tell(pop, sphere(pop))
    assert float(mgg.best_penalty[0]) == 0.0
    cold = CMAES(low, high, 1, generator=torch.Generator().manual_seed(1), population=8, generations=3, sigma0=0.05)
    warm = CMAES(low, high, 1, generator=torch.Generator().manual_seed(1), population=8, generations=3, sigma0=0.05,
                 init=centre[None, None])
    for opt in (cold, warm):
        while not opt.done:
            x = opt.ask()
            opt.tell(x, sphere(x))
    assert float(warm.best_penalty[0]) < 0.01 < float(cold.best_penalty[0])


def test_the_archive_keeps_the_best_distinct_candidates_in_order():
    from controllers.cmaes import CMAES

    low, high = -torch.ones(3), torch.ones(3)
    opt = CMAES(low, high, 2, generator=torch.Generator().manual_seed(3), population=8, generations=5)
    seen_x, seen_e = [], []
    while not opt.done:
        x = opt.ask()
        e = (x ** 2).sum(-1)
        opt.tell(x, e)
        seen_x.append(x), seen_e.append(e)
    all_e = torch.cat(seen_e, 1)
    runners, runner_e = opt.runners_up
    for s in range(2):
        best4 = all_e[s].unique().sort().values[:4]
        assert torch.allclose(opt.archive_penalty[s], best4)
        assert torch.allclose(runner_e[s], best4[1:])
    assert torch.allclose(opt.archive_x[:, 0], opt.best_x)


# ---------------------------------------------------------------- contexts and symmetries


def _rotation(axis, angle):
    return quat.to_matrix(quat.from_axis_angle(torch.tensor([axis], dtype=torch.float64),
                                               torch.tensor([angle], dtype=torch.float64)))[0]


def _scene_state(world, gen, B=5):
    x = 0.2 * torch.randn(B, 3, generator=gen, dtype=torch.float64)
    q = quat.normalize(torch.randn(B, 4, generator=gen, dtype=torch.float64))
    P = 3 * torch.randn(B, 3, generator=gen, dtype=torch.float64)
    L = torch.randn(B, 3, generator=gen, dtype=torch.float64)
    return State(x, q, P, L)


def _context_of(world, state, path_ctrl, water):
    path = CubicPath(path_ctrl)
    windows = Windows.for_paths(path, world.model.body_length)
    prob = cycle_problem(path, state, torch.zeros(state.x.shape[0], dtype=torch.float64), windows)
    return context(world.model, state, path, prob.u0, water, cycle_time=2.0)


def test_contexts_do_not_change_when_the_whole_scene_moves_and_turns(world64):
    gen = torch.Generator().manual_seed(11)
    st = _scene_state(world64, gen)
    B = st.x.shape[0]
    ctrl = torch.tensor(path_shape("left", 0.6, 3.0, world64.model.body_length), dtype=torch.float64).expand(B, 4, 3)
    water = 0.05 * torch.randn(B, 3, generator=gen, dtype=torch.float64)
    ctx = _context_of(world64, st, ctrl, water)
    ax = (np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])).tolist()
    R = _rotation(ax, 1.1)
    shift = torch.tensor([1.5, -2.0, 0.7], dtype=torch.float64)
    rq = quat.from_axis_angle(torch.tensor([ax], dtype=torch.float64), torch.tensor([1.1], dtype=torch.float64))
    moved = State(st.x @ R.T + shift, quat.multiply(rq.expand(B, 4), st.q), st.P @ R.T, st.L @ R.T)
    ctx2 = _context_of(world64, moved, ctrl @ R.T + shift, water @ R.T)
    assert ctx.shape == (B, CONTEXT_SIZE) and len(CONTEXT_NAMES) == CONTEXT_SIZE
    torch.testing.assert_close(ctx2, ctx, atol=1e-9, rtol=1e-9)
    # ...but it does see a change of the water relative to the agent
    ctx3 = _context_of(world64, st, ctrl, water + torch.tensor([0.0, 0.05, 0.0], dtype=torch.float64))
    assert (ctx3 - ctx)[:, :3].abs().max() > 0.01 and torch.allclose(ctx3[:, 3:], ctx[:, 3:])


def test_context_terms_have_the_documented_meaning(world64):
    m = world64.model
    bl = m.body_length
    ctrl = torch.tensor(path_shape("straight", 0, 4.0, bl), dtype=torch.float64)[None]
    # at rest, 0.1 BL to the +y side of a straight +x path, axis (apex) along +x: body z = world x
    st = quat.from_two_vectors(torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64),
                               torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
    state = State(torch.tensor([[0.0, 0.1 * bl, 0.0]], dtype=torch.float64), st,
                  torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
    ctx = _context_of(world64, state, ctrl, torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64))[0]
    names = dict(zip(CONTEXT_NAMES, ctx.tolist()))
    to_body = quat.to_matrix(st)[0].T
    tangent_b = to_body @ torch.tensor([1.0, 0, 0], dtype=torch.float64)
    offset_b = to_body @ torch.tensor([0, -0.1, 0], dtype=torch.float64)
    assert [names[f"tangent_{c}"] for c in "xyz"] == pytest.approx(tangent_b.tolist(), abs=1e-9)
    assert [names[f"offset_{c}"] for c in "xyz"] == pytest.approx(offset_b.tolist(), abs=1e-6)
    assert names["tangent_z"] == pytest.approx(1.0)  # the path runs apex first
    assert names["target_dist"] == pytest.approx(math.hypot(0.3, 0.1), abs=1e-3)
    assert all(abs(names[f"curvature_{c}"]) < 1e-9 for c in "xyz")


def test_a_symmetry_maps_strokes_states_and_contexts_consistently():
    world = build_world(load_scene(SCENES / "straight.yaml"), dtype="float64")
    syms = world.scene.agent.symmetries
    assert len(syms) == 7 and any(s.det < 0 for s in syms)
    gen = torch.Generator().manual_seed(5)
    a = (torch.rand(1, 1, 8, generator=gen, dtype=torch.float64) * 2 - 1) * 0.5
    b = 0.2 + 0.6 * torch.rand(1, 1, 8, generator=gen, dtype=torch.float64)
    strokes = torch.stack([a, b], -1)
    # body frame = world frame at the start; a current from an oblique side, a spin to start with
    v0 = torch.tensor([[0.02, -0.03, 0.01]], dtype=torch.float64)
    L0 = torch.tensor([[0.5, -0.2, 0.3]], dtype=torch.float64)
    start = State(torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
                  torch.zeros(1, 3, dtype=torch.float64), L0)
    base = rollout(world.model, world.water, strokes, start, Current.constant(v0), sim=world.sim)
    for sym in syms:
        T = torch.tensor(sym.matrix, dtype=torch.float64)
        mapped = torch.tensor(map_strokes(strokes.numpy(), sym))
        st2 = State(start.x, start.q, start.P, sym.det * L0 @ T.T)
        img = rollout(world.model, world.water, mapped, st2, Current.constant(v0 @ T.T), sim=world.sim)
        torch.testing.assert_close(img.x, base.x @ T.T, atol=1e-9, rtol=1e-7)
        torch.testing.assert_close(img.L, sym.det * base.L @ T.T, atol=1e-9, rtol=1e-7)
        # a wrong sign on the mirrored amplitude would be caught
        if sym.det < 0:
            wrong = mapped.clone()
            wrong[..., 0] = -wrong[..., 0]
            bad = rollout(world.model, world.water, wrong, st2, Current.constant(v0 @ T.T), sim=world.sim)
            assert (bad.x - base.x @ T.T).abs().max() > 1e-3
    # the context of the mapped situation is the mapped context
    path = torch.tensor(path_shape("left", 0.5, 3.0, world.model.body_length), dtype=torch.float64)[None]
    state = State(torch.tensor([[0.1, 0.05, 0.0]], dtype=torch.float64),
                  quat.normalize(torch.tensor([[0.7, 0.1, 0.6, 0.2]], dtype=torch.float64)),
                  torch.tensor([[1.0, 2.0, 0.5]], dtype=torch.float64), L0)
    water = torch.tensor([[0.01, 0.04, -0.02]], dtype=torch.float64)
    ctx = _context_of(world, state, path, water).numpy()
    R = quat.to_matrix(state.q)[0]
    # the image situation: the same agent (its body maps onto itself, so its orientation stays),
    # everything around it mapped by the symmetry as seen in the world, W = R T R^T
    for sym in syms:
        T = torch.tensor(sym.matrix, dtype=torch.float64)
        W = R @ T @ R.T
        det = sym.det
        img = State(state.x, state.q, state.P @ W.T, det * state.L @ W.T)
        img_path = (path - state.x[:, None]) @ W.T + state.x[:, None]
        ctx2 = _context_of(world, img, img_path, water @ W.T).numpy()
        np.testing.assert_allclose(ctx2, map_context(ctx, sym.matrix), atol=1e-9)


def test_an_agent_file_symmetry_that_does_not_hold_is_refused(tmp_path, capsys):
    agent = yaml.safe_load((SCENES / "agents" / "jellyfish.yaml").read_text())
    agent["symmetries"] = [[[math.cos(0.3), -math.sin(0.3), 0], [math.sin(0.3), math.cos(0.3), 0], [0, 0, 1]]]
    (tmp_path / "a.yaml").write_text(yaml.safe_dump(agent))
    scene = yaml.safe_load((SCENES / "straight.yaml").read_text()) | {"agent": "a.yaml"}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(scene))
    code = main(["simulate", str(tmp_path / "s.yaml"), "--strokes", str(SCENES / "strokes" / "symmetric.yaml"),
                 "-o", str(tmp_path / "r.npz")])
    err = capsys.readouterr().err
    assert code == 2 and "symmetries[0]: does not map the control net onto itself" in err


# ---------------------------------------------------------------- building libraries


@pytest.fixture(scope="module")
def small_library(tmp_path_factory):
    d = tmp_path_factory.mktemp("lib")
    spec = load_spec(_spec_file(d))
    out = d / "lib.npz"
    build_library(spec, out)
    return spec, out


def test_a_library_holds_one_entry_per_swum_cycle(small_library):
    spec, out = small_library
    lib = load_library(out)
    cells = spec.cells()
    assert lib.n_cells == len(cells) == 2 * 2 * 2  # (still + 1 current) x (straight + left) x (on + off path)
    assert lib.n_entries == int(lib["cell_cycles"].sum()) == 2 * len(cells)
    assert lib["context"].shape == (lib.n_entries, CONTEXT_SIZE)
    assert lib["runners_up"].shape[1:] == (3, 8, 2) and np.all(lib["runner_penalty"] >= lib["penalty"][:, None] - 0.05)
    assert set(lib["cell_start"].tolist()) == {"on_path", "perturbed"}
    # the water relative to the agent in the first cycle of an on-path cell is the current itself
    first = (lib["cycle"] == 0) & (lib["cell_start"][lib["cell"]] == "on_path")
    speed = np.linalg.norm(lib["context"][first, :3], axis=1) * lib["body_length"] / (0.0333 * 60)
    np.testing.assert_allclose(speed, np.linalg.norm(lib["cell_current"][lib["cell"][first]], axis=1), atol=1e-6)
    # an entry's strokes are those its cell's swim chose in that cycle
    shard0 = build_shard(spec, 0)
    np.testing.assert_array_equal(shard0["strokes"], lib["strokes"][: len(shard0["strokes"])])


def test_a_killed_build_resumes_to_the_same_library(tmp_path, small_library):
    spec_path = _spec_file(tmp_path)
    _, whole = small_library
    out = tmp_path / "lib.npz"
    parts = tmp_path / "lib.npz.parts"
    cmd = [sys.executable, "-m", "torchagent.cli", "library", "build", str(spec_path), "-o", str(out), "-q"]
    kill_when_there(cmd, parts / "shard-00001.npz")
    assert not out.exists() and (parts / "shard-00000.npz").exists()
    kept = sorted(parts.glob("shard-*.npz"))
    for p in kept:  # whatever the kill interrupted, every file left there loads
        np.load(p, allow_pickle=False)["penalty"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not parts.exists()
    a, b = load_library(out), load_library(whole)
    for key in a:
        if key not in ("built", "build_seconds"):
            assert np.array_equal(a[key], b[key]), key


def test_ctrl_c_keeps_the_finished_shards(tmp_path):
    spec_path = _spec_file(tmp_path)
    out = tmp_path / "lib.npz"
    cmd = [sys.executable, "-m", "torchagent.cli", "library", "build", str(spec_path), "-o", str(out), "-q"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 180
    while time.time() < deadline and not (tmp_path / "lib.npz.parts" / "shard-00000.npz").exists():
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "rerun the same command to continue" in stdout and "Traceback" not in stderr
    assert not out.exists() and 1 <= len(list((tmp_path / "lib.npz.parts").glob("shard-*.npz"))) < 4


def test_a_shard_made_with_another_step_is_made_again(tmp_path):
    """The steps differ in the last bits, so a library's entries all come from one: a build
    resumes only the shards its own step made (a shard from before the C step says only whether
    it was compiled), and names the step in each shard."""
    from controllers.build import build_backend
    from controllers.shards import save_shard, shard_problem

    spec = load_spec(_spec_file(tmp_path))
    assert build_backend(spec) == "eager" and build_backend(spec, "auto") == "native"
    assert build_backend(spec, "compiled") == "compiled"
    parts = tmp_path / "parts"
    parts.mkdir()
    fields = build_shard(spec, 0)
    assert str(fields["step"]) == "eager"
    save_shard(parts, spec.digest, 0, fields)
    assert not shard_problem(parts, spec.digest, 0, "eager") and shard_problem(parts, spec.digest, 0, "native")
    old = {k: v for k, v in fields.items() if k != "step"}
    save_library(parts / "shard-00000.npz", old | {"spec_digest": np.array(spec.digest), "shard": np.int64(0),
                                                   "compiled": np.bool_(True)})
    assert not shard_problem(parts, spec.digest, 0, "compiled") and shard_problem(parts, spec.digest, 0, "native")
    assert shard_problem(parts, spec.digest, 0, "eager") == "made with the torch.compile step, this build runs the eager step"


def test_a_resumed_build_makes_again_the_shards_of_another_torchagent_version(tmp_path, capsys):
    """And those of none (made before shards recorded it), saying so; the library is the one an
    uninterrupted build makes."""
    import torchagent
    from controllers.shards import prepare_parts, save_shard

    spec_path = _spec_file(tmp_path, **{"sweep.sample": 2, "sweep.shard_size": 1, "sweep.compile": True})  # C step: quick
    spec, out = load_spec(spec_path), tmp_path / "lib.npz"
    fresh = [build_shard(spec, i) for i in range(2)]
    assert all(str(f["torchagent_version"]) == torchagent.__version__ for f in fresh)
    parts = prepare_parts(out, spec.text)
    save_shard(parts, spec.digest, 0, fresh[0] | {"torchagent_version": np.array("0.0.1")})
    save_shard(parts, spec.digest, 1, {k: v for k, v in fresh[1].items() if k != "torchagent_version"})
    code = main(["library", "build", str(spec_path), "-o", str(out), "-q"])
    said = capsys.readouterr().out
    assert code == 0
    v = torchagent.__version__
    assert f"1 shard in {out}.parts made by torchagent 0.0.1, this is {v}: building it again" in said
    assert f"1 shard in {out}.parts made by a torchagent that recorded no version, this is {v}: building it again" in said
    assert np.array_equal(load_library(out)["strokes"], np.concatenate([f["strokes"] for f in fresh]))


def test_ray_nodes_get_this_code_and_are_checked_before_the_build():
    import torchagent
    import controllers
    from controllers.shards import node_facts, node_mismatch, ray_init_options

    assert ray_init_options("ray://head:10001")["runtime_env"] == {"py_modules": [torchagent, controllers]}
    assert "runtime_env" not in ray_init_options(None) and ray_init_options(None)["num_cpus"] >= 1
    head = node_facts("native", "float32")
    assert head["torchagent"] == torchagent.__version__ and head["C step"] == "" and head["torch"] == torch.__version__
    assert node_mismatch(head, dict(head), "10.0.0.2") == ""
    assert node_mismatch(head, head | {"torch": "2.12.0"}, "10.0.0.2") == \
        f"node 10.0.0.2 runs torch 2.12.0, this machine {torch.__version__}"
    assert node_mismatch(head, head | {"C step": "no C compiler (cc, gcc or clang; or set CC)"}, "n3").startswith(
        "node n3 cannot build the C step this build runs (no C compiler")


def test_shards_of_another_spec_are_never_mixed_in(tmp_path, capsys):
    spec_a = _spec_file(tmp_path)
    out = tmp_path / "lib.npz"
    parts = tmp_path / "lib.npz.parts"
    parts.mkdir()
    (parts / "spec.yaml").write_text("something else")
    code = main(["library", "build", str(spec_a), "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "holds the shards of a different spec" in err


def test_the_ray_engine_builds_the_same_library(tmp_path, small_library):
    pytest.importorskip("ray")
    _, whole = small_library
    out = tmp_path / "ray.npz"
    code = main(["library", "build", str(_spec_file(tmp_path)), "-o", str(out), "--engine", "ray", "-q"])
    assert code == 0
    a, b = load_library(out), load_library(whole)
    for key in a:
        if key not in ("built", "build_seconds"):
            assert np.array_equal(a[key], b[key]), key


# ---------------------------------------------------------------- the file and its errors


def _tampered(tmp_path, lib_path, **changes):
    with np.load(lib_path, allow_pickle=False) as d:
        fields = {k: d[k] for k in d.files}
    fields.update(changes)
    for k, v in list(fields.items()):
        if v is None:
            del fields[k]
    return save_library(tmp_path / "bad.npz", fields)


def test_bad_libraries_fail_with_one_line(tmp_path, small_library, capsys):
    _, lib_path = small_library
    data = lib_path.read_bytes()
    cases = {}
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    cases["trunc.npz"] = "not a library file"
    run_like = save_run(tmp_path / "run.npz", {"position": np.zeros((2, 3)), "scene": "x"})
    cases[run_like.name] = "not a torchagent controller library (it looks like a run file)"
    for name, change, message in [
        ("version", {"version": np.int64(99)}, "format version 99; this torchagent reads version 1"),
        ("nan", {"penalty": np.full(16, np.nan)}, "penalty: holds non-finite values"),
        ("missing", {"strokes": None}, "strokes: missing from the library"),
        ("shape", {"cell": np.zeros(3, dtype=np.int64)}, "cell: has 3 along N"),
    ]:
        p = _tampered(tmp_path, lib_path, **change)
        p = p.rename(tmp_path / f"{name}.npz")
        cases[p.name] = message
    for name, message in cases.items():
        code = main(["library", "info", str(tmp_path / name)])
        err = capsys.readouterr().err
        assert code == 2 and message in err and name in err and len(err.strip().splitlines()) == 1, (name, err)


def test_a_library_refuses_another_agent_or_other_settings(small_library):
    _, lib_path = small_library
    lib = load_library(lib_path)
    world = build_world(load_scene(SCENES / "straight.yaml"))
    lib.check_world(world)
    from torchagent.config import ConfigError

    with pytest.raises(ConfigError, match="settings.dt: built for 0.0333"):
        lib.check_world(build_world(load_scene(SCENES / "straight.yaml", ["sim.dt=0.02"])))
    heavy = build_world(load_scene(SCENES / "straight.yaml", [f"agent={SCENES / 'agents' / 'jellyfish.yaml'}"]))
    lib2 = load_library(_tampered(Path(lib_path).parent, lib_path, agent_checksum=np.array("0123456789abcdef")))
    with pytest.raises(ConfigError, match="built for another agent"):
        lib2.check_world(heavy)


def test_library_info_names_what_is_covered(small_library, capsys):
    _, lib_path = small_library
    assert main(["library", "info", str(lib_path)]) == 0
    out = capsys.readouterr().out
    assert "16 entries from 8 cells" in out and "left (curvature 0.5 /BL)" in out and "7 symmetries" in out
    assert main(["library", "info", str(lib_path), "--json"]) == 0
    import json

    s = json.loads(capsys.readouterr().out)
    assert s["current_speeds_m_s"] == [0.0, 0.05] and s["starts"] == {"on_path": 4, "perturbed": 4}
    assert str(FORMAT) == "torchagent-library"


@pytest.mark.parametrize("change,message", [
    ({"sweep.currents.speeds": [-0.1]}, "sweep.currents.speeds: must be > 0"),
    ({"sweep.currents.directions": 5}, "sweep.currents.directions: a count must be 6, 14 or 26"),
    ({"sweep.paths.shapes": ["zigzag"]}, "sweep.paths.shapes: must be a non-empty list of"),
    ({"sweep.sample": 100}, "sweep.sample: asks for 100 cells, the sweep has 8"),
    ({"sweep.shards": 3}, "sweep.shards: unknown key"),
    ({"water.current": [0, 0, 0.1]}, "water.current: is set per cell by sweep.currents"),
    ({"optimizer.method": "annealing"}, "optimizer.method: must be one of mgg, cmaes"),
    ({"sweep.starts.cruise": {"speed": [0.05, -0.05]}}, "sweep.starts.cruise.speed: must be [low, high]"),
    ({"sweep.starts.cruise": {"roll": 10}}, "sweep.starts.cruise.roll: unknown key"),
    ({"sweep.starts.on_path": False, "sweep.starts.perturbed": 0}, "sweep.starts.on_path: no starts"),
])
def test_bad_specs_fail_with_one_line(tmp_path, capsys, change, message):
    spec = _spec_file(tmp_path, **change)
    code = main(["library", "build", str(spec), "-o", str(tmp_path / "lib.npz")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "spec.yaml" in err and len(err.strip().splitlines()) == 1, err


CRUISE = {"count": 3, "offset": 0.15, "heading": 15.0, "speed": [-0.05, -0.01], "drift": 0.02, "spin": 0.03}


def test_cruise_starts_are_under_way_near_the_path_within_their_bounds(tmp_path):
    spec = load_spec(_spec_file(tmp_path, **{"sweep.starts": {"on_path": False, "perturbed": 0, "cruise": CRUISE}}))
    cells = spec.cells()
    assert len(cells) == 2 * 2 * 3 and {c.start for c in cells} == {"cruise"}
    bl = 0.84
    rolls = []
    for cell in cells:
        scene = spec.scene(cell, bl)
        st, p = scene.start, scene.path
        t = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
        h, v = np.array(st.heading), np.array(st.velocity)
        assert np.linalg.norm(np.array(st.position) - p[0]) <= 0.15 * bl + 1e-12
        assert math.degrees(math.acos(min(1.0, float(h @ t)))) <= 15.0 + 1e-9
        assert -0.05 <= v @ h <= -0.01 and np.linalg.norm(v - (v @ h) * h) <= 0.02 + 1e-12
        assert np.linalg.norm(st.spin) <= 0.03 + 1e-12 and 0.0 <= st.roll < 360.0
        rolls.append(st.roll)
    assert np.ptp(rolls) > 90  # rolled every way, not about one angle
    world = build_world(spec.scene(cells[0], bl), dtype="float64")
    start = world.start(1)
    np.testing.assert_allclose(start.P[0].numpy() / world.model.mass, spec.scene(cells[0], bl).start.velocity)


@pytest.fixture(scope="module")
def cruise_library(tmp_path_factory):
    d = tmp_path_factory.mktemp("cruise")
    spec = load_spec(_spec_file(d, **{"sweep.paths.shapes": ["straight"], "sweep.seed": 1000,
                                      "sweep.starts": {"on_path": False, "perturbed": 0, "cruise": {"count": 1}}}))
    out = d / "cruise.npz"
    build_library(spec, out)
    return spec, out


def test_merged_libraries_hold_every_entry_with_its_own_cell(tmp_path, small_library, cruise_library, capsys):
    from controllers.library import specs

    a, b = load_library(small_library[1]), load_library(cruise_library[1])
    out = tmp_path / "merged.npz"
    assert main(["library", "merge", str(small_library[1]), str(cruise_library[1]), "-o", str(out)]) == 0
    assert f"{a.n_entries + b.n_entries} entries from {a.n_cells + b.n_cells} cells of 2 libraries" in capsys.readouterr().out
    m = load_library(out)
    for key in ("context", "strokes", "penalty", "cell_current", "cell_start", "cell_seed"):
        np.testing.assert_array_equal(m[key], np.concatenate([a[key], b[key]]))
    # every entry still points at the cell it came from
    np.testing.assert_array_equal(m["cell_current"][m["cell"]], np.concatenate([a["cell_current"][a["cell"]],
                                                                                b["cell_current"][b["cell"]]]))
    assert [sp["sweep"]["starts"] for sp in specs(m)] == [specs(a)[0]["sweep"]["starts"], specs(b)[0]["sweep"]["starts"]]
    assert main(["library", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["starts"] == {"cruise": 2, "on_path": 4, "perturbed": 4} and info["merged_from"] == 2


def test_libraries_of_other_settings_or_onto_themselves_are_not_merged(tmp_path, small_library, cruise_library, capsys):
    other = _tampered(tmp_path, cruise_library[1], settings=np.array("dt: 0.02\n"))
    code = main(["library", "merge", str(small_library[1]), str(other), "-o", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err
    assert code == 2 and "settings: differs from" in err and len(err.strip().splitlines()) == 1
    code = main(["library", "merge", str(small_library[1]), str(cruise_library[1]), "-o", str(cruise_library[1])])
    err = capsys.readouterr().err
    assert code == 2 and "is one of the libraries being merged" in err


def test_path_shapes_turn_the_way_they_are_named():
    bl = 0.84
    for shape, axis, sign in (("left", 1, 1), ("right", 1, -1), ("up", 2, 1), ("down", 2, -1)):
        ctrl = path_shape(shape, 0.5, 3.0, bl)
        assert sign * ctrl[3, axis] > 0.3 * bl and np.allclose(ctrl[0], 0)
        p = CubicPath(torch.tensor(ctrl))
        u = torch.linspace(0, 1, 201, dtype=torch.float64)[None]
        pts = p.point(u)[0]
        length = (pts[1:] - pts[:-1]).norm(dim=-1).sum()
        assert float(length) == pytest.approx(3.0 * bl, rel=0.02)  # an arc of the asked length
    s = path_shape("s_left", 0.5, 3.0, bl)
    assert s[1, 1] > 0 > s[2, 1] and s[3, 1] == 0


# ---------------------------------------------------------------- the adaptive controller


def test_an_exact_library_context_returns_that_entrys_strokes(small_library):
    from controllers.lookup import BLENDS, LibraryIndex

    _, lib_path = small_library
    lib = load_library(lib_path)
    index = LibraryIndex(lib, dtype=torch.float64)
    assert len(index) == 8 * lib.n_entries  # the entries and their 7 symmetric images
    q = torch.tensor(lib["context"][[3, 7]], dtype=torch.float64)
    idx, dist = index.query(q, 5)
    assert idx[:, 0].tolist() == [3, 7] and torch.all(dist[:, 0] == 0) and torch.all(dist[:, 1:] > 0)
    for blend in BLENDS.values():
        out = blend(index.strokes[idx], dist)
        np.testing.assert_array_equal(out.numpy(), lib["strokes"][[3, 7]])
    # an image's context finds the image, whose strokes are the permuted strokes
    sym = lib.agent_config().symmetries[3]
    idx, dist = index.query(torch.tensor(map_context(lib["context"][[3]], sym.matrix)), 1)
    np.testing.assert_allclose(index.strokes[idx[0, 0]].numpy(), map_strokes(lib["strokes"][3], sym))


def test_sensing_converges_on_a_steady_current_in_a_closed_loop():
    """The last-cycle sensing of before issue #20 (``estimator: last-cycle``)."""
    from controllers.adaptive import AdaptiveConfig, AdaptiveController

    lib = load_library(SHIPPED)
    truth = np.array([0.02, -0.03, 0.01])
    world = build_world(load_scene(SCENES / "straight.yaml", [f"water.current={truth.tolist()}",
                                                              "planner.max_cycles=4"]))
    last_cycle = AdaptiveConfig(estimator="last-cycle")
    result = swim(world, AdaptiveController(world, lib, config=last_cycle, backend="eager"))
    sensed = result.runs[0]
    est = sensed["current_estimate"]
    assert np.allclose(est[0], 0)  # the first cycle believes still water
    err = np.linalg.norm(est - truth, axis=1) / np.linalg.norm(truth)
    assert err[2] < 0.10 and err[3] < 0.02, err  # within 10 % after two cycles, then closer
    # once the estimate has converged, being told the current changes nothing: same choice
    from dataclasses import replace

    last = result.records[-1].obs
    sensing = AdaptiveController(world, lib, config=last_cycle, backend="eager")
    sensing.estimate[:] = torch.tensor(est[-1], dtype=sensing.estimate.dtype)
    knowing = AdaptiveController(world, lib, config=AdaptiveConfig(know_current=True, estimator="last-cycle"),
                                 backend="eager")
    told = replace(last, told=Current.constant(torch.tensor(truth, dtype=torch.float32)))
    a, b = sensing.choose(last), knowing.choose(told)
    np.testing.assert_allclose(a.record["current_estimate"].numpy(), b.record["current_estimate"].numpy(), atol=2e-4)
    np.testing.assert_array_equal(a.strokes.numpy(), b.strokes.numpy())


def test_the_adaptive_controller_follows_a_straight_path_in_a_current_the_library_holds():
    from controllers.adaptive import AdaptiveController

    lib = load_library(SHIPPED)
    world = build_world(load_scene(SCENES / "straight.yaml", ["water.current=[0, 0.03, 0]"]))
    run = swim(world, AdaptiveController(world, lib, backend="eager")).runs[0]
    bl = run["body_length"]
    assert run["reached"] and run["distance"].max() < 0.25 * bl and run["distance"].mean() < 0.1 * bl
    # the filter's 11 and 9 candidates from 3 draws of the belief: issue #20's budget is 50
    assert run["rollouts"][0] == 27 and np.all(run["rollouts"][1:] == 38)


def test_verification_charges_the_spin_a_cycle_leaves_and_only_that():
    from controllers.adaptive import AdaptiveConfig, AdaptiveController

    world = build_world(load_scene(SCENES / "straight.yaml", ["planner.max_cycles=1"]), dtype="float64")
    obs = swim(world, ReplayController(np.zeros((1, 8, 2)) + [0.3, 0.3])).records[0].obs  # at rest, on the path
    believed = Current.constant(torch.zeros(1, 3, dtype=torch.float64))
    plain, charged = (AdaptiveController(world, SHIPPED, config=AdaptiveConfig(spin_weight=w), backend="eager")
                      for w in (0.0, 2.0))
    symmetric = torch.tensor([0.4, 0.3] * 8, dtype=torch.float64)
    one_sided = torch.tensor([0.4, 0.3] + [0.0, 0.3] * 7, dtype=torch.float64)  # group 0 alone
    genes = torch.stack([symmetric, one_sided])[None]  # [1, 2, 2K]
    extra = charged._evaluator(obs, believed)(genes) - plain._evaluator(obs, believed)(genes)
    assert abs(float(extra[0, 0])) < 1e-12  # a symmetric stroke from rest in still water leaves no spin
    assert float(extra[0, 1]) > 1e-4  # one flap swinging alone turns the body, and that is charged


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
    code = main(["evaluate", str(cases), "--library", str(lib_path), "-o", str(tmp_path / "ev"), "--no-compile",
                 "-q", "--set", "planner.max_cycles=3"])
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


def test_live_playback_reacts_to_the_current_slider(small_library):
    pytest.importorskip("pyvista")
    from controllers.adaptive import AdaptiveController
    from torchagent.viz.live import LivePlayer

    _, lib_path = small_library
    lib = load_library(lib_path)
    world = build_world(load_scene(SCENES / "straight.yaml"))

    def player():
        return LivePlayer(world, AdaptiveController(world, lib, backend="eager"), off_screen=True, size=(320, 240),
                          resolution=3, frames_per_tick=20)

    calm, windy = player(), player()
    slider = windy.sliders["speed"]
    slider.GetRepresentation().SetValue(0.06)
    slider.InvokeEvent("EndInteractionEvent")
    az = windy.sliders["azimuth"]
    az.GetRepresentation().SetValue(90.0)
    az.InvokeEvent("EndInteractionEvent")
    np.testing.assert_allclose(windy.current, [0.0, 0.06, 0.0], atol=1e-9)
    for p in (calm, windy):
        for _ in range(9):  # 3 ticks a cycle: into the third cycle
            p.tick()
        assert p.swim.n_cycles == 3 and p.frame > 120
    assert np.allclose(windy.run["current"][:61], 0) and np.allclose(windy.run["current"][61:], [0, 0.06, 0])
    assert np.abs(windy.run["position"][-1] - calm.run["position"][-1]).max() > 0.01  # the trajectory changed
    assert np.allclose(windy.run["position"][:61], calm.run["position"][:61])  # ... from the change on
    est = windy.run["current_estimate"]
    assert np.allclose(est[:2], 0) and est[2, 1] > 0.04  # it sensed the new current after one cycle in it
    text = windy.overlay_text()
    assert "true current (+0.000, +0.060, +0.000)" in text and "estimate" in text and "distance to path" in text
    for p in (calm, windy):
        p.pl.close()
