"""The controller seam: the swim loop, the search and replay controllers, and a scene's start section."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from controllers.planner import plan
from controllers.replay import ReplayController
from controllers.search import SearchController
from controllers.swim import swim
from torchagent import quaternion as quat
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.runfile import load_run, save_run
from torchagent.scene import build_world

from .conftest import SCENES
from .library_helpers import SHORT


def test_swimming_with_the_search_controller_gives_the_golden_plan():
    # Planned in float64. The float32 record of the planner before the controller seam existed (same
    # seed, same settings) held here at 1e-6 until commit b8e49cf, where these float64 values were
    # recorded. float32 is not kept: a BLAS or torch update may sum a matmul or a reduction in another
    # order, a change of ~1e-7 relative, and over 3 cycles of 60 GA generations one such change can
    # flip the choice between two near-equal candidates and so change the whole plan (float32 and
    # float64 plans of the same seed share no stroke). In float64 a reordered sum moves a rollout by
    # ~1e-13; 1e-9 leaves room for that while any real change (a sign, a wrong index, another draw or
    # selection) moves a stroke or a penalty by far more than 1e-6.
    run = plan(build_world(load_scene(SCENES / "straight.yaml", SHORT), dtype="float64"), backend="eager").runs[0]
    golden_first = [[0.4777610048350914, 0.43152243747715535], [0.1364722766518554, 0.4364384124597054],
                    [0.3937640207257962, 0.20590492170662214], [-0.041887340678837856, 0.4517450380781146],
                    [0.3746838737346271, 0.7093782699620024], [-0.12931655203893497, 0.5524455495605147],
                    [0.24467305162441078, 0.7144744493283417], [-0.15990122968689868, 0.5665002329513164]]
    assert run["strokes"].dtype == np.float64 and len(run["strokes"]) == 3
    np.testing.assert_allclose(run["strokes"][0], golden_first, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run["penalty"], [0.2878604540443632, 0.29723392302019297, 0.304180521154934],
                               rtol=1e-9)
    np.testing.assert_allclose(run["position"][-1], [0.1303781277602373, 0.004859836121634488,
                                                     -0.002735683204362786], atol=1e-9)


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
