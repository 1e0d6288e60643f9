"""Sequences of H cycles' strokes for the adaptive controller over a receding horizon
(``AdaptiveConfig.horizon``, docs/adaptive.md, "Over a horizon"): where they come from and how
they are scored.

- :func:`stored_sequences`: each neighbour followed by its stored continuation (the successors
  of its entry in the library, through the same symmetry: :meth:`LibraryIndex.continuation`);
- :func:`warm_start`: the sequence chosen a cycle before, shifted by one, its last cycle to find;
- :func:`fill_by_lookup`: every cycle a candidate is missing, looked up again from the state the
  candidate's cycles before it are predicted to end in (chained lookups, batched);
- :func:`chained_prediction`: a choice followed by the cycles its chained lookups would swim,
  each predicted cycle's penalty and distance to the path (what the coverage's look-ahead reads);
- :func:`sequence_scores`: every candidate rolled out over its H cycles as one batch and scored
  by :func:`~controllers.cycle.sequence_penalty` (each cycle's eq. (13) from where the cycle
  before ended, plus the terminal term) plus a cost of the state the *first* cycle ends in (the
  spin: the next choice is made there, and it keeps the spin's weight what it is at H = 1).

Shapes: ``B`` agents, ``n`` candidates an agent, ``H`` cycles, ``K`` stroke groups; a sequence is
``[..., H, K, 2]`` (the planner's and MPPI's layout), its genes cycle-major ``[..., H * 2K]``.
"""
from __future__ import annotations

from collections.abc import Callable

import torch

from torchagent.path import CubicPath
from torchagent.rollout import Current, State, rollout

from .context import context
from .cycle import CycleProblem, penalty_of, problem_rows, sequence_penalty
from .lookup import LibraryIndex


