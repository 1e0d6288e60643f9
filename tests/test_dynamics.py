"""Physics that must hold: rest, currents, invariances, symmetry, convergence, dissipation."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from torchagent import quaternion as quat
from torchagent.agent import AgentModel
from torchagent.rollout import Current, SimParams, State, rollout, start_state
from torchagent.scene import make_water
from torchagent.water import element_forces

from .conftest import random_strokes, start_at_origin, strokes_const

F64 = torch.float64


_start = start_at_origin


def _still(batch=1):
    return Current.constant(torch.zeros(batch, 3, dtype=F64))


def _sim(**kw):
    return replace(SimParams(), **kw)


@pytest.fixture(params=["eager", "native"])
def roll(request, world64):
    """``rollout`` with world64's eager torch step or its C step: the invariance tests run on both."""
    if request.param == "eager":
        return rollout
    from torchagent.rollout import make_step
    step = make_step(world64.model, world64.water, "heun", SimParams().dt, backend="native")
    return lambda *args, **kw: rollout(*args, step_fn=step, **kw)


def test_rest_stays_exactly_at_rest(world64, roll):
    m, w = world64.model, world64.water
    tr = roll(m, w, strokes_const(1, 2, 8, 0.0, 0.5), _start(m), _still())
    assert torch.count_nonzero(tr.x) == 0 and torch.count_nonzero(tr.P) == 0 and torch.count_nonzero(tr.L) == 0
    assert (tr.q - tr.q[:, :1]).abs().max() < 1e-15  # only renormalisation rounding


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_rigid_agent_is_carried_by_a_current_without_overshoot(world64, sign):
    """Current along the symmetry axis (apex first or rim first): no torque, no lift sideways."""
    m, w = world64.model, world64.water
    u = 0.3 * sign * torch.tensor([1.0, 0.0, 0.0], dtype=F64)
    tr = rollout(m, w, strokes_const(1, 4, 8, 0.0, 0.5), _start(m), Current.constant(u))
    v = tr.P[0] / m.mass
    along = v @ u / u.norm()
    assert along[-1] > 0.5 * u.norm()  # it really is carried
    assert torch.all(along <= u.norm() + 1e-12)  # never faster than the water
    assert torch.all(along[1:] >= along[:-1] - 1e-12)  # accelerates monotonically
    np.testing.assert_allclose(v[:, 1:].numpy(), 0.0, atol=1e-12)


@pytest.mark.parametrize("direction", [(0.0, 0.0, 1.0), (0.6, 0.0, 0.8), (0.3, -0.5, 0.2)])
def test_rigid_agent_loses_energy_relative_to_the_water(world64, direction):
    """In any current, a rigid body's kinetic energy relative to the water only falls: drag
    dissipates, lift is perpendicular to the flow at every element and does no work."""
    m, w = world64.model, world64.water
    u = 0.3 * torch.tensor(direction, dtype=F64) / torch.tensor(direction).norm()
    tr = rollout(m, w, strokes_const(1, 3, 8, 0.0, 0.5), _start(m), Current.constant(u))
    R = quat.to_matrix(tr.q[0])
    Lb = (R.transpose(1, 2) @ tr.L[0][..., None])[..., 0]
    rel = tr.P[0] / m.mass - u
    ke = 0.5 * m.mass * (rel ** 2).sum(-1) + 0.5 * (Lb * (Lb @ m.inertia_inv)).sum(-1)
    assert torch.all(ke[1:] <= ke[:-1] + 1e-12)
    assert ke[-1] < 0.2 * ke[0]


def test_galilean_invariance(world64, roll):
    m, w = world64.model, world64.water
    gen = torch.Generator().manual_seed(1)
    s = random_strokes(gen, 1, 2, 8)
    u = torch.tensor([[0.2, -0.1, 0.15]], dtype=F64)
    rest = roll(m, w, s, _start(m), _still())
    st = _start(m)
    moving = roll(m, w, s, State(st.x, st.q, m.mass * u, st.L), Current.constant(u))
    shifted = moving.x - moving.time[None, :, None] * u[:, None]
    np.testing.assert_allclose(shifted.numpy(), rest.x.numpy(), atol=1e-10)
    np.testing.assert_allclose(moving.q.numpy(), rest.q.numpy(), atol=1e-10)


