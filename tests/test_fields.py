"""Water that varies in space (torchagent/field.py, flowconfig.py): the physics of each
field kind, the torch step against the C step in every kind, and every bad field value a one-line
error."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import yaml

from torchagent import quaternion as quat
from torchagent.config import ConfigError, load_scene
from torchagent.field import Turbulence
from torchagent.flowconfig import TurbulenceConfig, fold_uniform, read_field
from torchagent.rollout import Current, SimParams, State, make_step, rollout, start_state
from torchagent.scene import build_world, make_current

from .cli_helpers import _run, _scene_with
from .conftest import SCENES, random_strokes, strokes_const

F64 = torch.float64
QUICK = SimParams(dt=0.05, steps_per_cycle=10)  # short cycles: these tests compare steps, not swims
VORTEX = {"field": "vortex", "center": [0.1, -0.2, 0.05], "axis": [0.3, -0.2, 1.0], "circulation": 0.3,
          "core_radius": 0.35}
JET = {"field": "jet", "origin": [-0.2, 0.1, 0.0], "direction": [1.0, 0.4, -0.2], "speed": 0.15, "width": 0.5}
SHEAR = {"field": "shear", "velocity": [0.02, -0.01, 0.0],
         "gradient": [[0.05, 0.12, -0.03], [0.02, -0.08, 0.04], [-0.06, 0.01, 0.03]]}


def _flow_current(raw: dict, dtype=F64, base=(0.0, 0.0, 0.0)) -> Current:
    """The shared current a scene with ``water.current: raw`` (a field mapping) gets."""
    vel, flow = fold_uniform(read_field(raw, "test.yaml", "water.current"))
    return make_current((0.0,), (tuple(np.asarray(base) + vel),), dtype=dtype, flow=flow)


def _sum_raw() -> dict:
    """A sum of every analytic kind, one scheduled, a scheduled uniform part, and turbulence."""
    return {"field": "sum", "turbulence": {"intensity": 0.02, "timescale": 0.4, "seed": 5},
            "parts": [VORTEX, dict(JET, schedule=[{"t": 0.0, "scale": 0.2}, {"t": 0.6, "scale": 1.5}]), SHEAR,
                      {"field": "uniform", "velocity": [0.0, 0.03, 0.01],
                       "schedule": [{"t": 0.2, "scale": 1.0}, {"t": 0.8, "scale": -1.0}]}]}


def _grid_file(tmp_path, name="flow.npz") -> str:
    """A grid of a velocity that is not linear, smaller than the agents' reach (so some elements
    lie outside it and are clamped)."""
    origin, spacing, shape = np.array([-0.7, -0.6, -0.5]), np.array([0.25, 0.2, 0.3]), (7, 6, 5)
    ii = [origin[a] + spacing[a] * np.arange(shape[a]) for a in range(3)]
    X, Y, Z = np.meshgrid(*ii, indexing="ij")
    vel = np.stack([0.1 * np.sin(3 * Y) + 0.02 * Z, 0.08 * np.cos(2 * X + Z), 0.05 * X * Y], -1)
    path = tmp_path / name
    np.savez(path, origin=origin, spacing=spacing, velocity=vel)
    return str(path)


def _kinds(tmp_path) -> dict:
    return {"shear": SHEAR, "vortex": VORTEX, "jet": JET,
            "grid": {"field": "grid", "file": _grid_file(tmp_path)}, "sum": _sum_raw()}


def _case(model, batch: int, seed: int):
    """Random strokes, start poses near the fields' features and a per-agent plain current."""
    gen = torch.Generator().manual_seed(seed)
    s = random_strokes(gen, batch, 1, model.n_groups).to(model.dtype)
    direction = torch.nn.functional.normalize(torch.randn(batch, 3, generator=gen, dtype=F64), dim=1)
    start = start_state(model, 0.3 * torch.randn(batch, 3, generator=gen, dtype=F64), direction)
    return s, start


def _close(a, b, tol: float) -> None:
    for k in ("x", "q", "P", "L"):
        x, y = getattr(a, k), getattr(b, k)
        scale = max(1.0, float(y.abs().max()))
        err = float((x.to(F64) - y.to(F64)).abs().max())
        assert err <= tol * scale, (k, err)


# --------------------------------------------------------------------------- the C step is the torch step


