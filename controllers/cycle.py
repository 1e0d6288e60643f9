"""What the penalty of one cycle needs (MODEL.md section 6), shared by the swim loop, the search
and the library: the closest path point at the cycle's start, the search window along the path,
and the penalty of candidates whose cycles ended in a given state.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from torchagent import quaternion as quat
from torchagent.path import CubicPath
from torchagent.rollout import State

from .penalty import cycle_penalty


@dataclass(frozen=True)
class Windows:
    """How far (in u) the closest-point search may look behind and ahead of the progress."""

    back: torch.Tensor  # [S]
    ahead: torch.Tensor  # [S]

    @staticmethod
    def for_paths(path: CubicPath, body_length: float) -> "Windows":
        """0.5 body lengths behind and 3 ahead, converted to u by the path's slowest speed."""
        ctrl = path.ctrl
        u = torch.linspace(0, 1, 257, dtype=ctrl.dtype, device=ctrl.device)[None].expand(ctrl.shape[0], -1)
        speed = path.tangent(u).norm(dim=-1).min(1).values.clamp_min(1e-9)  # min |p'(u)|
        return Windows((0.5 * body_length / speed).clamp(max=1.0), (3.0 * body_length / speed).clamp(max=1.0))

    def __getitem__(self, idx) -> "Windows":
        return Windows(self.back[idx], self.ahead[idx])


@dataclass(frozen=True)
class CycleProblem:
    """What the penalty of one cycle needs, per scene (S rows): the path, the start ``x0``, its
    closest path point ``p0`` with tangent ``pdot0`` at ``u0``, and the search windows."""

    path: CubicPath
    x0: torch.Tensor
    p0: torch.Tensor
    pdot0: torch.Tensor
    u0: torch.Tensor
    windows: Windows


def cycle_problem(path: CubicPath, state: State, u_prog: torch.Tensor, windows: Windows) -> CycleProblem:
    """The problem of a cycle that starts in ``state`` with progress ``u_prog: [S]`` along ``path``."""
    cp = path.closest(state.x, u_prog - windows.back, u_prog + windows.ahead)
    return CycleProblem(path, state.x, cp.point, cp.tangent, cp.u, windows)


def shifted_problem(pr: CycleProblem, x: torch.Tensor, rows: torch.Tensor | None = None) -> CycleProblem:
    """The problem of rows ``rows`` of ``pr`` (all: None) with their starts moved to ``x: [n, 3]``
    by a few millimetres or centimetres (a belief or a draw of it beside an observation): the
    closest point slides along the tangent by the move's component along it, to first order
    (off by ``curvature x move^2``, a tenth of a millimetre for a centimetre on a 1 m bend), in
    place of a new closest-point search."""
    pr = pr if rows is None else problem_rows(pr, rows)
    speed = pr.pdot0.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    along = ((x - pr.x0) * pr.pdot0).sum(-1, keepdim=True) / speed  # metres along the tangent
    u0 = (pr.u0 + along[:, 0] / speed[:, 0]).clamp(0.0, 1.0)
    return CycleProblem(pr.path, x, pr.p0 + along * pr.pdot0 / speed, pr.pdot0, u0, pr.windows)


def problem_rows(pr: CycleProblem, k: torch.Tensor) -> CycleProblem:
    """The problem of rows ``k: [n]`` of ``pr`` (indices, repeats allowed)."""
    return CycleProblem(CubicPath(pr.path.ctrl[k]), pr.x0[k], pr.p0[k], pr.pdot0[k], pr.u0[k], pr.windows[k])


def closest_after(problem: CycleProblem, x: torch.Tensor, n: int = 1):
    """Closest path points to ``x: [S*n, 3]`` (rows grouped by scene), in each scene's window."""
    rep = lambda t: t.repeat_interleave(n, 0)
    path = CubicPath(rep(problem.path.ctrl)) if n > 1 else problem.path
    u0 = rep(problem.u0)
    return path.closest(x, u0 - rep(problem.windows.back), u0 + rep(problem.windows.ahead))


def penalty_of(problem: CycleProblem, final: State, axis: torch.Tensor, weights, n: int,
               band: float = 0.0) -> torch.Tensor:
    """Penalty, eq. (13), of ``n`` candidates per scene whose cycles ended in ``final``
    (``[S*n]`` rows grouped by scene) -> ``[S*n]``."""
    rep = lambda t: t.repeat_interleave(n, 0)
    cp1 = closest_after(problem, final.x, n)
    r = quat.rotate(final.q, axis.expand_as(final.x))
    e, _ = cycle_penalty(rep(problem.x0), final.x, r, rep(problem.p0), rep(problem.pdot0), cp1.point, cp1.tangent,
                         weights, band=band)
    return e


def sequence_penalty(problem: CycleProblem, x: torch.Tensor, q: torch.Tensor, axis: torch.Tensor, weights,
                     terminal: tuple[float, float], band: float = 0.0) -> torch.Tensor:
    """The score of sequences of H cycles that passed through ``x: [R, H + 1, 3]`` with
    orientations ``q: [R, H + 1, 4]`` at their cycle starts and end (rows of ``problem``): the
    sum of each cycle's eq. (13), every cycle's problem starting where the one before ended (its
    closest point searched in the window around the one before's), plus the terminal term
    ``terminal[0] e1 + terminal[1] e3`` of the last cycle's end. ``[R]``; inf where any cycle
    diverged."""
    pr, total = problem, torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)
    for c in range(x.shape[1] - 1):
        end = x[:, c + 1]
        cp1 = pr.path.closest(end, pr.u0 - pr.windows.back, pr.u0 + pr.windows.ahead)
        r = quat.rotate(q[:, c + 1], axis.expand_as(end))
        e, terms = cycle_penalty(pr.x0, end, r, pr.p0, pr.pdot0, cp1.point, cp1.tangent, weights, band=band)
        total = total + e
        pr = CycleProblem(pr.path, end, cp1.point, cp1.tangent, cp1.u, pr.windows)
    total = total + terms[:, [0, 2]] @ torch.tensor(terminal, dtype=x.dtype, device=x.device)
    return torch.where(torch.isfinite(total), total, torch.full_like(total, float("inf")))