def test_rotating_the_scene_rotates_the_result(world64, roll):
    m, w = world64.model, world64.water
    gen = torch.Generator().manual_seed(2)
    s = random_strokes(gen, 1, 2, 8)
    cur = torch.tensor([[0.05, 0.1, -0.02]], dtype=F64)
    base = roll(m, w, s, _start(m), Current.constant(cur))
    rq = quat.normalize(torch.tensor([[0.3, -0.5, 0.7, 0.2]], dtype=F64))
    st = _start(m)
    rot = roll(m, w, s, State(st.x, quat.multiply(rq, st.q), st.P, st.L),
                  Current.constant(quat.rotate(rq, cur)))
    R = quat.to_matrix(rq)[0]
    np.testing.assert_allclose(rot.x[0].numpy(), (base.x[0] @ R.T).numpy(), atol=1e-10)
    expect_q = quat.multiply(rq.expand(base.q.shape[1], 4), base.q[0])
    assert torch.allclose(rot.q[0], expect_q, atol=1e-10) or torch.allclose(rot.q[0], -expect_q, atol=1e-10)


def _mirror_permutation(model, M):
    """Group index of each group's mirror image under the reflection M (axes as pseudovectors)."""
    ctrl = model.ctrl_rest.numpy()
    axes = model.group_axes.numpy()
    g = model.group_of_point.numpy()
    perm = []
    for k in range(model.n_groups):
        img = ctrl[g == k] @ M.T
        for j in range(model.n_groups):
            pts = ctrl[g == j]
            if len(pts) == len(img) and all(np.min(np.abs(pts - p).sum(1)) < 1e-9 for p in img):
                assert np.allclose(-(M @ axes[k]), axes[j]), "a mirrored group must swing the mirrored way"
                perm.append(j)
                break
        else:
            raise AssertionError(f"group {k} has no mirror image")
    return perm


def test_mirrored_strokes_mirror_the_result(world64, roll):
    m, w = world64.model, world64.water
    M = np.diag([1.0, -1.0, 1.0])  # the agent's xz plane is a symmetry plane
    perm = _mirror_permutation(m, M)
    assert perm != list(range(8))
    gen = torch.Generator().manual_seed(4)
    s = random_strokes(gen, 1, 2, 8)
    s_m = torch.empty_like(s)
    s_m[:, :, perm] = s
    ident = torch.tensor([[1.0, 0, 0, 0]], dtype=F64)
    zero = torch.zeros(1, 3, dtype=F64)
    st = State(zero, ident, zero, zero)
    a = roll(m, w, s, st, _still())
    b = roll(m, w, s_m, st, _still())
    Mt = torch.tensor(M)
    np.testing.assert_allclose(b.x[0].numpy(), (a.x[0] @ Mt).numpy(), atol=1e-10)
    Ra, Rb = quat.to_matrix(a.q[0]), quat.to_matrix(b.q[0])
    np.testing.assert_allclose(Rb.numpy(), (Mt @ Ra @ Mt).numpy(), atol=1e-10)
    assert a.x[0, -1, 1].abs() > 1e-3  # the asymmetric stroke really moves sideways


def test_symmetric_stroke_moves_along_the_axis_without_turning(world64, roll):
    m, w = world64.model, world64.water
    d = torch.tensor([0.0, 0.6, 0.8], dtype=F64)
    tr = roll(m, w, strokes_const(1, 2, 8, math.pi / 6, 0.28), _start(m, direction=d.tolist()), _still())
    axis = quat.rotate(tr.q[0], m.axis.expand(tr.q.shape[1], 3))
    np.testing.assert_allclose(axis.numpy(), d.expand_as(axis).numpy(), atol=1e-10)
    disp = tr.x[0, -1]
    assert disp @ d > 0.1  # apex first
    assert torch.linalg.cross(disp, d).norm() < 1e-10


