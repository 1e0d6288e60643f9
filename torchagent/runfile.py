"""Run files: one NumPy ``.npz`` per run, loadable with ``allow_pickle=False``.

Every field is a plain array; text (the scene, the agent) is stored as a 0-d unicode array.
The fields are listed in docs/formats.md ("Run file"). Writing is durable (:mod:`torchagent.durable`),
so an interrupted write, a crash or a power cut never leaves half a run behind.
"""
from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import yaml

from .config import AgentConfig, ConfigError, SimConfig, parse_agent
from .durable import write_file
from .reading import load_yaml

REQUIRED = {
    "time": (None,),
    "position": (None, 3),
    "orientation": (None, 4),
    "momentum": (None, 3),
    "angular_momentum": (None, 3),
    "phi": (None, None),
    "strokes": (None, None, 2),
    "current": (None, 3),
    "scene": (),
    "agent": (),
}


def agent_to_yaml(agent: AgentConfig) -> str:
    """The agent as agent-file YAML, so a run file carries its own geometry."""
    doc = {
        "name": agent.name,
        "mass": agent.mass,
        "axis": list(agent.axis),
        "patches": agent.patches.tolist(),
        "groups": [{"name": g.name, "axis": list(g.axis), "points": [list(p) for p in g.points]}
                   for g in agent.groups],
        "drag": agent.drag.tolist(),
        "lift": agent.lift.tolist(),
        "amplitude_limit": agent.amplitude_limit,
    }
    if agent.symmetries:
        doc["symmetries"] = [s.matrix.tolist() for s in agent.symmetries]
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)


def run_constants(world) -> dict:
    """The fields of a run file that do not change along the run: the scene and the agent (their
    text) and the settings a reader needs (body length, time step, steps per cycle, resolution)."""
    return {
        "scene": world.scene.text,
        "agent": agent_to_yaml(world.scene.agent),
        "body_length": world.model.body_length,
        "dt": world.sim.dt,
        "steps_per_cycle": world.sim.steps_per_cycle,
        "resolution": world.model.resolution,
    }


def trajectory_fields(world, traj, row: int = 0) -> dict:
    """The per-step part of a run file for batch row ``row`` of a Trajectory (numpy)."""
    def np_(t):
        return t[row].detach().cpu().double().numpy()

    fields = {
        "time": traj.time.detach().cpu().double().numpy(),
        "position": np_(traj.x),
        "orientation": np_(traj.q),
        "momentum": np_(traj.P),
        "angular_momentum": np_(traj.L),
        "phi": np_(traj.phi),
        "current": np_(traj.current),
    } | run_constants(world)
    if traj.forces is not None:
        fields["forces"] = np_(traj.forces)
        fields["elements"] = np_(traj.elements)
    return fields


def swim_fields(world, trajs: list[dict], strokes: list, penalty: list, record: dict[str, list], *,
                reached: bool, interrupted: bool, build: dict | None = None) -> dict:
    """Run-file fields of one swum scene: the per-cycle trajectories (dicts of ``x, q, P, L, phi,
    current`` ``[N+1, ...]`` and ``time``) joined, what made the controller's choices (``build``:
    ``step``, ``step_target``, ``step_vec_bytes``, :attr:`torchagent.backends.Step.build`),
    plus the per-cycle strokes ``[K, 2]``, real penalties, and the controller's per-cycle records
    (each stacked to ``[C, ...]``; histories of different lengths are padded with their last
    value)."""
    import torch

    from .path import CubicPath
    from .rollout import Trajectory

    cat = lambda key: torch.cat([trajs[0][key][:1]] + [p[key][1:] for p in trajs], 0)
    traj = Trajectory(time=cat("time"), x=cat("x")[None], q=cat("q")[None], P=cat("P")[None], L=cat("L")[None],
                      phi=cat("phi")[None], current=cat("current")[None])
    fields = trajectory_fields(world, traj) | {k: np.array(v) for k, v in (build or {}).items()}
    path = CubicPath(world.path_tensor())
    fields.update({
        "strokes": np.stack(strokes),
        "penalty": np.asarray(penalty),
        "path": world.scene.path,
        "distance": path.closest(traj.x[0], samples=256).distance.detach().cpu().double().numpy(),
        "reached": np.array(reached),
        "interrupted": np.array(interrupted),
        "cycle_start": np.arange(len(trajs) + 1) * world.sim.steps_per_cycle,
    })
    for key, values in record.items():
        fields[key] = _stack_padded(values)
    return fields


