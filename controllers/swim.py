"""The closed loop: a controller chooses each cycle's strokes, the cycle is simulated in the true
water, and the agent moves on (MODEL.md section 5, last paragraph, and section 7).

At every cycle start the controller gets an :class:`Observation` of the active agents: what an
agent could know (its state, the path and its progress along it, the time, what it was told
about the water, and the previous cycle's observed motion). It returns a :class:`Choice`: the
strokes ``[B, K, 2]``. The swim simulates them for real (one eager rollout of the active
agents), scores the cycle with eq. (13), updates the progress, and stops a scene when the agent
is within ``planner.end_distance`` body lengths of the path's end (or has passed it), at
``planner.max_cycles``, when its controller has no strokes left, or, for all, when ``stop()``
says so (Ctrl-C in the CLI). Several scenes that share an agent, water, sim and planner settings
swim together, as one batch.

**Truth and observation** (MODEL.md section 8). A scene describes what its controller believes;
its ``truth`` section says how the real water and body differ, and the swim simulates that
(:func:`~torchagent.scene.truth_world`). Its ``observation_noise`` section makes the state a
controller is shown a noisy copy of the true one, drawn once per cycle start from the scene's
own stream (:func:`~torchagent.observation.observe`); ``Observation.state``, its ``problem``
and ``previous`` are then what was observed. The run file keeps the true trajectory and, with
noise, adds the observed state at each cycle start (``observed_position``, ``_orientation``,
``_velocity``, ``_spin``). The progress along the path (``Observation.progress``, the window
of the closest-point search) is kept from the true trajectory, as the end test needs: under
noise it tells a controller a little of the truth (where along the path it is, not how far off).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import torch

from torchagent.agree import check_batch
from torchagent.observation import noise_sd, observe, velocities, world_inertia
from torchagent.path import CubicPath
from torchagent.rollout import Current, State, Trajectory, rollout, make_step
from torchagent.runlog import GrowingRun
from torchagent.scene import World, check_finite, truth_world

from .cycle import CycleProblem, Windows, closest_after, cycle_problem, penalty_of, problem_rows


@dataclass(frozen=True)
class Motion:
    """The previous cycle as the agent saw it: ``start``, ``end`` states ``[B]``, the strokes it
    swam ``[B, K, 2]`` and the cycle's start time ``t0`` (s)."""

    start: State
    strokes: torch.Tensor
    end: State
    t0: float


@dataclass(frozen=True)
class Observation:
    """What the B active agents could know at a cycle's start.

    ``rows``: which scenes they are; ``state``: rigid-body state ``[B]``; ``path``: ``[B, 4, 3]``;
    ``progress: [B]`` the path parameter reached so far; ``problem``: the cycle's penalty setup
    from this state (closest point, tangent, windows); ``told``: the current ``[B]`` as the swim
    told it (the truth where the swim tells it, else None); ``previous``: the last cycle's motion
    (None in the first cycle).
    """

    rows: list[int]
    cycle: int
    t0: float
    state: State
    path: CubicPath
    progress: torch.Tensor
    windows: Windows
    problem: CycleProblem
    told: Current | None
    previous: Motion | None


@dataclass
class Choice:
    """A controller's answer. ``strokes: [B, K, 2]``; ``record``: per-row arrays stored in the run
    file per cycle (e.g. ``history``); ``info``: per-row extras kept in :class:`CycleRecord` only;
    ``exhausted: [B]`` rows that have no strokes to swim (their swim ends)."""

    strokes: torch.Tensor
    record: dict[str, torch.Tensor] = field(default_factory=dict)
    info: dict[str, torch.Tensor] = field(default_factory=dict)
    exhausted: torch.Tensor | None = None


class Controller(Protocol):
    def choose(self, obs: Observation) -> Choice:
        """The strokes of the next cycle for every agent of ``obs``."""


@dataclass(frozen=True)
class CycleRecord:
    """One swum cycle: what was observed, what was chosen, and what happened (``penalty: [B]``
    the real cycle's eq. (13), ``end``: state ``[B]``)."""

    obs: Observation
    choice: Choice
    penalty: torch.Tensor
    end: State


@dataclass
class SwimResult:
    """Per scene the run-file fields; the cycle records; whether ``stop()`` ended it."""

    runs: list[dict]
    records: list[CycleRecord]
    interrupted: bool = False


