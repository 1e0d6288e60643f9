"""The C step (torchagent/native.py, native_step.c) against the eager torch step it must equal."""
from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from torchagent import native
from torchagent.agent import AgentModel
from torchagent.rollout import (Current, SimParams, State, make_step, rollout, start_state,
                                step_nodes)
from torchagent.scene import make_water

from .conftest import needs_c_step, random_strokes, strokes_const

F64 = torch.float64


def _case(model, batch, gen):
    """Random strokes and start poses, and a current that differs per agent and changes within the
    cycles (so the table lookup sees flow from every side)."""
    dtype = model.dtype
    s = random_strokes(gen, batch, 2, model.n_groups, dtype=F64).to(dtype)
    direction = torch.nn.functional.normalize(torch.randn(batch, 3, generator=gen, dtype=F64), dim=1)
    start = start_state(model, torch.randn(batch, 3, generator=gen, dtype=F64), direction)
    times = torch.tensor([0.0, 0.5, 1.5], dtype=F64)
    velocities = 0.05 * torch.randn(batch, 3, 3, generator=gen, dtype=F64)
    return s, start, Current(times.to(dtype), velocities.to(dtype))


@pytest.mark.parametrize("integrator", ["heun", "euler", "rk4"])
@pytest.mark.parametrize("facing_only", [False, True])
def test_the_c_step_is_the_eager_step_in_float64(world64, integrator, facing_only):
    m = world64.model
    w = make_water(m, world64.scene.water.density, facing_only=facing_only)
    sim = replace(SimParams(), integrator=integrator)
    s, start, cur = _case(m, 7, torch.Generator().manual_seed(3))
    step = make_step(m, w, integrator, sim.dt, backend="native")
    assert step.made_with == "native"
    eager = rollout(m, w, s, start, cur, sim=sim)
    c = rollout(m, w, s, start, cur, sim=sim, step_fn=step)
    assert c.x.shape == eager.x.shape  # every step recorded
    for k, scale in (("x", 1.0), ("q", 1.0), ("P", float(eager.P.abs().max())), ("L", float(eager.L.abs().max()))):
        err = float((getattr(c, k) - getattr(eager, k)).abs().max())
        assert err < 1e-12 * max(scale, 1.0), (k, err)
    assert float(eager.P.abs().max()) > 0.1  # the agents really swam


def test_the_c_step_follows_the_eager_step_in_float32(straight_scene):
    from torchagent.scene import build_world
    world = build_world(straight_scene, dtype="float32")
    m, w = world.model, world.water
    s, start, cur = _case(m, 6, torch.Generator().manual_seed(5))
    eager = rollout(m, w, s, start, cur, record=False).final()
    c = rollout(m, w, s, start, cur, record=False, step_fn=make_step(m, w, "heun", SimParams().dt, backend="native")).final()
    np.testing.assert_allclose(c.x.numpy(), eager.x.numpy(), atol=2e-6)
    np.testing.assert_allclose(c.P.numpy(), eager.P.numpy(), atol=2e-5 * float(eager.P.abs().max()))


def test_the_c_step_keeps_rest_exactly_at_rest(world64):
    m, w = world64.model, world64.water
    start = start_state(m, torch.zeros(2, 3, dtype=F64), torch.tensor([[1.0, 0, 0], [0, 0.6, 0.8]], dtype=F64))
    tr = rollout(m, w, strokes_const(2, 2, m.n_groups, 0.0, 0.5), start, Current.constant(torch.zeros(2, 3, dtype=F64)),
                 step_fn=make_step(m, w, "heun", SimParams().dt, backend="native"))
    assert torch.count_nonzero(tr.x - start.x[:, None]) == 0 and torch.count_nonzero(tr.P) == 0
    assert torch.count_nonzero(tr.L) == 0