def _stack_padded(values: list[np.ndarray]) -> np.ndarray:
    """Stack ``[n_c, ...]`` arrays to ``[C, max n, ...]``, each padded with its last entry."""
    n = max(len(v) for v in values) if values and np.ndim(values[0]) else 0
    if not n:
        return np.stack(values)
    return np.stack([pad_to(v, n) for v in values])


def pad_to(v: np.ndarray, n: int) -> np.ndarray:
    """``v: [m, ...]`` padded to ``[n, ...]`` with its last entry (``v`` itself where ``m >= n``)."""
    return np.concatenate([v, np.repeat(v[-1:], n - len(v), 0)]) if len(v) < n else v


def estimate_errors(run) -> np.ndarray:
    """``|current_estimate - true current|`` at each cycle's start, ``[C]`` m/s (an adaptive run;
    cycle 0 believes still water, so its error is the current itself)."""
    truth = np.asarray(run["current"])[np.asarray(run["cycle_start"])[:-1]]
    return np.linalg.norm(np.asarray(run["current_estimate"]) - truth, axis=1)


COVERAGE_SIGNALS = ("lookup", "penalty", "path", "spin", "current")  # controllers.confidence.SIGNALS


def escalation_summary(run) -> dict:
    """How often an adaptive run escalated: the cycles and their share, the search's
    rollouts in an escalated cycle (mean), the rollouts of the cycles that did not escalate
    (mean, everything included), and per signal the cycles it was short in (ratio above 1).
    Empty for runs without escalation fields."""
    if "escalated" not in run or "coverage_ratio" not in run:
        return {}
    esc = np.asarray(run["escalated"]) > 0
    ratio = np.asarray(run["coverage_ratio"])
    spent = np.asarray(run["escalation_rollouts"]) if "escalation_rollouts" in run else np.zeros(len(esc))
    rollouts = np.asarray(run["rollouts"]) if "rollouts" in run else None
    return {"escalated_cycles": int(esc.sum()), "escalated_share": float(esc.mean()) if len(esc) else 0.0,
            "rollouts_per_escalated_cycle": float(spent[esc].mean()) if esc.any() else None,
            "rollouts_not_escalated": float(rollouts[~esc].mean()) if rollouts is not None and (~esc).any() else None,
            "short_in": {name: int((ratio[:, k] > 1).sum()) for k, name in enumerate(COVERAGE_SIGNALS)}}


def escalation_text(run, cycle: int) -> str | None:
    """One line on cycle ``cycle``'s coverage (None without escalation fields): which signals fell
    short and what the search spent, or the worst ratio where the library covered it."""
    if "escalated" not in run or cycle >= len(run["escalated"]):
        return None
    ratio = np.asarray(run["coverage_ratio"][cycle])
    if float(run["escalated"][cycle]) > 0:
        short = ", ".join(f"{n} {r:.2f}" for n, r in zip(COVERAGE_SIGNALS, ratio) if r > 1)
        return f"escalated ({short}): {int(run['escalation_rollouts'][cycle])} rollouts"
    k = int(np.argmax(ratio))
    return f"library covers it (worst: {COVERAGE_SIGNALS[k]} {ratio[k]:.2f} of 1)"


def belief_errors(run) -> dict:
    """How far the believed and the observed state at the cycle starts lay from the true one (rms
    over cycles: position m, velocity m/s, heading degrees), and the force-scale estimates, for
    the fields a run has (an adaptive run with the filter, a noisy one)."""
    out: dict = {}
    if "cycle_start" not in run:
        return out
    starts = np.asarray(run["cycle_start"])[:-1]
    true_x, true_q = np.asarray(run["position"])[starts], np.asarray(run["orientation"])[starts]
    mass = float(load_yaml(str(run["agent"])).get("mass", 1.0)) if "agent" in run else 1.0
    true_v = np.asarray(run["momentum"])[starts] / mass
    rms = lambda d: float(np.sqrt(np.mean(np.sum(np.asarray(d) ** 2, axis=-1))))  # noqa: E731
    for what in ("believed", "observed"):
        if f"{what}_position" not in run:
            continue
        name = "belief" if what == "believed" else "observation"
        n = len(run[f"{what}_position"])
        q = np.asarray(run[f"{what}_orientation"])
        dot = np.clip(np.abs(np.sum(q * true_q[:n], axis=-1)), 0.0, 1.0)
        out[f"{name}_position_error_m"] = rms(np.asarray(run[f"{what}_position"]) - true_x[:n])
        out[f"{name}_velocity_error_m_s"] = rms(np.asarray(run[f"{what}_velocity"]) - true_v[:n])
        out[f"{name}_heading_error_deg"] = float(np.degrees(np.sqrt(np.mean((2 * np.arccos(dot)) ** 2))))
    if "force_scale_estimate" in run:
        out["force_scale_estimate"] = [float(v) for v in run["force_scale_estimate"]]
        out["force_scale_std"] = [float(v) for v in run["force_scale_std"]]
    if "lift_factor_estimate" in run:
        out["lift_factor_estimate"] = [float(v) for v in run["lift_factor_estimate"]]
        out["lift_factor_std"] = [float(v) for v in run["lift_factor_std"]]
    return out