def check_together(worlds: list[World]) -> None:
    """Scenes swum in one batch must share the agent, water, sim, optimizer and planner settings
    (:func:`torchagent.agree.check_batch`)."""
    check_batch(worlds)


def merged_current(worlds: list[World]) -> Current:
    """One Current for several scenes: their schedules evaluated on the union of their times, and
    the flow they share (a batch has one: :func:`torchagent.agree.check_batch`)."""
    times = sorted({float(t) for w in worlds for t in w.current.times.tolist()})
    t = torch.tensor(times, dtype=worlds[0].dtype, device=worlds[0].device)
    vel = torch.cat([w.current.plain().at(t) for w in worlds], 0)
    return Current(t, vel, worlds[0].current.flow)


def swim(worlds: list[World] | World, controller: Controller, *, tell_current: bool = False,
         max_cycles: int | None = None, progress: Callable[[str, dict], None] | None = None,
         stop: Callable[[], bool] = lambda: False, after_cycle: Callable[["Swim"], None] | None = None) -> SwimResult:
    """Swim every scene of ``worlds`` with ``controller`` (see the module docstring).

    ``tell_current`` shows the controller the true current (``Observation.told``).
    ``progress(event, info)`` is called with ``"cycle_start"`` and ``"cycle_end"``;
    ``after_cycle(swim)`` after every cycle (the CLI saves the runs so far there).
    """
    loop = Swim(worlds, controller, tell_current=tell_current, progress=progress)
    interrupted = False
    for _ in range(loop.max_cycles if max_cycles is None else max_cycles):
        if not loop.cycle():
            break
        if after_cycle is not None:
            after_cycle(loop)
        if stop():
            interrupted = True
            break
    return loop.result(interrupted)