@pytest.mark.parametrize("integrator", ["euler", "heun", "rk4"])
@pytest.mark.parametrize("kind", ["shear", "vortex", "jet", "grid", "sum"])
def test_the_c_step_is_the_torch_step_in_every_field(world64, tmp_path, kind, integrator):
    """In float64 to 1e-12, whole, in chunks, and on several threads (the same bits on any number:
    12 agents are three parts of at least native.MIN_PER_THREAD)."""
    m, w = world64.model, world64.water
    sim = replace(QUICK, integrator=integrator)
    cur = _flow_current(_kinds(tmp_path)[kind])
    s, start = _case(m, 12, 11)
    eager = rollout(m, w, s, start, cur, sim=sim)
    step = make_step(m, w, integrator, sim.dt, backend="native")
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        c = rollout(m, w, s, start, cur, sim=sim, step_fn=step)
        torch.set_num_threads(3)
        c3 = rollout(m, w, s, start, cur, sim=sim, step_fn=step)
        chunked = rollout(m, w, s, start, cur, sim=sim, step_fn=step, chunk=8)  # 8 agents on 2 threads, then 4
    finally:
        torch.set_num_threads(threads)
    _close(c, eager, 1e-12)
    _close(chunked, eager, 1e-12)
    assert all(torch.equal(getattr(c, k), getattr(c3, k)) for k in ("x", "q", "P", "L", "current"))
    # the field really acts: the same swim in the field's plain part alone goes elsewhere
    still = rollout(m, w, s, start, cur.plain(), sim=sim, step_fn=step)
    assert float((still.x - eager.x).abs().max()) > 1e-4


def test_the_c_step_follows_the_torch_step_in_float32_in_a_field(straight_scene, tmp_path):
    world = build_world(straight_scene, dtype="float32")
    m, w = world.model, world.water
    for raw in (_sum_raw(), {"field": "grid", "file": _grid_file(tmp_path)}):
        cur = _flow_current(raw, dtype=torch.float32)
        s, start = _case(m, 4, 2)
        eager = rollout(m, w, s, start, cur, sim=QUICK, record=False).final()
        c = rollout(m, w, s, start, cur, sim=QUICK, record=False,
                    step_fn=make_step(m, w, "heun", QUICK.dt, backend="native")).final()
        np.testing.assert_allclose(c.x.numpy(), eager.x.numpy(), atol=2e-6)
        np.testing.assert_allclose(c.P.numpy(), eager.P.numpy(), atol=2e-5 * float(eager.P.abs().max()))


def test_the_compiled_step_in_a_field_is_the_eager_step(world64, monkeypatch):
    """The compiled step takes the field as an argument that torch.compile traces. Traced here with
    the aot_eager backend (the graph dynamo captures, run without inductor's code generation,
    which the uniform-water compiled tests exercise and which took 78 s cold for this case)."""
    from torchagent import backends

    monkeypatch.setattr(backends, "_compile", lambda fn: torch.compile(fn, backend="aot_eager"))
    m, w = world64.model, world64.water
    cur = _flow_current(VORTEX)  # one part, one Euler step a call: the least there is to compile
    s, start = _case(m, 2, 4)
    sim = replace(QUICK, steps_per_cycle=4, integrator="euler")
    eager = rollout(m, w, s, start, cur, sim=sim, record=False)
    step = make_step(m, w, "euler", sim.dt, backend="compiled", unroll=1)
    got = rollout(m, w, s, start, cur, sim=sim, step_fn=step, record=False)
    if step.failures:
        pytest.skip(f"torch.compile is not available here: {step.failures[0]}")
    _close(got, eager, 1e-9)


def test_a_lift_factor_in_a_field_is_the_same_in_every_step(world64, monkeypatch):
    """A ``[B, 2]`` force scale (the belief's force scale and lift factor) in a field: the C step
    and the compiled step (aot_eager, as above) equal the eager step, and the lift factor acts."""
    from torchagent import backends

    monkeypatch.setattr(backends, "_compile", lambda fn: torch.compile(fn, backend="aot_eager"))
    m, w = world64.model, world64.water
    cur = _flow_current(VORTEX)
    s, start = _case(m, 2, 6)
    sim = replace(QUICK, steps_per_cycle=4, integrator="euler")
    scale = torch.tensor([[1.1, 0.7], [0.9, 1.3]], dtype=F64)
    eager = rollout(m, w, s, start, cur, sim=sim, record=False, force_scale=scale)
    native = rollout(m, w, s, start, cur, sim=sim, record=False, force_scale=scale,
                     step_fn=make_step(m, w, "euler", sim.dt, backend="native"))
    _close(native, eager, 1e-12)
    step = make_step(m, w, "euler", sim.dt, backend="compiled", unroll=1)
    compiled = rollout(m, w, s, start, cur, sim=sim, step_fn=step, record=False, force_scale=scale)
    if not step.failures:
        _close(compiled, eager, 1e-9)
    plain = rollout(m, w, s, start, cur, sim=sim, record=False, force_scale=scale[:, 0])
    assert float((plain.x - eager.x).abs().max()) > 1e-7