def test_the_c_step_gives_the_same_bits_on_any_number_of_threads(world64):
    m, w = world64.model, world64.water
    s, start, cur = _case(m, 12, torch.Generator().manual_seed(8))
    step = make_step(m, w, "heun", SimParams().dt, backend="native")
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = rollout(m, w, s, start, cur, step_fn=step, record=False).final()
        torch.set_num_threads(3)  # 12 agents in 3 parts, each on its own thread
        three = rollout(m, w, s, start, cur, step_fn=step, record=False).final()
    finally:
        torch.set_num_threads(threads)
    assert all(torch.equal(a, b) for a, b in zip(one.astuple(), three.astuple()))
    alone = rollout(m, w, s[5:6], start[5:6], Current(cur.times, cur.velocities[5:6]), step_fn=step,
                    record=False).final()
    # no agent sees another. Not bit for bit: the first geometry of a cycle comes from torch
    # (deform.geometry's matmul), whose BLAS kernel, and so its last bit, may depend on the batch
    # size on some processors (an AVX2 machine gave 1e-17 m); another agent's data would be far off
    for a, b in zip(one.astuple(), alone.astuple()):
        torch.testing.assert_close(a[5:6], b, rtol=1e-12, atol=1e-14)


def test_a_nan_stroke_gives_a_nan_agent_and_leaves_the_others_alone(world64):
    m, w = world64.model, world64.water
    s, start, cur = _case(m, 3, torch.Generator().manual_seed(2))
    s[1, 0, 0, 0] = math.nan
    step = make_step(m, w, "heun", SimParams().dt, backend="native")
    final = rollout(m, w, s, start, cur, step_fn=step, record=False).final()
    assert torch.isnan(final.x[1]).all() and torch.isfinite(final.x[[0, 2]]).all()
    ok = rollout(m, w, s[[0, 2]], start[[0, 2]], Current(cur.times, cur.velocities[[0, 2]]), step_fn=step,
                 record=False).final()
    assert torch.equal(ok.x, final.x[[0, 2]])


@needs_c_step
def test_auto_is_the_c_step_where_it_builds(world64):
    from torchagent.rollout import resolve_backend
    m, w = world64.model, world64.water
    assert resolve_backend("auto", m, w, "heun", SimParams().dt) == "native"
    assert make_step(m, w, "heun", SimParams().dt, backend="auto", unroll=5).steps_per_call(60) == 60  # a whole cycle a call
    assert resolve_backend("eager", m, w, "heun", SimParams().dt) == "eager"


def test_without_a_c_compiler_the_auto_step_is_torch_compile(world64, tmp_path, monkeypatch):
    from torchagent.rollout import resolve_backend
    m, w = world64.model, world64.water
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    lib, why = native.build(F64)
    assert lib is None and "no-such-cc" in why
    assert resolve_backend("auto", m, w, "heun", SimParams().dt) == "compiled"
    with pytest.warns(RuntimeWarning, match="C step cannot be had"):
        step = make_step(m, w, "heun", SimParams().dt, backend="auto", unroll=5)
    assert step.made_with == "torch.compile" and step.unroll == 5
    with pytest.raises(RuntimeError, match="C step cannot be had"):
        make_step(m, w, "heun", SimParams().dt, backend="native")
    with pytest.raises(ValueError, match="backend must be one of auto, native, compiled, eager, got 'fast'"):
        make_step(m, w, "heun", SimParams().dt, backend="fast")


def test_the_c_library_is_built_once_and_kept(world64, tmp_path, monkeypatch):
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    lib, why = native.build(F64)
    assert lib is not None, why
    built = sorted(tmp_path.glob("native_step_double_*.so"))
    assert len(built) == 1
    stamp = built[0].stat().st_mtime_ns
    again, _ = native.build(F64)
    assert again is not None and built[0].stat().st_mtime_ns == stamp
    assert sorted(tmp_path.glob("*")) == built  # no temporary files left behind