class Swim:
    """The swim loop as an object, one :meth:`cycle` at a time (:func:`swim` runs it to the end;
    the live player runs it cycle by cycle and may change the water in between with
    :meth:`set_current`, or the sensors with :attr:`noisy`)."""

    def __init__(self, worlds: list[World] | World, controller: Controller, *, tell_current: bool = False,
                 progress: Callable[[str, dict], None] | None = None):
        worlds = [worlds] if isinstance(worlds, World) else list(worlds)
        check_together(worlds)
        self.worlds, self.controller, self.tell_current, self.progress = worlds, controller, tell_current, progress
        self.truths = [truth_world(w) for w in worlds]  # what is simulated
        check_together(self.truths)
        w0 = self.truths[0]
        self.model, self.water, self.sim, self.pcfg = w0.model, w0.water, w0.sim, w0.scene.planner
        self.max_cycles = self.pcfg.max_cycles
        S = len(worlds)
        opts = dict(dtype=self.model.dtype, device=self.model.device)
        self.path = CubicPath(torch.stack([w.path_tensor() for w in worlds]))
        self.windows = Windows.for_paths(self.path, self.model.body_length)
        self.current = merged_current(self.truths)
        self.end = self.path.point(torch.ones(S, 1, **opts))[:, 0]
        self.end_tangent = self.path.tangent(torch.ones(S, 1, **opts))[:, 0]
        self.real_step = make_step(self.model, self.water, self.sim.integrator, self.sim.dt)
        self.cycle_time = self.sim.dt * self.sim.steps_per_cycle
        self.band = self.pcfg.return_band * self.model.body_length
        self.state = State.cat([w.start(1) for w in self.truths])
        self.u_prog = torch.zeros(S, **opts)
        made = getattr(controller, "build", None) or self.real_step.build  # a replay chooses with no step
        made = made | getattr(controller, "run_constants", {})  # settings a controller records (its horizon)
        self.runs = [GrowingRun(w, made) for w in self.truths]  # each scene's run so far
        self.records: list[CycleRecord] = []
        self.previous: dict[int, tuple[State, torch.Tensor, float]] = {}  # observed start, strokes, t0
        self.noise_sd = torch.stack([noise_sd(w.scene.observation_noise) for w in worlds])  # [S, 12]
        self.noise_streams = [torch.Generator().manual_seed(_noise_seed(w.scene)) for w in worlds]
        self.belief_model = worlds[0].model  # whose mass and inertia turn a sensed velocity into momenta
        b = self.belief_model
        self.same_body = b is self.model or (b.mass == self.model.mass and torch.equal(b.inertia, self.model.inertia))
        self.noisy = True  # False: controllers see the true state (the live player's switch)
        self.active = list(range(S))
        self.n_cycles = 0

    def set_current(self, current: Current) -> None:
        """The true water from now on: ``velocities`` ``[S, T, 3]`` (one row per scene) or ``[1, T, 3]``,
        and its flow (None: the water is the same everywhere)."""
        v = current.velocities.to(self.current.velocities)
        self.current = Current(current.times.to(v), v.expand(len(self.worlds), -1, -1).contiguous(), current.flow)

    def cycle(self) -> bool:
        """Swim one cycle of every active scene; False when none is left (or the controller has no strokes)."""
        if not self.active:
            return False
        model, cycle, active = self.model, self.n_cycles, self.active
        idx = torch.tensor(active, device=model.device)
        t0 = cycle * self.cycle_time
        st = self.state[idx]
        sub_path, sub_windows = CubicPath(self.path.ctrl[idx]), self.windows[idx]
        sub_current = self.current.select(idx)
        told = sub_current if self.tell_current else None
        true_problem = cycle_problem(sub_path, st, self.u_prog[idx], sub_windows)
        seen = self._observe(st, active)
        problem = true_problem if seen is st else cycle_problem(sub_path, seen, self.u_prog[idx], sub_windows)
        obs = Observation(list(active), cycle, t0, seen, sub_path, self.u_prog[idx], sub_windows, problem, told,
                          _previous(self.previous, active, seen))
        if self.progress:
            self.progress("cycle_start", {"cycle": cycle, "active": len(active)})
        choice = self.controller.choose(obs)
        if choice.exhausted is not None and bool(choice.exhausted.any()):
            keep = [j for j in range(len(active)) if not bool(choice.exhausted[j])]
            if not keep:
                self.active = []
                return False
            kept = torch.tensor(keep, device=model.device)
            obs, choice = _keep_rows(obs, choice, keep)
            true_problem = problem_rows(true_problem, kept)
            active = obs.rows
            idx, st = torch.tensor(active, device=model.device), st[kept]
            sub_current = self.current.select(idx)

        strokes = choice.strokes.view(len(active), 1, model.n_groups, 2)
        traj = self._swim(strokes, st, sub_current, t0, active)
        final = traj.final()
        e_real = penalty_of(true_problem, final, model.axis, self.pcfg.weights, 1, self.band)
        self.records.append(CycleRecord(obs, choice, e_real, final))
        self._log(obs, choice, traj, strokes, e_real, t0)
        done_now = self._advance(idx, active, final, closest_after(true_problem, final.x).u)
        self.n_cycles += 1
        if self.progress:
            self.progress("cycle_end", {"cycle": cycle, "active": len(self.active), "reached": done_now})
        return True

    def _swim(self, strokes: torch.Tensor, st: State, current: Current, t0: float, active: list[int]) -> Trajectory:
        """The true world's rollout of the chosen ``strokes [A, 1, K, 2]`` from ``st``; a
        non-finite choice or a diverged truth is an error naming the scene, never NaN in a run."""
        if not bool(torch.isfinite(strokes).all()):
            bad = [s for j, s in enumerate(active) if not bool(torch.isfinite(strokes[j]).all())]
            raise ValueError(f"{type(self.controller).__name__} chose non-finite strokes for "
                             f"{', '.join(self.worlds[s].scene.source for s in bad)} at cycle {self.n_cycles}")
        traj = rollout(self.model, self.water, strokes, st, current, sim=self.sim, t0=t0, step_fn=self.real_step)
        ok = torch.isfinite(torch.cat([traj.x, traj.q, traj.P, traj.L], -1)).all()
        for j, s in ([] if bool(ok) else enumerate(active)):
            check_finite(self.truths[s], Trajectory(traj.time, *(getattr(traj, k)[j:j + 1] for k in "xqPL"),
                                                    traj.phi[j:j + 1], traj.current[j:j + 1]))
        return traj

    def _log(self, obs: Observation, choice: Choice, traj: Trajectory, strokes: torch.Tensor,
             e_real: torch.Tensor, t0: float) -> None:
        """Append the cycle to every active scene's growing run (with what it observed, under
        noise) and keep what the next observation's ``previous`` needs."""
        seen_v, seen_w = velocities(self.belief_model, obs.state)  # obs.state holds the belief's momenta
        for j, s in enumerate(obs.rows):
            record = dict(choice.record)
            if not self.worlds[s].scene.observation_noise.empty:
                record |= {"observed_position": obs.state.x, "observed_orientation": obs.state.q,
                           "observed_velocity": seen_v, "observed_spin": seen_w}
            self.runs[s].append({k: getattr(traj, k)[j].detach() for k in ("x", "q", "P", "L", "phi", "current")}
                                | {"time": traj.time}, strokes[j, 0].detach().cpu().double().numpy(),
                                float(e_real[j]), {key: value[j].detach().cpu().double().numpy()
                                                   for key, value in record.items()})
            self.previous[s] = (obs.state[j:j + 1], strokes[j, 0], t0)

    def _advance(self, idx: torch.Tensor, active: list[int], final: State, u: torch.Tensor) -> list[int]:
        """Move the active scenes' state and progress on to the cycle's end (``u [A]``: its
        closest point's parameter); -> the scenes that reached the end now (taken out of
        ``active``)."""
        self.state = State(*(t.index_put((idx,), f) for t, f in zip(self.state.astuple(), final.astuple())))
        self.u_prog = self.u_prog.index_put((idx,), torch.maximum(self.u_prog[idx], u))
        to_end = final.x - self.end[idx]
        near = to_end.norm(dim=-1) < self.pcfg.end_distance * self.model.body_length
        past = (self.u_prog[idx] > 1 - 1e-6) & ((to_end * self.end_tangent[idx]).sum(-1) > 0)
        done_now = [s for j, s in enumerate(active) if bool(near[j] | past[j])]
        for s in done_now:
            self.runs[s].reached = True
        self.active = [s for s in active if s not in done_now]
        return done_now

    def _observe(self, st: State, active: list[int]) -> State:
        """What the active scenes' controllers are shown of their true states ``st``: ``st``
        itself where there is no noise (or :attr:`noisy` is off), else each row drawn from its
        scene's own stream (so a scene's noise does not depend on what it is batched with)."""
        if self.noisy and not all(self.worlds[s].scene.observation_noise.empty for s in active):
            st = State.cat([observe(self.model, st[j:j + 1], self.noise_sd[s], self.noise_streams[s])
                            for j, s in enumerate(active)])
        if self.same_body:
            return st
        # sensors read velocities: a controller of another believed body holds them as its momenta
        v, w = velocities(self.model, st)
        inertia, _ = world_inertia(self.belief_model, st.q)
        return State(st.x, st.q, self.belief_model.mass * v, (inertia @ w[..., None])[..., 0])

    def run_fields(self, s: int, interrupted: bool = False) -> dict | None:
        """Scene ``s``'s run-file fields so far (None before its first cycle)."""
        run = self.runs[s]
        return run.fields(interrupted=interrupted) if run.cycles else None

    def result(self, interrupted: bool = False) -> SwimResult:
        return SwimResult([self.run_fields(s, interrupted) for s in range(len(self.worlds))], self.records, interrupted)