# --------------------------------------------------------------------------- uniform water, symmetries


def _vector_and_field_worlds(u: list[float]):
    vec = load_scene(SCENES / "straight.yaml", [f"water.current={u}"])
    fld = load_scene(SCENES / "straight.yaml", [f"water.current={{field: uniform, velocity: {u}}}"])
    return build_world(vec, dtype="float64"), build_world(fld, dtype="float64"), vec, fld


@pytest.mark.parametrize("backend", ["eager", "native"])
def test_a_uniform_field_is_todays_current_bit_for_bit(backend):
    u = [0.031, -0.017, 0.012]
    wv, wf, vec, fld = _vector_and_field_worlds(u)
    assert fld.water.current == vec.water.current and wf.current.flow is None
    m = wv.model
    s, start = _case(m, 3, 6)
    step = make_step(m, wv.water, "heun", QUICK.dt, backend=backend)
    a = rollout(m, wv.water, s, start, wv.current, sim=QUICK, step_fn=step)
    b = rollout(m, wf.water, s, start, wf.current, sim=QUICK, step_fn=step)
    assert all(torch.equal(getattr(a, k), getattr(b, k)) for k in ("x", "q", "P", "L", "current"))


@pytest.mark.parametrize("backend", ["eager", "native"])
def test_a_shear_without_gradient_is_the_uniform_current(world64, backend):
    """The field's path (the water at every element) in water the same everywhere is the uniform
    path's physics: v0 - v turned into the body frame either way."""
    m, w = world64.model, world64.water
    u = [0.04, 0.02, -0.03]
    field = _flow_current({"field": "shear", "velocity": u, "gradient": [[0, 0, 0]] * 3})
    assert field.field is not None
    s, start = _case(m, 3, 7)
    step = make_step(m, w, "rk4", QUICK.dt, backend=backend)
    sim = replace(QUICK, integrator="rk4")
    a = rollout(m, w, s, start, Current.constant(torch.tensor(u, dtype=F64)), sim=sim, step_fn=step)
    b = rollout(m, w, s, start, field, sim=sim, step_fn=step)
    _close(b, a, 1e-13)


@pytest.mark.parametrize("backend", ["eager", "native"])
@pytest.mark.parametrize("how", ["vector", "field"])
def test_galilean_invariance_in_a_uniform_current(world64, backend, how):
    """A body started with the water's velocity u swims as in still water, carried by u t."""
    m, w = world64.model, world64.water
    u = torch.tensor([0.05, -0.03, 0.02], dtype=F64)
    cur = (Current.constant(u) if how == "vector" else
           _flow_current({"field": "shear", "velocity": u.tolist(), "gradient": [[0, 0, 0]] * 3}))
    s, start = _case(m, 3, 8)
    moving = State(start.x, start.q, start.P + m.mass * u, start.L)
    step = make_step(m, w, "heun", QUICK.dt, backend=backend)
    still = rollout(m, w, s, start, Current.constant(torch.zeros(3, dtype=F64)), sim=QUICK, step_fn=step)
    carried = rollout(m, w, s, moving, cur, sim=QUICK, step_fn=step)
    t = (carried.time - carried.time[0])[None, :, None]
    np.testing.assert_allclose(carried.x.numpy(), (still.x + u * t).numpy(), rtol=0, atol=1e-10)
    np.testing.assert_allclose(carried.q.numpy(), still.q.numpy(), rtol=0, atol=1e-10)
    np.testing.assert_allclose(carried.P.numpy(), (still.P + m.mass * u).numpy(), rtol=0, atol=1e-9)
    np.testing.assert_allclose(carried.L.numpy(), still.L.numpy(), rtol=0, atol=1e-9)
    assert float(still.P.abs().max()) > 0.1  # they really swam


def _rotated_field(R: np.ndarray) -> dict:
    G = np.asarray(SHEAR["gradient"])
    return {"field": "sum", "parts": [
        dict(VORTEX, center=(R @ VORTEX["center"]).tolist(), axis=(R @ VORTEX["axis"]).tolist()),
        dict(JET, origin=(R @ JET["origin"]).tolist(), direction=(R @ JET["direction"]).tolist()),
        dict(SHEAR, velocity=(R @ SHEAR["velocity"]).tolist(), gradient=(R @ G @ R.T).tolist())]}


