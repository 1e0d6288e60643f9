"""A linear policy trained by the cross-entropy method in the Gymnasium environment, compared with
the library's adaptive controller on the same seeds (docs/rl.md "A policy in a few lines").

    python tools/rl_cem.py [--scene straight] [--generations 15] [--population 32] [--episodes 4]
        [--test 16] [--backend auto]

The policy is ``action = tanh(W obs + c)`` (16 x 22 + 16 numbers). Each generation draws
``--population`` policies from a diagonal Gaussian, swims each on the same ``--episodes``
training seeds (one batched env of population x episodes envs), and refits the Gaussian to the
best quarter by return. Then the mean policy, the adaptive controller (``controller_actions``,
the shipped library, its defaults) and the still strokes (action 0) each swim the ``--test``
episodes seeded 1000 + i, in the env's randomised currents (:data:`RANDOMIZE`); the table gives
the mean return, the mean distance to the path (BL, over each episode's cycle starts), the
episodes that reached the end, the cycles swum and the time each took.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from controllers.adaptive import AdaptiveController  # noqa: E402
from controllers.library import SHIPPED, load_library  # noqa: E402
from torchagent.envs import SwimVectorEnv, controller_actions  # noqa: E402
from torchagent.native import _cpu_name  # noqa: E402

RANDOMIZE = {"current": {"speed": [0.0, 0.03], "azimuth": [-180, 180]}}  # horizontal, up to 3 cm/s


def episodes(env, act, seed: int) -> dict:
    """Every env's first episode from ``reset(seed=seed)`` with ``act(obs) -> actions``."""
    obs, info = env.reset(seed=seed)
    B = env.num_envs
    ret, dist, cycles = np.zeros(B), [info["distance"]], np.zeros(B, dtype=int)
    reached, live = np.zeros(B, dtype=bool), np.ones(B, dtype=bool)
    while live.any():
        obs, r, term, trunc, info = env.step(act(obs))
        ret += np.where(live, r, 0.0)
        dist.append(np.where(live, info["distance"], np.nan))
        cycles += live
        reached |= live & info["reached"]
        live &= ~(term | trunc)
    return {"return": ret, "distance": np.nanmean(np.array(dist), 0), "reached": reached, "cycles": cycles}


def linear(theta: np.ndarray, obs_size: int, act_size: int):
    """``act(obs)`` of the policies ``theta: [n, act_size * (obs_size + 1)]``, env ``b`` by policy
    ``b // (envs / n)``."""
    W = theta[:, :act_size * obs_size].reshape(-1, act_size, obs_size)
    c = theta[:, act_size * obs_size:]

    def act(obs):
        per = len(obs) // len(theta)
        return np.tanh(np.einsum("bij,bj->bi", np.repeat(W, per, 0), obs) + np.repeat(c, per, 0))

    return act


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="straight")
    ap.add_argument("--generations", type=int, default=15)
    ap.add_argument("--population", type=int, default=32)
    ap.add_argument("--episodes", type=int, default=4)
    ap.add_argument("--test", type=int, default=16)
    ap.add_argument("--backend", default="auto")
    args = ap.parse_args()
    print(f"CPU: {_cpu_name()}; scene {args.scene}; randomize {RANDOMIZE}; backend {args.backend}")
    P, E = args.population, args.episodes
    train = SwimVectorEnv(args.scene, P * E, randomize=RANDOMIZE, backend=args.backend)
    D, A = train.single_observation_space.shape[0], train.single_action_space.shape[0]
    rng = np.random.default_rng(0)
    mean, sd = np.zeros(A * (D + 1)), np.full(A * (D + 1), 0.5)
    t0 = time.perf_counter()
    for g in range(args.generations):
        theta = mean + sd * rng.standard_normal((P, mean.size))
        # env p * E + e: policy p on training seed e (reset(seed=s): env i draws with s + i)
        result = episodes(train, linear(theta, D, A), seed=[e for _ in range(P) for e in range(E)])
        score = result["return"].reshape(P, E).mean(1)
        elite = theta[np.argsort(score)[-P // 4:]]
        mean, sd = elite.mean(0), elite.std(0) + 0.02
        print(f"generation {g + 1}: best {score.max():.3f}, mean {score.mean():.3f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    seeds = [1000 + i for i in range(args.test)]
    test = SwimVectorEnv(args.scene, args.test, randomize=RANDOMIZE, backend=args.backend)
    lib = load_library(SHIPPED)
    rows = []
    for name, make in (("CEM linear policy", lambda env: linear(mean[None], D, A)),
                       ("adaptive controller", lambda env: _controller(env, lib)),
                       ("still strokes (action 0)", lambda env: (lambda obs: np.zeros((env.num_envs, A))))):
        t = time.perf_counter()
        test.reset(seed=seeds)  # the controller is made for these episodes' worlds
        r = episodes(test, make(test), seed=seeds)
        rows.append((name, r, time.perf_counter() - t))
    print(f"\n| policy | mean return | mean distance (BL) | reached | cycles | time (s) |\n|---|---|---|---|---|---|")
    for name, r, t in rows:
        print(f"| {name} | {r['return'].mean():.2f} | {r['distance'].mean():.3f} | {int(r['reached'].sum())} / "
              f"{len(r['reached'])} | {r['cycles'].mean():.1f} | {t:.0f} |")


def _controller(env, lib):
    controller = AdaptiveController([env.episode_world(b) for b in range(env.num_envs)], lib)
    return lambda obs: controller_actions(env, controller)


if __name__ == "__main__":
    main()
