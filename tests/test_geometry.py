"""The agent as data: seams stay C0 and G1 while it deforms; mass properties; poles."""
from __future__ import annotations


import numpy as np
import pytest
import torch

from torchagent.agent import AgentModel
from torchagent.bezier import bernstein3_t, evaluate_patches
from torchagent.config import ConfigError, load_agent, parse_agent
from torchagent.deform import cycle_coefficients, geometry
from torchagent.mass import mass_properties
from torchagent.runfile import agent_to_yaml

from .conftest import SCENES, random_strokes

AGENT = SCENES / "agents" / "jellyfish.yaml"


@pytest.fixture(scope="module")
def model():
    return AgentModel(load_agent(AGENT), resolution=4, dtype=torch.float64)


def _net(model, phi):
    """Deformed control net per patch: [..., F, 4, 4, 3]."""
    return model.control_points(phi)[..., torch.as_tensor(model.index), :]


def _seams(model):
    """Pairs of patch edges that coincide at rest: (f, edge, g, edge, reversed)."""
    net = model.config.patches
    edges = {}
    for f in range(len(net)):
        edges[(f, "i0")] = net[f, 0]
        edges[(f, "i3")] = net[f, 3]
        edges[(f, "j0")] = net[f, :, 0]
        edges[(f, "j3")] = net[f, :, 3]
    out = []
    keys = list(edges)
    for n, a in enumerate(keys):
        for b in keys[n + 1:]:
            if a[0] == b[0]:
                continue
            ea, eb = edges[a], edges[b]
            if np.ptp(ea, axis=0).max() < 1e-9:  # collapsed edge (pole), not a seam
                continue
            for rev in (False, True):
                if np.allclose(ea, eb[::-1] if rev else eb, atol=1e-9):
                    out.append((a, b, rev))
    return out


def _inner_row(net_f, edge):
    """The control points next to an edge, inside the patch: [4, 3]."""
    return {"i0": net_f[1], "i3": net_f[2], "j0": net_f[:, 1], "j3": net_f[:, 2]}[edge]


def _edge(net_f, edge):
    return {"i0": net_f[0], "i3": net_f[3], "j0": net_f[:, 0], "j3": net_f[:, 3]}[edge]


def test_default_agent_is_the_paper_agent(model):
    assert model.config.patches.shape == (8, 4, 4, 3)
    assert model.n_groups == 8
    # neutrally buoyant 100 kg in 1020 kg/m^3 (MODEL.md section 9), to the fine tessellation's accuracy
    assert model.props.volume == pytest.approx(100 / 1020, rel=0.01)
    assert np.all(np.linalg.eigvalsh(model.props.inertia) > 0)


def test_seams_c0_and_g1_at_every_phase(model):
    seams = _seams(model)
    assert len(seams) == 12  # 4 azimuthal seams on each layer + 4 rim seams
    gen = torch.Generator().manual_seed(3)
    strokes = random_strokes(gen, 6, 1, model.n_groups)
    t = torch.linspace(0, 1, 13, dtype=torch.float64)
    ang, _, _ = cycle_coefficients(strokes[:, 0], t, 2.0)
    nets = _net(model, ang).reshape(-1, 8, 4, 4, 3).numpy()
    assert float(ang.abs().max()) > 0.3  # the strokes really deform the body
    for net in nets:
        for (fa, ea), (fb, eb), rev in seams:
            pa, pb = _edge(net[fa], ea), _edge(net[fb], eb)
            pb = pb[::-1] if rev else pb
            np.testing.assert_allclose(pa, pb, atol=1e-12)  # C0: the shared boundary coincides
            ia, ib = _inner_row(net[fa], ea), _inner_row(net[fb], eb)
            ib = ib[::-1] if rev else ib
            for k in range(4):  # G1: inner - boundary - inner colinear, on opposite sides
                u, w = pa[k] - ia[k], ib[k] - pb[k]
                if np.linalg.norm(u) < 1e-12 or np.linalg.norm(w) < 1e-12:
                    continue
                cross = np.linalg.norm(np.cross(u, w)) / (np.linalg.norm(u) * np.linalg.norm(w))
                assert cross < 1e-9
                assert np.dot(u, w) > 0


