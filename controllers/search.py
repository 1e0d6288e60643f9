"""The search controller: each cycle's strokes found by an optimiser (MGG GA or CMA-ES, MODEL.md
section 5), every population evaluated as one batched rollout from the agents' current states in
the water they are told. It is the only controller that may be told the true current (the swim's
``tell_current``); a warm start (``init``) lets a caller seed each search, e.g. from a library.
"""
from __future__ import annotations

import subprocess
from typing import Callable

import torch

from torchagent.config import OptimizerConfig
from torchagent.rollout import Current, State, compile_in_background, make_step, pick_unroll, rollout
from torchagent.scene import World

from .base import Optimizer, Streams
from .cmaes import CMAES
from .cycle import CycleProblem, penalty_of
from .ga import MGG, in_flight
from .swim import Choice, Observation, check_together

OPTIMIZERS = {"mgg": MGG, "cmaes": CMAES}  # the names are torchagent.config.OPTIMIZER_SECTIONS'


def gene_bounds(cfg: OptimizerConfig, K: int, *, dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
    """``[2K]`` bounds, genes ordered ``a_1, b_1, ..., a_K, b_K``."""
    low = torch.tensor([cfg.bounds_a[0], cfg.bounds_b[0]] * K, dtype=dtype, device=device)
    high = torch.tensor([cfg.bounds_a[1], cfg.bounds_b[1]] * K, dtype=dtype, device=device)
    return low, high


def make_optimizer(cfg: OptimizerConfig, K: int, problems: int, generator, *, dtype, device,
                   init: torch.Tensor | None = None, keep: int = 4) -> Optimizer:
    """The optimiser ``cfg.method`` with its own section's settings. ``init: [S, n, 2K]`` warm start."""
    low, high = gene_bounds(cfg, K, dtype=dtype, device=device)
    return OPTIMIZERS[cfg.method].from_config(low, high, problems, generator=generator, cfg=cfg.settings,
                                              init=init, keep=keep)


def search_batch(cfg: OptimizerConfig, problems: int) -> int:
    """Candidates per regular ask, all problems together (what a compiled step is made for)."""
    s = cfg.settings
    if cfg.method == "mgg":
        return problems * s.families * s.children * in_flight(s.population, s.families, s.lookahead, problems)
    return problems * s.population


def cycle_evaluator(model, water, sim, problem: CycleProblem, start: State, current: Current, *, t0: float = 0.0,
                    step_fn=None, weights=(0.3, 0.3, 0.1, 0.3), band: float = 0.0, eager_step=None,
                    end_cost: Callable[[State], torch.Tensor] | None = None, force_scale: torch.Tensor | None = None):
    """``evaluate(genes [S, n, 2K], one_off=False) -> penalty [S, n]``: every candidate's cycle as
    one batched rollout from its scene's ``start`` (rows of ``start``, ``current`` and ``problem``
    are scenes). A ``one_off`` batch (the GA's initial population) runs ``eager_step`` when
    ``step_fn`` is a torch.compile'd step (its ``kind``), so that a graph is made for the regular
    batch size only; the C step takes every batch. ``end_cost(final) -> [S*n]``,
    if given, is added to eq. (13): a cost of the state each candidate's cycle ends in.
    ``force_scale: [S]`` multiplies each scene's water forces (None: 1)."""
    K = model.n_groups

    def evaluate(genes: torch.Tensor, one_off: bool = False) -> torch.Tensor:
        A, n, _ = genes.shape
        strokes = genes.reshape(A * n, 1, K, 2)
        st = State(*(t.repeat_interleave(n, 0) for t in start.astuple()))
        cur = Current(current.times, current.velocities.repeat_interleave(n, 0)) \
            if current.velocities.shape[0] > 1 else current
        # torch.compile makes a graph per batch size: a one-off batch runs eager (the C step takes any)
        fn = eager_step if (one_off and eager_step is not None and getattr(step_fn, "kind", "") == "torch.compile") \
            else step_fn
        scale = None if force_scale is None else force_scale.repeat_interleave(n, 0)
        final = rollout(model, water, strokes, st, cur, sim=sim, t0=t0, step_fn=fn, record=False,
                        force_scale=scale).final()
        e = penalty_of(problem, final, model.axis, weights, n, band)
        return (e if end_cost is None else e + end_cost(final)).view(A, n)

    return evaluate


class SearchController:
    """Search every cycle (see the module docstring).

    ``seed`` overrides every scene's own ``seed``; each scene's search draws from its own
    generator, so its result does not depend on the scenes batched with it. ``optimizer``
    overrides the scenes' optimizer section. ``init(obs) -> [B, n, 2K] | None`` warm-starts each
    search. ``progress(event, info)`` gets ``"search_start"`` (``budget``) and ``"search"`` (after
    every ask/tell: ``best`` per agent, ``asks``, ``budget``). ``keep`` candidates are archived:
    ``Choice.info`` holds ``penalty [B]`` (the search's best), ``runners_up [B, keep-1, K, 2]``
    and ``runner_penalty [B, keep-1]``; ``Choice.record`` the best-penalty ``history [B, asks]``.
    ``batch``: the search batch to make a compiled step for (default: these worlds' own), so that
    callers with batches of several sizes (a library build's last, smaller shard) compile one kind.

    ``compile``: as :func:`~torchagent.rollout.make_step`'s (True: the C step on the CPU, built
    in about a second, else torch.compile at the first search, which waits for it; ``"torch"``,
    ``"native"``: that one), or ``"background"``: as True, but where that is torch.compile it
    compiles in another process while the first cycle's search runs with the eager step
    (:func:`~torchagent.rollout.compile_in_background`), and every later cycle runs compiled
    (the second waits for that process, then compiles from its cache), so the first result comes
    without waiting for the compiler and a seed still repeats a run exactly (the switch is always
    at cycle 2); False runs eager throughout.
    """

    def __init__(self, worlds: list[World] | World, *, seed: int | None = None, compile: bool | str = True,
                 optimizer: OptimizerConfig | None = None,
                 init: Callable[[Observation], torch.Tensor | None] | None = None,
                 progress: Callable[[str, dict], None] | None = None, keep: int = 4, batch: int | None = None):
        worlds = [worlds] if isinstance(worlds, World) else list(worlds)
        check_together(worlds)
        w0 = worlds[0]
        self.model, self.water, self.sim = w0.model, w0.water, w0.sim
        self.cfg = optimizer or w0.scene.optimizer
        self.planner = w0.scene.planner
        self.generators = [torch.Generator().manual_seed(w.scene.seed if seed is None else seed) for w in worlds]
        self.init, self.progress, self.keep = init, progress, keep
        batch = batch or search_batch(self.cfg, len(worlds))
        unroll = pick_unroll(self.sim.steps_per_cycle, batch) if compile else 1
        self.step = make_step(self.model, self.water, self.sim.integrator, self.sim.dt,
                              compile=True if compile == "background" else compile, unroll=unroll)
        self.eager_step = make_step(self.model, self.water, self.sim.integrator, self.sim.dt)
        self._compiling = None  # the background compile, until a search has waited for it
        # the first search runs eager beside the compiler; the C step (the CPU's) is built already
        self._eager_first = compile == "background" and self.step.kind == "torch.compile"
        if self._eager_first:
            self._compiling = compile_in_background(self.model, self.water, batch, unroll, sim=self.sim)

    def choose(self, obs: Observation) -> Choice:
        if obs.told is None:
            raise ValueError("the search controller searches in the water it is told: swim(..., tell_current=True)")
        step, threads = self.step, torch.get_num_threads()
        if self._eager_first:
            self._eager_first = False
            step = self.eager_step
            torch.set_num_threads(1)  # beside the compiling process: more threads would spin against it
        elif self._compiling is not None:
            try:
                self._compiling.wait(timeout=900)  # then compile here, from its cache if it finished
            except subprocess.TimeoutExpired:
                self._compiling.kill()
            self._compiling = None
        try:
            return self._search(obs, step)
        finally:
            torch.set_num_threads(threads)

    def _search(self, obs: Observation, step) -> Choice:
        model, B, K = self.model, len(obs.rows), self.model.n_groups
        streams = Streams([self.generators[r] for r in obs.rows], B)
        init = self.init(obs) if self.init is not None else None
        opt = make_optimizer(self.cfg, K, B, streams, dtype=model.dtype, device=model.device, init=init,
                             keep=self.keep)
        if self.progress:
            self.progress("search_start", {"cycle": obs.cycle, "budget": opt.budget})
        if isinstance(opt, MGG):
            opt.fixed_batch = getattr(step, "kind", "") == "torch.compile"  # one graph for every ask; no gain elsewhere
        evaluate = cycle_evaluator(model, self.water, self.sim, obs.problem, obs.state, obs.told, t0=obs.t0,
                                   step_fn=step, weights=self.planner.weights,
                                   band=self.planner.return_band * model.body_length, eager_step=self.eager_step)
        while not opt.done:
            genes = opt.ask()
            opt.tell(genes, evaluate(genes, one_off=opt.one_off))
            if self.progress:
                self.progress("search", {"cycle": obs.cycle, "best": opt.best_penalty, "asks": opt.asks,
                                         "budget": opt.budget})
        runners, runner_penalty = opt.runners_up
        return Choice(opt.best_x.view(B, K, 2), record={"history": torch.stack(opt.history, 1)},
                      info={"penalty": opt.best_penalty, "runners_up": runners.view(B, -1, K, 2),
                            "runner_penalty": runner_penalty, "rollouts": torch.full((B,), opt.evaluations // B)})