@pytest.mark.parametrize("backend", ["eager", "native"])
def test_a_rotated_scene_in_a_rotated_field_swims_the_rotated_trajectory(world64, backend):
    m, w = world64.model, world64.water
    qr = quat.normalize(torch.tensor([0.7, -0.3, 0.5, 0.4], dtype=F64))
    R = quat.to_matrix(qr)
    base = torch.tensor([0.01, 0.02, -0.015], dtype=F64)
    s, start = _case(m, 3, 9)
    turned = State(start.x @ R.T, quat.multiply(qr.expand(3, 4), start.q), start.P @ R.T, start.L @ R.T)
    step = make_step(m, w, "heun", QUICK.dt, backend=backend)
    a = rollout(m, w, s, start, _flow_current(_rotated_field(np.eye(3)), base=base.numpy()), sim=QUICK, step_fn=step)
    b = rollout(m, w, s, turned, _flow_current(_rotated_field(R.numpy()), base=(R @ base).numpy()), sim=QUICK,
                step_fn=step)
    np.testing.assert_allclose(b.x.numpy(), (a.x @ R.T).numpy(), rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.P.numpy(), (a.P @ R.T).numpy(), rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.L.numpy(), (a.L @ R.T).numpy(), rtol=0, atol=1e-10)
    q_turned = quat.multiply(qr.expand(*a.q.shape[:2], 4), a.q)
    sign = torch.sign((q_turned * b.q).sum(-1, keepdim=True))  # q and -q are one rotation
    np.testing.assert_allclose(b.q.numpy(), (sign * q_turned).numpy(), rtol=0, atol=1e-10)
    np.testing.assert_allclose(b.current.numpy(), (a.current @ R.T).numpy(), rtol=0, atol=1e-10)
    assert float((a.x[:, -1] - a.x[:, 0]).abs().max()) > 1e-3


# --------------------------------------------------------------------------- the analytic fields


def _field(raw: dict):
    return _flow_current(raw).field


def _divergence(field, points: torch.Tensor, h: float = 1e-5) -> tuple[torch.Tensor, torch.Tensor]:
    """Central differences at ``points: [N, 3]``: ``(div [N], jacobian [N, 3, 3])``."""
    w = torch.ones(1, field.n_parts, dtype=F64)
    J = torch.empty(points.shape[0], 3, 3, dtype=F64)
    for j in range(3):
        e = torch.zeros(3, dtype=F64)
        e[j] = h
        hi = field.velocity((points + e).T[None], w)[0].T
        lo = field.velocity((points - e).T[None], w)[0].T
        J[:, :, j] = (hi - lo) / (2 * h)
    return J.diagonal(dim1=1, dim2=2).sum(-1), J


@pytest.mark.parametrize("kind", ["shear", "vortex", "jet", "sum"])
def test_the_analytic_fields_are_divergence_free(kind):
    raw = {"shear": SHEAR, "vortex": VORTEX, "jet": JET, "sum": {"field": "sum", "parts": [SHEAR, VORTEX, JET]}}[kind]
    points = 0.6 * torch.randn(200, 3, generator=torch.Generator().manual_seed(1), dtype=F64)
    div, J = _divergence(_field(raw), points)
    assert float(J.abs().max()) > 0.05  # the field does vary
    assert float(div.abs().max()) < 1e-8 * float(J.abs().max())


def test_a_grid_of_a_linear_field_is_divergence_free_inside():
    tmp = {"field": "shear", "velocity": SHEAR["velocity"], "gradient": SHEAR["gradient"]}
    v0, G = np.asarray(tmp["velocity"]), np.asarray(tmp["gradient"])
    origin, spacing, shape = np.array([-1.0, -0.8, -0.9]), np.array([0.4, 0.3, 0.45]), (6, 7, 5)
    X, Y, Z = np.meshgrid(*[origin[a] + spacing[a] * np.arange(shape[a]) for a in range(3)], indexing="ij")
    vel = v0 + np.stack([X, Y, Z], -1) @ G.T
    field = _grid_field(origin, spacing, vel)
    hi = origin + spacing * (np.asarray(shape) - 1)
    gen = np.random.default_rng(3)
    points = torch.tensor(origin + 0.05 + (hi - origin - 0.1) * gen.random((100, 3)), dtype=F64)
    div, J = _divergence(field, points)
    assert float(div.abs().max()) < 1e-8
    np.testing.assert_allclose(J.numpy(), np.broadcast_to(G, J.shape), atol=1e-8)


def _grid_field(origin, spacing, vel, tmp=None):
    from torchagent.field import make_flow
    from torchagent.flowconfig import FlowConfig, GridValues, PartConfig
    numbers = tuple(np.concatenate([origin, spacing, np.asarray(vel.shape[:3], float)]).tolist())
    part = PartConfig("grid", numbers, (), GridValues("memory", vel))
    return make_flow(FlowConfig((part,)), dtype=F64, device="cpu").field


