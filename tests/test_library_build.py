"""Building a controller library: the sweep spec and its cells, the build, resuming after a kill or Ctrl-C,
shards of another step, version or spec, and Ray."""
from __future__ import annotations

import math
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch

from controllers.build import build_shard
from controllers.context import CONTEXT_SIZE
from controllers.library import load_library, save_library
from controllers.sweep import load_spec, path_shape
from torchagent.cli import main
from torchagent.path import CubicPath
from torchagent.scene import build_world

from .conftest import C_STEP_BUILD, ROOT, kill_when_there, wait_for_file
from .library_helpers import _spec_file


def test_a_library_holds_one_entry_per_swum_cycle(small_library):
    spec, out = small_library
    lib = load_library(out)
    cells = spec.cells()
    assert lib.n_cells == len(cells) == 2 * 2 * 2  # (still + 1 current) x (straight + left) x (on + off path)
    assert lib.n_entries == int(lib["cell_cycles"].sum()) == 2 * len(cells)
    assert lib["context"].shape == (lib.n_entries, CONTEXT_SIZE)
    assert lib["runners_up"].shape[1:] == (3, 8, 2) and np.all(lib["runner_penalty"] >= lib["penalty"][:, None] - 0.05)
    assert set(lib["cell_start"].tolist()) == {"on_path", "perturbed"}
    # the water relative to the agent in the first cycle of an on-path cell is the current itself
    first = (lib["cycle"] == 0) & (lib["cell_start"][lib["cell"]] == "on_path")
    speed = np.linalg.norm(lib["context"][first, :3], axis=1) * lib["body_length"] / (0.0333 * 60)
    np.testing.assert_allclose(speed, np.linalg.norm(lib["cell_current"][lib["cell"][first]], axis=1), atol=1e-6)
    # an entry's strokes are those its cell's swim chose in that cycle
    shard0 = build_shard(spec, 0)
    np.testing.assert_array_equal(shard0["strokes"], lib["strokes"][: len(shard0["strokes"])])


def test_a_killed_build_resumes_to_the_same_library(tmp_path, small_library):
    spec_path = _spec_file(tmp_path, **C_STEP_BUILD)
    _, whole = small_library
    out = tmp_path / "lib.npz"
    parts = tmp_path / "lib.npz.parts"
    cmd = [sys.executable, "-m", "torchagent.cli", "library", "build", str(spec_path), "-o", str(out), "-q"]
    kill_when_there(cmd, parts / "shard-00001.npz")
    assert not out.exists() and (parts / "shard-00000.npz").exists()
    kept = sorted(parts.glob("shard-*.npz"))
    for p in kept:  # whatever the kill interrupted, every file left there loads
        np.load(p, allow_pickle=False)["penalty"]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not parts.exists()
    a, b = load_library(out), load_library(whole)
    for key in a:
        if key not in ("built", "build_seconds"):
            assert np.array_equal(a[key], b[key]), key


