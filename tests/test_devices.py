"""Every tensor lives on the model's device (issue 10, item 6).

No GPU is lent here, so the bug class (a tensor made on the CPU by mistake, mixed with the
model's tensors on a GPU) is caught on PyTorch's ``meta`` device: shapes only, no data. Meta
alone is not enough: element-wise ops refuse a CPU operand there, but matmul and einsum accept
one silently. So the simulation runs under :class:`OnlyOn`, which fails on any torch call that
takes or makes a tensor on another device, naming the call.

What cannot run on meta, and is therefore not covered here: anything that reads values on the
host (``simulate``'s divergence check and run-file fields, the GA's roulette via
``torch.multinomial`` on the CPU generator, the planner's logging and stop tests), and the
torch.compile'd step.
"""
from __future__ import annotations

from dataclasses import replace

import pytest
import torch
from torch.overrides import TorchFunctionMode
from torch.utils._pytree import tree_flatten

from torchagent.config import load_scene
from torchagent.path import CubicPath
from torchagent.rollout import Current, rollout
from torchagent.scene import build_world

from .conftest import SCENES

META = torch.device("meta")


class OnlyOn(TorchFunctionMode):
    """Fail on any torch function or tensor method that takes or returns a tensor not on ``device``."""

    def __init__(self, device: torch.device):
        super().__init__()
        self.device = device

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        self._check(func, (args, kwargs), "takes")
        out = func(*args, **kwargs)
        self._check(func, out, "makes")
        return out

    def _check(self, func, tree, verb: str) -> None:
        for t in tree_flatten(tree)[0]:
            if isinstance(t, torch.Tensor) and t.device != self.device:
                name = getattr(func, "__qualname__", None) or getattr(func, "__name__", repr(func))
                raise AssertionError(f"{name} {verb} a tensor on {t.device}, not {self.device} (shape {list(t.shape)})")


@pytest.fixture(scope="module")
def meta_world():
    return build_world(load_scene(SCENES / "paper_sharp.yaml"), device="meta")


def _model_tensors(world):
    m, c = world.model, world.water.coefficients
    yield from (v for v in vars(m).values() if isinstance(v, torch.Tensor))
    yield from (c.cd0, c.cd_slope, c.cl0, c.cl_slope, world.current.times, world.current.velocities)


def test_the_world_is_built_on_the_model_device(meta_world):
    tensors = list(_model_tensors(meta_world))
    assert len(tensors) > 15
    assert all(t.device == META for t in tensors), [t.device for t in tensors]
    assert meta_world.path_tensor().device == META and meta_world.start(3).x.device == META


def test_only_on_catches_a_cpu_tensor_fed_to_a_matmul(meta_world):
    """The guard itself: meta lets ``cpu @ meta`` through, OnlyOn does not."""
    basis = meta_world.model.geom_basis
    (torch.zeros(2, basis.shape[0]) @ basis)  # no error on meta alone
    with pytest.raises(AssertionError, match="on cpu, not meta"), OnlyOn(META):
        torch.zeros(2, basis.shape[0]) @ basis


@pytest.mark.parametrize("integrator", ["euler", "heun", "rk4"])
def test_a_rollout_stays_on_the_model_device(meta_world, integrator):
    B, C, N = 3, 2, 4
    m = meta_world.model
    strokes = torch.full((B, C, m.n_groups, 2), 0.3, device=META)
    start = meta_world.start(B)
    with OnlyOn(META):
        traj = rollout(m, meta_world.water, strokes, start, meta_world.current,
                       sim=replace(meta_world.sim, steps_per_cycle=N, integrator=integrator), record_forces=True)
    T, E = C * N + 1, m.n_elements
    shapes = {k: tuple(getattr(traj, k).shape) for k in ("time", "x", "q", "P", "L", "phi", "current", "forces")}
    assert shapes == {"time": (T,), "x": (B, T, 3), "q": (B, T, 4), "P": (B, T, 3), "L": (B, T, 3),
                      "phi": (B, T, m.n_groups), "current": (B, T, 3), "forces": (B, T, E, 3)}
    assert traj.elements.shape == (B, T, E, 3) and traj.x.device == META


def test_a_current_schedule_and_an_unrecorded_rollout_stay_on_the_model_device(meta_world):
    B, m = 2, meta_world.model
    cur = Current(torch.zeros(3, device=META), torch.zeros(B, 3, 3, device=META))
    strokes = torch.full((B, 1, m.n_groups, 2), 0.3, device=META)
    with OnlyOn(META):
        traj = rollout(m, meta_world.water, strokes, meta_world.start(B), cur,
                       sim=replace(meta_world.sim, steps_per_cycle=4), t0=2.0, record=False)
    assert traj.x.shape == (B, 2, 3) and traj.current.shape == (B, 2, 3)


def test_closest_points_stay_on_the_model_device(meta_world):
    path = CubicPath(meta_world.path_tensor()[None].expand(4, 4, 3))
    x = torch.zeros(4, 3, device=META)
    with OnlyOn(META):
        cp = path.closest(x, torch.zeros(4, device=META), 0.5)
    assert cp.u.shape == (4,) and cp.point.shape == (4, 3) and cp.distance.device == META


def test_a_planner_cycle_search_step_stays_on_the_model_device(meta_world):
    """One ask/evaluate of a cycle search: the optimiser's candidates, the batched rollout from the
    scene's state and the penalty. (The optimiser's own tell reads values on the host.)"""
    from controllers.cycle import Windows, cycle_problem
    from controllers.search import cycle_evaluator, make_optimizer

    world, K = meta_world, meta_world.model.n_groups
    opt = make_optimizer(world.scene.optimizer, K, 1, torch.Generator().manual_seed(0), dtype=world.dtype,
                         device=world.device)
    genes = opt.ask()  # drawn on the CPU generator (reproducible), then moved
    assert genes.shape == (1, world.scene.optimizer.mgg.population, 2 * K) and genes.device == META
    path = CubicPath(world.path_tensor()[None])
    windows = Windows(torch.full((1,), 0.1, device=META), torch.full((1,), 0.3, device=META))
    with OnlyOn(META):
        start = world.start(1)
        problem = cycle_problem(path, start, torch.zeros(1, device=META), windows)
        evaluate = cycle_evaluator(world.model, world.water, replace(world.sim, steps_per_cycle=4), problem, start,
                                   world.current)
        penalty = evaluate(genes)
    assert penalty.shape == (1, world.scene.optimizer.mgg.population) and penalty.device == META


def test_planner_windows_are_made_on_the_model_device(meta_world):
    from controllers.cycle import Windows

    with OnlyOn(META):
        Windows.for_paths(CubicPath(meta_world.path_tensor()[None]), meta_world.model.body_length)


def test_a_rollout_moves_host_inputs_to_the_model_device(meta_world):
    """Strokes, start state and current given on the CPU (as a user writes them) are moved."""
    B, m = 2, meta_world.model
    strokes = torch.full((B, 1, m.n_groups, 2), 0.3, dtype=torch.float64)
    start = build_world(load_scene(SCENES / "paper_sharp.yaml")).start(B)
    cur = Current(torch.tensor([0.0, 1.0]), torch.zeros(1, 2, 3))
    traj = rollout(m, meta_world.water, strokes, start, cur, sim=replace(meta_world.sim, steps_per_cycle=4))
    assert traj.x.shape == (B, 5, 3) and traj.x.device == META