def save_npz(path: str | Path, fields: dict, what: str = "run") -> Path:
    """Write ``fields`` (arrays, numbers or strings) to ``path`` durably (:mod:`torchagent.durable`):
    a reader never sees half a file, and a crash leaves the old file or the whole new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: (np.array(v) if isinstance(v, str) else np.asarray(v)) for k, v in fields.items()}
    for k, v in arrays.items():
        if v.dtype == object:
            raise TypeError(f"{what} field {k!r} is not a plain array")

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:  # a file, not a name: numpy would add .npz to a name without it
            np.savez_compressed(fh, **arrays)

    return write_file(path, write)


def save_run(path: str | Path, fields: dict) -> Path:
    """Write a run file atomically."""
    return save_npz(path, fields, "run")


class Run(dict):
    """A loaded run file: a dict of arrays, with text fields as ``str``."""

    source: str = ""

    def text(self, key: str) -> str:
        return str(self[key])

    def agent_config(self) -> AgentConfig:
        return parse_agent(load_yaml(self.text("agent")), f"{self.source} (agent)")

    def scene_dict(self) -> dict:
        return load_yaml(self.text("scene")) or {}

    @property
    def n_frames(self) -> int:
        return len(self["time"])


def load_run(path: str | Path) -> Run:
    """Read and check a run file; a missing or corrupt one raises ConfigError naming the field."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(path, "", "run file not found")
    try:
        with np.load(path, allow_pickle=False) as data:
            run = Run({k: data[k] for k in data.files})
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise ConfigError(path, "", f"not a readable .npz run file ({err})") from None
    run.source = str(path)
    for key, shape in REQUIRED.items():
        if key not in run:
            raise ConfigError(path, key, "missing from the run file")
        arr = run[key]
        if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
            raise ConfigError(path, key, f"has shape {list(arr.shape)}, expected {['N' if s is None else s for s in shape]}")
        if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
            raise ConfigError(path, key, "holds non-finite values")
    T = len(run["time"])
    for key in ("position", "orientation", "momentum", "angular_momentum", "phi", "current"):
        if len(run[key]) != T:
            raise ConfigError(path, key, f"has {len(run[key])} frames, time has {T}")
    if "sequence" in run:
        _check_sequence(path, run["sequence"], run["strokes"])
    return run


def _check_sequence(path: Path, seq: np.ndarray, strokes: np.ndarray) -> None:
    """``sequence`` must be ``[C, H, K, 2]`` for the run's ``strokes [C, K, 2]``, finite."""
    C, K = strokes.shape[:2]
    if seq.ndim != 4 or seq.shape[0] != C or seq.shape[1] < 1 or seq.shape[2:] != (K, 2):
        raise ConfigError(path, "sequence", f"has shape {list(seq.shape)}, expected [{C}, H, {K}, 2] (each "
                          "cycle's chosen sequence of H cycles' strokes)")
    if not np.all(np.isfinite(seq)):
        raise ConfigError(path, "sequence", "holds non-finite values")


def steps_per_cycle(run) -> int:
    """The simulation steps of a cycle of ``run``: its ``steps_per_cycle`` field, else (a run file
    written without it) its scene's ``sim.steps_per_cycle``, else the scene default's."""
    if "steps_per_cycle" in run:
        return int(run["steps_per_cycle"])
    try:
        scene = load_yaml(str(run["scene"])) if "scene" in run else None
        return int(scene["sim"]["steps_per_cycle"])
    except (yaml.YAMLError, KeyError, TypeError, ValueError):
        return SimConfig.steps_per_cycle


def cycle_starts(run) -> np.ndarray:
    """The sample index where each cycle starts, and the last sample's: ``[C+1]``."""
    if "cycle_start" in run:
        return np.asarray(run["cycle_start"])
    return np.arange(0, len(run["time"]), steps_per_cycle(run))