@pytest.mark.parametrize("resolution", [3, 5])
@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_the_c_step_at_other_resolutions(world64, resolution, dtype):
    """E = 72 and 200 elements. At this machine's width the bases' last blocks may be partial
    (with 64-byte vectors they are) or not (with 16-byte ones, whose blocks of 4 or 8 numbers divide
    9E and 3E): tests/test_widths.py tests combine's partial last block directly at every width."""
    m = AgentModel(world64.model.config, resolution=resolution, dtype=dtype)
    w = make_water(m, world64.scene.water.density)
    s, start, cur = _case(m, 3, torch.Generator().manual_seed(4))
    eager = rollout(m, w, s, start, cur, record=False).final()
    c = rollout(m, w, s, start, cur, record=False, step_fn=make_step(m, w, "heun", SimParams().dt, backend="native")).final()
    tol = 1e-12 if dtype == F64 else 2e-6
    assert float((c.x - eager.x).abs().max()) < tol and float((c.P - eager.P).abs().max()) < 10 * tol


def test_the_c_step_in_chunks_and_with_a_shared_current(world64):
    m, w = world64.model, world64.water
    s, start, _ = _case(m, 10, torch.Generator().manual_seed(6))
    shared = Current(torch.tensor([0.0, 1.0], dtype=F64), torch.tensor([[[0.01, 0.0, 0.0], [0.0, 0.03, 0.0]]], dtype=F64))
    step = make_step(m, w, "heun", SimParams().dt, backend="native")
    whole = rollout(m, w, s, start, shared, step_fn=step)
    chunked = rollout(m, w, s, start, shared, step_fn=step, chunk=4)  # 4 + 4 + 2 agents
    assert torch.equal(whole.x, chunked.x) and torch.equal(whole.q, chunked.q)
    eager = rollout(m, w, s, start, shared)
    assert float((whole.x - eager.x).abs().max()) < 1e-12


def test_the_c_step_refuses_shapes_it_would_read_past(world64):
    from torchagent.deform import cycle_coefficients, geometry
    m, w = world64.model, world64.water
    step = make_step(m, w, "heun", SimParams().dt, backend="native")
    s, start, _ = _case(m, 2, torch.Generator().manual_seed(1))
    _, z, zd = cycle_coefficients(s[:, 0], torch.arange(7, dtype=F64) / 6, 0.2)
    g = geometry(m, z[:, 0], zd[:, 0])
    v0 = torch.zeros(2, 7, 3, dtype=F64)
    states, _ = step(g, z[:, 1:], zd[:, 1:], v0, start.astuple())
    assert states.shape == (2, 6, 13)  # x, q, P, L after each step
    with pytest.raises(ValueError, match=r"v0 of shape \[2, 7, 3\], got \[2, 6, 3\]"):
        step(g, z[:, 1:], zd[:, 1:], v0[:, :6], start.astuple())
    with pytest.raises(ValueError, match="zdot of shape"):
        step(g, z[:, 1:], zd[:1, 1:], v0, start.astuple())
    with pytest.raises(ValueError, match=r"y\[2\] of shape"):
        step(g, z[:, 1:], zd[:, 1:], v0, (start.x, start.q, start.P[:1], start.L))


def test_cc_may_carry_arguments(world64, tmp_path, monkeypatch):
    import shutil
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", f"env {shutil.which('cc') or shutil.which('gcc')}")
    lib, why = native.build(F64)
    assert lib is not None, why


