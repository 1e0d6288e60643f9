"""The C step at every vector width and for several compiler targets, on whatever machine runs the
suite: GCC's and Clang's vector extension lowers a 16-, 32- or 64-byte vector to what
the CPU has, so each width is the eager step's physics here as on the machine it is meant for."""
from __future__ import annotations

from pathlib import Path

import ctypes
from dataclasses import replace

import numpy as np
import pytest
import torch

from torchagent import native
from torchagent.backends import NativeStep
from torchagent.config import ConfigError
from torchagent.rollout import Current, SimParams, rollout, start_state

from .conftest import needs_c_step, random_strokes
from .test_fields import QUICK, _flow_current, _sum_raw

F64 = torch.float64
WIDTHS = native.VEC_BYTES


def _step(m, w, integrator, dt, **target):
    step, why = native.native_step(m, w, integrator, dt, **target)
    if step is None and "cannot run here" in why or step is None and "does not know the target" in why:
        pytest.skip(why)
    assert step is not None, why
    return NativeStep(step)


def _swim(model, batch: int, seed: int, cycles: int = 2):
    gen = torch.Generator().manual_seed(seed)
    s = random_strokes(gen, batch, cycles, model.n_groups, dtype=F64).to(model.dtype)
    direction = torch.nn.functional.normalize(torch.randn(batch, 3, generator=gen, dtype=F64), dim=1)
    start = start_state(model, 0.3 * torch.randn(batch, 3, generator=gen, dtype=F64), direction)
    times = torch.tensor([0.0, 0.5, 1.5], dtype=F64)
    cur = Current(times, 0.05 * torch.randn(batch, 3, 3, generator=gen, dtype=F64))
    scale = torch.stack([0.8 + 0.4 * torch.rand(batch, generator=gen, dtype=F64),
                         0.7 + 0.6 * torch.rand(batch, generator=gen, dtype=F64)], 1)
    return s, start, cur, scale


def _close(a, b, tol: float) -> None:
    for k in ("x", "q", "P", "L"):
        x, y = getattr(a, k), getattr(b, k)
        err = float((x - y).abs().max())
        assert err <= tol * max(1.0, float(y.abs().max())), (k, err)


@pytest.mark.parametrize("integrator", ["euler", "heun", "rk4"])
@pytest.mark.parametrize("width", WIDTHS)
def test_every_width_is_the_eager_step_in_float64(world64, width, integrator):
    """In a current that changes, with a force scale and a lift factor per agent, to 1e-12."""
    m, w = world64.model, world64.water
    sim = replace(SimParams(), integrator=integrator)
    step = _step(m, w, integrator, sim.dt, vec_bytes=width)
    assert step.target.vec_bytes == width and step.build["step_vec_bytes"] == width
    s, start, cur, scale = _swim(m, 5, 3)
    eager = rollout(m, w, s, start, cur, sim=sim, force_scale=scale)
    c = rollout(m, w, s, start, cur, sim=sim, force_scale=scale, step_fn=step)
    _close(c, eager, 1e-12)
    assert float(eager.P.abs().max()) > 0.1  # the agents really swam


@pytest.mark.parametrize("width", WIDTHS)
def test_every_width_is_the_eager_step_in_a_field(world64, width):
    """Every field kind at once (a vortex, a jet, a shear, a scheduled uniform part, turbulence),
    with a force scale and a lift factor, Heun and RK4."""
    m, w = world64.model, world64.water
    cur = _flow_current(_sum_raw())
    for integrator in ("heun", "rk4"):
        sim = replace(QUICK, integrator=integrator)
        s, start, _, scale = _swim(m, 4, 7, cycles=1)
        eager = rollout(m, w, s, start, cur, sim=sim, force_scale=scale)
        c = rollout(m, w, s, start, cur, sim=sim, force_scale=scale,
                    step_fn=_step(m, w, integrator, sim.dt, vec_bytes=width))
        _close(c, eager, 1e-12)


@pytest.mark.parametrize("width", WIDTHS)
def test_every_width_gives_the_same_bits_on_any_number_of_threads(world64, width):
    m, w = world64.model, world64.water
    step = _step(m, w, "heun", SimParams().dt, vec_bytes=width)
    s, start, cur, scale = _swim(m, 12, 8, cycles=1)
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = rollout(m, w, s, start, cur, step_fn=step, force_scale=scale, record=False).final()
        torch.set_num_threads(3)
        three = rollout(m, w, s, start, cur, step_fn=step, force_scale=scale, record=False).final()
    finally:
        torch.set_num_threads(threads)
    assert all(torch.equal(a, b) for a, b in zip(one.astuple(), three.astuple()))