def test_g1_check_catches_a_kink(model):
    """The seam check above would see a group that moves a seam point without its neighbours."""
    cfg = model.config
    bad_groups = list(cfg.groups)
    g0 = bad_groups[0]
    bad_groups[0] = type(g0)(g0.name, g0.axis, g0.points[:1] + tuple(p for p in g0.points if p[1] in (3, 0)))
    from dataclasses import replace
    bad = AgentModel(replace(cfg, groups=tuple(bad_groups)), resolution=4, dtype=torch.float64)
    phi = torch.zeros(8, dtype=torch.float64)
    phi[0] = 0.5
    net = _net(bad, phi).numpy()
    worst = 0.0
    for (fa, ea), (fb, eb), rev in _seams(bad):
        pa, ia = _edge(net[fa], ea), _inner_row(net[fa], ea)
        pb, ib = _edge(net[fb], eb), _inner_row(net[fb], eb)
        ib = ib[::-1] if rev else ib
        pb = pb[::-1] if rev else pb
        for k in range(4):
            u, w = pa[k] - ia[k], ib[k] - pb[k]
            if min(np.linalg.norm(u), np.linalg.norm(w)) > 1e-12:
                worst = max(worst, np.linalg.norm(np.cross(u, w)) / (np.linalg.norm(u) * np.linalg.norm(w)))
    assert worst > 1e-3


def test_surface_matches_direct_patch_evaluation(model):
    phi = torch.linspace(-0.5, 0.5, 8, dtype=torch.float64)
    net = _net(model, phi).numpy()
    n = model.resolution
    g = np.linspace(0, 1, n + 1)
    gu, gv = np.meshgrid(g, g, indexing="ij")
    direct = evaluate_patches(net, gu.ravel(), gv.ravel()).reshape(-1, 3)
    np.testing.assert_allclose(model.surface(phi).numpy(), direct, atol=1e-12)


def test_element_geometry_matches_the_surface(model):
    """The modal basis gives the same element centres and areas as evaluating the deformed net."""
    phi = torch.tensor([[0.4, -0.2, 0.1, 0.5, -0.5, 0.3, 0.0, 0.2]], dtype=torch.float64)
    z = torch.cat([torch.cos(phi) - 1, torch.sin(phi)], -1)
    geom = geometry(model, z, torch.zeros_like(z))
    nodes = model.surface(phi[0]).numpy()
    c = model.tess.corners
    areas = 0.5 * np.cross(nodes[c[:, 2]] - nodes[c[:, 0]], nodes[c[:, 3]] - nodes[c[:, 1]])
    np.testing.assert_allclose(geom.areas[0].T.numpy(), areas, atol=1e-12)
    centres = model.tess.centre @ model.control_points(phi[0]).numpy()
    np.testing.assert_allclose(geom.centres[0].T.numpy(), centres, atol=1e-12)


def test_deformation_velocity_is_the_time_derivative(model):
    gen = torch.Generator().manual_seed(0)
    strokes = random_strokes(gen, 2, 1, 8)[:, 0]
    t = torch.tensor([0.3, 0.3 + 1e-6], dtype=torch.float64)
    duration = 2.0
    _, z, zdot = cycle_coefficients(strokes, t, duration)
    g0 = geometry(model, z[:, 0], zdot[:, 0])
    g1 = geometry(model, z[:, 1], zdot[:, 1])
    fd = (g1.centres - g0.centres) / (1e-6 * duration)
    np.testing.assert_allclose(g0.velocities.numpy(), fd.numpy(), atol=1e-5)


def test_poles_give_finite_elements(model):
    geom = geometry(model, torch.zeros(1, 16, dtype=torch.float64), torch.zeros(1, 16, dtype=torch.float64))
    assert torch.isfinite(geom.areas).all() and (geom.area >= 0).all()
    # the apex quads have a collapsed edge (two coincident corners) yet keep an outward area
    nodes = model.surface(torch.zeros(8, dtype=torch.float64)).numpy()
    c = model.tess.corners
    collapsed = np.linalg.norm(nodes[c[:, 0]] - nodes[c[:, 3]], axis=1) < 1e-12
    assert collapsed.sum() >= 8
    outward = (geom.areas[0].T.numpy() * geom.centres[0].T.numpy()).sum(1)
    assert (outward[collapsed] > 0).mean() > 0.5


