"""Sensing the current from the previous cycle (an adaptive controller is not told it).

Eq. (6) depends on the current ``v0`` only through the velocity of the water relative to each
element, so a cycle's outcome is a function of the strokes, the start state and ``v0``. Given
what the agent actually did in its last cycle (start and end state, strokes), the estimate is
the constant current whose simulated cycle from the same start, with the same strokes, ends
where the agent did: Gauss-Newton on the residual of the end position and of the end velocity
(times the cycle time, so both are in metres), with a forward-difference Jacobian. Each
iteration is one batched rollout of ``4 B`` agents (the estimate and a step along x, y, z).

The body keeps most of its momentum through a cycle (a 100 kg bell loses little speed to drag
in 2 s), so the end position moves by only a fraction of ``v0 T`` when ``v0`` changes: the
Jacobian, not a fixed-point ``residual / T``, is what makes the estimate converge in a step or two.
"""
from __future__ import annotations

import torch

from torchagent.rollout import Current, State, rollout

STEP = 0.005  # m/s, the forward-difference step


def predict_end(model, water, sim, start: State, strokes: torch.Tensor, currents: torch.Tensor, *,
                step_fn=None) -> torch.Tensor:
    """End ``[x, v * T]`` ``[B, n, 6]`` of the cycle from ``start: [B]`` with ``strokes: [B, K, 2]``
    in each of the constant ``currents: [B, n, 3]``."""
    B, n, _ = currents.shape
    rep = lambda t: t.repeat_interleave(n, 0)  # noqa: E731
    st = State(*(rep(t) for t in start.astuple()))
    cur = Current(torch.zeros(1, dtype=currents.dtype, device=currents.device), currents.reshape(B * n, 1, 3))
    traj = rollout(model, water, rep(strokes)[:, None], st, cur, sim=sim, step_fn=step_fn, record=False)
    end = traj.final()
    T = sim.dt * sim.steps_per_cycle
    return torch.cat([end.x, end.P / model.mass * T], -1).view(B, n, 6)


def estimate_current(model, water, sim, start: State, strokes: torch.Tensor, end: State, guess: torch.Tensor, *,
                     iterations: int = 2, step_fn=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The constant current ``[B, 3]`` (m/s, world) that best explains the observed cycle
    ``start -> end`` under ``strokes: [B, K, 2]``, from ``guess: [B, 3]``; and the remaining
    residual ``[B]`` (m) of the last iteration's estimate."""
    T = sim.dt * sim.steps_per_cycle
    observed = torch.cat([end.x, end.P / model.mass * T], -1)  # [B, 6]
    eye = torch.eye(3, dtype=guess.dtype, device=guess.device)
    c = guess.clone()
    residual = torch.zeros(c.shape[0], dtype=c.dtype, device=c.device)
    for _ in range(iterations):
        cands = torch.cat([c[:, None], c[:, None] + STEP * eye[None]], 1)  # [B, 4, 3]
        pred = predict_end(model, water, sim, start, strokes, cands, step_fn=step_fn)
        r = observed - pred[:, 0]  # [B, 6]
        residual = r.norm(dim=-1)
        J = (pred[:, 1:] - pred[:, :1]).transpose(1, 2) / STEP  # [B, 6, 3]
        delta = torch.linalg.lstsq(J, r[..., None]).solution[..., 0]
        c = c + torch.where(torch.isfinite(delta), delta, torch.zeros_like(delta))
    return c, residual