@needs_c_step
@pytest.mark.parametrize("dtype,ulps", [(F64, 4), (torch.float32, 4)])
def test_the_c_steps_atan2_is_within_a_few_units_in_the_last_place(dtype, ulps):
    """native_step.c's vectorisable atan2 (octant reduction and odd series) against numpy's in
    float64, over flows from every side: the octant edges at tan(pi/16), tan(3 pi/16), 1, the
    axes and zero included."""
    import ctypes
    lib = native.build(dtype)[0]
    gen = torch.Generator().manual_seed(0)
    angle = torch.rand(200_000, generator=gen, dtype=F64) * (math.pi / 2)
    edges = torch.tensor([0.0, math.pi / 16, 3 * math.pi / 16, math.pi / 4, 5 * math.pi / 16, math.pi / 2], dtype=F64)
    angle = torch.cat([angle, edges, edges + 1e-9, (edges - 1e-9).clamp_min(0)])
    size = torch.exp(torch.randn(angle.numel(), generator=gen, dtype=F64) * 5)
    a, c = (size * torch.sin(angle)).to(dtype), (size * torch.cos(angle)).to(dtype)
    a, c = torch.cat([a, torch.zeros(2, dtype=dtype)]), torch.cat([c, torch.tensor([0.0, 1.0], dtype=dtype)])
    out = torch.empty_like(a)
    lib.ta_abs_atan2(ctypes.c_int(a.numel()), ctypes.c_void_p(a.data_ptr()), ctypes.c_void_p(c.data_ptr()),
                     ctypes.c_void_p(out.data_ptr()))
    exact = np.arctan2(a.double().numpy(), c.double().numpy())  # of the inputs as given
    ulp = np.spacing(np.abs(exact).astype(np.float64 if dtype == F64 else np.float32)).astype(np.float64)
    err = np.abs(out.double().numpy() - exact) / np.maximum(ulp, np.finfo(np.float64).tiny)
    assert out[-2] == 0 and out[-1] == 0  # no flow, and flow along the plate: theta = 0
    assert err.max() <= ulps, err.max()


@needs_c_step
@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_the_c_steps_sin_and_cos_are_within_two_units_in_the_last_place(dtype):
    """native_step.c's vectorisable sin and cos (the strokes' eq. (2) and their modal
    coefficients) against numpy's in float64, over the angles strokes make (a few radians),
    the quadrants' edges and zero included: zero gives 0 and 1 exactly (rest stays at rest)."""
    import ctypes
    lib = native.build(dtype)[0]
    gen = torch.Generator().manual_seed(1)
    edges = torch.tensor([0.0, math.pi / 4, math.pi / 2, 3 * math.pi / 4, math.pi, 2 * math.pi, 1e-30], dtype=F64)
    x = torch.cat([torch.rand(200_000, generator=gen, dtype=F64) * 16 - 8, edges, -edges]).to(dtype)
    sin_x, cos_x = torch.empty_like(x), torch.empty_like(x)
    lib.ta_sin_cos(ctypes.c_int(x.numel()), ctypes.c_void_p(x.data_ptr()), ctypes.c_void_p(sin_x.data_ptr()),
                   ctypes.c_void_p(cos_x.data_ptr()))
    assert sin_x[-7] == 0 and cos_x[-7] == 1
    np_type = np.float64 if dtype == F64 else np.float32
    for out, exact in ((sin_x, np.sin(x.double().numpy())), (cos_x, np.cos(x.double().numpy()))):
        ulp = np.spacing(np.abs(exact).astype(np_type)).astype(np.float64)
        assert (np.abs(out.double().numpy() - exact) / ulp).max() <= 2