@pytest.mark.parametrize("dtype", [F64, torch.float32])
@pytest.mark.parametrize("width", WIDTHS)
def test_combine_with_a_partial_last_block_at_every_width(width, dtype):
    """native_step.c's combine directly: a sparse basis whose output count no block width divides
    (the jellyfish's 9E and 3E are multiples of 8, so at 16 bytes its blocks are all whole), with
    and without the rest to add; the numbers past N are never written."""
    lib, why = native.build(dtype, vec_bytes=width)
    assert lib is not None, why
    W = lib.ta_block()
    assert W == 2 * width // (8 if dtype == F64 else 4)
    gen = torch.Generator().manual_seed(width)
    K2, N = 6, 5 * W + 3
    basis = torch.randn(K2, N, generator=gen, dtype=F64) * (torch.rand(K2, N, generator=gen) < 0.4)
    basis[:, W:2 * W] = 0  # a block no mode moves
    basis[2, 2 * W:] = 0  # a mode that moves only some blocks
    basis = basis.to(dtype)
    blocks, start, mode, data = native.block_basis(basis, W)
    assert blocks == 6 and int(start[2] - start[1]) == 0
    z = torch.randn(K2, generator=gen, dtype=F64).to(dtype)
    rest = torch.zeros(blocks * W, dtype=dtype)
    rest[:N] = torch.randn(N, generator=gen, dtype=F64).to(dtype)
    P = ctypes.c_void_p
    for add in (None, rest):
        out = torch.full((N + 4,), 7.0, dtype=dtype)  # 4 guards past N
        lib.ta_combine(ctypes.c_int(N), ctypes.c_int(blocks), P(start.data_ptr()), P(mode.data_ptr()),
                       P(data.data_ptr()), P(z.data_ptr()), None if add is None else P(add.data_ptr()),
                       P(out.data_ptr()))
        want = z.double() @ basis.double() + (0 if add is None else add[:N].double())
        tol = 1e-13 if dtype == F64 else 2e-5
        np.testing.assert_allclose(out[:N].double().numpy(), want.numpy(), rtol=tol, atol=tol)
        assert torch.equal(out[N:], torch.full((4,), 7.0, dtype=dtype))


@pytest.mark.parametrize("march", ["x86-64-v2", "x86-64-v3", "x86-64-v4"])
def test_each_x86_target_at_its_own_width_is_the_eager_step(world64, march):
    """Built for a common target at the width its instruction sets give (skipped, with the reason,
    where the compiler lacks the target or this CPU cannot run it)."""
    import platform
    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip(f"{march} is an x86 target; this machine is {platform.machine()}")
    m, w = world64.model, world64.water
    step = _step(m, w, "heun", SimParams().dt, march=march)
    assert step.target.vec_bytes == {"x86-64-v2": 16, "x86-64-v3": 32, "x86-64-v4": 64}[march]
    assert step.build["step_target"] == march
    s, start, cur, scale = _swim(m, 4, 5, cycles=1)
    _close(rollout(m, w, s, start, cur, force_scale=scale, step_fn=step),
           rollout(m, w, s, start, cur, force_scale=scale), 1e-12)


def test_a_target_this_cpu_cannot_run_is_refused_not_loaded():
    """A build for instruction sets this CPU lacks would die with SIGILL at its first call: it is
    refused with what the CPU lacks. Found among targets the compiler knows."""
    for march in ("x86-64-v4", "sapphirerapids", "graniterapids", "armv9-a+sve2", "armv8.6-a+sve"):
        try:
            target = native.resolve_target(march)
        except native._Failed:
            continue
        if target.unfit:
            lib, why = native.build(F64, march=march)
            assert lib is None and why.startswith(f"the C step's target {march} (given) cannot run here: "
                                                  "this CPU lacks ")
            return
    pytest.skip("this CPU runs every target tried")


def test_a_target_the_compiler_lacks_is_one_line(world64):
    lib, why = native.build(F64, march="no-such-cpu-9")
    assert lib is None and "does not know the target no-such-cpu-9 (given)" in why
    assert "\n" not in why
    step, why = native.native_step(world64.model, world64.water, "heun", 0.03, march="no-such-cpu-9")
    assert step is None and "no-such-cpu-9" in why


def test_the_environment_picks_the_target_and_bad_values_name_the_variable(monkeypatch):
    monkeypatch.setenv("TORCHAGENT_VEC_BYTES", "32")
    lib, why = native.build(F64)
    assert lib is not None, why
    assert lib.ta_vec_bytes() == 32 and lib.target.forced and lib.target.describe().endswith("32-byte vectors (set)")
    monkeypatch.setenv("TORCHAGENT_VEC_BYTES", "48")
    with pytest.raises(ConfigError, match=r"\$TORCHAGENT_VEC_BYTES: must be one of 16, 32, 64 \(bytes\), got '48'"):
        native.build(F64)
    monkeypatch.delenv("TORCHAGENT_VEC_BYTES")
    monkeypatch.setenv("TORCHAGENT_MARCH", "native -O0")
    with pytest.raises(ConfigError, match=r"\$TORCHAGENT_MARCH: must be a compiler target"):
        native.build(F64)


