"""The step backends (torchagent/backends.py): one registry, one setting, the same physics."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from controllers.planner import plan
from controllers.search import SearchController
from torchagent.backends import REGISTRY as BACKENDS
from torchagent.cli import build_parser, main
from torchagent.config import BACKEND_NAMES, load_scene
from torchagent.rollout import Current, SimParams, make_step, rollout
from torchagent.scene import build_world

from .conftest import SCENES, random_strokes, start_at_origin

F64 = torch.float64
# how far each backend's float64 trajectory may be from the eager step's (as tests/test_native.py and
# tests/test_dynamics.py hold them): the same function bit for bit; the C step's own sums to 1e-12; the
# compiler's fused and reordered sums to 1e-9
TOLERANCE = {"eager": 0.0, "native": 1e-12, "compiled": 1e-9}
SHORT = ["path.control_points=[[0,0,0],[0.15,0,0],[0.3,0,0],[0.45,0,0]]", "planner.end_distance=0.2",
         "planner.max_cycles=2", "optimizer.mgg.generations=6", "optimizer.mgg.families=10",
         "optimizer.mgg.population=30", "optimizer.mgg.children=8", "sim.dtype=float64"]


def test_the_registry_is_the_setting_s_values():
    assert set(BACKENDS) | {"auto"} == set(BACKEND_NAMES)
    assert {b.made_with for b in BACKENDS.values()} == {"eager", "native", "torch.compile"}  # the names files hold


@pytest.mark.parametrize("name", sorted(BACKENDS))
def test_every_backend_steps_the_eager_trajectory_in_float64(world64, name):
    m, w = world64.model, world64.water
    s = random_strokes(torch.Generator().manual_seed(9), 3, 2, 8)
    st = start_at_origin(m, 3)
    cur = Current.constant(torch.tensor([[0.02, 0.01, 0.0]] * 3, dtype=F64))
    # Euler's step two steps a call: its compiled graph is half of Heun's (one derivative a step),
    # unrolled twice, not five times, the cold compile 27 s instead of 44 (one quiet hour) and
    # still steps unrolled within one graph; tests/test_dynamics.py compiles this very graph again
    sim = SimParams(integrator="euler")
    base = rollout(m, w, s, st, cur, sim=sim, record=False)
    step = make_step(m, w, "euler", sim.dt, backend=name, unroll=2)
    assert type(step) is BACKENDS[name]
    got = rollout(m, w, s, st, cur, sim=sim, step_fn=step, record=False)
    assert list(step.failures) == []  # no fall-back to the eager step
    for k in ("x", "q", "P", "L"):
        np.testing.assert_allclose(getattr(got, k).numpy(), getattr(base, k).numpy(), rtol=0, atol=TOLERANCE[name])
    assert float(base.P.abs().max()) > 0.01  # the agents really swam


def test_a_bad_sim_backend_is_one_line_naming_the_key(tmp_path, capsys):
    code = main(["plan", str(SCENES / "straight.yaml"), "-o", str(tmp_path / "r.npz"), "--set", "sim.backend=fast",
                 "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "straight.yaml" in err[0] and "sim.backend" in err[0] and "auto, native, compiled, eager" in err[0]


RUNS_A_SIMULATION = {
    "plan": ["plan", "s.yaml", "-o", "r.npz"], "adapt": ["adapt", "s.yaml", "-o", "r.npz"],
    "evaluate": ["evaluate", "c.yaml", "-o", "ev"], "library build": ["library", "build", "spec.yaml", "-o", "l.npz"],
    "library grow": ["library", "grow", "l.npz", "c.yaml", "-o", "g.npz"], "play --live": ["play", "--live", "s.yaml"]}


@pytest.mark.parametrize("command", sorted(RUNS_A_SIMULATION))
def test_every_command_that_searches_takes_backend_and_no_compile(command):
    parser, argv = build_parser(), RUNS_A_SIMULATION[command]
    assert parser.parse_args(argv).backend is None  # the scene's sim.backend
    assert parser.parse_args(argv + ["--no-compile"]).backend == "eager"
    for name in BACKEND_NAMES:
        assert parser.parse_args(argv + ["--backend", name]).backend == name
    with pytest.raises(SystemExit):
        parser.parse_args(argv + ["--backend", "fast"])


def test_the_scene_s_backend_is_the_search_s_step():
    from torchagent.native import build
    if build(torch.float32)[0] is None:
        pytest.skip(f"the C step cannot be had here: {build(torch.float32)[1]}")
    eager = build_world(load_scene(SCENES / "straight.yaml", SHORT + ["sim.backend=eager"]))
    assert SearchController(eager).step.made_with == "eager"
    assert SearchController(eager, backend="native").step.made_with == "native"  # --backend wins
    assert SearchController(build_world(load_scene(SCENES / "straight.yaml", SHORT))).step.made_with == "native"


def test_the_same_plan_with_the_eager_and_the_c_step():
    """The controller only runs its step: the search is the same with either backend, its
    strokes equal to the C step's float64 tolerance (no selection flipped by the last bits)."""
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    eager, native = (plan(world, backend=name).runs[0] for name in ("eager", "native"))
    assert len(eager["strokes"]) == len(native["strokes"]) == 2
    np.testing.assert_allclose(native["strokes"], eager["strokes"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(native["position"], eager["position"], rtol=0, atol=1e-12)


def test_every_backend_says_whether_it_is_available_without_building_twice(tmp_path, monkeypatch):
    from torchagent import native
    from torchagent.backends import REGISTRY
    assert REGISTRY["eager"].available(F64, "cpu") == (True, "")
    ok, why = REGISTRY["native"].available(F64, "cuda")
    assert not ok and "runs on the CPU, not cuda" in why
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    ok, why = REGISTRY["native"].available(F64, "cpu")
    if not ok:
        pytest.skip(f"the C step cannot be had here: {why}")
    first = native.build(F64)[0]
    assert native.build(F64)[0] is first  # loaded once a process, not again
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    ok, why = REGISTRY["native"].available(F64, "cpu")
    assert not ok and "no-such-cc" in why


@pytest.fixture
def calibrating(tmp_path, monkeypatch, world64):
    """auto left to its calibration (the suite pins it), in a fresh cache, with the C step timed at
    ``times["native"]`` and the eager step at ``times["eager"]`` (seconds a cycle), no clock read."""
    from torchagent import backends, native
    monkeypatch.delenv("TORCHAGENT_AUTO", raising=False)
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    if native.build(F64)[0] is None:
        pytest.skip(f"the C step cannot be had here: {native.build(F64)[1]}")
    times, order = {"native": 0.001, "eager": 0.02}, iter(("native", "eager") * 4)
    measured = []

    def best(run):
        run()
        name = next(order)
        measured.append(name)
        return times[name]

    monkeypatch.setattr(backends, "_best", best)
    return times, measured, tmp_path


def test_auto_is_calibrated_once_and_the_run_file_records_it(calibrating, world64):
    from torchagent.backends import cached_calibration, resolve_choice
    times, measured, cache = calibrating
    m, w = world64.model, world64.water
    assert cached_calibration(F64) is None
    step = make_step(m, w, "heun", 0.0333, backend="auto")
    assert step.made_with == "native" and measured == ["native", "eager"]
    assert "the C step 1.00 ms, the eager step 20.00 ms for 10 steps of 64 agents" in step.build["step_auto"] and "x20.0" in step.build["step_auto"]
    assert len(list(cache.glob("calibration_double_*.json"))) == 1
    assert resolve_choice("auto", m, w, "heun").name == "native" and measured == ["native", "eager"]  # cached: not again
    assert "step_auto" not in make_step(m, w, "heun", 0.0333, backend="native").build  # named, not chosen


def test_auto_never_picks_a_slower_c_step_and_says_so(calibrating, world64):
    times, _, _ = calibrating
    times["native"] = 0.05
    with pytest.warns(RuntimeWarning, match=r"the C step 50.00 ms, the eager step 20.00 ms.*using the eager step"):
        step = make_step(world64.model, world64.water, "heun", 0.0333, backend="auto")
    assert step.made_with == "eager"


def test_a_corrupt_calibration_is_measured_again(calibrating, world64):
    from torchagent.backends import cached_calibration
    _, measured, cache = calibrating
    make_step(world64.model, world64.water, "heun", 0.0333, backend="auto")
    next(cache.glob("calibration_double_*.json")).write_text("{not json")
    assert cached_calibration(F64) is None
    make_step(world64.model, world64.water, "heun", 0.0333, backend="auto")
    assert measured == ["native", "eager"] * 2


def test_the_pin_is_checked_and_recorded(world64, monkeypatch):
    from torchagent.backends import resolve_choice
    from torchagent.config import ConfigError
    monkeypatch.setenv("TORCHAGENT_AUTO", "fastest")
    with pytest.raises(ConfigError, match=r"\$TORCHAGENT_AUTO.*one of native, compiled, eager, got 'fastest'"):
        resolve_choice("auto", world64.model, world64.water, "heun")
    monkeypatch.setenv("TORCHAGENT_AUTO", "eager")
    assert resolve_choice("auto", world64.model, world64.water, "heun").why == "pinned by $TORCHAGENT_AUTO=eager"
    step = make_step(world64.model, world64.water, "heun", 0.0333, backend="auto")
    assert step.made_with == "eager" and step.build["step_auto"] == "pinned by $TORCHAGENT_AUTO=eager"


def test_recording_forces_asks_the_step_for_one_step_a_call(world64):
    m, w = world64.model, world64.water
    s = random_strokes(torch.Generator().manual_seed(3), 2, 1, 8)
    st, cur = start_at_origin(m, 2), Current.constant(torch.zeros(3, dtype=F64))
    with pytest.raises(ValueError, match="recording forces needs one integrator step a call; this eager step "
                                         "unrolls 5: make it with unroll=1"):
        rollout(m, w, s, st, cur, step_fn=make_step(m, w, "heun", 0.0333, unroll=5), record_forces=True)
    eager = rollout(m, w, s, st, cur, record_forces=True)
    from torchagent.native import build
    if build(F64)[0] is not None:  # the C step records too, one step a call, its own numbers
        c = rollout(m, w, s, st, cur, step_fn=make_step(m, w, "heun", 0.0333, backend="native"), record_forces=True)
        assert c.forces.shape == eager.forces.shape
        np.testing.assert_allclose(c.x.numpy(), eager.x.numpy(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(c.forces.numpy(), eager.forces.numpy(), rtol=0, atol=1e-9)