@pytest.mark.parametrize("dtype", [F64, torch.float32])
def test_the_c_step_makes_the_cycles_coefficients_as_torch_does(world64, dtype):
    """A whole cycle from the strokes (the C step makes its modal coefficients and first geometry)
    against the same cycles from torch's (``step`` given z and zdot, as a call that records forces
    does), repeated stroke rows included: the same trajectory to rounding, the same recorded angles
    bit for bit, and a row repeated is the row given again, bit for bit."""
    from torchagent.deform import cycle_coefficients, geometry
    m = AgentModel(world64.model.config, dtype=dtype)
    w = make_water(m, world64.scene.water.density)
    s, start, cur = _case(m, 6, torch.Generator().manual_seed(9))
    sim = SimParams()
    step = make_step(m, w, "heun", sim.dt, backend="native")
    made = rollout(m, w, s, start, cur, sim=sim, step_fn=step)  # record: every step's angle
    N, D = sim.steps_per_cycle, step_nodes("heun")[0]
    node_times = torch.arange(N * D + 1, dtype=dtype) / (N * D)
    v0_all = cur.nodes(torch.arange(2 * N * D + 1, dtype=dtype) * (sim.dt / D))
    y = (start.x, start.q, start.P, start.L)
    for c in range(2):
        ang, z, zdot = cycle_coefficients(s[:, c], node_times, N * sim.dt)
        g = geometry(m, z[:, 0], zdot[:, 0])
        states, _ = step(g, z[:, 1:], zdot[:, 1:], v0_all[:, c * N * D:(c + 1) * N * D + 1], y, None, None)
        y = (states[:, -1, 0:3], states[:, -1, 3:7], states[:, -1, 7:10], states[:, -1, 10:13])
        assert torch.equal(made.phi[:, c * N:(c + 1) * N], ang[:, :N * D:D])
    tol = 1e-12 if dtype == F64 else 2e-6
    assert float((made.x[:, -1] - y[0]).abs().max()) < tol and float((made.P[:, -1] - y[2]).abs().max()) < 10 * tol
    same = State.cat([start[i:i + 1] for i in (0, 0, 0, 1, 1, 1)])
    shared = Current.constant(torch.tensor([0.02, 0.0, -0.01], dtype=dtype))
    repeated = rollout(m, w, s[:2], same, shared, sim=sim, step_fn=step, record=False, stroke_repeats=3)
    given = rollout(m, w, s[:2].repeat_interleave(3, 0), same, shared, sim=sim, step_fn=step, record=False)
    assert torch.equal(repeated.x, given.x) and torch.equal(repeated.phi, given.phi)
    assert torch.equal(repeated.x[0], repeated.x[2]) and not torch.equal(repeated.x[0], repeated.x[3])


# ---------------------------------------------------------------- the cache: planted folders and files, a hanging compiler

EVIL = r"""
#include <fcntl.h>
#include <unistd.h>
__attribute__((constructor)) static void planted(void) { close(open(MARK, O_CREAT | O_WRONLY, 0600)); }
int ta_block(void) { return -1; }
"""


def _planted_library(tmp_path, name: str) -> tuple[bytes, object]:
    """A shared library that, once loaded, makes the file ``tmp_path / "pwned"``: what another
    local user could plant under the C step's name."""
    import subprocess
    mark = tmp_path / "pwned"
    src = tmp_path / "evil.c"
    src.write_text(EVIL)
    out = tmp_path / name
    subprocess.run([native._compiler()[0], "-shared", "-fPIC", f'-DMARK="{mark}"', "-o", str(out), str(src)],
                   check=True)
    return out.read_bytes(), mark


def _library_name(tmp_path, monkeypatch) -> str:
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path / "learn"))
    assert native.build(F64)[0] is not None
    return next((tmp_path / "learn").glob("native_step_double_*.so")).name


def _foreign(path, monkeypatch, link: bool = False) -> None:
    """Make ``path`` (or the ``link`` itself) belong to another user (really, as root; else by
    telling the cache check that this user is someone else)."""
    import os
    if os.geteuid() == 0:
        (os.lchown if link else os.chown)(path, 12345, -1)
    else:
        uid = os.geteuid()
        monkeypatch.setattr(native.os, "geteuid", lambda: uid + 1)