def test_fast_contraction_slow_recovery_moves_apex_first(world64, roll):
    m, w = world64.model, world64.water
    B = 3
    s = torch.stack([strokes_const(1, 2, 8, math.pi / 6, b)[0] for b in (0.2, 0.5, 0.8)])
    tr = roll(m, w, s, _start(m, B), _still(B))
    fwd = tr.x[:, -1, 0]
    assert fwd[0] > 0.05
    assert fwd[0] > fwd[1] > fwd[2]  # the impulse scales like amplitude^2 / duration


@pytest.mark.parametrize("name,order,smooth", [("euler", 1, False), ("heun", 2, False), ("heun", 2, True),
                                               ("rk4", 4, True)])
def test_integrator_order(world64, name, order, smooth):
    """Halving dt divides the error by 2^order. The default coefficient tables are piecewise
    linear in theta, so the force has kinks and caps the observed order at 2: rk4 is checked
    with smooth curves (constant c_d, no lift)."""
    m, w = world64.model, world64.water
    if smooth:
        cfg = replace(m.config, drag=np.array([[0.0, 1.0], [90.0, 1.0]]), lift=np.array([[0.0, 0.0], [90.0, 0.0]]))
        m = AgentModel(cfg, dtype=F64)
        w = make_water(m, 1020.0)
    gen = torch.Generator().manual_seed(5)
    s = random_strokes(gen, 1, 1, 8)
    s[..., 1] = 0.5  # b = 1/2 makes eq. (2) smooth; other b put a kink in phi'' at t = b
    st = _start(m)
    st = State(st.x, st.q, torch.tensor([[20.0, 5.0, -3.0]], dtype=F64), torch.tensor([[2.0, -1.0, 3.0]], dtype=F64))
    duration = 2.0

    def final(n, integ):
        tr = rollout(m, w, s, st, Current.constant(torch.tensor([0.1, 0.0, 0.05], dtype=F64)),
                     sim=_sim(dt=duration / n, steps_per_cycle=n, integrator=integ))
        return torch.cat([tr.x[0, -1], tr.q[0, -1]])

    ref = final(960, "rk4")
    errs = [float((final(n, name) - ref).norm()) for n in (60, 120, 240)]
    rates = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert min(rates) > order - 0.35, (errs, rates)


def test_mesh_refinement_converges(straight_scene):
    out = []
    for res in (4, 8, 16, 32):
        m = AgentModel(straight_scene.agent, resolution=res, dtype=F64)
        w = make_water(m, 1020.0)
        tr = rollout(m, w, strokes_const(1, 1, 8, math.pi / 6, 0.3), _start(m), _still())
        out.append(float(tr.x[0, -1, 0]))
    d = [abs(out[i + 1] - out[i]) for i in range(3)]
    assert d[0] > d[1] > d[2] and d[2] < 0.05 * abs(out[-1])


def test_coasting_rigid_agent_loses_energy_every_step(world64):
    m, w = world64.model, world64.water
    st = _start(m)
    st = State(st.x, st.q, torch.tensor([[30.0, -10.0, 5.0]], dtype=F64), torch.tensor([[3.0, 1.0, -2.0]], dtype=F64))
    tr = rollout(m, w, strokes_const(1, 2, 8, 0.0, 0.5), st, _still())
    R = quat.to_matrix(tr.q[0])
    Lb = (R.transpose(1, 2) @ tr.L[0][..., None])[..., 0]
    ke = (tr.P[0] ** 2).sum(-1) / (2 * m.mass) + 0.5 * (Lb * (Lb @ m.inertia_inv)).sum(-1)
    assert torch.all(ke[1:] < ke[:-1])
    assert ke[-1] < 0.5 * ke[0]


def test_quaternions_stay_unit(world64):
    m, w = world64.model, world64.water
    gen = torch.Generator().manual_seed(6)
    tr = rollout(m, w, random_strokes(gen, 3, 2, 8), _start(m, 3), _still(3))
    np.testing.assert_allclose(tr.q.norm(dim=-1).numpy(), 1.0, atol=1e-12)