def test_ctrl_c_keeps_the_finished_shards(tmp_path):
    spec_path = _spec_file(tmp_path, **C_STEP_BUILD)
    out = tmp_path / "lib.npz"
    cmd = [sys.executable, "-m", "torchagent.cli", "library", "build", str(spec_path), "-o", str(out), "-q"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for_file(proc, tmp_path / "lib.npz.parts" / "shard-00000.npz")  # the first shard is kept: Ctrl-C now
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stderr[-2000:]
    assert "rerun the same command to continue" in stdout and "Traceback" not in stderr
    assert not out.exists() and 1 <= len(list((tmp_path / "lib.npz.parts").glob("shard-*.npz"))) < 4


def test_a_shard_made_with_another_step_is_made_again(tmp_path):
    """The steps differ in the last bits, so a library's entries all come from one: a build
    resumes only the shards its own step made (a shard from before the C step says only whether
    it was compiled), and names the step in each shard."""
    from controllers.build import build_backend
    from controllers.shards import save_shard, shard_problem, step_build

    spec = load_spec(_spec_file(tmp_path))
    eager, native, compiled = (step_build(k) for k in ("eager", "native", "compiled"))
    assert build_backend(spec) == "eager" and build_backend(spec, "auto") == "native"
    assert build_backend(spec, "compiled") == "compiled"
    parts = tmp_path / "parts"
    parts.mkdir()
    fields = build_shard(spec, 0)
    assert str(fields["step"]) == "eager" and str(fields["step_target"]) == "" and int(fields["step_vec_bytes"]) == 0
    save_shard(parts, spec.digest, 0, fields)
    assert not shard_problem(parts, spec.digest, 0, eager) and shard_problem(parts, spec.digest, 0, native)
    old = {k: v for k, v in fields.items() if k not in ("step", "step_target", "step_vec_bytes")}
    save_library(parts / "shard-00000.npz", old | {"spec_digest": np.array(spec.digest), "shard": np.int64(0),
                                                   "compiled": np.bool_(True)})
    # a shard from before steps recorded their target is made again whatever the step (its merge
    # would have no target to record)
    assert shard_problem(parts, spec.digest, 0, compiled) == ("made with the torch.compile step before files recorded "
                                                              "the step's target, this build runs the torch.compile step")
    assert shard_problem(parts, spec.digest, 0, eager).startswith("made with the torch.compile step before")
    save_shard(parts, spec.digest, 0, old | {"step": np.array("eager")})  # a step, no target
    assert shard_problem(parts, spec.digest, 0, eager).startswith("made with the eager step before files recorded")
    save_shard(parts, spec.digest, 0, old | {"step": np.array("torch.compile"), "step_target": np.array(""),
                                             "step_vec_bytes": np.int64(0)})
    assert not shard_problem(parts, spec.digest, 0, compiled)
    assert shard_problem(parts, spec.digest, 0, eager) == "made with the torch.compile step, this build runs the eager step"
    # a C step's shard is made again where this build's C step has another target or width, or
    # where it recorded none (before targets were recorded)
    assert native["step"] == "native" and native["step_vec_bytes"] in (16, 32, 64)
    other = {"step": "native", "step_target": "x86-64-v3", "step_vec_bytes": 32}
    if (native["step_target"], native["step_vec_bytes"]) == ("x86-64-v3", 32):
        other = {"step": "native", "step_target": "x86-64-v2", "step_vec_bytes": 16}
    save_shard(parts, spec.digest, 0, old | {k: np.array(v) for k, v in other.items()})
    assert not shard_problem(parts, spec.digest, 0, other)
    assert shard_problem(parts, spec.digest, 0, native) == (
        f"made with the native step for {other['step_target']} with {other['step_vec_bytes']}-byte vectors, this "
        f"build runs the native step for {native['step_target']} with {native['step_vec_bytes']}-byte vectors")
    save_shard(parts, spec.digest, 0, old | {"step": np.array("native")})
    assert shard_problem(parts, spec.digest, 0, native).startswith(
        "made with the native step for a target it did not record before files recorded the step's target")


def test_a_resumed_build_makes_again_the_shards_of_another_torchagent_version(tmp_path, capsys):
    """And those of none (made before shards recorded it), saying so; the library is the one an
    uninterrupted build makes."""
    import torchagent
    from controllers.shards import prepare_parts, save_shard

    spec_path = _spec_file(tmp_path, **{"sweep.sample": 2, "sweep.shard_size": 1, "sweep.compile": True})  # C step: quick
    spec, out = load_spec(spec_path), tmp_path / "lib.npz"
    fresh = [build_shard(spec, i) for i in range(2)]
    assert all(str(f["torchagent_version"]) == torchagent.__version__ for f in fresh)
    parts = prepare_parts(out, spec.text)
    save_shard(parts, spec.digest, 0, fresh[0] | {"torchagent_version": np.array("0.0.1")})
    save_shard(parts, spec.digest, 1, {k: v for k, v in fresh[1].items() if k != "torchagent_version"})
    code = main(["library", "build", str(spec_path), "-o", str(out), "-q"])
    said = capsys.readouterr().out
    assert code == 0
    v = torchagent.__version__
    assert f"1 shard in {out}.parts made by torchagent 0.0.1, this is {v}: building it again" in said
    assert f"1 shard in {out}.parts made by a torchagent that recorded no version, this is {v}: building it again" in said
    assert np.array_equal(load_library(out)["strokes"], np.concatenate([f["strokes"] for f in fresh]))


def test_ray_nodes_get_this_code_and_are_checked_before_the_build(monkeypatch):
    import torchagent
    import controllers
    from controllers.shards import node_facts, node_mismatch, ray_init_options

    for name in ("TORCHAGENT_MARCH", "TORCHAGENT_VEC_BYTES"):  # no target set here (the next test sets one)
        monkeypatch.delenv(name, raising=False)

    assert ray_init_options("ray://head:10001")["runtime_env"] == {"py_modules": [torchagent, controllers]}
    assert "runtime_env" not in ray_init_options(None) and ray_init_options(None)["num_cpus"] >= 1
    head = node_facts("native", "float32")
    assert head["torchagent"] == torchagent.__version__ and head["C step"] == "" and head["torch"] == torch.__version__
    assert node_mismatch(head, dict(head), "10.0.0.2") == ""
    assert node_mismatch(head, head | {"torch": "2.12.0"}, "10.0.0.2") == \
        f"node 10.0.0.2 runs torch 2.12.0, this machine {torch.__version__}"
    assert node_mismatch(head, head | {"C step": "no C compiler (cc, gcc or clang; or set CC)"}, "n3").startswith(
        "node n3 cannot build the C step this build runs (no C compiler")
    assert head["C target"].startswith("the native step for ")
    node = head | {"C target": "the native step for native (Another CPU) with 32-byte vectors"}
    assert node_mismatch(head, node, "n4") == (
        f"node n4 runs the native step for native (Another CPU) with 32-byte vectors, this machine {head['C target']}: "
        "set TORCHAGENT_MARCH to one target (e.g. x86-64-v3) on every node")


def test_the_c_steps_target_travels_to_ray_workers(monkeypatch):
    """TORCHAGENT_MARCH and TORCHAGENT_VEC_BYTES set here are set on every Ray worker, local or
    on a cluster, so that every node builds the target the head checks."""
    import torchagent
    import controllers
    from controllers.shards import ray_init_options

    monkeypatch.setenv("TORCHAGENT_MARCH", "x86-64-v3")
    monkeypatch.delenv("TORCHAGENT_VEC_BYTES", raising=False)
    assert ray_init_options(None)["runtime_env"] == {"env_vars": {"TORCHAGENT_MARCH": "x86-64-v3"}}
    assert ray_init_options("ray://head:10001")["runtime_env"] == {
        "py_modules": [torchagent, controllers], "env_vars": {"TORCHAGENT_MARCH": "x86-64-v3"}}


def test_shards_of_another_spec_are_never_mixed_in(tmp_path, capsys):
    spec_a = _spec_file(tmp_path)
    out = tmp_path / "lib.npz"
    parts = tmp_path / "lib.npz.parts"
    parts.mkdir()
    (parts / "spec.yaml").write_text("something else")
    code = main(["library", "build", str(spec_a), "-o", str(out), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "holds the shards of a different spec" in err


def test_the_ray_engine_builds_the_same_library(tmp_path, small_library):
    pytest.importorskip("ray")
    _, whole = small_library
    out = tmp_path / "ray.npz"
    code = main(["library", "build", str(_spec_file(tmp_path, **C_STEP_BUILD)), "-o", str(out), "--engine", "ray", "-q"])
    assert code == 0
    a, b = load_library(out), load_library(whole)
    for key in a:
        if key not in ("built", "build_seconds"):
            assert np.array_equal(a[key], b[key]), key


@pytest.mark.parametrize("change,message", [
    ({"sweep.currents.speeds": [-0.1]}, "sweep.currents.speeds: must be > 0"),
    ({"sweep.currents.directions": 5}, "sweep.currents.directions: a count must be 6, 14 or 26"),
    ({"sweep.paths.shapes": ["zigzag"]}, "sweep.paths.shapes: must be a non-empty list of"),
    ({"sweep.sample": 100}, "sweep.sample: asks for 100 cells, the sweep has 8"),
    ({"sweep.shards": 3}, "sweep.shards: unknown key"),
    ({"water.current": [0, 0, 0.1]}, "water.current: is set per cell by sweep.currents"),
    ({"optimizer.method": "annealing"}, "optimizer.method: must be one of mgg, cmaes"),
    ({"sweep.starts.cruise": {"speed": [0.05, -0.05]}}, "sweep.starts.cruise.speed: must be [low, high]"),
    ({"sweep.starts.cruise": {"roll": 10}}, "sweep.starts.cruise.roll: unknown key"),
    ({"sweep.starts.on_path": False, "sweep.starts.perturbed": 0}, "sweep.starts.on_path: no starts"),
    ({"sweep.fields": [{"field": "vortex", "center": [0, 0, 0], "axis": [0, 0, 1], "circulation": 0.1,
                        "core_radius": -1}]}, "sweep.fields[0].core_radius: must be >= 1e-06"),
    ({"sweep.fields": {"field": "jet"}}, "sweep.fields: must be a list of field mappings"),
])
def test_bad_specs_fail_with_one_line(tmp_path, capsys, change, message):
    spec = _spec_file(tmp_path, **change)
    code = main(["library", "build", str(spec), "-o", str(tmp_path / "lib.npz")])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "spec.yaml" in err and len(err.strip().splitlines()) == 1, err


CRUISE = {"count": 3, "offset": 0.15, "heading": 15.0, "speed": [-0.05, -0.01], "drift": 0.02, "spin": 0.03}


def test_cruise_starts_are_under_way_near_the_path_within_their_bounds(tmp_path):
    spec = load_spec(_spec_file(tmp_path, **{"sweep.starts": {"on_path": False, "perturbed": 0, "cruise": CRUISE}}))
    cells = spec.cells()
    assert len(cells) == 2 * 2 * 3 and {c.start for c in cells} == {"cruise"}
    bl = 0.84
    rolls = []
    for cell in cells:
        scene = spec.scene(cell, bl)
        st, p = scene.start, scene.path
        t = (p[1] - p[0]) / np.linalg.norm(p[1] - p[0])
        h, v = np.array(st.heading), np.array(st.velocity)
        assert np.linalg.norm(np.array(st.position) - p[0]) <= 0.15 * bl + 1e-12
        assert math.degrees(math.acos(min(1.0, float(h @ t)))) <= 15.0 + 1e-9
        assert -0.05 <= v @ h <= -0.01 and np.linalg.norm(v - (v @ h) * h) <= 0.02 + 1e-12
        assert np.linalg.norm(st.spin) <= 0.03 + 1e-12 and 0.0 <= st.roll < 360.0
        rolls.append(st.roll)
    assert np.ptp(rolls) > 90  # rolled every way, not about one angle
    world = build_world(spec.scene(cells[0], bl), dtype="float64")
    start = world.start(1)
    np.testing.assert_allclose(start.P[0].numpy() / world.model.mass, spec.scene(cells[0], bl).start.velocity)


def test_path_shapes_turn_the_way_they_are_named():
    bl = 0.84
    for shape, axis, sign in (("left", 1, 1), ("right", 1, -1), ("up", 2, 1), ("down", 2, -1)):
        ctrl = path_shape(shape, 0.5, 3.0, bl)
        assert sign * ctrl[3, axis] > 0.3 * bl and np.allclose(ctrl[0], 0)
        p = CubicPath(torch.tensor(ctrl))
        u = torch.linspace(0, 1, 201, dtype=torch.float64)[None]
        pts = p.point(u)[0]
        length = (pts[1:] - pts[:-1]).norm(dim=-1).sum()
        assert float(length) == pytest.approx(3.0 * bl, rel=0.02)  # an arc of the asked length
    s = path_shape("s_left", 0.5, 3.0, bl)
    assert s[1, 1] > 0 > s[2, 1] and s[3, 1] == 0


VORTEX = {"field": "vortex", "center": [1.0, 1.0, 0.0], "axis": [0.0, 0.0, 2.0], "circulation": 0.2, "core_radius": 0.5}


def test_a_sweep_over_fields_swims_every_cell_again_in_each_field_one_field_a_shard(tmp_path):
    plain = load_spec(_spec_file(tmp_path))
    spec = load_spec(_spec_file(tmp_path, **{"sweep.fields": [VORTEX], "sweep.shard_size": 3}))
    cells, n = spec.cells(), len(plain.cells())
    assert len(cells) == 2 * n and [c.field for c in cells[:n]] == [""] * n
    assert [(c.current, c.shape, c.start) for c in cells[n:]] == [(c.current, c.shape, c.start) for c in plain.cells()]
    assert all(len({c.field for c in shard}) == 1 for shard in spec.shards())  # a batch swims one field
    assert sum(len(shard) for shard in spec.shards()) == len(cells)
    moving = next(c for c in cells[n:] if any(c.current))
    scene = spec.scene(moving, 0.84)
    world = build_world(scene, dtype="float64")
    at = torch.tensor([[[1.0, 1.5, 0.0]]], dtype=torch.float64)
    felt = world.current.velocity_at(at, torch.zeros(1, dtype=torch.float64))[0, 0].numpy()
    rho = 0.5  # the vortex (unit axis) at 0.5 m from its axis, plus the cell's current
    speed = 0.2 / (2 * math.pi * rho) * (1 - math.exp(-rho ** 2 / 0.5 ** 2))
    np.testing.assert_allclose(felt, np.array(moving.current) + [-speed, 0.0, 0.0], atol=1e-12)
    assert spec.scene(cells[0], 0.84).water.current.flow.empty  # the uniform cells are as before


def test_a_shard_in_a_field_records_its_field_and_the_water_at_each_centre(tmp_path):
    spec = load_spec(_spec_file(tmp_path, **{"sweep.fields": [VORTEX], "planner.max_cycles": 1}))
    index = next(i for i, shard in enumerate(spec.shards()) if shard[0].field)
    out = build_shard(spec, index, backend="eager")
    cells = spec.shards()[index]
    assert list(out["cell_field"]) == [c.field for c in cells] and all(out["cell_field"])
    world = build_world(spec.scene(cells[0], 0.84), dtype="float64")
    row = int(np.flatnonzero(out["cell"] == cells[0].index)[0])  # its first cycle: the scene's start
    at = torch.as_tensor(out["position"][row])[None, None]
    felt = world.current.velocity_at(at, torch.zeros(1, dtype=torch.float64))[0, 0].numpy()
    np.testing.assert_allclose(out["water"][row], felt, rtol=1e-6, atol=1e-9)  # float32 build vs float64 here
    assert np.linalg.norm(felt - np.array(cells[0].current)) > 1e-3  # the field is felt, not the cell's current alone