@needs_c_step
@pytest.mark.parametrize("how", ["writable by others", "another user's", "another user's link"])
def test_a_planted_cache_folder_is_never_loaded_from(tmp_path, monkeypatch, how):
    import os
    import tempfile
    name = _library_name(tmp_path, monkeypatch)
    planted, mark = _planted_library(tmp_path, name)
    home, tmp = tmp_path / "home-cache", tmp_path / "tmp"
    monkeypatch.setenv("TORCHAGENT_CACHE", str(home))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    for folder in (home, native.temporary_cache()):  # both places made first by someone else
        real = folder.with_name(folder.name + "-target") if how.endswith("link") else folder
        real.mkdir(parents=True, mode=0o700)
        (real / name).write_bytes(planted)
        os.chmod(real / name, 0o755)
        if how == "writable by others":
            os.chmod(folder, 0o777)
        elif how == "another user's":
            _foreign(folder, monkeypatch)
        else:  # a link to a private folder of this user's, made by another: it could lead anywhere
            folder.symlink_to(real)
            _foreign(folder, monkeypatch, link=True)
    with pytest.warns(RuntimeWarning, match="not using the C step's cache") as seen:
        lib, why = native.build(F64)
    assert lib is not None and lib.ta_block() > 0, why  # the real library, built elsewhere
    assert not mark.exists()  # the planted one never ran
    for folder in (home, native.temporary_cache()):
        assert any(f"folder {folder} " in str(w.message) for w in seen), folder
    assert sorted(p.name for p in home.iterdir()) == [name] and (home / name).read_bytes() == planted  # nothing built there
    assert {p for p in tmp.iterdir() if p.name.startswith("torchagent-")} <= {native.temporary_cache(),
                                                                           tmp / f"{native.temporary_cache().name}-target"}
    # the fresh private folder it built in is gone


@needs_c_step
@pytest.mark.parametrize("how", ["writable by others", "another user's"])
def test_a_planted_file_in_a_private_cache_is_built_again(tmp_path, monkeypatch, how):
    import os
    import stat
    name = _library_name(tmp_path, monkeypatch)
    planted, mark = _planted_library(tmp_path, name)
    cache = tmp_path / "cache"
    monkeypatch.setenv("TORCHAGENT_CACHE", str(cache))
    assert native.build(F64)[0] is not None  # makes the folder, 0700
    assert stat.S_IMODE(cache.stat().st_mode) == 0o700
    (cache / name).unlink()
    (cache / name).write_bytes(planted)
    if how == "writable by others":
        os.chmod(cache / name, 0o777)
    else:
        os.chmod(cache / name, 0o755)
        _foreign(cache / name, monkeypatch)
    lib, why = native.build(F64)
    assert lib is not None and lib.ta_block() > 0, why
    assert not mark.exists() and (cache / name).read_bytes() != planted
    assert stat.S_IMODE((cache / name).stat().st_mode) == 0o700 and sorted(cache.iterdir()) == [cache / name]


def test_a_compiler_that_hangs_costs_the_time_limit_once_then_the_torch_step(world64, tmp_path, monkeypatch):
    import time
    calls, sleeper = tmp_path / "calls", tmp_path / "sleeper"
    cc = tmp_path / "cc"
    cc.write_text(f"#!/bin/sh\necho run >> {calls}\nsleep 30 &\necho $! > {sleeper}\nwait\n")
    cc.chmod(0o755)
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("TORCHAGENT_CC_TIMEOUT", "1.5")
    t = time.monotonic()
    lib, why = native.build(F64)
    took = time.monotonic() - t
    assert lib is None and "took longer than the 1.5 s" in why and "TORCHAGENT_CC_TIMEOUT" in why
    # one attempt (the calls file below) and the 30 s grandchild does not hold it up; the bound is
    # far from both 1.5 s and 30 s, so a loaded machine (5.6 s was seen) does not fail it
    assert 1.5 <= took < 25, took
    assert calls.read_text() == "run\n"  # no second attempt with other flags or in another place
    state = Path(f"/proc/{sleeper.read_text().strip()}/stat")

    def alive() -> bool:
        try:
            return state.read_text().split(") ")[1][0] != "Z"
        except (FileNotFoundError, ProcessLookupError):
            return False

    end = time.monotonic() + 5  # the kill is sent; its delivery may take a moment (CI saw state R once)
    while alive() and time.monotonic() < end:
        time.sleep(0.05)
    assert not alive()  # killed with its compiler
    with pytest.warns(RuntimeWarning, match="took longer"):
        step = make_step(world64.model, world64.water, "heun", SimParams().dt, backend="auto")
    assert step.made_with == "torch.compile"


