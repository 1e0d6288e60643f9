"""The Gymnasium environments (torchagent.envs): Gymnasium's own checker, the vector API (shapes,
dtypes, next-step autoreset), seeds that repeat episodes bit for bit, the adaptive controller
swum through the env as ``torchagent adapt`` swims it, randomisation within its ranges, and bad
input named. Short scenes, few envs and cycles: the eager step of one agent costs 0.2 s a cycle."""
from __future__ import annotations

import importlib
import sys
import warnings

import numpy as np
import pytest
import torch

gymnasium = pytest.importorskip("gymnasium")

import torchagent.envs as envs  # noqa: E402
from controllers.adaptive import AdaptiveController  # noqa: E402
from controllers.context import CONTEXT_NAMES  # noqa: E402
from controllers.sweep import path_shape  # noqa: E402
from torchagent.config import ConfigError  # noqa: E402
from torchagent.envs.randomize import draw, load_randomize  # noqa: E402
from torchagent.envs.vector import diverged_bound  # noqa: E402

from .adaptive_helpers import NOISE, SHIPPED, lib  # noqa: E402,F401  (lib: the session's shipped library)

SHORT = ["planner.max_cycles=2", "sim.steps_per_cycle=12"]  # short episodes of short cycles: the API alike
EVERYTHING = {"current": {"speed": [0.01, 0.03], "azimuth": [0, 90], "elevation": [-10, 10], "switch": [1, 2]},
              "truth_current": {"speed": [0.0, 0.02]}, "force_scale": [0.8, 1.2], "lift_factor": [0.9, 1.1],
              "observation_noise": {"position": [0.0, 0.01], "heading": [0.0, 2.0]},
              "path": {"shapes": ["left", "scene"], "curvatures": [0.3, 0.6], "jitter": 0.05}}


def run_steps(env, actions, seed):
    """Reset with ``seed`` and step every row of ``actions: [n, num_envs, 2K]``: what came back."""
    out = [env.reset(seed=seed)]
    for a in actions:
        out.append(env.step(a))
    return out


def test_gymnasiums_checker_passes_on_the_single_env():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make(envs.ENV_ID, scene="straight", overrides=SHORT)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # the context is unbounded (a distance to the path), which the checker only remarks on
    assert [str(w.message) for w in seen if "infinity" not in str(w.message)] == []
    assert env.observation_space.shape == (len(CONTEXT_NAMES),) and env.action_space.shape == (16,)


def test_the_vector_env_follows_the_api_and_autoresets_at_the_next_step():
    env = gymnasium.make_vec(envs.ENV_ID, num_envs=3, scene="straight", overrides=SHORT)
    assert isinstance(env.unwrapped, envs.SwimVectorEnv)
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    assert env.observation_space.shape == (3, 22) and env.action_space.shape == (3, 16)
    first, info = env.reset(seed=3)
    assert first.dtype == np.float32 and first in env.observation_space
    assert info["position"].shape == (3, 3) and list(info["cycle"]) == [0, 0, 0]
    env.action_space.seed(3)
    for cycle in (1, 2):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert obs.shape == (3, 22) and obs.dtype == np.float32 and np.isfinite(obs).all()
        assert reward.shape == (3,) and reward.dtype == np.float64 and (reward < 0).all()
        assert terminated.dtype == truncated.dtype == np.bool_ and not terminated.any()
        assert list(info["cycle"]) == [cycle] * 3 and info["_penalty"].all()
        np.testing.assert_array_equal(info["penalty"], -reward)
    assert truncated.all()  # planner.max_cycles
    obs, reward, terminated, truncated, info = env.step(np.full((3, 16), np.nan))  # ignored: each env resets
    np.testing.assert_array_equal(obs, first)  # the same start: nothing is drawn
    assert (reward == 0).all() and not (terminated | truncated).any()
    assert list(info["cycle"]) == [0, 0, 0] and not info["_penalty"].any()
    obs, reward, *_ = env.step(np.zeros((3, 16)))
    assert (reward < 0).all()
    with pytest.raises(ValueError, match=r"non-finite actions for envs \[1\]"):
        env.step(np.array([[0.0] * 16, [np.nan] * 16, [0.0] * 16]))


def test_same_step_autoreset_and_a_partial_reset_follow_gymnasiums_modes():
    STROKE = np.tile([1.0, -1.0], (2, 8))  # full swings, quick power strokes: it moves
    env = envs.SwimVectorEnv("straight", 2, overrides=SHORT, autoreset_mode="SameStep")
    assert env.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.SAME_STEP
    first, _ = env.reset(seed=0)
    env.step(STROKE)
    obs, reward, terminated, truncated, info = env.step(STROKE)
    assert truncated.all() and (reward < 0).all() and info["_final_obs"].all()
    np.testing.assert_array_equal(obs, first)  # started again at once
    assert not np.array_equal(info["final_obs"][0], first[0]) and list(info["final_info"]["cycle"]) == [2, 2]
    assert list(info["cycle"]) == [0, 0]
    off = envs.SwimVectorEnv("straight", 2, overrides=SHORT, autoreset_mode="Disabled")
    off.reset(seed=0)
    moved, *_ = off.step(STROKE)
    again, _ = off.reset(options={"reset_mask": np.array([False, True])})
    np.testing.assert_array_equal(again[0], moved[0])
    np.testing.assert_array_equal(again[1], first[1])
    assert list(off.cycle) == [1, 0]


