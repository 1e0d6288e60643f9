"""torchagent: vectorized PyTorch simulation of soft, boneless swimmers (Aoki & Nagahashi).

The public surface is small; see README.md for the CLI and docs/formats.md for the run-file format.
"""
from .agent import AgentModel
from .config import ConfigError, SceneConfig, load_agent, load_scene, load_strokes
from .rollout import Current, SimParams, State, Trajectory, make_step, pick_unroll, rollout, start_state
from .runfile import Run, load_run, save_run
from .scene import World, build_world, simulate

__all__ = [
    "AgentModel", "ConfigError", "Current", "Run", "SceneConfig", "SimParams", "State", "Trajectory",
    "World", "build_world", "load_agent", "load_run", "load_scene", "load_strokes", "make_step", "pick_unroll",
    "rollout", "save_run", "simulate", "start_state",
]
__version__ = "0.1.0"