def test_trilinear_interpolation_reproduces_a_linear_field_and_clamps_outside():
    v0, G = np.array([0.1, -0.2, 0.05]), np.array([[0.3, -0.1, 0.2], [0.4, 0.1, -0.3], [-0.2, 0.5, 0.7]])
    origin, spacing, shape = np.array([0.5, -1.0, 2.0]), np.array([0.1, 0.25, 0.2]), (4, 3, 6)
    X, Y, Z = np.meshgrid(*[origin[a] + spacing[a] * np.arange(shape[a]) for a in range(3)], indexing="ij")
    field = _grid_field(origin, spacing, v0 + np.stack([X, Y, Z], -1) @ G.T)
    hi = origin + spacing * (np.asarray(shape) - 1)
    gen = np.random.default_rng(4)
    inside = origin + (hi - origin) * gen.random((300, 3))
    inside[:3] = [origin, hi, [hi[0], origin[1], hi[2]]]  # corners: the last cell's far faces
    w = torch.ones(1, 1, dtype=F64)
    got = field.velocity(torch.tensor(inside).T[None], w)[0].T.numpy()
    np.testing.assert_allclose(got, v0 + inside @ G.T, rtol=0, atol=1e-13)
    outside = origin + (hi - origin) * (3 * gen.random((100, 3)) - 1)
    got = field.velocity(torch.tensor(outside).T[None], w)[0].T.numpy()
    nearest = np.clip(outside, origin, hi)  # the value at the nearest point of the grid's box
    np.testing.assert_allclose(got, v0 + nearest @ G.T, rtol=0, atol=1e-13)


def test_a_vti_grid_is_read_on_the_points_pyvista_places(tmp_path):
    """A .vti file's array runs x fastest: read with pyvista's own point coordinates, a linear
    field must come out as that field, and as the same grid given as an .npz."""
    pv = pytest.importorskip("pyvista")
    G, v0 = np.asarray(SHEAR["gradient"]), np.asarray(SHEAR["velocity"])
    mesh = pv.ImageData(dimensions=(5, 4, 3), spacing=(0.3, 0.2, 0.4), origin=(-0.5, 0.1, -0.3))
    mesh.point_data["velocity"] = v0 + np.asarray(mesh.points) @ G.T
    mesh.point_data["pressure"] = np.arange(mesh.n_points, dtype=float)
    mesh.save(tmp_path / "flow.vti")
    field = _field({"field": "grid", "file": str(tmp_path / "flow.vti")})
    pts = np.asarray(mesh.points)[::3] * 0.97 + 0.01  # inside, between the points
    got = field.velocity(torch.tensor(pts).T[None], torch.ones(1, 1, dtype=F64))[0].T.numpy()
    np.testing.assert_allclose(got, v0 + pts @ G.T, rtol=0, atol=1e-12)


def _circle(center, axis, radius: float, n: int = 4000, shift: float = 0.0):
    """Points on a circle about ``axis`` (unit) and the tangent step dl, right-handed about it."""
    a = np.asarray(axis) / np.linalg.norm(axis)
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    th = 2 * np.pi * np.arange(n) / n
    pts = np.asarray(center) + shift * a + radius * (np.cos(th)[:, None] * e1 + np.sin(th)[:, None] * e2)
    dl = radius * (-np.sin(th)[:, None] * e1 + np.cos(th)[:, None] * e2) * (2 * np.pi / n)
    return pts, dl


def test_a_lamb_oseen_vortex_has_its_circulation():
    field = _field(VORTEX)
    gamma, rc = VORTEX["circulation"], VORTEX["core_radius"]
    w = torch.ones(1, 1, dtype=F64)
    for radius, shift in ((0.1 * rc, 0.0), (rc, 0.7), (2.0 * rc, -0.3), (30 * rc, 1.1)):
        pts, dl = _circle(VORTEX["center"], VORTEX["axis"], radius, shift=shift)
        v = field.velocity(torch.tensor(pts).T[None], w)[0].T.numpy()
        want = gamma * (1 - math.exp(-radius ** 2 / rc ** 2))  # at 30 r_c: gamma itself
        assert abs((v * dl).sum() - want) < 1e-10 * abs(gamma), radius
        speed = np.linalg.norm(v, axis=1)  # azimuthal: all of it along the circle
        np.testing.assert_allclose(speed, want / (2 * np.pi * radius), rtol=1e-10)
    on_axis = field.velocity(torch.tensor([VORTEX["center"]], dtype=F64).T[None], w)
    assert torch.count_nonzero(on_axis) == 0


