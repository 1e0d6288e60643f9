"""Sensing the current from the previous cycle (an adaptive controller is not told it).

Eq. (6) depends on the current ``v0`` only through the velocity of the water relative to each
element, so a cycle's outcome is a function of the strokes, the start state and ``v0``. Given
what the agent actually did in its last cycle (start and end state, strokes), the estimate is
the constant current whose simulated cycle from the same start, with the same strokes, ends
where the agent did: Gauss-Newton on the residual of the end state (centre, velocity, principal
axis and spin, all scaled to metres), with a forward-difference Jacobian. Each iteration is one
batched rollout of ``4 B`` agents (the estimate and a step along x, y, z).

The body keeps most of its momentum through a cycle (a 100 kg bell loses little speed to drag
in 2 s), so the end position moves by only a fraction of ``v0 T`` when ``v0`` changes, and
alone it is a poor guide: from still water a first Newton step on centre and velocity went the
wrong way by twice the current. The current also turns the body (lift, torque), and the axis
and spin at the cycle's end make the problem well conditioned: one step lands within a few
percent, two within a fraction of a percent (tests/test_sensing.py).
"""
from __future__ import annotations

import torch

from torchagent.rollout import Current, State, rollout

STEP = 0.005  # m/s, the forward-difference step
ITERATION_RUNS = 4  # rollouts of an iteration per agent: the estimate and a step along x, y, z


def observed_end(model, sim, end: State) -> torch.Tensor:
    """What the residual compares, ``[B, 12]`` in metres: the centre ``x``, the velocity ``v T``,
    the principal axis and the spin ``w T`` times the body length."""
    from torchagent import quaternion as quat

    T, bl = sim.dt * sim.steps_per_cycle, model.body_length
    R = quat.to_matrix(quat.normalize(end.q))
    axis = quat.rotate(end.q, model.axis.expand_as(end.x))
    spin = (R @ model.angular_velocity(R, end.L)[..., None])[..., 0]
    return torch.cat([end.x, end.P / model.mass * T, axis * bl, spin * T * bl], -1)


def predict_end(model, water, sim, start: State, strokes: torch.Tensor, currents: torch.Tensor, *,
                step_fn=None) -> torch.Tensor:
    """:func:`observed_end` ``[B, n, 12]`` of the cycle from ``start: [B]`` with ``strokes:
    [B, K, 2]`` in each of the constant ``currents: [B, n, 3]``."""
    B, n, _ = currents.shape
    rep = lambda t: t.repeat_interleave(n, 0)  # noqa: E731
    st = State(*(rep(t) for t in start.astuple()))
    cur = Current(torch.zeros(1, dtype=currents.dtype, device=currents.device), currents.reshape(B * n, 1, 3))
    traj = rollout(model, water, rep(strokes)[:, None], st, cur, sim=sim, step_fn=step_fn, record=False)
    return observed_end(model, sim, traj.final()).view(B, n, -1)


def estimate_current(model, water, sim, start: State, strokes: torch.Tensor, end: State, guess: torch.Tensor, *,
                     iterations: int = 2, step_fn=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The constant current ``[B, 3]`` (m/s, world) that best explains the observed cycle
    ``start -> end`` under ``strokes: [B, K, 2]``, from ``guess: [B, 3]``; and the remaining
    residual ``[B]`` (m) of the last iteration's estimate."""
    observed = observed_end(model, sim, end)  # [B, 12]
    eye = torch.eye(3, dtype=guess.dtype, device=guess.device)
    c = guess.clone()
    residual = torch.zeros(c.shape[0], dtype=c.dtype, device=c.device)
    for _ in range(iterations):
        cands = torch.cat([c[:, None], c[:, None] + STEP * eye[None]], 1)  # [B, 4, 3]
        pred = predict_end(model, water, sim, start, strokes, cands, step_fn=step_fn)
        r = observed - pred[:, 0]  # [B, 12]
        residual = r.norm(dim=-1)
        J = (pred[:, 1:] - pred[:, :1]).transpose(1, 2) / STEP  # [B, 12, 3]
        delta = torch.linalg.lstsq(J, r[..., None]).solution[..., 0]
        c = c + torch.where(torch.isfinite(delta), delta, torch.zeros_like(delta))
    return c, residual