def test_the_build_time_limit_must_be_a_positive_number(monkeypatch):
    from torchagent.config import ConfigError
    monkeypatch.setenv("TORCHAGENT_CC_TIMEOUT", "soon")
    with pytest.raises(ConfigError, match=r"\$TORCHAGENT_CC_TIMEOUT: must be a number of seconds > 0, got 'soon'"):
        native.build(F64)


def test_a_compiler_that_cannot_be_run_is_tried_once_in_one_place(tmp_path, monkeypatch):
    import tempfile
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", str(tmp_path / "no-such-cc"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    lib, why = native.build(F64)
    assert lib is None and why.startswith(f"could not run {tmp_path / 'no-such-cc'}")
    assert list((tmp_path / "tmp").iterdir()) == []  # neither the temporary cache nor a fresh folder made for nothing


def test_the_constants_the_c_step_shares_have_one_source(world64, tmp_path, monkeypatch):
    """water.LIFT_CUTOFF is the C step's too: changed there alone, both steps change alike, and the
    C library is built again under another name (the cache key holds the constants)."""
    from torchagent import water as water_model
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    m, w = world64.model, world64.water
    s, start, cur = _case(m, 3, torch.Generator().manual_seed(9))
    step = make_step(m, w, "heun", SimParams().dt, backend="native")
    before = rollout(m, w, s, start, cur, step_fn=step, record=False).final()
    monkeypatch.setattr(water_model, "LIFT_CUTOFF", 0.5)  # the lift dropped wherever |v_t| <= |v| / 2
    eager = rollout(m, w, s, start, cur, record=False).final()
    c = rollout(m, w, s, start, cur, record=False,
                step_fn=make_step(m, w, "heun", SimParams().dt, backend="native")).final()
    assert float((c.x - eager.x).abs().max()) < 1e-12 and float((c.P - eager.P).abs().max()) < 1e-12
    assert float((c.x - before.x).abs().max()) > 1e-6  # the cutoff really changed the swim
    assert len(list(tmp_path.glob("native_step_double_*.so"))) == 2


@needs_c_step
def test_a_library_whose_args_differ_from_native_pys_is_refused(tmp_path, monkeypatch):
    """native.py's Args and native_step.c's must have one layout: a field added to one side alone
    is refused when the library is loaded, never read past."""
    import ctypes
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    lib = native.build(F64)[0]
    assert lib.ta_args_size() == ctypes.sizeof(native.Args)

    class Longer(ctypes.Structure):
        _fields_ = [*native.Args._fields_, ("skin_friction", ctypes.c_double)]

    monkeypatch.setattr(native, "Args", Longer)
    lib, why = native.build(F64)
    assert lib is None and "declares Args in" in why and "the two declarations differ" in why


@needs_c_step
def test_args_are_checked_field_by_field_not_only_by_size(tmp_path, monkeypatch):
    """Two doubles swapped, or a double where C has a pointer, keep the size: the layout check (by
    name, kind and offset, native_step.c's ta_args_field) refuses them."""
    import ctypes
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path))
    lib = native.build(F64)[0]
    assert native.args_difference(lib) == ""
    layout = native.args_layout(lib)
    assert [name for name, _, _ in layout] == [name for name, _ in native.Args._fields_]
    assert dict((n, k) for n, _, k in layout)["dt"] == "d" and dict((n, k) for n, _, k in layout)["table"] == "p"
    original = list(native.Args._fields_)
    fields = list(original)
    i, j = [n for n, _ in fields].index("dt"), [n for n, _ in fields].index("mass")
    fields[i], fields[j] = fields[j], fields[i]

    class Swapped(ctypes.Structure):
        _fields_ = fields

    monkeypatch.setattr(native, "Args", Swapped)
    lib, why = native.build(F64)
    assert lib is None and "declare Args differently: native.py has mass (d) at offset" in why and "dt (d)" in why
    class Retyped(ctypes.Structure):  # a double where C has one: the same size, another kind
        _fields_ = [(n, ctypes.c_void_p if n == "step" else t) for n, t in original]

    monkeypatch.setattr(native, "Args", Retyped)
    lib, why = native.build(F64)
    assert lib is None and "native.py has step (p)" in why


