"""Batched rollout: B agents, each with its own strokes, start state and current.

A rollout computes each cycle's deformation once (the stroke coefficients at every integrator
node, :mod:`torchagent.deform`) and hands the steps to a step of :mod:`torchagent.backends`, as
many a call as the step takes; the physics of a step (MODEL.md sections 2-4) is
:mod:`torchagent.physics`'s and the C step's. The C step takes each cycle's strokes instead and
makes the coefficients and the first geometry itself (``NativeStep.cycle``; the same formulas,
to rounding): at the GA's batches of 40-320 torch's trigonometry of the coefficients cost about
a quarter of a rollout. Recording forces goes through torch's coefficients, a step a call.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from . import quaternion as quat
from .backends import Step, make_step, resolve_backend  # noqa: F401  (resolve_backend: rollout's callers)
from .config import SimConfig
from .deform import Geometry, cycle_angles, cycle_coefficients, geometry
from .field import Field, Flow
from .integrators import State4, step_nodes  # noqa: F401  (step_nodes: rollout's callers)
from .physics import FUSED_FROM, derivative  # noqa: F401  (FUSED_FROM: rollout's callers)

if TYPE_CHECKING:
    from .agent import AgentModel
    from .water import Water


@dataclass(frozen=True)
class State:
    """Rigid-body state, eq. (3). ``x: [B, 3]`` centre of mass, ``q: [B, 4]`` unit quaternion
    (w, x, y, z), body to world; ``P: [B, 3]`` momentum; ``L: [B, 3]`` angular momentum."""

    x: torch.Tensor
    q: torch.Tensor
    P: torch.Tensor
    L: torch.Tensor

    def astuple(self) -> State4:
        return (self.x, self.q, self.P, self.L)

    def __getitem__(self, idx) -> "State":
        return State(self.x[idx], self.q[idx], self.P[idx], self.L[idx])

    @staticmethod
    def cat(states: list["State"]) -> "State":
        return State(*(torch.cat(parts, 0) for parts in zip(*(s.astuple() for s in states))))


def start_state(model: AgentModel, position: torch.Tensor, direction: torch.Tensor) -> State:
    """At rest at ``position: [B, 3]``, principal axis along ``direction: [B, 3]``."""
    position = position.to(model.dtype)
    q = quat.from_two_vectors(model.axis.expand_as(position), direction.to(model.dtype))
    zero = torch.zeros_like(position)
    return State(position, q, zero, zero.clone())


@dataclass(frozen=True)
class Current:
    """Water velocity over time, per agent: piecewise linear through ``times: [S]`` with
    ``velocities: [B, S, 3]`` (or ``[1, S, 3]`` shared), constant outside; plus ``flow``, what
    varies in space or by part in time (:class:`~torchagent.field.Flow`, shared by the batch;
    None: nothing)."""

    times: torch.Tensor
    velocities: torch.Tensor
    flow: Flow | None = None

    @staticmethod
    def constant(v: torch.Tensor) -> "Current":
        """``v: [B, 3]`` or ``[3]``."""
        v = v if v.dim() == 2 else v[None]
        return Current(torch.zeros(1, dtype=v.dtype, device=v.device), v[:, None, :])

    @property
    def field(self) -> Field | None:
        """The parts that vary in space (None: the water is the same everywhere)."""
        return None if self.flow is None else self.flow.field

    def at(self, t: torch.Tensor) -> torch.Tensor:
        """``t: [T]`` seconds -> ``[B, T, 3]``, on ``t``'s device and dtype: the velocity that is the
        same at every point (the field's parts that vary in space are apart: :meth:`velocity_at`)."""
        v = self.velocities.to(dtype=t.dtype, device=t.device)
        if self.times.numel() == 1:
            out = v.expand(-1, t.numel(), -1)
        else:
            tt = self.times.to(dtype=t.dtype, device=t.device)
            i = (torch.searchsorted(tt, t.contiguous(), right=True) - 1).clamp(0, tt.numel() - 2)
            w = ((t - tt[i]) / (tt[i + 1] - tt[i])).clamp(0.0, 1.0)[None, :, None]
            out = v[:, i] + w * (v[:, i + 1] - v[:, i])
        return out if self.flow is None else out + self.flow.at(t)[None]

    def nodes(self, t: torch.Tensor) -> torch.Tensor:
        """What a step takes at times ``t: [T]``: ``[B, T, 3 + P]``, :meth:`at` and, in a field of P
        parts, each part's scale (:meth:`~torchagent.field.Field.weights`)."""
        v = self.at(t)
        if self.field is None:
            return v
        w = self.field.weights(t)[None].expand(v.shape[0], -1, -1)
        return torch.cat([v, w], -1)

    def velocity_at(self, points: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The water velocity at ``points: [B, T, 3]`` (world) at times ``t: [T]`` -> ``[B, T, 3]``."""
        v = self.at(t).to(points.dtype).expand(points.shape[0], -1, -1)
        if self.field is None:
            return v
        w = self.field.weights(t).to(points.dtype)  # [T, P]
        felt = self.field.velocity(points.permute(1, 2, 0), w)  # [T, 3, B]
        return v + felt.permute(2, 0, 1)

    def plain(self) -> "Current":
        """The schedule alone, without the flow."""
        return self if self.flow is None else Current(self.times, self.velocities)

    def select(self, idx) -> "Current":
        """The current of agents ``idx`` (a shared one stays shared)."""
        if self.velocities.shape[0] == 1:
            return self
        return Current(self.times, self.velocities[idx], self.flow)

    def repeat_interleave(self, n: int) -> "Current":
        """Each agent's current ``n`` times in turn (a shared one stays shared)."""
        if self.velocities.shape[0] == 1:
            return self
        return Current(self.times, self.velocities.repeat_interleave(n, 0), self.flow)


@dataclass(frozen=True)
class Trajectory:
    """Per-step results. T = cycles * steps_per_cycle + 1 samples, the start included.

    ``time: [T]``; ``x: [B, T, 3]``; ``q: [B, T, 4]``; ``P, L: [B, T, 3]``; ``phi: [B, T, K]``
    the stroke angles; ``current: [B, T, 3]`` the water at the centre of mass; ``forces: [B, T, E, 3]`` per-element drag plus
    lift in world axes, or None unless asked for.
    """

    time: torch.Tensor
    x: torch.Tensor
    q: torch.Tensor
    P: torch.Tensor
    L: torch.Tensor
    phi: torch.Tensor
    current: torch.Tensor
    forces: torch.Tensor | None = None
    elements: torch.Tensor | None = None

    def final(self) -> State:
        return State(self.x[:, -1], self.q[:, -1], self.P[:, -1], self.L[:, -1])


_SIM = SimConfig()  # the one source of the simulation defaults


@dataclass(frozen=True)
class SimParams:
    """The step settings a rollout needs: the ``sim`` section's, its defaults included."""

    dt: float = _SIM.dt
    steps_per_cycle: int = _SIM.steps_per_cycle
    integrator: str = _SIM.integrator

    @staticmethod
    def of(cfg: SimConfig) -> "SimParams":
        return SimParams(cfg.dt, cfg.steps_per_cycle, cfg.integrator)


def step_for(model: AgentModel, water: Water, sim: "SimParams", backend: str, batch: int, *,
             background: bool = False) -> Step:
    """:func:`make_step` for batches of about ``batch`` agents: a compiled step unrolls
    :func:`pick_unroll` steps a call, an eager one one step. ``background``: where that is the
    compiled step, it compiles in another process while the first search runs with the eager
    step (:meth:`~torchagent.backends.CompiledStep.in_background`, :func:`compile_in_background`)."""
    unroll = 1 if backend == "eager" else pick_unroll(sim.steps_per_cycle, batch)
    step = make_step(model, water, sim.integrator, sim.dt, backend=backend, unroll=unroll)
    if hasattr(step, "search_batch"):  # the C step: how it runs a search of these batches (NativeStep.search)
        step.search_batch = batch
    if background:
        step.in_background(lambda: compile_in_background(model, water, batch, step.unroll, sim=sim))
    return step


def compile_in_background(model: AgentModel, water: Water, batch: int, unroll: int, *, sim: SimParams = SimParams()):
    """Start compiling the step of ``make_step(..., backend="compiled", unroll=unroll)`` for batches
    of ``batch`` agents in a separate Python process (one rollout of still strokes), which fills
    torch's on-disk compile cache; returns the ``subprocess.Popen`` (killed when the caller exits),
    or None where no process could be started.

    The caller goes on with an eager step meanwhile, then waits for the process and makes its own
    compiled step: compiling it then reads the cache (a few seconds instead of most of a
    minute). A process, not a thread: the compiler is Python that holds the GIL, and beside it an
    eager search ran 4 x slower; if the process fails, the caller's compile simply starts cold."""
    import atexit
    import os
    import pickle
    import subprocess
    import sys

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # where this package is importable
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    try:
        proc = subprocess.Popen([sys.executable, "-c", "from torchagent.rollout import _compile_main; _compile_main()"],
                                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    except OSError:  # no process to be had: the caller compiles cold when it needs the step
        return None
    try:
        proc.stdin.write(pickle.dumps((model, water, batch, unroll, sim)))
        proc.stdin.close()
    except OSError:  # it died at once: the caller compiles cold
        pass
    atexit.register(lambda: proc.poll() is None and proc.kill())
    return proc


def _compile_main() -> None:
    """The process of :func:`compile_in_background`: its arguments come pickled on stdin."""
    import pickle
    import sys

    model, water, batch, unroll, sim = pickle.loads(sys.stdin.buffer.read())
    torch._inductor.config.compile_threads = 1  # the C++ compiler in this process: one core, the caller has the other
    K, opts = model.n_groups, dict(dtype=model.dtype, device=model.device)
    step = make_step(model, water, sim.integrator, sim.dt, backend="compiled", unroll=unroll)
    start = start_state(model, torch.zeros(batch, 3, **opts), model.axis.expand(batch, 3))
    rollout(model, water, torch.zeros(batch, 1, K, 2, **opts), start, Current.constant(torch.zeros(3, **opts)),
            sim=sim, step_fn=step, record=False)


def pick_unroll(steps_per_cycle: int, batch: int, wanted: int = 10) -> int:
    """Steps per compiled call: at small batches the per-call overhead dominates, so up to
    ``wanted`` steps (a divisor of ``steps_per_cycle``) are unrolled into one call; from batch
    256 on the compute dominates and one step per call compiles about 10 x faster."""
    if batch >= 256:
        return 1
    return max(u for u in range(1, min(wanted, steps_per_cycle) + 1) if steps_per_cycle % u == 0)


CHUNK = 1024  # agents stepped together; larger batches run chunk by chunk (cache locality)


def rollout(model: AgentModel, water: Water, strokes: torch.Tensor, start: State, current: Current,
            *, sim: SimParams = SimParams(), record_forces: bool = False, t0: float = 0.0,
            step_fn=None, chunk: int = CHUNK, record: bool = True,
            force_scale: torch.Tensor | None = None, stroke_repeats: int = 1) -> Trajectory:
    """Simulate ``strokes: [B, C, K, 2]`` (a, b per actuated group per cycle) from ``start``.

    ``current`` gives every agent's water velocity over time (world frame); ``t0`` is the time
    of the first step, so a planner can continue a schedule. One fixed step ``sim.dt`` for the
    whole batch. ``step_fn`` (from :func:`make_step`) lets callers reuse a compiled step.
    Batches larger than ``chunk`` on the CPU are simulated ``chunk`` agents at a time (with the C
    step too: the cycle's stroke coefficients of 10,000 agents are 150 MB; in chunks x 1.1).
    With ``record=False`` only the start and the final sample are kept (T = 2), as an
    optimiser needs. ``force_scale: [B]`` multiplies each agent's water forces (None: 1, bit for
    bit as without it); ``[B, 2]``: that factor, then one on the lift alone (:func:`derivative`).
    ``stroke_repeats``: ``strokes`` holds one row for every ``stroke_repeats`` consecutive agents
    (as ``strokes.repeat_interleave(stroke_repeats, 0)`` would, with the same numbers), so a
    cycle's stroke coefficients are computed once for them all.
    """
    if stroke_repeats > 1 and strokes.shape[0] * stroke_repeats > chunk:
        strokes, stroke_repeats = strokes.repeat_interleave(stroke_repeats, 0), 1
    B = strokes.shape[0] * stroke_repeats
    if force_scale is not None:
        force_scale = force_scale.expand(B, *force_scale.shape[1:])
    if B > chunk and model.device.type == "cpu":
        parts = []
        for i in range(0, B, chunk):
            sl = slice(i, i + chunk)
            cur = current.select(sl)
            parts.append(rollout(model, water, strokes[sl], start[sl], cur, sim=sim, record_forces=record_forces,
                                 t0=t0, step_fn=step_fn, chunk=chunk, record=record,
                                 force_scale=None if force_scale is None else force_scale[sl]))
        return Trajectory(parts[0].time, *(torch.cat([getattr(p, k) for p in parts], 0)
                                           for k in ("x", "q", "P", "L", "phi", "current")),
                          forces=torch.cat([p.forces for p in parts], 0) if record_forces else None,
                          elements=torch.cat([p.elements for p in parts], 0) if record_forces else None)
    return _rollout(model, water, strokes, start, current, sim=sim, record_forces=record_forces, t0=t0,
                    step_fn=step_fn, record=record, scale=force_scale, repeats=stroke_repeats)


def _rollout(model, water, strokes, start, current, *, sim, record_forces, t0, step_fn, record,
             scale=None, repeats: int = 1) -> Trajectory:
    B, C = start.x.shape[0], strokes.shape[1]
    _check_strokes(model, strokes, B, repeats)
    opts = dict(dtype=model.dtype, device=model.device)
    strokes = strokes.to(**opts)
    scale = None if scale is None else scale.to(**opts).expand(B, *scale.shape[1:]).contiguous()
    step = step_fn or make_step(model, water, sim.integrator, sim.dt)
    N, dt = sim.steps_per_cycle, sim.dt
    U = step.steps_per_call(N, record_forces)
    D = step_nodes(sim.integrator)[0]
    node_times = torch.arange(N * D + 1, **opts) / (N * D)  # cycle times of every node
    sample_t = t0 + torch.arange(C * N * D + 1, **opts) * (dt / D)
    v0_all = current.nodes(sample_t).to(**opts)  # [1 or B, C*N*D+1, 3 (+ P)]
    field = current.field
    packed = torch.cat([s.to(**opts) for s in start.astuple()], 1)[:, None]  # [B, 1, 13]: x, q, P, L side by side
    y, rows, phis, forces = _unpack(packed), [packed], [], []
    direct = getattr(step, "cycle", None) is not None and not record_forces  # the C step makes the cycle itself
    if not direct:  # a step a call (a torch step) takes every agent's row; the C step reads one shared row
        v0_all = v0_all.expand(B, -1, -1).contiguous()
    for c in range(C):
        if direct:
            v0 = v0_all[:, c * N * D: (c + 1) * N * D + 1]
            states = step.cycle(strokes[:, c], repeats, N, N * dt, v0, y, scale, field)
            y = _unpack(states[:, -1:])
            if record or c == C - 1:
                rows.append(states if record else states[:, -1:])
            if record:  # the angles recorded: every step's
                at = node_times[::D][: N if c < C - 1 else N + 1]
            else:  # only those the trajectory keeps, the first and the last
                at = node_times[[0, -1]][: 1 if c < C - 1 else 2]
            ang = cycle_angles(strokes[:, c], at)
            phis.append(ang.repeat_interleave(repeats, 0) if repeats > 1 else ang)
            continue
        ang, z, zdot = cycle_coefficients(strokes[:, c], node_times, N * dt)  # deformation of the cycle
        g = geometry(model, z[:, 0], zdot[:, 0])
        if repeats > 1:  # the same numbers for every agent that repeats a row
            ang, z, zdot = (t.repeat_interleave(repeats, 0) for t in (ang, z, zdot))
            g = Geometry(*(t.repeat_interleave(repeats, 0) for t in (g.centres, g.areas, g.area, g.velocities)))
        phis.append(ang[:, ::D][:, : N if c < C - 1 else N + 1])
        for i in range(0, N * D, U * D):
            v0 = v0_all[:, c * N * D + i: c * N * D + i + U * D + 1]  # the steps' nodes are consecutive
            if record_forces:
                forces.append(derivative(model, water, g, y, v0[:, 0], True, scale=scale, field=field)[1:])
            states, g = step(g, z[:, i + 1: i + U * D + 1], zdot[:, i + 1: i + U * D + 1], v0, y, scale, field)
            y = _unpack(states[:, -1:])
            if record or (c == C - 1 and i == (N - U) * D):
                rows.append(states if record else states[:, -1:])
    if record_forces:
        forces.append(derivative(model, water, g, y, v0_all[:, -1], True, scale=scale, field=field)[1:])
    return _trajectory(torch.cat(rows, 1), phis, forces, v0_all, current, sample_t, t0, sim, record, record_forces)


def _check_strokes(model, strokes: torch.Tensor, B: int, repeats: int) -> None:
    """``strokes: [B / repeats, C, K, 2]`` for ``B`` agents and the model's K groups, else a ValueError."""
    if strokes.shape[0] * repeats != B:
        raise ValueError(f"{strokes.shape[0]} strokes x {repeats} repeats for {B} agents")
    if strokes.shape[2] != model.n_groups:
        raise ValueError(f"strokes have {strokes.shape[2]} groups, the agent has {model.n_groups}")


def _unpack(packed: torch.Tensor) -> State4:
    """``packed: [B, 1, 13]`` (x, q, P, L side by side) as the state ``(x, q, P, L)``: views, no copy
    (the next step reads them once; the C step packs them again itself)."""
    s = packed[:, 0]
    return s[:, 0:3], s[:, 3:7], s[:, 7:10], s[:, 10:13]


def _trajectory(packed, phis, forces, v0_all, current, sample_t, t0, sim, record, record_forces) -> Trajectory:
    """The :class:`Trajectory` of the states kept, ``packed: [B, T, 13]``, with the cycles'
    stroke angles ``phis``, the forces recorded and the water at the centre of mass."""
    D = step_nodes(sim.integrator)[0]
    x, q, P, L = (packed[..., a:b].contiguous() for a, b in ((0, 3), (3, 7), (7, 10), (10, 13)))
    time = t0 + torch.arange(sample_t[::D].shape[0], dtype=x.dtype, device=x.device) * sim.dt  # every step's
    phi_all, cur_all = torch.cat(phis, 1), v0_all[:, ::D, :3].expand(x.shape[0], -1, -1)  # a shared row: every agent's
    if not record:
        time, phi_all, cur_all = time[[0, -1]], phi_all[:, [0, -1]], cur_all[:, [0, -1]]
    if current.field is not None:  # the water felt at the centre of mass
        cur_all = current.velocity_at(x, sample_t[::D] if record else sample_t[[0, -1]]).to(x.dtype)
    return Trajectory(
        time=time, x=x, q=q, P=P, L=L, phi=phi_all, current=cur_all,
        forces=torch.stack([f for f, _ in forces], 1).transpose(2, 3) if record_forces else None,
        elements=torch.stack([e for _, e in forces], 1).transpose(2, 3) if record_forces else None)
