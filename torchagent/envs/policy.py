"""A controller of :mod:`controllers` acting in the vector environment: the library's controllers
as a baseline policy on the env's own episodes.

:func:`controller_actions` shows the controller what the swim loop would show it at each env's
cycle start (:class:`controllers.swim.Observation`: the observed state, the path, the progress,
the previous cycle as observed; not told the current) and turns its strokes into the env's
actions. Envs at different cycles of their episodes are shown as one observation per cycle count.
The controller is made for the envs' episodes, e.g.
``AdaptiveController([env.episode_world(b) for b in range(env.num_envs)], library)``: row ``b``
of its batch is env ``b``; it starts an env afresh where that env is at cycle 0.
"""
from __future__ import annotations

import numpy as np
import torch

from controllers.cycle import problem_rows
from controllers.swim import Controller, Motion, Observation
from torchagent.path import CubicPath


def controller_actions(env, controller: Controller) -> np.ndarray:
    """The actions ``[num_envs, 2K]`` ``controller`` chooses at the cycle start of ``env`` (a
    :class:`~torchagent.envs.vector.SwimVectorEnv`); envs about to be reset get zeros."""
    now, B = env.now, env.num_envs
    actions = np.zeros((B, 2 * env.K))
    for cycle in sorted(set(env.cycle[~env.ended].tolist())):
        rows = np.flatnonzero((env.cycle == cycle) & ~env.ended).tolist()
        idx = torch.as_tensor(rows, device=env.model.device)
        previous = None
        if cycle > 0 and env.has_previous[rows].all():
            start, strokes = env.previous
            previous = Motion(start[idx], strokes[idx], now.seen[idx], (cycle - 1) * env.cycle_time)
        obs = Observation(rows, cycle, cycle * env.cycle_time, now.seen[idx], CubicPath(env.ctrl[idx]),
                          env.u_prog[idx], env.windows[idx], problem_rows(now.problem, idx), None, previous)
        choice = controller.choose(obs)
        actions[rows] = env.actions_of(choice.strokes)
    return actions