# --------------------------------------------------------------------------- a body in a field


def test_a_passive_body_drifts_along_a_jet_not_across_it(world64):
    """Still strokes, released at rest: a body whose axis lies along the jet's is carried down it and
    stays on its axis; one released five widths beside the jet barely moves. (Across the jet the
    bell's lift would push it along its own axis: a body facing the jet sideways drifts off the
    line, in its axis's direction alone, not toward either side of the bell.)"""
    m, w = world64.model, world64.water
    d = np.array([1.0, 0.0, 0.0])
    jet = {"field": "jet", "origin": [0.0, 0.0, 0.0], "direction": d.tolist(), "speed": 0.2, "width": 0.6}
    cur = _flow_current(jet)
    start = start_state(m, torch.tensor([[0.0, 0.0, 0.0], [0.0, 3.0, 0.0], [0.0, 0.0, 0.0]], dtype=F64),
                        torch.tensor(np.array([d, d, [0.0, 0.0, 1.0]]), dtype=F64))
    tr = rollout(m, w, strokes_const(3, 2, m.n_groups, 0.0, 0.5), start, cur,
                 step_fn=make_step(m, w, "heun", SimParams().dt, backend="native"))
    moved = (tr.x[:, -1] - tr.x[:, 0]).numpy()
    along = moved[0] @ d
    assert along > 0.05  # carried a good way downstream
    assert np.linalg.norm(moved[0] - along * d) < 1e-9 * along  # on the axis: not beside it
    assert np.linalg.norm(moved[1]) < 1e-3 * along  # five widths beside: barely moves
    assert moved[2] @ d > 0.05 and abs(moved[2][1]) < 1e-9 * along  # sideways: downstream, no side drift


def test_the_current_of_a_trajectory_in_a_field_is_the_water_at_its_centre(world64):
    m, w = world64.model, world64.water
    cur = _flow_current(_sum_raw(), base=(0.01, 0.0, -0.02))
    s, start = _case(m, 3, 12)
    step = make_step(m, w, "heun", QUICK.dt, backend="native")
    tr = rollout(m, w, s, start, cur, sim=QUICK, step_fn=step)
    np.testing.assert_allclose(tr.current.numpy(), cur.velocity_at(tr.x, tr.time).numpy(), rtol=0, atol=1e-15)
    assert float((tr.current - cur.at(tr.time)).norm(dim=-1).min()) > 1e-4  # the field's part is in it
    short = rollout(m, w, s, start, cur, sim=QUICK, step_fn=step, record=False)
    np.testing.assert_allclose(short.current.numpy(), tr.current[:, [0, -1]].numpy(), rtol=0, atol=1e-15)


# --------------------------------------------------------------------------- turbulence


def test_turbulence_has_its_variance_and_correlation_time():
    sigma, tau = 0.03, 0.4
    turb = Turbulence(TurbulenceConfig(sigma, tau, 17))
    span = 6000 * tau
    h = tau / 8  # every other sample of the process
    u = turb.at(torch.arange(0.0, span, h, dtype=F64)).numpy()  # [n, 3]
    tol = 5 * math.sqrt(2 * tau / span)  # five standard deviations of the estimates over this span
    var = u.var(0)
    assert np.all(np.abs(var / sigma ** 2 - 1) < tol), var / sigma ** 2
    assert abs(u.mean()) < 5 * sigma * math.sqrt(2 * tau / span / 3)
    for lag, want in ((tau / 2, math.exp(-0.5)), (tau, math.exp(-1.0)), (3 * tau, math.exp(-3.0))):
        k = int(round(lag / h))
        corr = (u[:-k] * u[k:]).mean(0) / var
        assert np.all(np.abs(corr - want) < tol), (lag, corr, want)


def test_turbulence_is_a_function_of_time_and_its_seed():
    cfg = TurbulenceConfig(0.05, 0.3, 4)
    t = torch.linspace(0.0, 400.0, 5001, dtype=F64)
    whole = Turbulence(cfg).at(t)
    assert torch.equal(Turbulence(cfg).at(t), whole)  # the same seed: the same water
    late_first = Turbulence(cfg)
    late_first.at(t[-10:])
    assert torch.equal(late_first.at(t[:50]), whole[:50])
    perm = torch.randperm(t.numel(), generator=torch.Generator().manual_seed(0))
    assert torch.equal(Turbulence(cfg).at(t[perm]), whole[perm])
    piece = Turbulence(cfg)
    parts = torch.cat([piece.at(t[i:i + 700]) for i in range(0, t.numel(), 700)])
    assert torch.equal(parts, whole)
    other = Turbulence(replace(cfg, seed=5)).at(t)
    assert float((other - whole).abs().mean()) > 0.02
    assert float(whole.abs().max()) > 0


