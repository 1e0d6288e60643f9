"""The adaptive controller's belief across cycles: its own state, the current, a force scale and
the lift's own factor, each with a covariance (MODEL.md section 8, "The belief").

An extended Kalman filter over one cycle at a time. The filter's vector has 17 numbers per agent:
the body's state at the cycle start as a change of a reference state (``[dx, r, dv, dw]``,
:mod:`torchagent.observation`), the constant current ``c`` (m/s, world), the force scale ``s``
(one factor on all water forces: a density or both tables off by a factor) and the lift factor
``l`` (one more on the lift alone), so the drag table is believed ``s`` times its value and the
lift table ``s l`` times: a density, a drag and a lift table each off by its own factor are
three numbers the filter holds in two (``s = density x drag``, ``l = lift / drag``).

- **Predict** (:meth:`Belief.predict`): the cycle just swum, simulated from the believed start
  with its strokes in the believed water, moves the mean; its Jacobian moves the covariance,
  plus the process noise ``Q`` (the model's error per cycle and a random walk of ``c``, ``s``, ``l``).
  The Jacobian takes 12 rollouts, not 18: a shift of the start shifts the end by the same
  (translation invariance, no rollout), and a start velocity ``u`` is a current ``-u`` seen from
  a frame moving with ``u`` (Galilean invariance: ``J_v = boost - J_c``, no rollout); the
  heading, the spin, the current, the scale and the lift factor take forward differences (the
  lift factor's none where it is held at 1: ``lift_prior = 0``).
- **Update** (:meth:`Belief.update`): the observed state at the new cycle start against the
  prediction, with the sensors' noise ``R``. The normalised innovation squared, above
  ``change_nis`` (chi-square, 12 degrees of freedom), means a sudden change: the current's, the
  scale's and the lift factor's covariance are re-opened to their priors and the update is made again, so a
  switch is followed within a cycle or two.

Where a cycle cannot tell the current from the scale, or the drag from the lift (a body that
barely moves, or one whose elements meet the water face on), the Jacobian's columns are nearly
parallel, the gain along that direction is small and the mean
stays where it was: the covariance, not the mean, takes the doubt.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from torchagent.observation import POSITION, ROTATION, SPIN, TANGENT, VELOCITY, difference, noise_sd, perturb
from torchagent.rollout import Current, State, rollout

N = TANGENT + 5  # state change, current, force scale, lift factor
RUNS = 12  # rollouts of a prediction per agent: nominal, 3 heading, 3 spin, 3 current, 1 scale, 1 lift
NOMINAL, HEADING_RUNS, SPIN_RUNS, CURRENT_RUNS, SCALE_RUN, LIFT_RUN = 0, slice(1, 4), slice(4, 7), slice(7, 10), 10, 11
CUR, SCALE, LIFT = slice(TANGENT, TANGENT + 3), TANGENT + 3, TANGENT + 4  # the belief's numbers after the state
SCALE_RANGE = (0.2, 5.0)  # the believed force scale and lift factor are kept within these after an update
DRAW_FLOOR = 0.05  # and a draw from the belief has them at least this (a draw far in the tail stays physical)


@dataclass(frozen=True)
class BeliefConfig:
    """The filter's settings. Standard deviations: ``sensor_*`` the floor of the sensors' noise
    (added in quadrature to the scene's ``observation_noise``, which the controller believes);
    ``process_*`` the model's error per cycle; ``current_prior`` (m/s per axis), ``scale_prior``
    and ``lift_prior`` where a swim starts (and where a change re-opens them); ``current_walk``,
    ``scale_walk`` and ``lift_walk`` their drift per cycle (``lift_prior = lift_walk = 0``: the
    lift factor held at 1, one force scale alone); ``change_nis``: the innovation test's
    threshold."""

    sensor_position: float = 0.001  # m
    sensor_heading: float = 0.1  # degrees
    sensor_velocity: float = 0.001  # m/s
    sensor_spin: float = 0.002  # rad/s
    process_position: float = 0.001  # m per cycle
    process_heading: float = 0.2  # degrees per cycle
    process_velocity: float = 0.0005  # m/s per cycle
    process_spin: float = 0.002  # rad/s per cycle
    current_prior: float = 0.03  # m/s
    scale_prior: float = 0.15
    current_walk: float = 0.002  # m/s per cycle
    scale_walk: float = 0.005  # per cycle
    lift_prior: float = 0.1
    lift_walk: float = 0.002  # per cycle
    change_nis: float = 40.0  # chi-square(12) exceeds 32.9 with probability 0.001

    def sensor_sd(self, noise) -> torch.Tensor:
        """The 12 sensor standard deviations believed: the scene's noise and the floor. -> ``[12]``."""
        floor = torch.tensor([self.sensor_position] * 3 + [math.radians(self.sensor_heading)] * 3
                             + [self.sensor_velocity] * 3 + [self.sensor_spin] * 3, dtype=torch.float64)
        return (noise_sd(noise) ** 2 + floor ** 2).sqrt()

    def process_var(self) -> torch.Tensor:
        """Diagonal of ``Q`` per cycle. -> ``[17]``."""
        sd = ([self.process_position] * 3 + [math.radians(self.process_heading)] * 3 + [self.process_velocity] * 3
              + [self.process_spin] * 3 + [self.current_walk] * 3 + [self.scale_walk, self.lift_walk])
        return torch.tensor(sd, dtype=torch.float64) ** 2

    def prior_var(self) -> torch.Tensor:
        """Diagonal of the parameters' prior covariance. -> ``[5]``."""
        return torch.tensor([self.current_prior ** 2] * 3 + [self.scale_prior ** 2, self.lift_prior ** 2],
                            dtype=torch.float64)

    @property
    def lift_held(self) -> bool:
        """Whether the lift factor is held at 1 (no prior and no walk: one force scale)."""
        return self.lift_prior == 0 and self.lift_walk == 0

    @property
    def runs(self) -> int:
        """Rollouts a prediction spends per agent: :data:`RUNS`, one fewer with the lift factor held."""
        return RUNS - self.lift_held


# forward-difference steps: heading (rad), spin (rad/s), current (m/s), scale, lift factor
STEPS = (0.002, 0.002, 0.001, 0.005, 0.01)


class Belief:
    """The belief of ``n`` agents (rows), kept between cycles by the adaptive controller.

    ``state``: the believed state ``[n]`` at the latest cycle start; ``current: [n, 3]``;
    ``forces: [n, 2]`` the force scale and the lift factor (as a rollout's ``force_scale`` takes
    them); ``cov: [n, 17, 17]`` float64 over ``[state change, current, scale, lift]``;
    ``nis: [n]`` the last normalised innovation squared; ``changed: [n]`` whether the last
    update re-opened the covariance (a sudden change). The covariance bookkeeping (17 x 17 per
    agent) is float64 on the CPU whatever the model's device; the state, current and scale are
    on the model's device and dtype."""

    def __init__(self, model, water, sim, n: int, cfg: BeliefConfig, sensor_sd: torch.Tensor, *, step_fn=None):
        self.model, self.water, self.sim, self.cfg, self.step_fn = model, water, sim, cfg, step_fn
        opts = dict(dtype=model.dtype, device=model.device)
        z = torch.zeros(n, 3, **opts)
        self.state = State(z.clone(), torch.tensor([1.0, 0, 0, 0], **opts).repeat(n, 1), z.clone(), z.clone())
        self.current = z.clone()
        self.forces = torch.ones(n, 2, **opts)
        self.cov = torch.zeros(n, N, N, dtype=torch.float64)
        self.nis = torch.zeros(n, dtype=torch.float64)
        self.changed = torch.zeros(n, dtype=torch.bool)
        self.pinned = torch.zeros(n, dtype=torch.bool)  # the current is told (pin_current)
        self.R = torch.diag_embed(sensor_sd.to(torch.float64).expand(n, TANGENT) ** 2)  # [n, 12, 12]
        self.Q = torch.diag(cfg.process_var())

    def reset(self, rows: torch.Tensor, seen: State) -> None:
        """A new swim for ``rows``: the state as observed (its covariance the sensors'), still
        water, a scale and a lift factor of 1 with the priors' covariance."""
        for t, s in zip(self.state.astuple(), seen.astuple()):
            t[rows] = s.to(t)
        self.current[rows] = 0.0
        self.forces[rows] = 1.0
        cr = rows.cpu()
        cov = torch.zeros(len(rows), N, N, dtype=torch.float64)
        cov[:, :TANGENT, :TANGENT] = self.R[cr]
        cov[:, TANGENT:, TANGENT:] = torch.diag(self.cfg.prior_var())
        self.cov[cr] = cov
        self.nis[cr] = 0.0
        self.changed[cr] = False
        self.pinned[cr] = False

    def pin_current(self, rows: torch.Tensor, current: torch.Tensor) -> None:
        """The current of ``rows`` is known: ``current [B, 3]``, no doubt left about it."""
        self.current[rows] = current.to(self.current)
        cr = rows.cpu()
        cov = self.cov[cr]
        cov[:, CUR, :] = 0.0
        cov[:, :, CUR] = 0.0
        self.cov[cr] = cov
        self.pinned[cr] = True

    def rows(self, rows: torch.Tensor) -> tuple[State, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(state [B], current [B, 3], forces [B, 2], cov [B, 17, 17])`` of ``rows``."""
        return self.state[rows], self.current[rows], self.forces[rows], self.cov[rows.cpu()]

    def predict(self, rows: torch.Tensor, strokes: torch.Tensor, t0: float) -> tuple[State, torch.Tensor, int]:
        """The cycle from the believed start of ``rows`` with ``strokes: [B, K, 2]`` (starting at
        time ``t0``): ``(predicted end state [B], F [B, 17, 17], rollouts spent per agent)``."""
        model, T = self.model, self.sim.dt * self.sim.steps_per_cycle
        start, c, s, _ = self.rows(rows)
        B, runs, lifted = len(rows), self.cfg.runs, not self.cfg.lift_held
        opts = dict(dtype=model.dtype, device=model.device)
        h_r, h_w, h_c, h_s, h_l = STEPS
        eye = torch.eye(3, **opts)
        # runs per agent: NOMINAL, HEADING_RUNS, SPIN_RUNS, CURRENT_RUNS, SCALE_RUN, LIFT_RUN (where it is not held)
        d_state = torch.zeros(B, runs, TANGENT, **opts)
        d_state[:, HEADING_RUNS, ROTATION] = h_r * eye
        d_state[:, SPIN_RUNS, SPIN] = h_w * eye
        starts = perturb(model, State(*(t.repeat_interleave(runs, 0) for t in start.astuple())),
                         d_state.reshape(B * runs, TANGENT))
        cur = c[:, None].repeat(1, runs, 1)
        cur[:, CURRENT_RUNS] += h_c * eye
        sc = s[:, None].repeat(1, runs, 1)  # [B, runs, 2]
        sc[:, SCALE_RUN, 0] += h_s
        if lifted:
            sc[:, LIFT_RUN, 1] += h_l
        traj = rollout(model, self.water, strokes[:, None].to(**opts), starts,
                       Current.constant(cur.reshape(B * runs, 3)), sim=self.sim, t0=t0, step_fn=self.step_fn, record=False, force_scale=sc.reshape(B * runs, 2),
                       stroke_repeats=runs)
        end = traj.final()
        nominal = end[torch.arange(B, device=model.device) * runs + NOMINAL]
        diff = difference(model, end, State(*(t.repeat_interleave(runs, 0) for t in nominal.astuple())))
        diff = diff.view(B, runs, TANGENT).to(dtype=torch.float64, device="cpu")
        J_r, J_w = diff[:, HEADING_RUNS] / h_r, diff[:, SPIN_RUNS] / h_w  # [B, 3 columns, 12]
        J_c, J_s = diff[:, CURRENT_RUNS] / h_c, diff[:, SCALE_RUN:SCALE_RUN + 1] / h_s
        # a held lift factor moves nothing
        J_l = diff[:, LIFT_RUN:LIFT_RUN + 1] / h_l if lifted else torch.zeros_like(J_s)
        boost = torch.zeros(B, 3, TANGENT, dtype=torch.float64)  # d end / d u of a frame moving with u
        boost[:, :, POSITION] = T * torch.eye(3, dtype=torch.float64)
        boost[:, :, VELOCITY] = torch.eye(3, dtype=torch.float64)
        J_x = torch.zeros(B, 3, TANGENT, dtype=torch.float64)
        J_x[:, :, POSITION] = torch.eye(3, dtype=torch.float64)  # translation invariance
        J_v = boost - J_c  # Galilean invariance
        cols = torch.cat([J_x, J_r, J_v, J_w, J_c, J_s, J_l], 1)  # [B, 17 columns, 12]
        F = torch.eye(N, dtype=torch.float64).repeat(B, 1, 1)
        F[:, :TANGENT, :] = cols.transpose(1, 2)
        return nominal, F, runs

    def update(self, rows: torch.Tensor, predicted: State, F: torch.Tensor, seen: State) -> None:
        """Move the belief of ``rows`` to the new cycle start: the prediction ``predicted`` with
        Jacobian ``F`` (from :meth:`predict`) fused with the observed ``seen``. A row whose
        prediction diverged (a non-finite rollout) starts again from what it sees, keeping its
        current and scale with their covariance re-opened (``changed``)."""
        lost = ~(torch.isfinite(F).flatten(1).all(1) & torch.cat(predicted.astuple(), 1).isfinite().all(1).cpu())
        if bool(lost.any()):
            F = torch.where(lost[:, None, None], torch.eye(N, dtype=F.dtype), F)
            predicted = State(*(torch.where(lost.to(p.device)[:, None], q.to(p), p)
                                for p, q in zip(predicted.astuple(), seen.astuple())))
        _, c, s, cov = self.rows(rows)
        cr = rows.cpu()
        y = difference(self.model, seen, predicted).to(dtype=torch.float64, device="cpu")  # innovation [B, 12]
        R = self.R[cr]
        prior = torch.diag(self.cfg.prior_var())
        Ft = F.transpose(1, 2)
        P_pred = F @ cov @ Ft + self.Q
        delta, P_new, nis = _kalman(P_pred, y, R)
        changed = (nis > self.cfg.change_nis) | lost
        if bool(changed.any()):  # a sudden change: re-open the parameters, update again
            opened = cov.clone()
            opened[lost, :TANGENT, :TANGENT] = R[lost]
            # the parameters' block back to (at least) the priors, uncorrelated: a valid covariance
            var = torch.maximum(opened[:, TANGENT:, TANGENT:].diagonal(dim1=1, dim2=2), prior.diagonal())
            opened[:, TANGENT:, TANGENT:] = torch.diag_embed(var)
            opened[:, TANGENT:, :TANGENT] = 0.0
            opened[:, :TANGENT, TANGENT:] = 0.0
            pinned = self.pinned[cr]
            opened[pinned[:, None, None] & _current_block()] = 0.0  # a told current stays told
            d2, P2, _ = _kalman(F @ opened @ Ft + self.Q, y, R)
            delta = torch.where(changed[:, None], d2, delta)
            P_new = torch.where(changed[:, None, None], P2, P_new)
        new_state = perturb(self.model, predicted, delta[:, :TANGENT])
        for t, v in zip(self.state.astuple(), new_state.astuple()):
            t[rows] = v.to(t)
        self.current[rows] = c + delta[:, CUR].to(c)
        self.forces[rows] = (s + delta[:, SCALE:LIFT + 1].to(s)).clamp(*SCALE_RANGE)
        self.cov[cr] = P_new
        self.nis[cr] = nis
        self.changed[cr] = changed

    def std(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Standard deviations of the current ``[B, 3]``, the scale ``[B]`` and the lift factor
        ``[B]`` of ``rows``."""
        d = torch.diagonal(self.cov[rows.cpu()], dim1=1, dim2=2).clamp_min(0).sqrt().to(self.current.device)
        return d[:, CUR], d[:, SCALE], d[:, LIFT]

    def samples(self, rows: torch.Tensor, z: torch.Tensor) -> tuple[State, torch.Tensor, torch.Tensor]:
        """``1 + 2m`` draws per agent of ``rows`` from the belief: the mean, then ``m`` antithetic
        pairs ``mean +- L z`` (``L L^T = cov``) for ``z: [B, m, 17]`` standard normal numbers.
        -> ``(states [B*(1+2m)], currents [B*(1+2m), 3], forces [B*(1+2m), 2])`` (the force scale
        and the lift factor), rows grouped by agent."""
        state, c, s, cov = self.rows(rows)
        B, n = len(rows), 1 + 2 * z.shape[1]
        eig, vec = torch.linalg.eigh(cov)  # a square root that a singular covariance does not break
        L = vec * eig.clamp_min(0).sqrt()[:, None, :]
        d = (L[:, None] @ z.to(torch.float64)[..., None])[..., 0]  # [B, m, 17]
        d = torch.cat([torch.zeros(B, 1, N, dtype=torch.float64), d, -d], 1).to(c)  # [B, n, 17], on c's device
        rep = State(*(t.repeat_interleave(n, 0) for t in state.astuple()))
        states = perturb(self.model, rep, d[..., :TANGENT].reshape(B * n, TANGENT))
        currents = (c[:, None] + d[..., CUR]).reshape(B * n, 3)
        scales = (s[:, None] + d[..., SCALE:LIFT + 1]).clamp_min(DRAW_FLOOR).reshape(B * n, 2)
        return states, currents, scales


def _current_block() -> torch.Tensor:
    """``[17, 17]`` True on the current's rows and columns."""
    m = torch.zeros(N, N, dtype=torch.bool)
    m[CUR, :] = True
    m[:, CUR] = True
    return m


def _kalman(P: torch.Tensor, y: torch.Tensor, R: torch.Tensor):
    """One measurement update of the first 12 numbers: ``(delta [B, 17], P_new [B, 17, 17],
    nis [B])``, Joseph form."""
    H = torch.zeros(TANGENT, N, dtype=P.dtype)
    H[:, :TANGENT] = torch.eye(TANGENT, dtype=P.dtype)
    S = P[:, :TANGENT, :TANGENT] + R
    PHt = P[:, :, :TANGENT]
    K = torch.linalg.solve(S, PHt.transpose(1, 2)).transpose(1, 2)  # P H^T S^-1 (S symmetric)
    delta = (K @ y[..., None])[..., 0]
    nis = (y[:, None] @ torch.linalg.solve(S, y[..., None]))[:, 0, 0]
    IKH = torch.eye(N, dtype=P.dtype) - K @ H
    P_new = IKH @ P @ IKH.transpose(1, 2) + K @ R @ K.transpose(1, 2)
    return delta, 0.5 * (P_new + P_new.transpose(1, 2)), nis
