"""The swimmer as a Gymnasium vector environment: ``num_envs`` agents, one cycle a step, one
batched rollout for them all (MODEL.md section 7, the swim; docs/rl.md).

A step is one stroke cycle of every env. It does what the swim loop does for a scene
(:class:`controllers.swim.Swim`), for the whole batch at once: the chosen strokes are simulated
in the real water (the scene's ``truth`` applied, and what ``randomize`` drew), the cycle is
scored by eq. (13) from the closest path point at its start, the progress along the path moves
on, and an episode ends where the swim would end that scene: **terminated** within
``planner.end_distance`` body lengths of the path's end (or past it), **truncated** at
``planner.max_cycles`` cycles. The reward is minus the cycle's penalty; where the rollout
diverged (its penalty is infinite) the episode terminates with the reward
``-bound * (cycles left)``, ``bound`` the most the penalty's direction and speed terms can
cost a cycle (``4 w2 + 4 w3 + w4``, 1.9 with the paper's weights), for every cycle to
``planner.max_cycles``, this one included: finite, and never better than swimming on; the state
stays the one the cycle started from. Autoreset is Gymnasium's next-step mode by default: the
step after an episode ends ignores that env's action and returns its new episode's first
observation, with reward 0 and neither flag set (same-step and disabled on request).

With the default ``backend`` (``eager``, the torch step the swim loop simulates the truth with)
an env swims the bits ``torchagent adapt`` or ``plan`` swim for the same strokes; ``auto`` (the
C step where it builds) is several times faster and differs in the last bits.

The observation, the action and ``info`` are :mod:`torchagent.envs.spaces`' and docs/rl.md's.
Each env draws its episodes (``randomize``) and its sensors' noise from its own streams, seeded
``seed + i`` by ``reset(seed=seed)``, so a seed repeats every episode bit for bit (on the CPU).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from controllers.context import context
from controllers.cycle import CycleProblem, Windows, closest_after, cycle_problem, problem_rows
from controllers.estimator import Belief, BeliefConfig
from controllers.penalty import cycle_penalty
from controllers.swim import merged_current
from torchagent import quaternion as quat
from torchagent.config import SceneConfig, load_scene
from torchagent.observation import TANGENT, noise_sd, perturb, velocities, world_inertia
from torchagent.path import CubicPath
from torchagent.rollout import Current, State, rollout, step_for
from torchagent.scene import World, build_world, truth_world
from torchagent.shipped import resolve

from .clock import EpisodeCurrent
from .randomize import Draw, Randomize, draw, load_randomize
from .spaces import OBSERVE, StrokeScale, action_names

SWIM_BACKEND = "eager"  # the step controllers.swim.Swim simulates the truth with (make_step's default)
DEFAULT_SCENE = "paper_gentle"


def diverged_bound(weights) -> float:
    """The most eq. (13)'s terms 2-4 can cost one cycle: ``4 w2 + 4 w3 + w4`` (two differences of
    unit vectors, squared, and ``exp(-|move|) <= 1``)."""
    return 4 * weights[1] + 4 * weights[2] + weights[3]


@dataclass
class CycleStart:
    """The batch at its cycles' start (what a step starts from and a controller is shown):
    ``seen``: the observed state ``[B]`` (the truth where there is no noise); ``problem`` and
    ``true_problem``: the cycle's penalty setup from the observed and the true state;
    ``water: [B, 3]`` the believed current at the agent (m/s, world)."""

    seen: State
    problem: CycleProblem
    true_problem: CycleProblem
    water: torch.Tensor


class SwimVectorEnv(VectorEnv):
    """``scene``: a shipped scene's name, a scene file, or a :class:`SceneConfig`; ``overrides``:
    ``key=value`` scene values (``--set``'s); ``observe``: ``"context"`` or ``"belief"``
    (:data:`~torchagent.envs.spaces.OBSERVE`); ``randomize``: a mapping or a YAML file
    (:mod:`torchagent.envs.randomize`); ``backend``: the step (``eager``, ``auto``, ``native``,
    ``compiled``); ``dtype``: the scene's ``sim.dtype`` by default; ``render_mode``:
    ``"rgb_array"`` records the first ``render_envs`` envs' episodes and :meth:`render` draws
    their last frames off screen (``render_size`` pixels); ``autoreset_mode``: Gymnasium's
    ``NextStep`` (default), ``SameStep`` (the last observation and info in ``info["final_obs"]``
    and ``info["final_info"]``) or ``Disabled`` (``reset(options={"reset_mask": ...})``)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": ["rgb_array"], "render_fps": 4}

    def __init__(self, scene: str | SceneConfig = DEFAULT_SCENE, num_envs: int = 1, *, observe: str = "context",
                 randomize: Randomize | dict | str | None = None, backend: str = SWIM_BACKEND,
                 overrides: tuple[str, ...] | list[str] = (), dtype: str | None = None, render_mode: str | None = None,
                 render_envs: int = 1, render_size: tuple[int, int] = (480, 360),
                 autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if observe not in OBSERVE:
            raise ValueError(f"observe must be one of {', '.join(OBSERVE)}, got {observe!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        B = self.num_envs = int(num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.base = scene if isinstance(scene, SceneConfig) else load_scene(resolve(scene, "scene"), list(overrides))
        self.world = build_world(self.base, dtype=dtype)  # what the scene believes
        self.truth = truth_world(self.world)  # what is simulated
        self.model, self.true_model, self.water = self.world.model, self.truth.model, self.truth.water
        self.sim, self.planner = self.world.sim, self.base.planner
        self.cycle_time = self.sim.dt * self.sim.steps_per_cycle
        self.body_length = self.model.body_length
        self.band = self.planner.return_band * self.true_model.body_length
        self.randomize = load_randomize(randomize)
        self.observe, self.render_mode = observe, render_mode
        self.K = self.model.n_groups
        self.scale = StrokeScale(self.base.optimizer, self.K, self.model.dtype)
        self.step_fn = step_for(self.true_model, self.water, self.sim, backend, B)
        b = self.model
        self.same_body = b is self.true_model or (b.mass == self.true_model.mass
                                                  and torch.equal(b.inertia, self.true_model.inertia))
        self.observation_names = OBSERVE[observe]
        self.action_names = action_names(self.K)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (len(self.observation_names),), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (2 * self.K,), np.float32)
        self.observation_space = batch_space(self.single_observation_space, B)
        self.action_space = batch_space(self.single_action_space, B)
        self._buffers()
        self.belief = self._make_belief() if observe == "belief" else None
        self.recorder = None
        if render_mode is not None:
            from .render import Recorder

            self.recorder = Recorder(self, list(range(min(render_envs, B))), render_size)
        self._rngs: list[np.random.Generator] | None = None
        self._noise: list[torch.Generator] = []
        self.now: CycleStart | None = None
        self._obs: np.ndarray | None = None  # the latest observations [B, D]

    # ------------------------------------------------------------------ the batch's buffers
    def _buffers(self) -> None:
        B, opts = self.num_envs, dict(dtype=self.model.dtype, device=self.model.device)
        r = self.randomize
        ramps = [c.ramp for c in (r.current, r.truth_current) if c is not None and c.switch is not None]
        # cycle boundaries of a drawn schedule (one point where nothing drawn switches)
        self.grid = np.arange(self.planner.max_cycles + max(ramps) + 2, dtype=np.float64) if ramps else np.zeros(1)
        grid_times = torch.tensor(self.grid * self.cycle_time, **opts)
        self.believed = self.world.current
        if r.current is not None:
            self.believed = Current(grid_times, torch.zeros(B, len(self.grid), 3, **opts), self.world.current.flow)
        if r.truth_current is not None or (r.current is not None and self.base.truth.current is None):
            self.current = Current(grid_times, torch.zeros(B, len(self.grid), 3, **opts), self.truth.current.flow)
        else:
            self.current = merged_current([self.truth])  # the swim's own
        self.forces = torch.ones(B, 2, **opts) if r.force_scale or r.lift_factor else None
        self.ctrl = torch.zeros(B, 4, 3, **opts)
        z = torch.zeros(B, **opts)
        self.windows = Windows(z.clone(), z.clone())
        self.end, self.end_tangent = torch.zeros(B, 3, **opts), torch.zeros(B, 3, **opts)
        self.state = State(torch.zeros(B, 3, **opts), torch.zeros(B, 4, **opts), torch.zeros(B, 3, **opts),
                           torch.zeros(B, 3, **opts))
        self.u_prog = z.clone()
        self.cycle = np.zeros(B, dtype=np.int64)
        self.noise_sd = torch.zeros(B, TANGENT, dtype=torch.float64)
        self.scenes: list[SceneConfig] = [self.base] * B
        self.ended = np.zeros(B, dtype=bool)  # autoreset at the next step
        self.previous: tuple[State, torch.Tensor] | None = None  # each env's last observed start and strokes
        self.has_previous = np.zeros(B, dtype=bool)

    def _make_belief(self) -> Belief:
        cfg = BeliefConfig()
        step = step_for(self.model, self.world.water, self.sim, self.base.sim.backend, self.num_envs * cfg.runs)
        sensors = cfg.sensor_sd(self.base.observation_noise).expand(self.num_envs, TANGENT)
        return Belief(self.model, self.world.water, self.sim, self.num_envs, cfg, sensors, step_fn=step)

    # ------------------------------------------------------------------ Gymnasium's API
    @torch.inference_mode()  # no autograd bookkeeping: the same numbers, a tenth faster
    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        """Every env starts a new episode; ``seed`` (an int: env ``i`` gets ``seed + i``; or one per
        env) restarts the envs' streams, None goes on with them (fresh ones the first time).
        ``options={"reset_mask": mask}`` (``[num_envs]`` bool, Gymnasium's partial reset) starts
        those envs alone; the others' observations come back as they were."""
        mask = None if not options or options.get("reset_mask") is None else np.asarray(options["reset_mask"], bool)
        if mask is not None and (mask.shape != (self.num_envs,) or self.now is None or seed is not None):
            raise ValueError("reset_mask must be [num_envs] bool, given after a first reset and without a seed")
        if seed is not None or self._rngs is None:
            self._seed(seed)
        rows = np.arange(self.num_envs) if mask is None else np.flatnonzero(mask)
        self._start(rows)
        self.ended[rows] = False
        return self._cycle_start(rows, rows, np.arange(0), None), self._info(None)

    @torch.inference_mode()
    def step(self, actions):
        """One cycle of every env (see the module docstring). ``actions: [num_envs, 2K]``."""
        if self.now is None:
            raise RuntimeError("reset() the environment before its first step")
        actions = np.array(actions, dtype=np.float64)
        next_step = self.autoreset_mode == AutoresetMode.NEXT_STEP
        pending = self.ended & next_step
        actions[pending] = 0.0  # an env about to be reset ignores its action
        strokes = self.scale.strokes(actions)
        B = self.num_envs
        going, starting = np.flatnonzero(~pending), np.flatnonzero(pending)
        reward = np.zeros(B)
        terminated, truncated = np.zeros(B, dtype=bool), np.zeros(B, dtype=bool)
        swum = None
        if len(going):
            swum = self._swim(going, strokes[torch.as_tensor(going)] if len(starting) else strokes)
            reward[going], terminated[going], truncated[going] = swum["reward"], swum["terminated"], swum["truncated"]
        if len(starting):
            self._start(starting)
        self.ended = terminated | truncated
        moved = going if swum is None else going[~swum["diverged"]]
        obs = self._cycle_start(np.arange(B), starting, moved, None if swum is None else strokes[torch.as_tensor(moved)])
        info = self._info(swum, going)
        if self.autoreset_mode == AutoresetMode.SAME_STEP and self.ended.any():
            obs, info = self._same_step(obs, info)
        return obs, reward, terminated, truncated, info

    def _same_step(self, obs: np.ndarray, info: dict) -> tuple[np.ndarray, dict]:
        """Gymnasium's same-step autoreset: the ended envs start again at once; their last
        observations and infos go to ``info["final_obs"]`` and ``info["final_info"]``."""
        rows = np.flatnonzero(self.ended)
        final = np.full(self.num_envs, None, dtype=object)
        for b in rows:
            final[b] = obs[b]
        self._start(rows)
        self.ended[rows] = False
        obs = self._cycle_start(rows, rows, np.arange(0), None)
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[rows] = True
        fresh = self._info(None)  # the new episodes' first, the others' as the step left them
        for key in ("penalty", "_penalty", "reached", "diverged"):
            fresh[key] = np.where(mask, fresh[key], info[key])
        return obs, fresh | {"final_obs": final, "_final_obs": mask, "final_info": info, "_final_info": mask}

    def render(self):
        """The recorded envs' last frames, ``[H, W, 3]`` uint8 each (None without ``render_mode``)."""
        return None if self.recorder is None else tuple(self.recorder.frames())

    def close_extras(self, **kwargs) -> None:
        if self.recorder is not None:
            self.recorder.close()

    # ------------------------------------------------------------------ strokes <-> actions
    def actions_of(self, strokes: torch.Tensor) -> np.ndarray:
        """The actions ``[B, 2K]`` that swim ``strokes: [B, K, 2]`` (a controller's choice)."""
        return self.scale.actions(strokes)

    # ------------------------------------------------------------------ episodes
    def _seed(self, seed) -> None:
        if seed is None:
            seed = int(np.random.SeedSequence().generate_state(1, np.uint32)[0])
        seeds = [int(seed) + i for i in range(self.num_envs)] if np.ndim(seed) == 0 else [int(s) for s in seed]
        if len(seeds) != self.num_envs:
            raise ValueError(f"{len(seeds)} seeds for {self.num_envs} envs")
        super().reset(seed=seeds[0])
        self._rngs = [np.random.default_rng(s) for s in seeds]
        self._noise = [torch.Generator().manual_seed(s) for s in seeds]

    def _start(self, rows: np.ndarray) -> None:
        """New episodes for the envs ``rows``: their draws, paths and start states."""
        opts = dict(dtype=self.model.dtype, device=self.model.device)
        starts = []
        for b in rows.tolist():
            d = Draw(self.base, None, None, None) if self.randomize.empty else draw(
                self.randomize, self.base, self._rngs[b], self.body_length, self.grid)
            self.scenes[b] = d.scene
            if d.believed is not None:
                self.believed.velocities[b] = torch.tensor(d.believed, **opts)
            if d.true is not None:
                self.current.velocities[b] = torch.tensor(d.true, **opts)
            if d.forces is not None:
                self.forces[b] = torch.tensor(d.forces, **opts)
            self.noise_sd[b] = noise_sd(d.scene.observation_noise)
            # the swim's start: the truth world's (its model's mass and inertia)
            starts.append(World(d.scene, self.true_model, self.water, self.truth.current, self.sim).start(1))
            if self.belief is not None:
                self.belief.R[b] = torch.diag(self.belief.cfg.sensor_sd(d.scene.observation_noise) ** 2)
        idx = torch.as_tensor(rows, device=self.model.device)
        ctrl = torch.stack([torch.tensor(self.scenes[b].path, **opts) for b in rows.tolist()])
        path = CubicPath(ctrl)
        one = torch.ones(len(rows), 1, **opts)
        self.ctrl[idx] = ctrl
        w = Windows.for_paths(path, self.model.body_length)
        self.windows.back[idx], self.windows.ahead[idx] = w.back, w.ahead
        self.end[idx], self.end_tangent[idx] = path.point(one)[:, 0], path.tangent(one)[:, 0]
        start = State.cat(starts)
        for t, s in zip(self.state.astuple(), start.astuple()):
            t[idx] = s
        self.u_prog[idx] = 0.0
        self.cycle[rows] = 0
        self.has_previous[rows] = False
        if self.recorder is not None:
            self.recorder.start(rows)

    def episode_world(self, b: int) -> World:
        """Env ``b``'s episode as a World of what it believes (its scene, the env's agent model,
        water and sim): what a controller of that scene is made with."""
        return World(self.scenes[b], self.model, self.world.water, self.world.current, self.sim)

    # ------------------------------------------------------------------ one cycle
    def _swim(self, rows: np.ndarray, strokes: torch.Tensor) -> dict:
        """One cycle of the envs ``rows`` with ``strokes: [A, K, 2]``, as the swim loop swims it."""
        A, everyone = len(rows), len(rows) == self.num_envs
        idx = None if everyone else torch.as_tensor(rows, device=self.model.device)
        pick = (lambda t: t) if everyone else (lambda t: t[idx])  # noqa: E731
        st = pick(self.state)
        problem = self.now.true_problem if everyone else problem_rows(self.now.true_problem, idx)
        vel = self.current.velocities
        current = EpisodeCurrent(self.current.times, vel if vel.shape[0] == 1 else pick(vel), self.current.flow,
                                 tuple(float(c) * self.cycle_time for c in self.cycle[rows]))
        traj = rollout(self.true_model, self.water, strokes.view(A, 1, self.K, 2), st, current, sim=self.sim, t0=0.0,
                       step_fn=self.step_fn, record=self.recorder is not None,
                       force_scale=None if self.forces is None else pick(self.forces))
        final = traj.final()
        ok = torch.isfinite(torch.cat(final.astuple(), -1)).all(-1)
        cp1 = closest_after(problem, final.x)  # the penalty's closest point and the progress, as the swim's
        r = quat.rotate(final.q, self.true_model.axis.expand_as(final.x))
        e, _ = cycle_penalty(problem.x0, final.x, r, problem.p0, problem.pdot0, cp1.point, cp1.tangent,
                             self.planner.weights, band=self.band)  # eq. (13)
        diverged = (~ok | ~torch.isfinite(e)).cpu().numpy()
        u = torch.maximum(pick(self.u_prog), cp1.u)
        to_end = final.x - pick(self.end)
        near = to_end.norm(dim=-1) < self.planner.end_distance * self.true_model.body_length
        past = (u > 1 - 1e-6) & ((to_end * pick(self.end_tangent)).sum(-1) > 0)
        keep = torch.as_tensor(~diverged, device=final.x.device)
        moved = torch.as_tensor(rows[~diverged], device=final.x.device)
        for t, f in zip(self.state.astuple(), final.astuple()):
            t[moved] = f[keep]
        self.u_prog[moved] = u[keep]
        left = self.planner.max_cycles - self.cycle[rows]
        penalty = np.where(diverged, diverged_bound(self.planner.weights) * left,
                           np.nan_to_num(e.detach().cpu().double().numpy(), posinf=0.0))
        self.previous = self._remember(rows, strokes)
        if self.recorder is not None:
            self.recorder.append(rows, traj, strokes, penalty, self.cycle[rows] * self.cycle_time)
        self.cycle[rows] += 1
        reached = (near | past).cpu().numpy() & ~diverged
        terminated = reached | diverged
        truncated = (self.cycle[rows] >= self.planner.max_cycles) & ~terminated
        return {"reward": -penalty, "penalty": penalty, "terminated": terminated, "truncated": truncated,
                "reached": reached, "diverged": diverged}

    def _remember(self, rows: np.ndarray, strokes: torch.Tensor) -> tuple[State, torch.Tensor]:
        """Each env's last observed start and strokes (the swim's ``previous``), ``rows`` updated."""
        if self.previous is None:
            B = self.num_envs
            self.previous = (State(*(torch.zeros(B, *t.shape[1:], dtype=t.dtype, device=t.device)
                                     for t in self.now.seen.astuple())),
                             torch.zeros(B, self.K, 2, dtype=strokes.dtype, device=strokes.device))
        seen, kept = self.previous
        idx = torch.as_tensor(rows, device=strokes.device)
        for t, s in zip(seen.astuple(), self.now.seen.astuple()):
            t[idx] = s[idx]
        kept[idx] = strokes
        self.has_previous[rows] = True
        return seen, kept

    # ------------------------------------------------------------------ what is observed
    def _cycle_start(self, rows: np.ndarray, started: np.ndarray, moved: np.ndarray,
                     strokes: torch.Tensor | None) -> np.ndarray:
        """The new cycle start of the envs ``rows`` (:class:`CycleStart`, the others' kept) and the
        observations ``[B, D]``; ``started``: envs that began an episode, ``moved``: envs that swam
        a cycle with ``strokes`` (both among ``rows``)."""
        everyone = len(rows) == self.num_envs
        idx = None if everyone else torch.as_tensor(rows, device=self.model.device)
        pick = (lambda t: t) if everyone else (lambda t: t[idx])  # noqa: E731
        st = State(*(t.clone() for t in self.state.astuple())) if everyone else self.state[idx]  # kept apart
        path, u, windows = CubicPath(pick(self.ctrl)), pick(self.u_prog), pick(self.windows)
        true_problem = cycle_problem(path, st, u, windows)
        seen = self._seen(st, rows)
        problem = true_problem if seen is st else cycle_problem(path, seen, u, windows)
        vel = self.believed.velocities
        clocks = EpisodeCurrent(self.believed.times, vel if vel.shape[0] == 1 else pick(vel), self.believed.flow,
                                tuple(float(c) * self.cycle_time for c in self.cycle[rows]))
        water = clocks.velocity_at(seen.x[:, None], torch.zeros(1, dtype=seen.x.dtype, device=seen.x.device))[:, 0]
        water = water.contiguous()  # [B, 3] of its own, not a shared row expanded
        ctx = context(self.model, seen, path, problem.u0, water, cycle_time=self.cycle_time)
        if self.belief is not None:
            ctx = torch.cat([ctx, self._belief_block(seen, rows, started, moved, strokes)], 1)
        obs = ctx.detach().to("cpu", torch.float32).numpy()
        if everyone:
            self.now, self._obs = CycleStart(seen, problem, true_problem, water), obs
            return obs.copy()
        now = self.now
        for t, v in zip(now.seen.astuple(), seen.astuple()):
            t[idx] = v
        for whole, part in ((now.problem, problem), (now.true_problem, true_problem)):
            for name in ("x0", "p0", "pdot0", "u0"):
                getattr(whole, name)[idx] = getattr(part, name)
            whole.path.ctrl[idx], whole.windows.back[idx], whole.windows.ahead[idx] = \
                path.ctrl, windows.back, windows.ahead
        now.water[idx] = water
        self._obs[rows] = obs
        return self._obs.copy()

    def _seen(self, st: State, rows: np.ndarray) -> State:
        """What the sensors of the envs ``rows`` report of their true states ``st``: ``st`` itself
        without noise, else each noisy env's numbers drawn from its own stream (as
        :func:`~torchagent.observation.observe` draws them); momenta held as the scene's believed
        body holds them (the swim's ``_observe``)."""
        sd = self.noise_sd[torch.as_tensor(rows)]
        noisy = (sd != 0).any(1)
        if bool(noisy.any()):
            delta = torch.zeros(len(rows), TANGENT, dtype=torch.float64)
            for j in noisy.nonzero()[:, 0].tolist():
                delta[j] = torch.randn(1, TANGENT, generator=self._noise[rows[j]], dtype=torch.float64)[0] * sd[j]
            moved = perturb(self.true_model, st, delta.to(device=st.x.device))
            quiet = (~noisy).to(st.x.device)
            st = State(*(torch.where(quiet.view(-1, *([1] * (t.dim() - 1))), t, n)
                         for t, n in zip(st.astuple(), moved.astuple())))
        if self.same_body:
            return st
        v, w = velocities(self.true_model, st)
        inertia, _ = world_inertia(self.model, st.q)
        return State(st.x, st.q, self.model.mass * v, (inertia @ w[..., None])[..., 0])

    def _belief_block(self, seen: State, rows: np.ndarray, started: np.ndarray, moved: np.ndarray,
                      strokes) -> torch.Tensor:
        """The filter's belief after the cycle start's observation ``seen`` of ``rows`` -> ``[n, 5]``
        (:data:`BELIEF_NAMES`): started envs believe afresh, moved ones predict and update."""
        b, at = self.belief, {r: j for j, r in enumerate(rows.tolist())}
        if len(started):
            b.reset(torch.as_tensor(started, device=self.model.device), seen[torch.as_tensor([at[r] for r in started])])
        if len(moved):
            mine = torch.as_tensor(moved, device=self.model.device)
            predicted, F, _ = b.predict(mine, strokes.to(self.model.dtype), 0.0)  # a constant believed current
            b.update(mine, predicted, F, seen[torch.as_tensor([at[r] for r in moved])])
        idx = torch.as_tensor(rows, device=self.model.device)
        R = quat.to_matrix(quat.normalize(seen.q))
        c = (R.transpose(1, 2) @ b.current[idx][..., None])[..., 0] * (self.cycle_time / self.body_length)
        return torch.cat([c, b.forces[idx]], 1)

    def _info(self, swum: dict | None, going: np.ndarray | None = None) -> dict:
        """``info`` (docs/rl.md): the true state and progress of every env at its cycle start; the
        cycle's ``penalty`` (masked by ``_penalty`` to the envs that swam one), ``reached``, ``diverged``."""
        B, st, now = self.num_envs, self.state, self.now
        v, w = velocities(self.true_model, st)
        arr = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
        info = {"cycle": self.cycle.copy(), "position": arr(st.x), "orientation": arr(st.q), "velocity": arr(v),
                "spin": arr(w), "progress": arr(self.u_prog),
                "distance": arr((now.true_problem.x0 - now.true_problem.p0).norm(dim=-1)) / self.body_length,
                "penalty": np.zeros(B), "_penalty": np.zeros(B, dtype=bool),
                "reached": np.zeros(B, dtype=bool), "diverged": np.zeros(B, dtype=bool)}
        if swum is not None:
            info["penalty"][going], info["_penalty"][going] = swum["penalty"], True
            info["reached"][going], info["diverged"][going] = swum["reached"], swum["diverged"]
        return info
