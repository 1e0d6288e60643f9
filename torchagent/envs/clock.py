"""The water of a batch whose agents are each at their own point of their own episode.

A rollout has one clock for its batch (its ``t0``); the envs of a vector environment reset at
different cycles, so each keeps its own episode time. :class:`EpisodeCurrent` is a
:class:`~torchagent.rollout.Current` that adds agent ``b``'s episode time ``starts[b]`` (s) to
every time it is asked about: a rollout run from ``t0 = 0`` gives agent ``b`` the water of its
schedule (and of the flow's scheduled parts) from ``starts[b]`` on. Agents of the same start
are evaluated together, as one :class:`Current` over ``starts[b] + t`` (the sum a swim's rollout
forms from its own ``t0``), so an env swims the numbers the swim loop would.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from torchagent.rollout import Current


@dataclass(frozen=True)
class EpisodeCurrent(Current):
    """``times: [S]``, ``velocities: [B, S, 3]`` or ``[1, S, 3]`` (shared), ``flow`` as a
    Current's; ``starts``: each agent's episode time at the rollout's time 0 (s), ``B`` floats."""

    starts: tuple[float, ...] = ()

    def plain_current(self, rows: list[int] | None = None) -> Current:
        """The Current of agents ``rows`` (all: None) without the clocks."""
        if rows is None or self.velocities.shape[0] == 1:
            return Current(self.times, self.velocities, self.flow)
        return Current(self.times, self.velocities[rows], self.flow)

    def _groups(self) -> dict[float, list[int]]:
        out: dict[float, list[int]] = {}
        for b, s in enumerate(self.starts):
            out.setdefault(s, []).append(b)
        return out

    def _per_start(self, t: torch.Tensor, fn) -> torch.Tensor:
        """``fn(current of a group, its times, its rows) -> [n or 1, T, C]`` gathered to ``[B, T, C]``."""
        groups = self._groups()
        if len(groups) == 1:
            (s, rows), = groups.items()
            return fn(self.plain_current(None), s + t, None)
        parts = {s: fn(self.plain_current(rows), s + t, rows) for s, rows in groups.items()}
        first = next(iter(parts.values()))
        out = torch.empty(len(self.starts), *first.shape[1:], dtype=first.dtype, device=first.device)
        for s, rows in groups.items():
            out[torch.tensor(rows, device=first.device)] = parts[s]
        return out

    def at(self, t: torch.Tensor) -> torch.Tensor:
        """``t: [T]`` (the rollout's times) -> ``[B, T, 3]`` (``[1, T, 3]`` where all agents share)."""
        return self._per_start(t, lambda c, tt, rows: c.at(tt))

    def nodes(self, t: torch.Tensor) -> torch.Tensor:
        return self._per_start(t, lambda c, tt, rows: c.nodes(tt))

    def velocity_at(self, points: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """The water at ``points: [B, T, 3]`` at the rollout's times ``t: [T]`` -> ``[B, T, 3]``."""
        return self._per_start(t, lambda c, tt, rows: c.velocity_at(points if rows is None else points[rows], tt))

    def select(self, idx) -> "EpisodeCurrent":
        rows = torch.arange(len(self.starts))[idx].tolist()
        rows = [rows] if isinstance(rows, int) else rows
        vel = self.velocities if self.velocities.shape[0] == 1 else self.velocities[rows]
        return EpisodeCurrent(self.times, vel, self.flow, tuple(self.starts[r] for r in rows))
