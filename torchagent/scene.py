"""From a validated scene to the objects a simulation needs (model, water, current, start)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from . import quaternion as quat
from .agent import AgentModel, coefficient_tables
from .agree import WATER_PARAMETERS, same_world
from .config import DTYPES, SceneConfig, WaterConfig, true_scene
from .field import make_flow
from .flowconfig import FlowConfig
from .rollout import Current, SimParams, State, start_state
from .water import Coefficients, Water


@dataclass(frozen=True)
class World:
    """A scene made ready to simulate, on one device and dtype."""

    scene: SceneConfig
    model: AgentModel
    water: Water
    current: Current  # shared by the batch: velocities [1, S, 3]
    sim: SimParams

    @property
    def dtype(self):
        return self.model.dtype

    @property
    def device(self):
        return self.model.device

    def path_tensor(self) -> torch.Tensor:
        return torch.tensor(self.scene.path, dtype=self.dtype, device=self.device)

    def start(self, batch: int = 1) -> State:
        """The scene's ``start`` section; by default at rest at the path's start, principal axis
        along the start tangent (MODEL.md section 7)."""
        p, st = self.scene.path, self.scene.start
        tangent = p[1] - p[0] if np.linalg.norm(p[1] - p[0]) > 1e-12 else p[3] - p[0]
        opts = dict(dtype=self.dtype, device=self.device)
        pos = torch.tensor(p[0] if st.position is None else st.position, **opts).expand(batch, 3)
        d = torch.tensor(tangent if st.heading is None else st.heading, **opts).expand(batch, 3)
        state = start_state(self.model, pos, d)
        q = state.q
        if st.roll:  # turned about the principal axis (now along d), in the world frame
            axis = d / d.norm(dim=-1, keepdim=True)
            turn = quat.from_axis_angle(axis, torch.full((batch,), math.radians(st.roll), **opts))
            q = quat.normalize(quat.multiply(turn, q))
        if st.orientation is not None:  # an exact state (a grown library's cells): taken as given
            q = torch.tensor(st.orientation, **opts).expand(batch, 4)
        velocity = torch.tensor(st.velocity, **opts).expand(batch, 3)
        R = quat.to_matrix(q)  # L = R I0 R^T w for the world angular velocity w (eq. 5)
        spin = torch.tensor(st.spin, **opts).expand(batch, 3)
        L = (R @ (self.model.inertia @ (R.transpose(1, 2) @ spin[..., None])))[..., 0]
        P = self.model.mass * velocity
        if st.momentum is not None:
            P = torch.tensor(st.momentum, **opts).expand(batch, 3)
        if st.angular_momentum is not None:
            L = torch.tensor(st.angular_momentum, **opts).expand(batch, 3)
        return State(state.x, q, P, L)


def make_water(model: AgentModel, density: float, facing_only: bool = False, **parameters) -> Water:
    """The water for ``model``, its coefficient grid built from the agent file's tables on the host
    and put on the model's device and dtype; ``parameters``: the water's other fields by name."""
    drag, lift = (torch.from_numpy(t) for t in coefficient_tables(model.config))
    coefficients = Coefficients.from_tables(drag, lift, dtype=model.dtype, device=model.device)
    return Water(density, coefficients, facing_only, **parameters)


def water_parameters(water: WaterConfig) -> dict:
    """A scene's ``water`` section as :func:`make_water` takes it: every field but the current
    (the step's :class:`~torchagent.water.Water` has a field of the same name for each)."""
    return {name: getattr(water, name) for name in WATER_PARAMETERS}


def make_current(times, velocities, *, dtype=torch.float64, device="cpu", flow: FlowConfig = FlowConfig()) -> Current:
    """A shared current from a schedule of ``velocities`` at ``times`` and what varies in space (``flow``)."""
    return Current(torch.tensor(np.asarray(times), dtype=dtype, device=device),
                   torch.tensor(np.asarray(velocities), dtype=dtype, device=device)[None],
                   make_flow(flow, dtype=dtype, device=device))


def build_world(scene: SceneConfig, *, dtype: str | None = None, device: str | None = None,
                like: World | None = None) -> World:
    """The scene ready to simulate. ``like``: a world whose agent model and water are reused when
    they are the same (:func:`torchagent.agree.same_world`: same agent, resolution, dtype, device,
    density), as for the many cells of a library build."""
    dt = DTYPES[dtype or scene.sim.dtype]
    dev = device or scene.sim.device
    same = like is not None and same_world(scene, dtype or scene.sim.dtype, str(dev), like)
    model = like.model if same else AgentModel(scene.agent, resolution=scene.sim.resolution, dtype=dt, device=dev)
    water = like.water if same else make_water(model, **water_parameters(scene.water))
    c = scene.water.current
    cur = make_current(c.times, c.velocities, dtype=dt, device=dev, flow=c.flow)
    sim = SimParams.of(scene.sim)
    return World(scene, model, water, cur, sim)


def truth_world(world: World) -> World:
    """The world a swim simulates: ``world`` with its scene's ``truth`` applied
    (:func:`~torchagent.config.true_scene`); ``world`` itself when the truth is empty."""
    scene = true_scene(world.scene)
    if scene is world.scene:
        return world
    name = next(n for n, d in DTYPES.items() if d == world.dtype)
    return build_world(scene, dtype=name, device=str(world.device), like=world)


def check_finite(world: World, traj) -> None:
    """A diverged simulation is an error naming the step, never NaNs in a run file."""
    from .config import ConfigError

    ok = torch.isfinite(torch.cat([traj.x, traj.q, traj.P, traj.L], -1)).all(-1).all(0)  # [T]
    if not bool(ok.all()):
        n = int((~ok).nonzero()[0])
        raise ConfigError(world.scene.source, "sim.dt", f"the simulation diverged at step {n} "
                          f"(t = {float(traj.time[n]):.3f} s): use a smaller time step")


def simulate(world: World, strokes: np.ndarray, *, record_forces: bool = False) -> dict:
    """Simulate one agent from the path's start with ``strokes: [C, K, 2]``; run-file fields.
    A stroke past the agent's ``amplitude_limit`` is a ConfigError naming the agent file."""
    from .config import ConfigError, first_past_limit
    from .rollout import rollout

    agent = world.scene.agent
    past = first_past_limit(np.asarray(strokes, dtype=np.float64), agent.amplitude_limit)
    if past:
        c, k = past
        key = "agent.amplitude_limit" if agent.source == world.scene.source else "amplitude_limit"  # inline agent
        raise ConfigError(agent.source, key, f"is {agent.amplitude_limit:g} rad, but the strokes' "
                          f"cycle {c}, group {k} ({agent.groups[k].name}) has a = {float(strokes[c][k][0]):g}")
    s = torch.as_tensor(np.asarray(strokes), dtype=world.dtype, device=world.device)[None]
    traj = rollout(world.model, world.water, s, world.start(1), world.current, sim=world.sim,
                   record_forces=record_forces)
    check_finite(world, traj)
    from .runfile import trajectory_fields

    from .backends import EAGER_BUILD

    fields = trajectory_fields(world, traj) | EAGER_BUILD  # rollout's own step
    fields["strokes"] = np.asarray(strokes, dtype=np.float64)
    return fields
