"""Cycle planner (MODEL.md sections 5-7): search a cycle, simulate it for real, repeat.

From the path's start (principal axis along the start tangent), each cycle's strokes are
searched by an optimiser whose candidates are evaluated as one batched rollout from the
agent's current state; the best is then simulated and the agent moves on. It stops when the
agent is within ``planner.end_distance`` body lengths of the path's end (or has passed it),
at ``planner.max_cycles``, or when ``stop()`` says so (Ctrl-C in the CLI). Several scenes that
share an agent and sim settings are planned together, all their searches in one batch.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from torchagent import quaternion as quat
from torchagent.config import OptimizerConfig
from torchagent.path import CubicPath
from torchagent.rollout import Current, State, Trajectory, make_step, pick_unroll, rollout
from torchagent.scene import World, trajectory_fields

from .base import Optimizer
from .cmaes import CMAES
from .ga import MGG
from .penalty import cycle_penalty

OPTIMIZERS = {"mgg": MGG, "cmaes": CMAES}


def gene_bounds(cfg: OptimizerConfig, K: int, *, dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    """``[2K]`` bounds, genes ordered ``a_1, b_1, ..., a_K, b_K``."""
    low = torch.tensor([cfg.bounds_a[0], cfg.bounds_b[0]] * K, dtype=dtype, device=device)
    high = torch.tensor([cfg.bounds_a[1], cfg.bounds_b[1]] * K, dtype=dtype, device=device)
    return low, high


def make_optimizer(cfg: OptimizerConfig, K: int, problems: int, generator: torch.Generator, *, dtype,
                   device) -> Optimizer:
    low, high = gene_bounds(cfg, K, dtype=dtype, device=device)
    cls = OPTIMIZERS[cfg.method]
    return cls(low, high, problems, generator=generator, population=cfg.population, children=cfg.children,
               generations=cfg.generations, crossover_rate=cfg.crossover_rate, mutation_rate=cfg.mutation_rate,
               alpha=cfg.alpha, families=cfg.families)


@dataclass
class Windows:
    """How far (in u) the closest-point search may look behind and ahead of the progress."""

    back: torch.Tensor  # [S]
    ahead: torch.Tensor  # [S]

    @staticmethod
    def for_paths(path: CubicPath, body_length: float) -> "Windows":
        u = torch.linspace(0, 1, 257, dtype=path.ctrl.dtype)[None].expand(path.ctrl.shape[0], -1)
        speed = path.tangent(u).norm(dim=-1).min(1).values.clamp_min(1e-9)  # min |p'(u)|
        return Windows((0.5 * body_length / speed).clamp(max=1.0), (3.0 * body_length / speed).clamp(max=1.0))


@dataclass
class CycleProblem:
    """What the penalty of one cycle needs, per scene (S rows)."""

    path: CubicPath
    x0: torch.Tensor
    p0: torch.Tensor
    pdot0: torch.Tensor
    u0: torch.Tensor
    windows: Windows


def cycle_problem(path: CubicPath, state: State, u_prog: torch.Tensor, windows: Windows) -> CycleProblem:
    cp = path.closest(state.x, u_prog - windows.back, u_prog + windows.ahead)
    return CycleProblem(path, state.x, cp.point, cp.tangent, cp.u, windows)


def penalty_of(problem: CycleProblem, final: State, axis: torch.Tensor, weights, n: int,
               band: float = 0.0) -> torch.Tensor:
    """Penalty of ``n`` candidates per scene whose cycles ended in ``final`` (rows grouped by scene)."""
    rep = lambda t: t.repeat_interleave(n, 0)
    path = CubicPath(rep(problem.path.ctrl))
    u0 = rep(problem.u0)
    cp1 = path.closest(final.x, u0 - rep(problem.windows.back), u0 + rep(problem.windows.ahead))
    r = quat.rotate(final.q, axis.expand_as(final.x))
    e, _ = cycle_penalty(rep(problem.x0), final.x, r, rep(problem.p0), rep(problem.pdot0), cp1.point, cp1.tangent,
                         weights, band=band)
    return e


def cycle_evaluator(model, water, sim, problem: CycleProblem, start: State, current: Current, *, t0: float = 0.0,
                    step_fn=None, weights=(0.3, 0.3, 0.1, 0.3), band: float = 0.0, eager_batch: int | None = None,
                    eager_step=None):
    """``evaluate(genes [S, n, 2K]) -> penalty [S, n]``: every candidate's cycle as one batched
    rollout from its scene's ``start`` (rows of ``start``, ``current`` and ``problem`` are scenes).
    Batches of ``eager_batch`` candidates per scene (the GA's one-off initial population) use
    ``eager_step`` so that a compiled ``step_fn`` is specialised to one batch size only."""
    K = model.n_groups

    def evaluate(genes: torch.Tensor) -> torch.Tensor:
        A, n, _ = genes.shape
        strokes = genes.reshape(A * n, 1, K, 2)
        st = State(*(t.repeat_interleave(n, 0) for t in start.astuple()))
        cur = Current(current.times, current.velocities.repeat_interleave(n, 0)) \
            if current.velocities.shape[0] > 1 else current
        fn = eager_step if (eager_batch is not None and n == eager_batch and eager_step is not None) else step_fn
        traj = rollout(model, water, strokes, st, cur, sim=sim, t0=t0, step_fn=fn, record=False)
        return penalty_of(problem, traj.final(), model.axis, weights, n, band).view(A, n)

    return evaluate


def merged_current(worlds: list[World]) -> Current:
    """One Current for several scenes: their schedules evaluated on the union of their times."""
    times = sorted({float(t) for w in worlds for t in w.current.times.tolist()})
    t = torch.tensor(times, dtype=worlds[0].dtype, device=worlds[0].device)
    vel = torch.cat([w.current.at(t) for w in worlds], 0)
    return Current(t, vel)


@dataclass
class PlanResult:
    """Per scene: the run-file fields of the planned motion, plus what the search saw."""

    runs: list[dict]
    interrupted: bool = False


@dataclass
class _SceneLog:
    strokes: list = field(default_factory=list)
    penalty: list = field(default_factory=list)
    terms: list = field(default_factory=list)
    history: list = field(default_factory=list)
    trajs: list = field(default_factory=list)
    reached: bool = False


def plan(worlds: list[World] | World, *, seed: int | None = None, compile: bool = False,
         progress: Callable[[str, dict], None] | None = None, stop: Callable[[], bool] = lambda: False) -> PlanResult:
    """Plan every scene of ``worlds`` cycle by cycle (see the module docstring).

    ``progress(event, info)`` is called with ``"cycle_start"``, ``"search"`` (after every ask/tell,
    ``info["best"]`` the best penalty per active scene) and ``"cycle_end"``.
    """
    worlds = [worlds] if isinstance(worlds, World) else list(worlds)
    w0 = worlds[0]
    for w in worlds[1:]:
        if (w.scene.agent.source != w0.scene.agent.source or w.sim != w0.sim
                or (w.water.density, w.water.facing_only) != (w0.water.density, w0.water.facing_only)
                or w.model.resolution != w0.model.resolution or w.scene.optimizer != w0.scene.optimizer
                or w.scene.planner != w0.scene.planner):
            raise ValueError("scenes planned together must share the agent, water, sim, optimizer and planner "
                             f"settings ({w.scene.source} differs from {w0.scene.source})")
    model, water, sim = w0.model, w0.water, w0.sim
    ocfg, pcfg = w0.scene.optimizer, w0.scene.planner
    S, K = len(worlds), model.n_groups
    seed = w0.scene.seed if seed is None else seed
    gen = torch.Generator().manual_seed(seed)
    opts = dict(dtype=model.dtype, device=model.device)
    path = CubicPath(torch.stack([w.path_tensor() for w in worlds]))
    windows = Windows.for_paths(path, model.body_length)
    current = merged_current(worlds)
    end = path.point(torch.ones(S, 1, **opts))[:, 0]
    end_tangent = path.tangent(torch.ones(S, 1, **opts))[:, 0]
    search_batch = S * (ocfg.families * ocfg.children if ocfg.method == "mgg" else ocfg.children)
    step_fn = make_step(model, water, sim.integrator, sim.dt, compile=compile,
                        unroll=pick_unroll(sim.steps_per_cycle, search_batch) if compile else 1)
    real_step = make_step(model, water, sim.integrator, sim.dt)
    cycle_time = sim.dt * sim.steps_per_cycle
    band = pcfg.return_band * model.body_length

    state = State.cat([w.start(1) for w in worlds])
    u_prog = torch.zeros(S, **opts)
    logs = [_SceneLog() for _ in range(S)]
    active = list(range(S))
    interrupted = False
    for cycle in range(pcfg.max_cycles):
        if not active:
            break
        idx = torch.tensor(active, device=model.device)
        t0 = cycle * cycle_time
        st = state[idx]
        sub_path = CubicPath(path.ctrl[idx])
        sub_windows = Windows(windows.back[idx], windows.ahead[idx])
        problem = cycle_problem(sub_path, st, u_prog[idx], sub_windows)
        sub_current = Current(current.times, current.velocities[idx])
        opt = make_optimizer(ocfg, K, len(active), gen, **opts)
        if progress:
            progress("cycle_start", {"cycle": cycle, "active": len(active), "budget": opt.budget})

        evaluate = cycle_evaluator(model, water, sim, problem, st, sub_current, t0=t0, step_fn=step_fn,
                                   weights=pcfg.weights, band=band,
                                   eager_batch=ocfg.population if ocfg.method == "mgg" else None, eager_step=real_step)

        while not opt.done:
            genes = opt.ask()
            opt.tell(genes, evaluate(genes))
            if progress:
                progress("search", {"cycle": cycle, "best": opt.best_penalty, "asks": opt.asks, "budget": opt.budget})

        best = opt.best_x.view(len(active), 1, K, 2)
        traj = rollout(model, water, best, st, sub_current, sim=sim, t0=t0, step_fn=real_step)
        final = traj.final()
        e_real = penalty_of(problem, final, model.axis, pcfg.weights, 1, band)
        hist = torch.stack(opt.history, 1)  # [A, asks]
        cp = sub_path.closest(final.x, problem.u0 - sub_windows.back, problem.u0 + sub_windows.ahead)
        for j, s in enumerate(active):
            logs[s].strokes.append(best[j, 0].detach().cpu().double().numpy())
            logs[s].penalty.append(float(e_real[j]))
            logs[s].history.append(hist[j].detach().cpu().double().numpy())
            logs[s].trajs.append(_slice_traj(traj, j))
        state = State(*(t.index_put((idx,), f) for t, f in zip(state.astuple(), final.astuple())))
        u_prog = u_prog.index_put((idx,), torch.maximum(u_prog[idx], cp.u))
        to_end = (final.x - end[idx])
        near = to_end.norm(dim=-1) < pcfg.end_distance * model.body_length
        past = (u_prog[idx] > 1 - 1e-6) & ((to_end * end_tangent[idx]).sum(-1) > 0)
        done_now = []
        for j, s in enumerate(active):
            if bool(near[j] | past[j]):
                logs[s].reached = True
                done_now.append(s)
        active = [s for s in active if s not in done_now]
        if progress:
            progress("cycle_end", {"cycle": cycle, "active": len(active), "reached": [s for s in done_now]})
        if stop():
            interrupted = True
            break

    runs = [_run_fields(worlds[s], logs[s], path, s, interrupted) for s in range(S)]
    return PlanResult(runs, interrupted)


def _slice_traj(traj: Trajectory, j: int) -> dict:
    return {k: getattr(traj, k)[j].detach() for k in ("x", "q", "P", "L", "phi", "current")} | {"time": traj.time}


def _run_fields(world: World, log: _SceneLog, path: CubicPath, s: int, interrupted: bool) -> dict:
    """Concatenate the per-cycle trajectories of one scene into run-file fields."""
    parts = log.trajs
    cat = lambda key: torch.cat([parts[0][key][:1]] + [p[key][1:] for p in parts], 0)
    traj = Trajectory(time=cat("time"), x=cat("x")[None], q=cat("q")[None], P=cat("P")[None], L=cat("L")[None],
                      phi=cat("phi")[None], current=cat("current")[None])
    fields = trajectory_fields(world, traj)
    one_path = CubicPath(path.ctrl[s])
    dist = one_path.closest(traj.x[0], samples=256).distance
    fields.update({
        "strokes": np.stack(log.strokes),
        "penalty": np.asarray(log.penalty),
        "history": np.stack(log.history),
        "path": world.scene.path,
        "distance": dist.detach().cpu().double().numpy(),
        "reached": np.array(log.reached),
        "interrupted": np.array(interrupted),
        "cycle_start": np.arange(len(parts) + 1) * world.sim.steps_per_cycle,
    })
    return fields