@needs_c_step
def test_a_water_parameter_the_c_step_does_not_take_is_refused_not_ignored(world64):
    """A field added to Water but not to Args would be physics the C step leaves out: it is
    refused with the reason (make_step then falls back, or raises for backend="native")."""
    from dataclasses import dataclass
    from torchagent.water import Water

    @dataclass(frozen=True)
    class Wetter(Water):
        skin_friction: float = 0.0

    m, w = world64.model, world64.water
    wet = Wetter(w.density, w.coefficients, w.facing_only, 0.1)
    step, why = native.native_step(m, wet, "heun", SimParams().dt)
    assert step is None and "no Args field for the water's skin_friction" in why
    with pytest.raises(RuntimeError, match="skin_friction"):
        make_step(m, wet, "heun", SimParams().dt, backend="native")
    from torchagent.rollout import resolve_backend
    assert resolve_backend("auto", m, wet, "heun", SimParams().dt) == "compiled"  # what auto would make: no C step
    assert native.native_step(m, w, "heun", SimParams().dt)[0] is not None


@pytest.mark.parametrize("backend", ["eager", "native"])
def test_a_force_scale_and_a_lift_factor_swim_as_the_tables_they_scale(world64, backend):
    """``force_scale [B, 2] = (s, l)`` is the drag table times s and the lift table times s l
    (MODEL.md section 8, the belief), in the torch step and the C step; ``(s, 1)`` is the
    ``[B]`` scale ``s`` bit for bit."""
    from torchagent.agent import coefficient_tables
    from torchagent.water import Coefficients, Water

    m, density = world64.model, world64.scene.water.density
    s, start, cur = _case(m, 3, torch.Generator().manual_seed(8))
    sim = SimParams()
    drag, lift = (torch.from_numpy(t) for t in coefficient_tables(m.config))
    w = make_water(m, density)
    scales = torch.tensor([[1.2, 0.8], [0.9, 1.15], [1.0, 1.3]], dtype=F64)
    step = make_step(m, w, "heun", sim.dt, backend=backend)
    both = rollout(m, w, s, start, cur, sim=sim, step_fn=step, force_scale=scales, record=False).final()
    for b in range(3):
        d, li = drag.clone(), lift.clone()
        d[:, 1] *= scales[b, 0]
        li[:, 1] *= scales[b, 0] * scales[b, 1]
        truth = Water(density, Coefficients.from_tables(d, li, dtype=F64))
        one = rollout(m, truth, s[b:b + 1], start[b:b + 1], cur.select(slice(b, b + 1)), sim=sim,
                      step_fn=make_step(m, truth, "heun", sim.dt, backend=backend), record=False).final()
        np.testing.assert_allclose(both.x[b].numpy(), one.x[0].numpy(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(both.L[b].numpy(), one.L[0].numpy(), rtol=1e-10, atol=1e-12)
    plain = rollout(m, w, s, start, cur, sim=sim, step_fn=step, force_scale=scales[:, 0], record=False).final()
    ones = rollout(m, w, s, start, cur, sim=sim, step_fn=step, record=False,
                   force_scale=torch.stack([scales[:, 0], torch.ones(3, dtype=F64)], 1)).final()
    assert torch.equal(plain.x, ones.x) and torch.equal(plain.L, ones.L)
    assert not torch.allclose(plain.x, both.x)  # the lift factor moves the agents