def test_a_scenes_turbulence_is_in_its_current():
    sc = load_scene(SCENES / "straight.yaml", ["water.current={field: uniform, velocity: [0.1, 0, 0], "
                                               "turbulence: {intensity: 0.02, timescale: 0.5, seed: 3}}"])
    cur = build_world(sc, dtype="float64").current
    t = torch.linspace(0.0, 50.0, 2001, dtype=F64)
    want = 0.1 * torch.tensor([1.0, 0.0, 0.0], dtype=F64) + Turbulence(TurbulenceConfig(0.02, 0.5, 3)).at(t)
    np.testing.assert_allclose(cur.at(t)[0].numpy(), want.numpy(), rtol=0, atol=1e-15)


# --------------------------------------------------------------------------- bad values


def _vti_scalar_only(tmp_path) -> str:
    pv = pytest.importorskip("pyvista")
    mesh = pv.ImageData(dimensions=(3, 3, 3))
    mesh.point_data["pressure"] = np.zeros(mesh.n_points)
    path = tmp_path / "scalar.vti"
    mesh.save(path)
    return str(path)


def _npz(tmp_path, name, **arrays) -> str:
    path = tmp_path / name
    np.savez(path, **arrays)
    return str(path)


GRID_OK = dict(origin=np.zeros(3), spacing=np.ones(3))
BAD = [
    (lambda p: {"field": "grid", "file": str(p / "nowhere.npz")}, "no such file"),
    (lambda p: {"field": "grid", "file": _npz(p, "novel.npz", **GRID_OK)}, "no velocity array"),
    (lambda p: {"field": "grid", "file": str((p / "flow.txt").write_text("1 2 3") and p / "flow.txt")},
     "must be .vti (VTK image data) or .npz"),
    (lambda p: {"field": "grid", "file": str((p / "flow.npz").write_text("1 2 3") and p / "flow.npz")},
     "not an .npz grid"),
    (lambda p: {"field": "grid", "file": _vti_scalar_only(p)}, "has no vector point array"),
    (lambda p: {"field": "grid", "file": _npz(p, "nan.npz", velocity=np.full((2, 2, 2, 3), np.nan), **GRID_OK)},
     "non-finite velocities"),
    (lambda p: {"field": "grid", "file": _npz(p, "flat.npz", velocity=np.zeros((2, 1, 2, 3)), **GRID_OK)},
     "at least 2 points along every axis"),
    (lambda p: {"field": "grid", "file": _npz(p, "scal.npz", velocity=np.zeros((2, 2, 2)), **GRID_OK)},
     "not a vector grid"),
    (lambda p: {"field": "grid", "file": _npz(p, "neg.npz", velocity=np.zeros((2, 2, 2, 3)), origin=np.zeros(3),
                                              spacing=np.array([1.0, 0.0, 1.0]))}, "spacing must be positive"),
    (lambda p: {"field": "shear", "gradient": [[0.1, 0, 0], [0, 0.1, 0], [0, 0, 0]]}, "gradient: must have trace 0"),
    (lambda p: dict(VORTEX, core_radius=0), "core_radius: must be >= 1e-06"),
    (lambda p: dict(VORTEX, core_radius=-0.1), "core_radius: must be >= 1e-06"),
    (lambda p: dict(VORTEX, axis=[0, 0, 0]), "axis: must not be zero"),
    (lambda p: dict(JET, direction=[0, 0, 0]), "direction: must not be zero"),
    (lambda p: dict(JET, width=0), "width: must be >= 1e-06"),
    (lambda p: {"field": "tornado"}, "field: must be one of"),
    (lambda p: {"velocity": [0, 0, 0]}, "field: is required"),
    (lambda p: dict(VORTEX, radius=1.0), "radius: unknown key"),
    (lambda p: {"field": "sum", "parts": []}, "parts: must be a non-empty list"),
    (lambda p: {"field": "sum", "parts": [JET, dict(VORTEX, core_radius=0)]},
     "water.current.parts[1].core_radius: must be >= 1e-06"),
    (lambda p: dict(JET, schedule=[{"t": 1.0, "scale": 1.0}, {"t": 1.0, "scale": 2.0}]), "times must increase"),
    (lambda p: dict(JET, schedule=[{"t": 1.0, "scale": 1.0}, {"t": 0.5, "scale": 2.0}]), "times must increase"),
    (lambda p: dict(JET, turbulence={"intensity": -0.1, "timescale": 1.0}), "turbulence.intensity: must be >= 0"),
    (lambda p: dict(JET, turbulence={"intensity": 0.1, "timescale": 0.0}), "turbulence.timescale: must be >= 0.01"),
    (lambda p: dict(VORTEX, core_radius=1e-200), "core_radius: must be >= 1e-06"),  # 1 / r^2 would overflow
    (lambda p: dict(JET, turbulence={"intensity": 0.1, "timescale": 1e-9}), "turbulence.timescale: must be >= 0.01"),
    (lambda p: dict(JET, turbulence={"intensity": 0.1, "timescale": 1.0, "seed": -1}), "turbulence.seed"),
    (lambda p: dict(JET, turbulence={"intensity": 0.1, "timescale": 1.0, "seed": 1.5}), "turbulence.seed"),
    (lambda p: dict(JET, turbulence={"intensity": float("nan"), "timescale": 1.0}), "turbulence.intensity"),
    (lambda p: dict(JET, turbulence={"intensity": 0.1, "timescale": 1.0, "sed": 1}), "turbulence.sed: unknown key"),
]