def _noise_seed(scene) -> int:
    """The observation noise's stream: its own ``seed``, else the scene's (so scenes without one
    do not share their noise)."""
    seed = scene.observation_noise.seed
    return scene.seed if seed is None else seed


def _previous(previous: dict, active: list[int], seen: State) -> Motion | None:
    """The last cycle as observed: its observed start, strokes, and ``seen`` (its observed end)."""
    if not all(s in previous for s in active):
        return None
    parts = [previous[s] for s in active]
    return Motion(State.cat([p[0] for p in parts]), torch.stack([p[1] for p in parts]), seen, parts[0][2])


def observation_rows(obs: Observation, keep: list[int]) -> Observation:
    """The observation of its rows ``keep`` (positions in ``obs.rows``) only."""
    k = torch.tensor(keep, device=obs.state.x.device)
    prev = obs.previous
    if prev is not None:
        prev = Motion(prev.start[k], prev.strokes[k], prev.end[k], prev.t0)
    told = None if obs.told is None else obs.told.select(k)  # a field stays
    return Observation([obs.rows[j] for j in keep], obs.cycle, obs.t0, obs.state[k], CubicPath(obs.path.ctrl[k]),
                       obs.progress[k], obs.windows[k], problem_rows(obs.problem, k), told, prev)


def _keep_rows(obs: Observation, choice: Choice, keep: list[int]):
    """The observation and choice of the rows ``keep`` only."""
    k = torch.tensor(keep, device=obs.state.x.device)
    obs = observation_rows(obs, keep)
    choice = Choice(choice.strokes[k], {n: v[k] for n, v in choice.record.items()},
                    {n: v[k] for n, v in choice.info.items()}, None)
    return obs, choice