def test_a_seed_repeats_randomized_episodes_bit_for_bit_and_env_i_draws_as_seed_plus_i():
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 2, 16))
    one = run_steps(envs.SwimVectorEnv("straight", 2, randomize=EVERYTHING, overrides=SHORT), actions, 11)
    two = run_steps(envs.SwimVectorEnv("straight", 2, randomize=EVERYTHING, overrides=SHORT), actions, 11)
    for a, b in zip(one, two):  # step 3 autoresets: a new draw, the same for both
        for x, y in zip(a, b):
            if isinstance(x, dict):
                assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)
            else:
                assert np.array_equal(x, y)
    other = envs.SwimVectorEnv("straight", 2, randomize=EVERYTHING, overrides=SHORT)
    assert not np.array_equal(other.reset(seed=12)[0], one[0][0])
    # env 1 of the batch seeded 11 swims the episode the single env seeded 12 draws
    single = envs.SwimEnv("straight", randomize=EVERYTHING, overrides=SHORT)
    single.reset(seed=12)
    np.testing.assert_array_equal(single.vector.scenes[0].path, other.scenes[0].path)
    np.testing.assert_array_equal(single.vector.noise_sd[0], other.noise_sd[0])


@pytest.mark.parametrize("sets, estimator, cycles", [
    (["water.current=[0,0.02,0]"], "filter", 2),
    (["water.current=[0,0.03,0]", NOISE, "truth={drag_scale: 1.2, current: [0.01,0.03,0]}"], "filter", 2),
    (["water.current=[0,0.03,0]", NOISE], "last-cycle", 2)],  # it senses from the previous cycle's start and end
    ids=["current", "noise-and-truth", "last-cycle"])
def test_the_adaptive_controller_through_the_env_swims_as_torchagent_adapt_to_the_bit(tmp_path, lib, sets,  # noqa: F811
                                                                                       estimator, cycles):
    from controllers.adaptive import AdaptiveConfig
    from torchagent.cli import main
    from torchagent.runfile import load_run

    sets = sets + [f"planner.max_cycles={cycles}"]
    assert main(["adapt", "straight", "-o", str(tmp_path / "a.npz"), "-q", "--estimator", estimator,
                 "--library", str(SHIPPED)] + [a for s in sets for a in ("--set", s)]) == 0
    run = load_run(tmp_path / "a.npz")
    env = envs.SwimVectorEnv("straight", 1, overrides=sets)
    noise = env.base.observation_noise
    obs, info = env.reset(seed=env.base.seed if noise.seed is None else noise.seed)  # the swim's noise stream
    controller = AdaptiveController([env.episode_world(0)], lib, config=AdaptiveConfig(estimator=estimator))
    positions, orientations, rewards = [info["position"][0]], [info["orientation"][0]], []
    for _ in range(cycles):
        obs, reward, terminated, truncated, info = env.step(envs.controller_actions(env, controller))
        positions.append(info["position"][0])
        orientations.append(info["orientation"][0])
        rewards.append(reward[0])
    starts = run["cycle_start"]
    np.testing.assert_array_equal(np.array(positions), run["position"][starts])
    np.testing.assert_array_equal(np.array(orientations), run["orientation"][starts])
    np.testing.assert_array_equal(-np.array(rewards), run["penalty"])
    assert truncated[0] and not terminated[0]


def test_randomize_draws_stay_within_their_ranges_and_the_env_swims_them():
    spec = load_randomize(EVERYTHING)
    env = envs.SwimVectorEnv("straight", 4, randomize=spec, overrides=SHORT)
    base, rng, bl = env.base, np.random.default_rng(5), env.body_length
    shapes = [base.path] + [path_shape("left", k, spec.path.length, bl) for k in (0.3, 0.6)]
    for _ in range(200):
        d = draw(spec, base, rng, bl, env.grid)
        for schedule, c in ((d.believed, spec.current), (d.true, spec.truth_current)):
            speed = np.linalg.norm(schedule, axis=1)
            assert c.speed[0] - 1e-12 <= speed.min() and speed.max() <= c.speed[1] + 1e-12
            held = schedule[0]
            az = np.degrees(np.arctan2(held[1], held[0]))
            el = np.degrees(np.arcsin(held[2] / max(np.linalg.norm(held), 1e-12)))
            assert c.azimuth[0] - 1e-9 <= az <= c.azimuth[1] + 1e-9 and c.elevation[0] - 1e-9 <= el <= c.elevation[1] + 1e-9
        switch = np.flatnonzero(np.abs(d.believed - d.believed[0]).max(1) > 0)
        assert len(switch) == 0 or 2 <= switch[0] <= 3  # it turns from cycle 1 or 2, reached a cycle later
        assert 0.8 <= d.forces[0] <= 1.2 and 0.9 <= d.forces[1] <= 1.1
        n = d.scene.observation_noise
        assert 0 <= n.position <= 0.01 and 0 <= n.heading <= 2 and n.velocity == n.spin == 0
        drawn = min(np.abs(d.scene.path - shape).max() for shape in shapes)  # the jitter off a shape
        assert drawn <= 0.05 * bl + 1e-12 and np.array_equal(d.scene.path[0], base.path[0])
    env.reset(seed=1)
    for b in range(4):  # what each env swims is what it drew
        scene = env.scenes[b]
        np.testing.assert_allclose(env.believed.velocities[b, 0].numpy(), scene.water.current.velocities[0], atol=1e-7)
        np.testing.assert_allclose(env.ctrl[b].numpy(), scene.path, atol=1e-6)
        assert 0.8 <= float(env.forces[b, 0]) <= 1.2
    assert len(set(map(float, env.forces[:, 0]))) == 4