# ---------------------------------------------------------------- mass properties


def _uv_sphere(n: int, radii=(1.0, 1.0, 1.0)):
    th = np.linspace(0, np.pi, n + 1)
    ph = np.linspace(0, 2 * np.pi, 2 * n + 1)
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3) * radii
    tris = []
    W = 2 * n + 1
    for i in range(n):
        for j in range(2 * n):
            a, b, c, d = i * W + j, (i + 1) * W + j, (i + 1) * W + j + 1, i * W + j + 1
            tris += [[a, b, c], [a, c, d]]
    return v, np.asarray(tris)


def test_sphere_mass_properties_converge():
    errs, ierrs = [], []
    exact_v = 4 / 3 * np.pi
    for n in (8, 16, 32):
        v, t = _uv_sphere(n)
        p = mass_properties(v + [1.0, -2.0, 0.5], t, density=1.0)
        errs.append(abs(p.volume - exact_v) / exact_v)
        ierrs.append(np.abs(p.inertia - np.eye(3) * 0.4 * exact_v).max() / (0.4 * exact_v))
        np.testing.assert_allclose(p.centre, [1.0, -2.0, 0.5], atol=1e-12)
    for e in (errs, ierrs):  # second order in the element size
        assert e[2] < 0.01 and e[0] / e[1] > 3.5 and e[1] / e[2] > 3.5


def test_box_mass_properties_exact():
    a, b, c = 1.0, 2.0, 3.0
    v = np.array([[x, y, z] for x in (0, a) for y in (0, b) for z in (0, c)], dtype=float)
    # faces, counter-clockwise seen from outside
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    t = np.array([tri for q in quads for tri in ([q[0], q[1], q[2]], [q[0], q[2], q[3]])])
    p = mass_properties(v, t, mass=6.0)
    assert p.volume == pytest.approx(6.0)
    np.testing.assert_allclose(p.centre, [0.5, 1.0, 1.5])
    np.testing.assert_allclose(np.diag(p.inertia), [6 / 12 * (b**2 + c**2), 6 / 12 * (a**2 + c**2), 6 / 12 * (a**2 + b**2)])
    np.testing.assert_allclose(p.inertia - np.diag(np.diag(p.inertia)), 0, atol=1e-12)
    assert mass_properties(v, t[:, ::-1], mass=6.0).volume == pytest.approx(-6.0)  # inward: negative


def test_ellipsoid_mass_properties():
    r = np.array([1.0, 2.0, 0.5])
    v, t = _uv_sphere(48, r)
    p = mass_properties(v, t, mass=2.0)
    assert p.volume == pytest.approx(4 / 3 * np.pi * r.prod(), rel=2e-3)
    exact = 2.0 / 5 * np.array([r[1] ** 2 + r[2] ** 2, r[0] ** 2 + r[2] ** 2, r[0] ** 2 + r[1] ** 2])
    np.testing.assert_allclose(np.diag(p.inertia), exact, rtol=3e-3)


def test_inward_patches_are_rejected():
    cfg = load_agent(AGENT)
    from dataclasses import replace
    flipped = replace(cfg, patches=cfg.patches[:, :, ::-1].copy())
    with pytest.raises(ConfigError, match="negative volume"):
        AgentModel(flipped)


def test_agent_roundtrips_through_yaml(model):
    import yaml
    again = parse_agent(yaml.safe_load(agent_to_yaml(model.config)), "x")
    np.testing.assert_array_equal(again.patches, model.config.patches)
    assert again.groups == model.config.groups


def test_bernstein_derivatives():
    u = torch.linspace(0, 1, 7, dtype=torch.float64)
    h = 1e-6
    fd = (bernstein3_t(u + h) - bernstein3_t(u - h)) / (2 * h)
    np.testing.assert_allclose(bernstein3_t(u, 1), fd, atol=1e-6)
    assert torch.allclose(bernstein3_t(u).sum(-1), torch.ones(7, dtype=torch.float64))
