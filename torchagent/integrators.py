"""Fixed-step integrators for the state ``Y = [x, q, P, L]`` (MODEL.md section 3, eq. 3-5).

The paper names no integrator. Each one here takes the whole batch with one step size and
renormalises ``q`` after every step. ``heun`` (explicit trapezoid, second order) is the default:
it needs the element geometry only at whole steps, which the rollout computes once per step and
reuses. Orders are checked by ``tests/test_dynamics.py::test_integrator_order``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

State4 = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]
# f(node, y) -> dy/dt, node indexing the integrator's sample times inside the step
Derivative = Callable[[int, State4], State4]


def _axpy(y: State4, h: float, k: State4) -> State4:
    return tuple(a + h * b for a, b in zip(y, k))  # type: ignore[return-value]


def _euler(f: Derivative, y: State4, h: float) -> State4:
    return _axpy(y, h, f(0, y))


def _heun(f: Derivative, y: State4, h: float) -> State4:
    k1 = f(0, y)
    k2 = f(1, _axpy(y, h, k1))
    return tuple(a + (0.5 * h) * (b + c) for a, b, c in zip(y, k1, k2))  # type: ignore[return-value]


def _rk4(f: Derivative, y: State4, h: float) -> State4:
    k1 = f(0, y)
    k2 = f(1, _axpy(y, 0.5 * h, k1))
    k3 = f(1, _axpy(y, 0.5 * h, k2))
    k4 = f(2, _axpy(y, h, k3))
    return tuple(a + (h / 6.0) * (b + 2 * c + 2 * d + e) for a, b, c, d, e in zip(y, k1, k2, k3, k4))  # type: ignore


@dataclass(frozen=True)
class Integrator:
    name: str
    order: int
    nodes: tuple[float, ...]  # sample times inside a step, as fractions of it
    step: Callable[[Derivative, State4, float], State4]


INTEGRATORS: dict[str, Integrator] = {
    "euler": Integrator("euler", 1, (0.0,), _euler),
    "heun": Integrator("heun", 2, (0.0, 1.0), _heun),
    "rk4": Integrator("rk4", 4, (0.0, 0.5, 1.0), _rk4),
}


def get_integrator(name: str) -> Integrator:
    try:
        return INTEGRATORS[name]
    except KeyError:
        raise ValueError(f"unknown integrator {name!r}; choose one of {', '.join(INTEGRATORS)}") from None


def step_nodes(integrator: str) -> tuple[int, list[int]]:
    """``(D, offsets)``: node times are multiples of ``dt / D``; ``offsets`` (in those units) of
    the integrator's nodes after the first, then the step's end if it is not a node already."""
    nodes = get_integrator(integrator).nodes
    D = 2 if any(0 < f < 1 for f in nodes) else 1
    later = [round(f * D) for f in nodes[1:]]
    if not later or later[-1] != D:
        later.append(D)
    return D, later