def test_a_common_targets_key_is_the_same_on_every_processor(monkeypatch):
    """A Ray cluster building one target (TORCHAGENT_MARCH=x86-64-v3) has one build key on every
    node with the same compiler; a native build's key holds the processor, so a library built on
    another CPU (a shared home directory) is never loaded here."""
    import platform
    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip(f"x86-64-v3 is an x86 target; this machine is {platform.machine()}")
    cc, src = native._compiler(), native.SOURCE.read_bytes()
    common, here = native.resolve_target("x86-64-v3"), native.resolve_target("native")
    keys = [(native.build_key(F64, common, cc, src), native.build_key(F64, here, cc, src))]
    monkeypatch.setattr(native, "_cpu", lambda: "model name : Another CPU\nflags : sse2")
    keys.append((native.build_key(F64, common, cc, src), native.build_key(F64, here, cc, src)))
    assert keys[0][0] == keys[1][0] and keys[0][1] != keys[1][1]
    assert native.build_key(F64, replace(common, vec_bytes=16), cc, src) != keys[0][0]  # the width is in it


def _version(main, capsys) -> str:
    with pytest.raises(SystemExit):
        main(["--version"])
    return capsys.readouterr().out


@needs_c_step
def test_version_says_what_the_c_step_is_built_for(monkeypatch, capsys):
    from torchagent.cli import main
    with pytest.raises(SystemExit) as done:
        main(["--version"])
    out = capsys.readouterr().out
    target = native.build(torch.float32)[0]
    assert done.value.code == 0 and out.startswith("torchagent ")
    assert f"C step: {target.target.describe()}; float32 build key {target.key}, built ($TORCHAGENT_MARCH" in out
    assert "auto picks: the C step (native) on the CPU (pinned by $TORCHAGENT_AUTO)" in out  # as the suite pins it
    monkeypatch.delenv("TORCHAGENT_AUTO")
    from torchagent.backends import Calibration, cached_calibration, calibration_file
    folder = Path(target.folder)
    path = calibration_file(torch.float32, target.key, folder)
    had = path.read_text() if path.is_file() else None
    try:
        path.unlink(missing_ok=True)
        main_out = _version(main, capsys)
        assert "unless a short calibration at its first use finds the eager step faster" in main_out
        path.write_text('{"native_s": 0.004, "eager_s": 0.002, "batch": 64, "steps": 10, "cpu": "a CPU"}')
        assert cached_calibration(torch.float32) == Calibration(0.004, 0.002, cpu="a CPU")
        assert "auto picks: the eager step on the CPU (calibrated on a CPU: the C step 4.00 ms" in _version(main, capsys)
    finally:
        path.unlink(missing_ok=True)
        if had is not None:
            path.write_text(had)
    monkeypatch.setenv("TORCHAGENT_MARCH", "no-such-cpu-9")
    with pytest.raises(SystemExit):
        main(["--version"])
    out = capsys.readouterr().out
    assert "C step: cannot be had here (" in out and "no-such-cpu-9" in out and "auto picks: torch.compile" in out


def test_a_compiler_without_native_builds_its_default_and_refuses_an_untold_target(tmp_path, monkeypatch, capsys):
    """A compiler that knows no -march=native: the C step is built for the compiler's own target
    (its width from its macros), ``--version`` says the same, and a named target is refused, since
    whether this CPU runs it cannot be told (loading it could die with SIGILL)."""
    import shutil
    import tempfile
    from torchagent.cli import main
    real = shutil.which("cc") or shutil.which("gcc")
    wrapper = tmp_path / "cc-without-native"
    wrapper.write_text('#!/bin/sh\nfor a in "$@"; do case "$a" in -march=native|-mcpu=native) '
                       'echo "unknown target native" >&2; exit 1;; esac; done\n' f'exec {real} "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.setenv("CC", str(wrapper))
    monkeypatch.setenv("TORCHAGENT_CACHE", str(tmp_path / "cache"))
    for name in ("TORCHAGENT_MARCH", "TORCHAGENT_VEC_BYTES"):  # the build's own choice, whatever this shell set
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    with pytest.raises(SystemExit):
        main(["--version"])
    out = capsys.readouterr().out
    assert "C step: default, " in out and "built at its first use" in out
    lib, why = native.build(torch.float32)  # the dtype --version describes
    assert lib is not None, why
    assert lib.target.march == "default" and lib.target.flags()[-1] == f"-DTA_VEC_BYTES={lib.ta_vec_bytes()}"
    with pytest.raises(SystemExit):
        main(["--version"])
    assert "built ($TORCHAGENT_MARCH" in capsys.readouterr().out
    lib, why = native.build(F64, march="x86-64-v2")
    assert lib is None and "knows no native target, so whether this CPU runs x86-64-v2 cannot be told" in why