def test_batch_equals_one_by_one(world64):
    m, w = world64.model, world64.water
    gen = torch.Generator().manual_seed(7)
    B = 4
    s = random_strokes(gen, B, 2, 8)
    st = _start(m, B)
    st = State(torch.randn(B, 3, generator=gen, dtype=F64), quat.normalize(torch.randn(B, 4, generator=gen, dtype=F64)),
               5 * torch.randn(B, 3, generator=gen, dtype=F64), torch.randn(B, 3, generator=gen, dtype=F64))
    cur = Current(torch.tensor([0.0, 2.0, 3.0], dtype=F64), 0.2 * torch.randn(B, 3, 3, generator=gen, dtype=F64))
    batch = rollout(m, w, s, st, cur)
    for i in range(B):
        one = rollout(m, w, s[i:i + 1], st[i:i + 1], Current(cur.times, cur.velocities[i:i + 1]))
        np.testing.assert_allclose(batch.x[i].numpy(), one.x[0].numpy(), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(batch.q[i].numpy(), one.q[0].numpy(), rtol=1e-12, atol=1e-12)


def test_float32_follows_float64(straight_scene):
    m64 = AgentModel(straight_scene.agent, dtype=F64)
    m32 = m64.to(dtype=torch.float32)
    gen = torch.Generator().manual_seed(8)
    s = random_strokes(gen, 2, 1, 8)
    a = rollout(m64, make_water(m64, 1020.0), s, _start(m64, 2), _still(2))
    st = _start(m32, 2)
    b = rollout(m32, make_water(m32, 1020.0), s.float(), st, Current.constant(torch.zeros(2, 3)))
    np.testing.assert_allclose(b.x.double().numpy(), a.x.numpy(), atol=1e-4)


def test_time_varying_current_is_interpolated():
    cur = Current(torch.tensor([0.0, 2.0], dtype=F64), torch.tensor([[[0.0, 0, 0], [1.0, 0, 0]]], dtype=F64))
    v = cur.at(torch.tensor([-1.0, 0.0, 0.5, 2.0, 5.0], dtype=F64))[0, :, 0]
    np.testing.assert_allclose(v.numpy(), [0.0, 0.0, 0.25, 1.0, 1.0])


# ---------------------------------------------------------------- the force law itself


def _one_plate(u, n=(0.0, 0.0, 1.0), s=1.0):
    """A single element at the centre of mass with normal n and area s, in a flow u (body frame)."""
    from torchagent.water import Coefficients, Water
    from torchagent.config import DEFAULT_DRAG, DEFAULT_LIFT
    rad = lambda t: torch.tensor([[math.radians(a), c] for a, c in t], dtype=F64)
    water = Water(1000.0, Coefficients.from_tables(rad(DEFAULT_DRAG), rad(DEFAULT_LIFT)))
    z = torch.zeros(1, 3, 1, dtype=F64)
    areas = (s * torch.tensor(n, dtype=F64))[None, :, None]
    area = torch.tensor([[s]], dtype=F64)
    f = element_forces(water, torch.tensor([u], dtype=F64), torch.zeros(1, 3, dtype=F64), z, areas, area, z)
    return f[0, :, 0]


def test_face_on_drag_is_the_table_value():
    f = _one_plate([0.0, 0.0, -2.0])  # water hits the outer face head on
    np.testing.assert_allclose(f.numpy(), [0.0, 0.0, -0.5 * 2.05 * 1000 * 1.0 * 4.0], rtol=1e-12)


def test_lift_has_the_right_sign_from_either_side():
    ang = math.radians(10)
    for side in (+1.0, -1.0):  # flow along x tilted toward or away from the normal
        u = [math.cos(ang), 0.0, side * math.sin(ang)]
        f = _one_plate(u)
        # the water pushes the plate the way it is deflected: along the flow's normal part
        assert f[2] * side > 0
        assert f @ torch.tensor(u, dtype=F64) > 0  # drag along the flow
    up, down = _one_plate([math.cos(ang), 0, math.sin(ang)]), _one_plate([math.cos(ang), 0, -math.sin(ang)])
    np.testing.assert_allclose(up.numpy(), down.numpy() * np.array([1, 1, -1]), atol=1e-12)


def test_degenerate_elements_give_zero_force_not_nan():
    assert torch.count_nonzero(_one_plate([0.0, 0.0, 0.0])) == 0  # no flow
    assert torch.count_nonzero(_one_plate([1.0, 2.0, 3.0], s=0.0)) == 0  # zero area
    f = _one_plate([0.0, 0.0, 1e-20])  # face-on, tiny
    assert torch.isfinite(f).all()
    edge_on = _one_plate([1.0, 0.0, 0.0])  # edge-on: drag only, c_d(0) = 0.05
    np.testing.assert_allclose(edge_on.numpy(), [0.5 * 0.05 * 1000, 0.0, 0.0], atol=1e-12)


def test_unrolled_and_compiled_steps_match_the_eager_step(world64):
    from torchagent.rollout import make_step
    m, w = world64.model, world64.water
    gen = torch.Generator().manual_seed(9)
    s = random_strokes(gen, 3, 2, 8)
    st = _start(m, 3)
    cur = Current.constant(torch.tensor([[0.02, 0.01, 0.0]] * 3, dtype=F64))
    base = rollout(m, w, s, st, cur)
    unrolled = rollout(m, w, s, st, cur, step_fn=make_step(m, w, "heun", 0.0333, unroll=6))
    assert torch.equal(unrolled.x, base.x) and torch.equal(unrolled.q, base.q)
    from torch._dynamo.utils import counters
    torch._dynamo.reset()  # an earlier test may have compiled this very graph: it must be compiled here
    graphs, breaks = counters["stats"]["unique_graphs"], sum(counters["graph_break"].values())
    # Euler's graph of 2 steps, as tests/test_backends.py compiles it (torch's on-disk cache then
    # serves it: one cold compile of a graph half of Heun's, whose unrolled eager step is above)
    euler = SimParams(integrator="euler")
    step = make_step(m, w, "euler", euler.dt, backend="compiled", unroll=2)
    compiled = rollout(m, w, s, st, cur, sim=euler, step_fn=step, record=False)
    assert step.failures == [], f"torch.compile fell back to eager: {step.failures}"
    assert counters["stats"]["unique_graphs"] > graphs  # a graph really was compiled
    assert sum(counters["graph_break"].values()) == breaks, dict(counters["graph_break"])  # one graph, no breaks
    eager = rollout(m, w, s, st, cur, sim=euler, record=False)
    np.testing.assert_allclose(compiled.x[:, -1].numpy(), eager.x[:, -1].numpy(), atol=1e-9)
    with pytest.raises(ValueError, match="does not divide"):
        rollout(m, w, s, st, cur, step_fn=make_step(m, w, "heun", 0.0333, unroll=7))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_coasting_along_the_axis_slows_as_quadratic_drag_says(world64, sign):
    """The rest shape coasting along its axis (apex or rim first) in still water feels only
    ``F = -c |v| v`` (no lift or torque by symmetry, c_d and c_l depend on the direction only), so
    ``M dv/dt = -c v^2``: ``v(t) = v0 / (1 + c v0 t / M)``, ``x(t) = M/c ln(1 + c v0 t / M)``,
    with ``c`` read from one force evaluation at unit speed."""
    from torchagent.deform import geometry
    from torchagent.rollout import derivative

    m, w = world64.model, world64.water
    d = torch.tensor([[sign, 0.0, 0.0]], dtype=F64)  # the direction of motion; the axis points along +x
    st = _start(m)
    rest = geometry(m, torch.zeros(1, 2 * m.n_groups, dtype=F64), torch.zeros(1, 2 * m.n_groups, dtype=F64))
    _, _, F, tau = derivative(m, w, rest, (st.x, st.q, m.mass * d, st.L), torch.zeros(1, 3, dtype=F64))
    c = float(-(F @ d.T))  # drag against the motion at 1 m/s
    assert c > 0 and torch.linalg.cross(F, d).norm() < 1e-9 * c and tau.norm() < 1e-9 * c
    v0, M = 2.0, m.mass
    n, dt = 200, 0.0005  # k dt ~ 0.01
    tr = rollout(m, w, strokes_const(1, 2, 8, 0.0, 0.5), State(st.x, st.q, M * v0 * d, st.L), _still(),
                 sim=_sim(dt=dt, steps_per_cycle=n))
    t = tr.time
    k = c * v0 / M
    assert k * t[-1] > 1.0  # slowed to under half its speed: the decay is really tested
    v = (tr.P[0] @ d[0]) / M
    np.testing.assert_allclose(v.numpy(), (v0 / (1 + k * t)).numpy(), rtol=5e-5)  # Heun's error here: 1.2e-5
    np.testing.assert_allclose((tr.x[0] @ d[0]).numpy(), (M / c * torch.log1p(k * t)).numpy(), rtol=5e-5, atol=1e-9)
    assert torch.linalg.cross(tr.x[0], d.expand_as(tr.x[0])).norm() < 1e-9 and tr.L.norm() < 1e-9


@pytest.mark.parametrize("tables", ["default", "coarse"])
@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_the_compiled_steps_table_lookup_is_atan2_and_the_table(tables, dtype):
    """The compiled step reads c_d, c_l without atan2 or a gather (Coefficients.of_flow, select
    path): against atan2 and the table in float64 it must agree to the dtype's rounding, as the
    eager lookup does, at the breakpoints, across them, in the degenerate cases, and keep NaN."""
    from torchagent.config import DEFAULT_DRAG, DEFAULT_LIFT
    from torchagent.water import Coefficients

    rad = lambda t: torch.tensor([[math.radians(a), c] for a, c in t], dtype=F64)
    if tables == "default":
        drag, lift = rad(DEFAULT_DRAG), rad(DEFAULT_LIFT)
    else:  # 15-degree grid: the select path splits each interval in three 5-degree cells
        drag = rad([[0, 0.1], [15, 0.4], [30, 1.2], [45, 1.5], [60, 1.9], [75, 2.0], [90, 2.1]])
        lift = rad([[0, 0.0], [15, 1.5], [45, 0.5], [90, 0.0]])
    c64 = Coefficients.from_tables(drag, lift)
    c = Coefficients.from_tables(drag, lift, dtype=dtype)
    assert c.cells is not None and len(c.cells) == 18  # 5-degree cells: 18 intervals, or 6 split in three
    g = torch.Generator().manual_seed(3)
    ang = torch.cat([torch.arange(0, 90.5, 0.5, dtype=F64), torch.rand(20000, generator=g, dtype=F64) * 90])
    ang = torch.cat([ang, -ang]) * (math.pi / 180)
    speed = torch.exp(torch.randn(ang.numel(), generator=g, dtype=F64))
    un, ut = speed * torch.sin(ang), speed * torch.cos(ang).clamp_min(0)
    un = torch.cat([un, torch.tensor([0.0, 0.0, 1.0, -1.0, 1e-30, float("nan")], dtype=F64)])
    ut = torch.cat([ut, torch.tensor([0.0, 1.0, 0.0, 0.0, 0.0, 1.0], dtype=F64)])
    ref_d, ref_l = c64.of_flow(un, ut, select=False)
    sel_d, sel_l = c.of_flow(un.to(dtype), ut.to(dtype), select=True)
    eag_d, eag_l = c.of_flow(un.to(dtype), ut.to(dtype), select=False)
    tol = 8 * torch.finfo(dtype).eps * 2.5  # a few ulps of the largest coefficient
    for sel, eag, ref in ((sel_d, eag_d, ref_d), (sel_l, eag_l, ref_l)):
        assert torch.isnan(sel[-1]) and torch.isnan(eag[-1])
        err_sel = (sel[:-1].double() - ref[:-1]).abs().max().item()
        err_eager = (eag[:-1].double() - ref[:-1]).abs().max().item()
        assert err_sel < tol and err_eager < tol, (err_sel, err_eager)
    assert sel_d[-6] == eag_d[-6] and sel_l[-6] == 0  # no flow reads theta = 0, as atan2(0, 0)


def test_fused_and_stacked_force_sums_agree(world64):
    # derivative(fused=True) sums six [B, E] planes, fused=False stacks [B, 3, E] and sums: one physics
    from torchagent.deform import geometry
    from torchagent.rollout import derivative

    m, F64 = world64.model, torch.float64
    g = torch.Generator().manual_seed(3)
    B = 5
    geom = geometry(m, 0.3 * torch.randn(B, 2 * m.n_groups, generator=g, dtype=F64),
                    torch.randn(B, 2 * m.n_groups, generator=g, dtype=F64))
    st = _start(m, B)
    y = (st.x, st.q, 5 * torch.randn(B, 3, generator=g, dtype=F64), torch.randn(B, 3, generator=g, dtype=F64))
    v0 = torch.tensor([[0.02, -0.03, 0.01]], dtype=F64).expand(B, 3)
    a, b = (derivative(m, world64.water, geom, y, v0, fused=f) for f in (True, False))
    for u, w in zip(a, b):
        torch.testing.assert_close(u, w, rtol=1e-12, atol=1e-12)
    assert float(a[2].abs().max()) > 1e-3  # the force is not trivially zero


# ---------------------------------------------------------------- gradients through the torch step (MODEL.md section 4)


def _small(world64, dtype=F64):
    """The paper agent at resolution 2 (32 elements) and its water: a rollout fast enough to differentiate."""
    m = AgentModel(world64.model.config, resolution=2, dtype=dtype)
    return m, make_water(m, world64.scene.water.density)


def _unguarded(monkeypatch):
    """The torch step as it was before its gradients were guarded: plain sqrt and a division in
    both branches of the lift's where."""
    import torchagent.deform
    import torchagent.water
    monkeypatch.setattr(torchagent.water, "sqrt0", torch.sqrt)
    monkeypatch.setattr(torchagent.deform, "sqrt0", torch.sqrt)
    monkeypatch.setattr(torchagent.water, "divide_where", lambda keep, num, den: torch.where(keep, num / den, 0.0))


def _bits(t: torch.Tensor) -> torch.Tensor:
    return t.contiguous().view(torch.int64 if t.dtype == F64 else torch.int32)


@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_the_gradient_guards_change_no_forward_value(world64, monkeypatch, dtype):
    from torchagent.deform import geometry
    m = AgentModel(world64.model.config, dtype=dtype)
    w = make_water(m, world64.scene.water.density)
    gen = torch.Generator().manual_seed(11)
    s = random_strokes(gen, 12, 2, m.n_groups).to(dtype)
    start = start_state(m, torch.randn(12, 3, generator=gen, dtype=F64),
                        torch.nn.functional.normalize(torch.randn(12, 3, generator=gen, dtype=F64), dim=1))
    cur = Current.constant((0.05 * torch.randn(12, 3, generator=gen, dtype=F64)).to(dtype))
    z = torch.zeros(3, 2 * m.n_groups, dtype=dtype)
    g = geometry(m, z, z)
    flow = torch.stack([torch.zeros(3), 0.05 * g.areas[0, :, 0] / g.area[0, 0], torch.tensor([0.02, -0.01, 0.03])]).to(dtype)

    def values():
        tr = rollout(m, w, s, start, cur)
        f = element_forces(w, flow, torch.zeros_like(flow), g.centres, g.areas, g.area, g.velocities)
        return [tr.x, tr.q, tr.P, tr.L, f]

    guarded = values()
    _unguarded(monkeypatch)
    for a, b in zip(guarded, values()):
        assert torch.equal(_bits(a), _bits(b))  # bit for bit, signed zeros included


def test_a_short_rollout_has_the_gradient_that_finite_differences_give(world64):
    m, w = _small(world64)
    gen = torch.Generator().manual_seed(4)
    strokes = random_strokes(gen, 1, 1, m.n_groups).requires_grad_(True)
    current = torch.tensor([[0.03, 0.01, -0.02]], dtype=F64, requires_grad=True)
    sim = _sim(steps_per_cycle=6, dt=0.2)
    start = _start(m)

    def final(strokes, current):
        st = rollout(m, w, strokes, start, Current.constant(current), sim=sim, record=False).final()
        return torch.cat(st.astuple(), 1)

    assert torch.autograd.gradcheck(final, (strokes, current), eps=1e-6, atol=1e-7, rtol=1e-5)


def test_gradients_are_finite_in_float32_where_the_flow_has_no_tangential_part_or_none(world64):
    """Three plates in three flows: none (|v| = 0), along the normal (u_t = 0 exactly), in the
    plane (theta = 0): every gradient finite (the plain sqrt and the lift's division gave NaN)."""
    m, w = _small(world64, torch.float32)
    f32 = dict(dtype=torch.float32)
    n = torch.tensor([0.0, 0.0, 1.0], **f32)
    flow = torch.stack([torch.zeros(3, **f32), 0.05 * n, torch.tensor([0.05, 0.0, 0.0], **f32)]).requires_grad_(True)
    omega = torch.zeros(3, 3, **f32, requires_grad=True)
    centres = torch.zeros(3, 3, 1, **f32, requires_grad=True)
    areas = (0.5 * n).expand(3, 3).reshape(3, 3, 1).clone().requires_grad_(True)
    area = torch.full((3, 1), 0.5, **f32, requires_grad=True)
    velocities = torch.zeros(3, 3, 1, **f32, requires_grad=True)
    inputs = (flow, omega, centres, areas, area, velocities)
    f = element_forces(w, *inputs)
    assert torch.count_nonzero(f[0]) == 0 and f[1, 2, 0] > 0 and f[2, 0, 0] > 0  # no force, face-on drag, edge-on drag
    (f * torch.tensor([1.0, -2.0, 3.0], **f32)[:, None]).sum().backward()
    assert all(torch.isfinite(t.grad).all() for t in inputs)
    assert flow.grad[2, 0] > 0  # more edge-on flow, more drag


def test_the_still_stroke_has_a_finite_gradient_in_float32(world64):
    """From rest in still water a zero stroke keeps every relative flow exactly zero, at every
    step: the gradient of where the body ends up is finite, and zero, as it must be: drag and lift
    are quadratic in the flow, so a small stroke moves the body only to second order."""
    m, w = _small(world64, torch.float32)
    strokes = strokes_const(1, 1, m.n_groups, 0.0, 0.3, dtype=torch.float32).requires_grad_(True)
    start = start_state(m, torch.zeros(1, 3), torch.tensor([[1.0, 0.0, 0.0]]))
    st = rollout(m, w, strokes, start, Current.constant(torch.zeros(1, 3)), sim=_sim(steps_per_cycle=6, dt=0.2),
                 record=False).final()
    assert torch.count_nonzero(st.x) == 0  # it did not move
    st.x[0, 0].backward()
    assert torch.isfinite(strokes.grad).all() and torch.count_nonzero(strokes.grad) == 0


def test_the_angular_velocity_is_the_world_inertias_inverse_times_L(world64):
    """AgentModel.angular_velocity (body axes, eq. 5), turned to the world, against w = (R I0 R^T)^-1 L
    solved in the world's axes, for random orientations and momenta."""
    m = world64.model
    gen = torch.Generator().manual_seed(11)
    q = quat.normalize(torch.randn(5, 4, generator=gen, dtype=F64))
    L = torch.randn(5, 3, generator=gen, dtype=F64)
    R = quat.to_matrix(q)
    w = (R @ m.angular_velocity(R, L)[..., None])[..., 0]
    world_inertia = R @ m.inertia @ R.transpose(1, 2)
    np.testing.assert_allclose(w.numpy(), torch.linalg.solve(world_inertia, L).numpy(), rtol=1e-10, atol=1e-12)
