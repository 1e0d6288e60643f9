"""One swimmer as a plain Gymnasium environment (``gymnasium.make("torchagent/Swim-v0")``): the
vector environment of one env with its autoreset disabled (what ``check_env`` and single-env
learners take). After an episode ends, call ``reset()``."""
from __future__ import annotations

import gymnasium
import numpy as np

from .vector import DEFAULT_SCENE, SwimVectorEnv


class SwimEnv(gymnasium.Env):
    """Takes :class:`~torchagent.envs.vector.SwimVectorEnv`'s arguments but ``num_envs``;
    ``vector`` is that env. Observations ``[D]``, actions ``[2K]``, ``info`` per env's values."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": SwimVectorEnv.metadata["render_fps"]}

    def __init__(self, scene=DEFAULT_SCENE, *, render_mode: str | None = None, **kwargs):
        self.vector = SwimVectorEnv(scene, 1, render_mode=render_mode, autoreset_mode="Disabled", **kwargs)
        self.render_mode = render_mode
        self.observation_space = self.vector.single_observation_space
        self.action_space = self.vector.single_action_space
        self._over = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.vector.reset(seed=seed, options=options)
        self._over = False
        return obs[0], _row(info)

    def step(self, action):
        if self._over:
            raise RuntimeError("the episode has ended (or not begun): call reset()")
        obs, reward, terminated, truncated, info = self.vector.step(np.asarray(action, dtype=np.float64)[None])
        self._over = bool(terminated[0] or truncated[0])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), _row(info)

    def render(self):
        frames = self.vector.render()
        return None if frames is None else frames[0]

    def close(self):
        self.vector.close()
        super().close()


def _row(info: dict) -> dict:
    """The one env's values of a vector env's ``info`` (masks dropped, a masked-out value too)."""
    out = {}
    for key, value in info.items():
        if key.startswith("_"):
            continue
        if info.get(f"_{key}", np.ones(1, dtype=bool))[0]:
            v = value[0]
            out[key] = v.item() if np.ndim(v) == 0 else v
    return out