@pytest.mark.parametrize("make,message", BAD, ids=[m for _, m in BAD])
def test_every_bad_field_value_is_one_line(tmp_path, capsys, make, message):
    value = yaml.safe_dump(make(tmp_path), default_flow_style=True, width=10 ** 6).strip()
    code, _, err = _run(["plan", SCENES / "straight.yaml", "-o", tmp_path / "r.npz", "--set",
                         f"water.current={value}"], capsys)
    assert code == 2, err
    assert message in err and "straight.yaml" in err and "water.current" in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "r.npz").exists()


def test_a_grid_file_is_read_relative_to_its_scene(tmp_path, monkeypatch):
    sub = tmp_path / "scenes"
    sub.mkdir()
    _grid_file(sub)
    scene = _scene_with(sub, water__current={"field": "grid", "file": "flow.npz"})
    monkeypatch.chdir(tmp_path)  # not the scene's folder
    part = load_scene(scene).water.current.flow.parts[0]
    assert part.kind == "grid" and part.grid.values.shape == (7, 6, 5, 3)


def test_scenes_in_different_fields_are_not_swum_in_one_batch(tmp_path, capsys):
    a = _scene_with(tmp_path, water__current=VORTEX).rename(tmp_path / "a.yaml")
    b = _scene_with(tmp_path, water__current=dict(VORTEX, circulation=0.2)).rename(tmp_path / "b.yaml")
    code, _, err = _run(["plan", a, b, "-q", "-o", tmp_path / "out"], capsys)
    assert code == 2, err
    assert "water.current.field" in err and str(a) in err and str(b) in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err

    from controllers.swim import check_together
    worlds = [build_world(load_scene(p), dtype="float64") for p in (a, b)]
    with pytest.raises(ConfigError, match="water.current.field"):
        check_together(worlds)
    check_together([worlds[0], build_world(load_scene(a), dtype="float64")])  # one field: one batch
    c = _scene_with(tmp_path, water__current=dict(VORTEX, turbulence={"intensity": 0.01, "timescale": 1.0}))
    with pytest.raises(ConfigError, match="water.current.field"):
        check_together([worlds[0], build_world(load_scene(c), dtype="float64")])


def test_one_grid_named_by_two_paths_is_one_field(tmp_path, monkeypatch):
    """A grid is compared by its numbers, not by how a scene names its file: a relative and an
    absolute path to it, or a copy of it, swim in one batch."""
    from controllers.swim import check_together
    _grid_file(tmp_path)
    (tmp_path / "copy").mkdir()
    _grid_file(tmp_path / "copy")
    monkeypatch.chdir(tmp_path)
    a = _scene_with(tmp_path, water__current={"field": "grid", "file": "flow.npz"}).rename(tmp_path / "a.yaml")
    b = _scene_with(tmp_path, water__current={"field": "grid", "file": str(tmp_path / "flow.npz")})
    b = b.rename(tmp_path / "b.yaml")
    c = _scene_with(tmp_path, water__current={"field": "grid", "file": "copy/flow.npz"})
    worlds = [build_world(load_scene(p), dtype="float64") for p in ("a.yaml", b, c)]
    check_together(worlds)


def test_a_huge_direction_is_made_unit_not_zero():
    """An axis whose squares overflow is scaled down before its norm is taken (it was silently 0)."""
    from torchagent.flowconfig import read_field

    raw = dict(VORTEX, axis=[1e200, 1e200, 0.0])
    axis = read_field(raw, "s.yaml", "water.current").parts[0].value("axis")
    np.testing.assert_allclose(axis, [2 ** -0.5, 2 ** -0.5, 0.0], rtol=1e-15)
