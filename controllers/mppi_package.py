"""The package ``pytorch-mppi`` (the ``[mppi]`` extra) as a controller: what a user who has never
heard of this toolkit would reach for, driven with our rollout and our penalty (docs/mppi.md).

Per agent one ``pytorch_mppi.MPPI`` whose control is a cycle's 2K stroke numbers in the unit box
(``u_min = 0``, ``u_max = 1``, noise ``sigma^2 I``), its time step one cycle:

- **state** (:data:`NX` = 17 numbers): the 13-number rigid body ``[x, q, P, L]``, the cycle's
  start position (3: eq. (13) measures the move from it, and ``running_cost`` sees only the state
  after a step) and the cycle's start time (1);
- **dynamics** (:class:`CycleDynamics`): one call is one cycle of every sample, one batched
  rollout in the believed current with the believed force scales;
- **running_cost**: the cycle's eq. (13); **terminal_state_cost**: ``w1 e1 + w3 e3`` of the last
  cycle's end (``planner.terminal_weights``), as :func:`~controllers.cycle.sequence_penalty`;
- the **belief** is the MPPI controller's (:class:`~controllers.mppi.FilterTracker`).

**[decision] Closest points past the first cycle.** The sequence score searches each cycle's
closest point in the window around the one before's; the state here does not carry that
parameter, so cycle ``c`` (from 0) searches ``[u0 - back, u0 + (c + 1) ahead]`` around the
cycle start's ``u0``: the first cycle is scored exactly as ours, later ones alike on any path
that does not come near itself within the window.

The package's own choices are kept: its control cost ``lambda U^T Sigma^-1 eps`` in each
sample's cost, a shift that ends the sequence with ``u_init`` (the box's centre), one
``command`` an iteration. Each agent's draws come from its own copy of torch's generator, seeded
by its scene's seed, so a seed repeats a swim.
"""
from __future__ import annotations

import time

import torch

from torchagent import quaternion as quat
from torchagent.config import MissingExtra
from torchagent.path import CubicPath
from torchagent.rollout import Current, State, rollout, step_for
from torchagent.scene import World

from .cycle import CycleProblem
from .estimator import BeliefConfig
from .mppi import FilterTracker, MPPIConfig, box
from .penalty import cycle_penalty
from .swim import Choice, Observation, check_together

NX = 13 + 3 + 1  # the rigid body, the cycle's start position, its start time
INSTALL = "pip install 'torchagent[mppi]'"


def require_package():
    """The ``pytorch_mppi`` module, or one line naming the extra."""
    try:
        import pytorch_mppi
    except ImportError:
        raise MissingExtra(f"the pytorch-mppi method needs the [mppi] extra (pytorch-mppi): {INSTALL}") from None
    return pytorch_mppi


def pack(state: State, t: float) -> torch.Tensor:
    """The package's state ``[B, 17]`` (float64) of ``state [B]`` at a cycle start at time ``t``."""
    x = state.x.double()
    tt = torch.full_like(x[:, :1], t)
    return torch.cat([x, state.q.double(), state.P.double(), state.L.double(), x, tt], 1)


def unpack(s: torch.Tensor, dtype) -> State:
    """The rigid body of the package's state ``s: [K, 17]``."""
    return State(s[:, 0:3].to(dtype), s[:, 3:7].to(dtype), s[:, 7:10].to(dtype), s[:, 10:13].to(dtype))


