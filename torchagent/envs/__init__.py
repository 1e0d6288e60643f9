"""The swimmer as Gymnasium environments, for reinforcement learning (docs/rl.md; the ``rl`` extra).

:class:`SwimVectorEnv` steps ``num_envs`` swimmers one stroke cycle at a time in one batched
rollout; :class:`SwimEnv` is one of them as a plain environment. Importing this package registers
both under ``torchagent/Swim-v0``: ``gymnasium.make("torchagent/Swim-v0", scene="paper_sharp")``
and ``gymnasium.make_vec("torchagent/Swim-v0", num_envs=64, scene="straight")`` (or, without the
import, ``gymnasium.make("torchagent.envs:torchagent/Swim-v0")``). :func:`controller_actions`
lets a controller of :mod:`controllers` (the adaptive one, a replay) act in them.
"""
from __future__ import annotations

try:
    import gymnasium
except ImportError:  # the one line a missing extra gives
    raise ImportError("torchagent.envs needs Gymnasium, the rl extra: pip install 'torchagent[rl]'") from None

from .policy import controller_actions
from .randomize import Randomize, load_randomize
from .single import SwimEnv
from .spaces import BELIEF_NAMES, OBSERVE
from .vector import SwimVectorEnv

ENV_ID = "torchagent/Swim-v0"

if ENV_ID not in gymnasium.registry:
    gymnasium.register(ENV_ID, entry_point="torchagent.envs.single:SwimEnv",
                       vector_entry_point="torchagent.envs.vector:SwimVectorEnv")

__all__ = ["BELIEF_NAMES", "ENV_ID", "OBSERVE", "Randomize", "SwimEnv", "SwimVectorEnv", "controller_actions",
           "load_randomize"]