def stored_sequences(index: LibraryIndex, idx: torch.Tensor, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The keys ``idx [B, k]`` as sequences: each key's strokes then its next ``horizon - 1``
    successors' -> ``(strokes [B, k, H, K, 2], missing [B, k, H])``, missing True past a cell's
    end (NaN strokes there), never at the first cycle."""
    tail, there = index.continuation(idx, horizon - 1)
    strokes = torch.cat([index.strokes[idx][:, :, None], tail], 2)
    missing = torch.cat([torch.zeros_like(there[..., :1]), ~there], -1)
    return strokes, missing


def with_tail_missing(first: torch.Tensor, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Candidates of one cycle ``first [B, m, K, 2]`` as sequences whose later cycles are all to
    find: ``(strokes [B, m, H, K, 2] (NaN after the first), missing [B, m, H])``."""
    B, m = first.shape[:2]
    tail = torch.full((B, m, horizon - 1, *first.shape[2:]), float("nan"), dtype=first.dtype, device=first.device)
    missing = torch.ones(B, m, horizon, dtype=torch.bool, device=first.device)
    missing[..., 0] = False
    return torch.cat([first[:, :, None], tail], 2), missing


def warm_start(previous: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The sequence ``previous [B, H, K, 2]`` chosen a cycle before, a cycle on: its first cycle
    (swum) dropped, the rest moved forward, the last to find -> ``(strokes [B, H, K, 2],
    missing [B, H])``."""
    B, H = previous.shape[:2]
    strokes = torch.cat([previous[:, 1:], torch.full_like(previous[:, :1], float("nan"))], 1)
    missing = torch.zeros(B, H, dtype=torch.bool, device=previous.device)
    missing[:, -1] = True
    return strokes, missing


def next_problem(pr: CycleProblem, end: State) -> CycleProblem:
    """The problem of the cycle that starts where the cycle of ``pr`` ended (``end``): its
    closest point searched in the window around the one before's, as
    :func:`~controllers.cycle.sequence_penalty` moves on."""
    cp = pr.path.closest(end.x, pr.u0 - pr.windows.back, pr.u0 + pr.windows.ahead)
    return CycleProblem(pr.path, end.x, cp.point, cp.tangent, cp.u, pr.windows)


def fill_by_lookup(model, water, sim, strokes: torch.Tensor, missing: torch.Tensor, *, problem: CycleProblem,
                   start: State, current: torch.Tensor, force_scale: torch.Tensor | None, t0: float, step_fn,
                   lookup: Callable[[torch.Tensor], torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """Every missing cycle of the candidates ``strokes [B, n, H, K, 2]`` (``missing [B, n, H]``,
    never the first) found by a chained lookup: the cycles before it are rolled out from the
    agent's believed ``start [B]`` in its believed ``current [B, 3]`` (and ``force_scale [B, 2]``;
    None: the model's own), and the context of the predicted end (:func:`~controllers.context.context`
    of the cycle problem that starts there) is looked up again: ``lookup(context [M, D]) ->
    strokes [M, K, 2]``. All candidates that still need a lookup are rolled out a cycle at a time
    as one batch. ``problem``: the agents' cycle problems ``[B]``. -> ``(strokes [B, n, H, K, 2],
    the rollouts spent per agent [B])`` (a predicted cycle counts one)."""
    B, _, H = missing.shape
    spent = torch.zeros(B, dtype=torch.float64)
    rows = torch.nonzero(missing.any(-1))  # [M, 2]: (agent, candidate) of every candidate to fill
    if not len(rows):
        return strokes, spent
    strokes = strokes.clone()
    agent, cand = rows[:, 0], rows[:, 1]
    seq, miss = strokes[agent, cand], missing[agent, cand]  # [M, H, K, 2], [M, H]
    # the last cycle each one misses: its cycles before that are predicted
    last = (miss * torch.arange(H, device=miss.device)).max(1).values
    state = State(*(t[agent] for t in start.astuple()))
    water_rows = current[agent]
    scale = None if force_scale is None else force_scale[agent]
    pr = problem_rows(problem, agent)
    cycle_time = sim.dt * sim.steps_per_cycle
    for c in range(1, H):
        on = torch.nonzero(last >= c)[:, 0]  # the rows rolled through cycle c - 1
        if not len(on):
            break
        final = rollout(model, water, seq[on, c - 1:c], state[on], Current.constant(water_rows[on]), sim=sim,
                        t0=t0 + (c - 1) * cycle_time, step_fn=step_fn, record=False,
                        force_scale=None if scale is None else scale[on]).final()
        spent.index_add_(0, agent[on].cpu(), torch.ones(len(on), dtype=torch.float64))
        state = State(*(t.index_put((on,), f) for t, f in zip(state.astuple(), final.astuple())))
        moved = next_problem(problem_rows(pr, on), final)
        pr = CycleProblem(pr.path, pr.x0.index_put((on,), moved.x0), pr.p0.index_put((on,), moved.p0),
                          pr.pdot0.index_put((on,), moved.pdot0), pr.u0.index_put((on,), moved.u0), pr.windows)
        need = torch.nonzero(miss[:, c])[:, 0]
        if len(need):
            ctx = context(model, state[need], CubicPath(pr.path.ctrl[need]), pr.u0[need], water_rows[need],
                          cycle_time=cycle_time)
            seq[need, c] = lookup(ctx).to(seq)
    strokes[agent, cand] = seq
    return strokes, spent


def chained_prediction(model, water, sim, first: torch.Tensor, cycles: int, *, problem: CycleProblem, start: State,
                       current: torch.Tensor, force_scale: torch.Tensor | None, t0: float, step_fn,
                       query: Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor]], weights, band: float,
                       end_cost: Callable[[State], torch.Tensor] | None = None,
                       repeat: bool = False) -> dict[str, torch.Tensor]:
    """The ``cycles - 1`` cycles after ``first [B, K, 2]`` as the controller's lookups would swim
    them, predicted from the belief (``start [B]``, ``current [B, 3]``, ``force_scale [B, 2]``):
    the first cycle is rolled out, the context where it ends is looked up (``query(context [B, D])
    -> (keys [B], strokes [B, K, 2])``: the nearest key; or ``[B, m, K, 2]``: m candidates, as
    verification has them, the best of which is taken), the strokes are rolled out from there
    (with ``repeat`` the strokes of the cycle before are a candidate too: what a warm start would
    swim), and so on, all agents and candidates as one batch a cycle. For each predicted cycle
    ``c = 1 .. cycles - 1``, ``[B, cycles - 1]``: ``distance`` (m) from the path at its start (as
    the ``path`` signal reads it), ``penalty`` (eq. (13) from its start, plus ``end_cost`` of its
    end; the lowest of its candidates'; not finite where every one diverged), ``key`` (the key
    looked up for it, the first of ``keys``); ``first [B]``, the first cycle's own score (as
    ``penalty``'s); and ``rollouts``, what each agent's prediction cost (``cycles`` with one
    candidate a cycle)."""
    state, strokes, pr = start, first, problem
    out = {"distance": [], "penalty": [], "key": []}
    cycle_time = sim.dt * sim.steps_per_cycle
    B, inf = len(first), float("inf")
    final = rollout(model, water, first[:, None], state, Current.constant(current), sim=sim, t0=t0, step_fn=step_fn,
                    record=False, force_scale=force_scale).final()
    own = _cycle_score(model, pr, final, weights, band, end_cost)  # eq. (13) of the cycle, from its own problem
    spent = 1
    for c in range(1, cycles):
        pr, state = next_problem(pr, final), final
        out["distance"].append((final.x - pr.p0).norm(dim=-1))
        ctx = context(model, state, pr.path, pr.u0, current, cycle_time=cycle_time)
        key, cands = query(ctx)
        cands = cands[:, None] if cands.dim() == 3 else cands
        if repeat:
            cands = torch.cat([cands, strokes[:, None].to(cands)], 1)
        m = cands.shape[1]
        rep = lambda t: t.repeat_interleave(m, 0)  # noqa: E731
        ends = rollout(model, water, cands.reshape(B * m, 1, *cands.shape[2:]),
                       State(*(rep(t) for t in state.astuple())), Current.constant(rep(current)), sim=sim,
                       t0=t0 + c * cycle_time, step_fn=step_fn, record=False,
                       force_scale=None if force_scale is None else rep(force_scale)).final()
        rows = torch.arange(B, device=cands.device).repeat_interleave(m)
        e = _cycle_score(model, problem_rows(pr, rows), ends, weights, band, end_cost)
        e = torch.where(torch.isfinite(e), e, torch.full_like(e, inf)).view(B, m)
        best = e.argmin(1)
        pick = torch.arange(B, device=cands.device) * m + best
        final, strokes = State(*(t[pick] for t in ends.astuple())), cands[torch.arange(B), best]
        out["penalty"].append(e[torch.arange(B), best])
        out["key"].append(key)
        spent += m
    empty = {"key": torch.zeros(B, 0, dtype=torch.long, device=first.device)}
    return {"first": own, "rollouts": spent} | {k: torch.stack(v, 1) if v else empty.get(k, first.new_zeros(B, 0))
                                               for k, v in out.items()}


def _cycle_score(model, pr: CycleProblem, final: State, weights, band: float, end_cost) -> torch.Tensor:
    """Eq. (13) of cycles of problems ``pr`` that ended in ``final``, plus ``end_cost`` of the end. ``[R]``."""
    e = penalty_of(pr, final, model.axis, weights, 1, band)
    return e + end_cost(final) if end_cost is not None else e


def sequence_scores(model, water, sim, problem: CycleProblem, start: State, current: torch.Tensor, genes: torch.Tensor,
                    *, force_scale: torch.Tensor | None, t0: float, step_fn, weights, terminal: tuple[float, float],
                    band: float, end_cost: Callable[[State], torch.Tensor] | None = None,
                    stroke_repeats: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """The scores of sequences rolled out as one batch of ``R`` rows: ``genes [R / stroke_repeats,
    H * 2K]`` (each row repeated ``stroke_repeats`` times, as :func:`~torchagent.rollout.rollout`
    takes them), from ``start [R]`` in ``current [R, 3]`` (and ``force_scale [R, 2]``), scored
    against ``problem [R]``. -> ``(score [R], first [R])``: the sequence score
    (:func:`~controllers.cycle.sequence_penalty`) and the first cycle's eq. (13), each plus
    ``end_cost`` of the state the first cycle ends in (None: nothing); inf where a cycle diverged."""
    K, N = model.n_groups, sim.steps_per_cycle
    H = genes.shape[-1] // (2 * K)
    traj = rollout(model, water, genes.reshape(-1, H, K, 2), start, Current.constant(current), sim=sim, t0=t0,
                   step_fn=step_fn, force_scale=force_scale, stroke_repeats=stroke_repeats)
    x, q = traj.x[:, ::N], traj.q[:, ::N]
    score = sequence_penalty(problem, x, q, model.axis, weights, terminal, band)
    first = sequence_penalty(problem, x[:, :2], q[:, :2], model.axis, weights, (0.0, 0.0), band)
    if end_cost is not None:
        cost = end_cost(State(traj.x[:, N], traj.q[:, N], traj.P[:, N], traj.L[:, N]))
        score, first = score + cost, first + cost
    inf = torch.full_like(score, float("inf"))
    return torch.where(torch.isfinite(score), score, inf), torch.where(torch.isfinite(first), first, inf)