class CycleDynamics:
    """One agent's model for the package: ``dynamics(s [K, 17], u [K, 2K], step) -> [K, 17]``,
    ``running_cost(s, u, step) -> [K]`` and ``terminal(states [M, K, H, 17], actions) -> [M, K]``.
    :meth:`at` sets the cycle start's problem, believed current ``[3]`` and forces ``[2]``."""

    def __init__(self, model, water, sim, planner, low: torch.Tensor, high: torch.Tensor, step_fn):
        self.model, self.water, self.sim, self.planner = model, water, sim, planner
        self.low, self.high, self.step_fn = low, high, step_fn
        self.cycle_time = sim.dt * sim.steps_per_cycle
        self.band = planner.return_band * model.body_length

    def at(self, problem: CycleProblem, current: torch.Tensor, forces: torch.Tensor) -> "CycleDynamics":
        self.problem, self.current, self.forces = problem, current, forces
        return self

    def dynamics(self, s: torch.Tensor, u: torch.Tensor, step: int) -> torch.Tensor:
        K, model = s.shape[0], self.model
        start = unpack(s, model.dtype)
        genes = self.low + u.to(model.dtype) * (self.high - self.low)
        t = float(s[0, 16])
        final = rollout(model, self.water, genes.view(K, 1, model.n_groups, 2), start,
                        Current.constant(self.current.expand(K, 3)), sim=self.sim, t0=t, step_fn=self.step_fn,
                        record=False, force_scale=self.forces.expand(K, 2)).final()
        return torch.cat([pack(final, t + self.cycle_time)[:, :13], s[:, 0:3], s[:, 16:] + self.cycle_time], 1)

    def _closest(self, x: torch.Tensor, cycles: int):
        """Closest points to ``x: [K, 3]`` in the window reaching ``cycles`` windows ahead."""
        pr = self.problem
        path = CubicPath(pr.path.ctrl.expand(x.shape[0], -1, -1))
        return path.closest(x, pr.u0 - pr.windows.back, pr.u0 + cycles * pr.windows.ahead)

    def _terms(self, s: torch.Tensor, step: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Eq. (13) of the cycle ``step`` that ended in ``s`` and its four terms: ``([K], [K, 4])``."""
        K, pr, dt = s.shape[0], self.problem, self.model.dtype
        x0, x1 = s[:, 13:16].to(dt), s[:, 0:3].to(dt)
        if step == 0:  # the cycle start's own problem, as the sequence score's
            p0, pdot0 = pr.p0.expand(K, 3), pr.pdot0.expand(K, 3)
        else:
            cp0 = self._closest(x0, step)
            p0, pdot0 = cp0.point, cp0.tangent
        cp1 = self._closest(x1, step + 1)
        r = quat.rotate(s[:, 3:7].to(dt), self.model.axis.expand_as(x1))
        return cycle_penalty(x0, x1, r, p0, pdot0, cp1.point, cp1.tangent, self.planner.weights, band=self.band)

    def running_cost(self, s: torch.Tensor, u: torch.Tensor, step: int) -> torch.Tensor:
        return self._terms(s, step)[0].double()

    def terminal(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        M, K, H, _ = states.shape
        _, terms = self._terms(states[:, :, -1].reshape(M * K, NX), H - 1)
        w = torch.tensor(self.planner.terminal_weights, dtype=terms.dtype, device=terms.device)
        c = (terms[:, [0, 2]] @ w).double()
        return torch.where(torch.isfinite(c), c, torch.full_like(c, float("inf"))).view(M, K)


class PackageMPPIController:
    """``pytorch_mppi.MPPI`` per agent (see the module docstring), with MPPI's settings
    (:class:`~controllers.mppi.MPPIConfig`: samples, iterations as ``command`` calls, the
    temperature as ``lambda_``, sigma, horizon) and the MPPI controller's belief and record."""

    def __init__(self, worlds: list[World] | World, *, config: MPPIConfig = MPPIConfig(),
                 belief: BeliefConfig = BeliefConfig(), know_current: bool = False, backend: str | None = None,
                 seed: int | None = None):
        pkg = require_package()
        worlds = [worlds] if isinstance(worlds, World) else list(worlds)
        check_together(worlds)
        self.cfg = config.check()
        w0 = worlds[0]
        self.model, self.sim = w0.model, w0.sim
        backend = backend or w0.scene.sim.backend
        self.step = step_for(w0.model, w0.water, w0.sim, backend, config.samples)
        self.tracker = FilterTracker(worlds, belief, know_current=know_current, backend=backend)
        K2 = 2 * self.model.n_groups
        low, high = box(w0.scene.optimizer, self.model.n_groups, dtype=self.model.dtype, device=self.model.device)
        self.low, self.high = low, high
        self.models = [CycleDynamics(w0.model, w0.water, w0.sim, w0.scene.planner, low, high, self.step)
                       for _ in worlds]
        centre = torch.full((K2,), 0.5, dtype=torch.float64)
        self.U_init = centre.repeat(config.horizon, 1)
        self.mppi = [pkg.MPPI(m.dynamics, m.running_cost, NX, config.sigma ** 2 * torch.eye(K2, dtype=torch.float64),
                              num_samples=config.samples, horizon=config.horizon, lambda_=config.temperature,
                              u_min=torch.zeros(K2, dtype=torch.float64), u_max=torch.ones(K2, dtype=torch.float64),
                              u_init=centre, U_init=self.U_init.clone(), step_dependent_dynamics=True,
                              terminal_state_cost=m.terminal) for m in self.models]
        self.rng = [torch.Generator().manual_seed(w.scene.seed if seed is None else seed).get_state() for w in worlds]

    @property
    def build(self) -> dict:
        return self.step.build

    def choose(self, obs: Observation) -> Choice:
        t_start = time.perf_counter()
        B, K = len(obs.rows), self.model.n_groups
        obs, current, forces, spent, record = self.tracker.believe(obs)
        actions, sequences, best = [], [], []
        for j, r in enumerate(obs.rows):
            if obs.cycle == 0:  # a new swim
                self.mppi[r].U = self.U_init.clone()
            self.models[r].at(_row(obs.problem, j), current[j], forces[j])
            actions.append(self._command(r, pack(obs.state[j:j + 1], obs.t0)[0]))
            sequences.append(self.mppi[r].U.clone())
            best.append(float(self.mppi[r].cost_total.min()))
        genes = lambda u: self.low + u.to(self.model.dtype) * (self.high - self.low)  # noqa: E731
        strokes = genes(torch.stack(actions)).view(B, K, 2)
        ms = (time.perf_counter() - t_start) * 1000
        record |= {"sequence": genes(torch.stack(sequences)).view(B, self.cfg.horizon, K, 2),
                   "rollouts": torch.full((B,), float(spent + self.cfg.rollouts)),
                   "controller_ms": torch.full((B,), ms / B)}
        return Choice(strokes, record=record, info={"penalty": torch.tensor(best, dtype=torch.float64)})

    def _command(self, r: int, state: torch.Tensor) -> torch.Tensor:
        """Agent ``r``'s action ``[2K]`` (unit box): ``iterations`` commands, the first shifting the
        sequence, drawn from the agent's own copy of torch's generator."""
        with torch.random.fork_rng(devices=[]):
            torch.set_rng_state(self.rng[r])
            action = self.mppi[r].command(state)
            for _ in range(self.cfg.iterations - 1):
                action = self.mppi[r].command(state, shift_nominal_trajectory=False)
            self.rng[r] = torch.get_rng_state()
        return action


def _row(problem: CycleProblem, j: int) -> CycleProblem:
    from .cycle import problem_rows

    return problem_rows(problem, torch.tensor([j], device=problem.x0.device))