def test_the_belief_observation_adds_the_filters_current_and_force_scales():
    env = envs.SwimVectorEnv("straight", 2, observe="belief", overrides=SHORT + ["sim.backend=eager",
                                                                                 "water.current=[0,0.03,0]"])
    assert env.observation_names[-5:] == envs.BELIEF_NAMES and env.single_observation_space.shape == (27,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs[:, 22:], [[0, 0, 0, 1, 1]] * 2)  # still water believed at first
    obs, *_ = env.step(np.zeros((2, 16)))
    assert np.abs(obs[:, 22:25]).max() > 0 and np.isfinite(obs).all()


def test_a_diverged_rollout_ends_its_episode_with_the_finite_reward_documented():
    huge = ["sim.dt=1.0", "sim.steps_per_cycle=2", "water.density=100000", "sim.integrator=euler"]
    env = envs.SwimVectorEnv("straight", 2, overrides=huge)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(6):
        cycle = env.cycle.copy()
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        assert np.isfinite(obs).all() and np.isfinite(reward).all()
        if info["diverged"].any():
            break
    gone = info["diverged"]
    assert gone.any() and terminated[gone].all()
    left = env.planner.max_cycles - cycle[gone]
    np.testing.assert_allclose(reward[gone], -diverged_bound(env.planner.weights) * left)
    assert diverged_bound((0.3, 0.3, 0.1, 0.3)) == pytest.approx(1.9)


def test_render_draws_the_recorded_env_off_screen():
    from torchagent.config import MissingExtra

    env = gymnasium.make(envs.ENV_ID, scene="straight", overrides=SHORT, render_mode="rgb_array")
    env.reset(seed=0)
    try:
        still = env.render()
    except MissingExtra as err:
        pytest.skip(str(err))
    env.step(np.zeros(16))
    frame = env.render()
    assert still.shape == frame.shape == (360, 480, 3) and frame.dtype == np.uint8
    assert (frame < 200).any() and not np.array_equal(still, frame)  # something drawn, and it moved
    env.close()


def test_bad_input_is_one_line_naming_it(tmp_path):
    with pytest.raises(ConfigError, match=r"^randomize: current\.speed: must lie within \[0, 10\] m/s, got \[0, 20\]$"):
        load_randomize({"current": {"speed": [0, 20]}})
    with pytest.raises(ConfigError, match=r"^randomize: force_scale: must be \[low, high\] with low <= high"):
        load_randomize({"force_scale": [1.2, 0.8]})
    with pytest.raises(ConfigError, match=r"^randomize: currnet: unknown key \(known: "):
        load_randomize({"currnet": {}})
    with pytest.raises(ConfigError, match=r"randomize: path\.shapes: must be a non-empty list of straight"):
        load_randomize({"path": {"shapes": ["loop"]}})
    f = tmp_path / "r.yaml"
    f.write_text("current: {switch: [1.5, 2]}\n")
    with pytest.raises(ConfigError, match=rf"^{f}: current\.switch: must be whole cycles"):
        envs.SwimVectorEnv("straight", randomize=str(f))
    with pytest.raises(ConfigError, match=r"^paper_sharpp: no such file, nor a shipped scene of that name"):
        envs.SwimVectorEnv("paper_sharpp")
    with pytest.raises(ValueError, match="observe must be one of context, belief, got 'truth'"):
        envs.SwimVectorEnv("straight", observe="truth")
    with pytest.raises(ValueError, match=r"actions must be \[num_envs, 16\]"):
        env = envs.SwimVectorEnv("straight")
        env.reset(seed=0)
        env.step(np.zeros((1, 8)))


def test_a_missing_gymnasium_is_one_line_naming_the_rl_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "gymnasium", None)  # as if it were not installed
    monkeypatch.delitem(sys.modules, "torchagent.envs")
    with pytest.raises(ImportError) as err:
        importlib.import_module("torchagent.envs")
    assert str(err.value) == "torchagent.envs needs Gymnasium, the rl extra: pip install 'torchagent[rl]'"
    assert err.value.__cause__ is None and err.value.__suppress_context__
