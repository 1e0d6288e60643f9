"""Contexts (what the controller sees of its situation) and the agent's symmetries: invariance, meaning,
the mapped strokes, states and contexts."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import yaml

from controllers.context import CONTEXT_NAMES, CONTEXT_SIZE, context, map_context
from controllers.cycle import Windows, cycle_problem
from controllers.sweep import path_shape
from torchagent import quaternion as quat
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.path import CubicPath
from torchagent.rollout import Current, State, rollout
from torchagent.scene import build_world
from torchagent.symmetry import map_strokes

from .conftest import SCENES


def _rotation(axis, angle):
    return quat.to_matrix(quat.from_axis_angle(torch.tensor([axis], dtype=torch.float64),
                                               torch.tensor([angle], dtype=torch.float64)))[0]


def _scene_state(world, gen, B=5):
    x = 0.2 * torch.randn(B, 3, generator=gen, dtype=torch.float64)
    q = quat.normalize(torch.randn(B, 4, generator=gen, dtype=torch.float64))
    P = 3 * torch.randn(B, 3, generator=gen, dtype=torch.float64)
    L = torch.randn(B, 3, generator=gen, dtype=torch.float64)
    return State(x, q, P, L)


def _context_of(world, state, path_ctrl, water):
    path = CubicPath(path_ctrl)
    windows = Windows.for_paths(path, world.model.body_length)
    prob = cycle_problem(path, state, torch.zeros(state.x.shape[0], dtype=torch.float64), windows)
    return context(world.model, state, path, prob.u0, water, cycle_time=2.0)


def test_contexts_do_not_change_when_the_whole_scene_moves_and_turns(world64):
    gen = torch.Generator().manual_seed(11)
    st = _scene_state(world64, gen)
    B = st.x.shape[0]
    ctrl = torch.tensor(path_shape("left", 0.6, 3.0, world64.model.body_length), dtype=torch.float64).expand(B, 4, 3)
    water = 0.05 * torch.randn(B, 3, generator=gen, dtype=torch.float64)
    ctx = _context_of(world64, st, ctrl, water)
    ax = (np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])).tolist()
    R = _rotation(ax, 1.1)
    shift = torch.tensor([1.5, -2.0, 0.7], dtype=torch.float64)
    rq = quat.from_axis_angle(torch.tensor([ax], dtype=torch.float64), torch.tensor([1.1], dtype=torch.float64))
    moved = State(st.x @ R.T + shift, quat.multiply(rq.expand(B, 4), st.q), st.P @ R.T, st.L @ R.T)
    ctx2 = _context_of(world64, moved, ctrl @ R.T + shift, water @ R.T)
    assert ctx.shape == (B, CONTEXT_SIZE) and len(CONTEXT_NAMES) == CONTEXT_SIZE
    torch.testing.assert_close(ctx2, ctx, atol=1e-9, rtol=1e-9)
    # ...but it does see a change of the water relative to the agent
    ctx3 = _context_of(world64, st, ctrl, water + torch.tensor([0.0, 0.05, 0.0], dtype=torch.float64))
    assert (ctx3 - ctx)[:, :3].abs().max() > 0.01 and torch.allclose(ctx3[:, 3:], ctx[:, 3:])


def test_context_terms_have_the_documented_meaning(world64):
    m = world64.model
    bl = m.body_length
    ctrl = torch.tensor(path_shape("straight", 0, 4.0, bl), dtype=torch.float64)[None]
    # at rest, 0.1 BL to the +y side of a straight +x path, axis (apex) along +x: body z = world x
    st = quat.from_two_vectors(torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64),
                               torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
    state = State(torch.tensor([[0.0, 0.1 * bl, 0.0]], dtype=torch.float64), st,
                  torch.zeros(1, 3, dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))
    ctx = _context_of(world64, state, ctrl, torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64))[0]
    names = dict(zip(CONTEXT_NAMES, ctx.tolist()))
    to_body = quat.to_matrix(st)[0].T
    tangent_b = to_body @ torch.tensor([1.0, 0, 0], dtype=torch.float64)
    offset_b = to_body @ torch.tensor([0, -0.1, 0], dtype=torch.float64)
    assert [names[f"tangent_{c}"] for c in "xyz"] == pytest.approx(tangent_b.tolist(), abs=1e-9)
    assert [names[f"offset_{c}"] for c in "xyz"] == pytest.approx(offset_b.tolist(), abs=1e-6)
    assert names["tangent_z"] == pytest.approx(1.0)  # the path runs apex first
    assert names["target_dist"] == pytest.approx(math.hypot(0.3, 0.1), abs=1e-3)
    assert all(abs(names[f"curvature_{c}"]) < 1e-9 for c in "xyz")


def test_a_symmetry_maps_strokes_states_and_contexts_consistently():
    world = build_world(load_scene(SCENES / "straight.yaml"), dtype="float64")
    syms = world.scene.agent.symmetries
    assert len(syms) == 7 and any(s.det < 0 for s in syms)
    gen = torch.Generator().manual_seed(5)
    a = (torch.rand(1, 1, 8, generator=gen, dtype=torch.float64) * 2 - 1) * 0.5
    b = 0.2 + 0.6 * torch.rand(1, 1, 8, generator=gen, dtype=torch.float64)
    strokes = torch.stack([a, b], -1)
    # body frame = world frame at the start; a current from an oblique side, a spin to start with
    v0 = torch.tensor([[0.02, -0.03, 0.01]], dtype=torch.float64)
    L0 = torch.tensor([[0.5, -0.2, 0.3]], dtype=torch.float64)
    start = State(torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[1.0, 0, 0, 0]], dtype=torch.float64),
                  torch.zeros(1, 3, dtype=torch.float64), L0)
    base = rollout(world.model, world.water, strokes, start, Current.constant(v0), sim=world.sim)
    for sym in syms:
        T = torch.tensor(sym.matrix, dtype=torch.float64)
        mapped = torch.tensor(map_strokes(strokes.numpy(), sym))
        st2 = State(start.x, start.q, start.P, sym.det * L0 @ T.T)
        img = rollout(world.model, world.water, mapped, st2, Current.constant(v0 @ T.T), sim=world.sim)
        torch.testing.assert_close(img.x, base.x @ T.T, atol=1e-9, rtol=1e-7)
        torch.testing.assert_close(img.L, sym.det * base.L @ T.T, atol=1e-9, rtol=1e-7)
        # a wrong sign on the mirrored amplitude would be caught
        if sym.det < 0:
            wrong = mapped.clone()
            wrong[..., 0] = -wrong[..., 0]
            bad = rollout(world.model, world.water, wrong, st2, Current.constant(v0 @ T.T), sim=world.sim)
            assert (bad.x - base.x @ T.T).abs().max() > 1e-3
    # the context of the mapped situation is the mapped context
    path = torch.tensor(path_shape("left", 0.5, 3.0, world.model.body_length), dtype=torch.float64)[None]
    state = State(torch.tensor([[0.1, 0.05, 0.0]], dtype=torch.float64),
                  quat.normalize(torch.tensor([[0.7, 0.1, 0.6, 0.2]], dtype=torch.float64)),
                  torch.tensor([[1.0, 2.0, 0.5]], dtype=torch.float64), L0)
    water = torch.tensor([[0.01, 0.04, -0.02]], dtype=torch.float64)
    ctx = _context_of(world, state, path, water).numpy()
    R = quat.to_matrix(state.q)[0]
    # the image situation: the same agent (its body maps onto itself, so its orientation stays),
    # everything around it mapped by the symmetry as seen in the world, W = R T R^T
    for sym in syms:
        T = torch.tensor(sym.matrix, dtype=torch.float64)
        W = R @ T @ R.T
        det = sym.det
        img = State(state.x, state.q, state.P @ W.T, det * state.L @ W.T)
        img_path = (path - state.x[:, None]) @ W.T + state.x[:, None]
        ctx2 = _context_of(world, img, img_path, water @ W.T).numpy()
        np.testing.assert_allclose(ctx2, map_context(ctx, sym.matrix), atol=1e-9)


def test_an_agent_file_symmetry_that_does_not_hold_is_refused(tmp_path, capsys):
    agent = yaml.safe_load((SCENES / "agents" / "jellyfish.yaml").read_text())
    agent["symmetries"] = [[[math.cos(0.3), -math.sin(0.3), 0], [math.sin(0.3), math.cos(0.3), 0], [0, 0, 1]]]
    (tmp_path / "a.yaml").write_text(yaml.safe_dump(agent))
    scene = yaml.safe_load((SCENES / "straight.yaml").read_text()) | {"agent": "a.yaml"}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(scene))
    code = main(["simulate", str(tmp_path / "s.yaml"), "--strokes", str(SCENES / "strokes" / "symmetric.yaml"),
                 "-o", str(tmp_path / "r.npz")])
    err = capsys.readouterr().err
    assert code == 2 and "symmetries[0]: does not map the control net onto itself" in err
