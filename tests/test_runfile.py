"""Run files that grow a cycle at a time (torchagent.runlog, torchagent.npzstream): every
checkpoint, the live player's run and a killed plan's file hold, field for field and bit for bit,
what today's full rebuild (torchagent.runfile.swim_fields) makes from the same cycles; and the
run summary counts the run's own steps per cycle."""
from __future__ import annotations

import json
import sys
import zlib

import numpy as np
import pytest
import torch

from controllers.planner import plan
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.npzstream import GrowingNpz, crc32_combine
from torchagent.runfile import Run, load_run, save_run, swim_fields
from torchagent.runlog import Checkpoint, GrowingRun
from torchagent.scene import build_world

from .conftest import ROOT, SCENES, kill_when_there

TINY = ["path.control_points=[[0,0,0],[0.15,0,0],[0.3,0,0],[0.45,0,0]]", "planner.end_distance=0.2",
        "planner.max_cycles=4", "optimizer.method=cmaes", "optimizer.cmaes.population=6",
        "optimizer.cmaes.generations=3"]


def assert_same_fields(got: dict, want: dict) -> None:
    """The same fields in the same order, each of the same dtype and shape and the same bytes."""
    assert list(got) == list(want)
    for key in want:
        a, b = np.asarray(got[key]), np.asarray(want[key])
        assert (a.dtype, a.shape) == (b.dtype, b.shape), key
        assert a.tobytes() == b.tobytes(), key


@pytest.fixture
def appended(monkeypatch):
    """What every GrowingRun was given, cycle by cycle: the arguments of swim_fields."""
    given: dict[int, dict] = {}
    real = GrowingRun.append

    def append(self, traj, strokes, penalty, record):
        g = given.setdefault(id(self), {"trajs": [], "strokes": [], "penalty": [], "record": {}})
        g["trajs"].append(traj)
        g["strokes"].append(strokes)
        g["penalty"].append(penalty)
        for key, value in record.items():
            g["record"].setdefault(key, []).append(value)
        real(self, traj, strokes, penalty, record)

    monkeypatch.setattr(GrowingRun, "append", append)

    def rebuilt(run: GrowingRun, interrupted: bool) -> dict:
        g = given[id(run)]
        return swim_fields(run.world, g["trajs"], g["strokes"], g["penalty"], g["record"], reached=run.reached,
                           interrupted=interrupted, build=run.build)

    return rebuilt


def test_every_checkpoint_is_the_file_a_full_rebuild_writes(tmp_path, appended):
    worlds = [build_world(load_scene(SCENES / "straight.yaml", TINY + extra))
              for extra in ([], ["water.current=[0, 0.02, 0]"])]
    outputs = [tmp_path / "a.npz", tmp_path / "b.npz"]
    checkpoint, loops = Checkpoint(outputs), []

    def after_cycle(loop):
        checkpoint(loop)
        for s, path in enumerate(outputs):
            want = tmp_path / f"full{s}.npz"
            save_run(want, appended(loop.runs[s], interrupted=True))  # what today's checkpoint wrote
            assert_same_fields(load_run(path), load_run(want))
        loops.append(loop)

    result = plan(worlds, backend="eager", after_cycle=after_cycle)
    assert len(loops) == 4
    for s, path in enumerate(outputs):
        last = load_run(path)
        assert len(last["strokes"]) == 4 and len(last["distance"]) == 4 * 60 + 1 and bool(last["interrupted"])
        assert_same_fields(result.runs[s], appended(loops[-1].runs[s], interrupted=False))
        final = save_run(tmp_path / f"final{s}.npz", result.runs[s])  # what plan writes at the end
        assert_same_fields({k: v for k, v in load_run(final).items() if k != "interrupted"},
                           {k: v for k, v in last.items() if k != "interrupted"})


def test_a_killed_plans_file_is_what_a_full_rebuild_writes_for_its_cycles(tmp_path, appended):
    """Killed at any moment after its first checkpoint, the file holds whole cycles: those a full
    rebuild of the same plan's first cycles writes."""
    out = tmp_path / "r.npz"
    settings = TINY[:-3] + ["planner.max_cycles=30", "planner.end_distance=0.01", "optimizer.method=cmaes",
                            "optimizer.cmaes.population=6", "optimizer.cmaes.generations=3"]
    cmd = [sys.executable, "-m", "torchagent.cli", "plan", str(SCENES / "straight.yaml"), "-o", str(out),
           "--no-compile", "-q"] + sum((["--set", s] for s in settings), [])
    kill_when_there(cmd, out)
    killed = load_run(out)
    cycles = len(killed["strokes"])
    assert bool(killed["interrupted"]) and 1 <= cycles < 30
    loops = []
    world = build_world(load_scene(SCENES / "straight.yaml", settings))
    plan(world, backend="eager", after_cycle=loops.append, stop=lambda: len(loops) == cycles)
    save_run(tmp_path / "full.npz", appended(loops[-1].runs[0], interrupted=True))
    assert_same_fields(killed, load_run(tmp_path / "full.npz"))


def test_records_of_changing_length_are_padded_as_the_full_stack_pads_them(tmp_path, appended):
    """A record longer than the ones before pads those again; a shorter one is padded; 0-d ones stack."""
    world = build_world(load_scene(SCENES / "straight.yaml"))
    run, gen = GrowingRun(world), torch.Generator().manual_seed(1)
    for c, n in enumerate([3, 5, 2, 5, 7, 1]):
        N = 6
        traj = {k: torch.randn(N + 1, d, generator=gen, dtype=world.dtype)
                for k, d in (("x", 3), ("q", 4), ("P", 3), ("L", 3), ("phi", world.model.n_groups), ("current", 3))}
        traj["time"] = torch.arange(c * N, (c + 1) * N + 1, dtype=world.dtype) * 0.1
        run.append(traj, np.full((world.model.n_groups, 2), float(c)), 0.5 * c,
                   {"history": np.arange(n, dtype=float) + c, "rollouts": np.array(10.0 * c)})
        run.write(tmp_path / "g.npz", interrupted=True)
        want = appended(run, interrupted=True)
        assert_same_fields(load_run(tmp_path / "g.npz"), want)
        assert_same_fields(run.fields(interrupted=True), want)
    assert run.fields()["history"].shape == (6, 7) and run.fields()["rollouts"].shape == (6,)


def test_a_growing_npz_is_read_by_numpy_as_the_arrays_it_was_given(tmp_path):
    rng = np.random.default_rng(0)
    a, b = rng.bytes(1000), rng.bytes(70001)
    assert crc32_combine(zlib.crc32(a), zlib.crc32(b), len(b)) == zlib.crc32(a + b)
    assert crc32_combine(zlib.crc32(a), 0, 0) == zlib.crc32(a)
    f, rows = GrowingNpz(), []
    f.set("scene", "name: x\n")
    for c in range(40):
        new = rng.normal(size=(1 + c % 3, 2, 3))
        rows.append(new)
        f.extend("x", new)
        f.set("count", c)
        f.write(tmp_path / "f.npz")
        with np.load(tmp_path / "f.npz", allow_pickle=False) as got:  # the CRCs are checked as it reads
            assert np.array_equal(got["x"], np.concatenate(rows)) and int(got["count"]) == c
            assert str(got["scene"]) == "name: x\n" and got.files == ["scene", "x", "count"]
    with pytest.raises(ValueError, match="do not continue"):
        f.extend("x", np.zeros((1, 3, 3)))
    with pytest.raises(TypeError, match="'bad' is not a plain array"):
        f.set("bad", [{"a": 1}])


def test_the_summary_counts_the_runs_own_steps_per_cycle(tmp_path, capsys):
    """A run file written without steps_per_cycle (as a hand-made or older one) is cut into
    cycles by its scene's sim.steps_per_cycle, here 30, not 60."""
    from torchagent.viz.frames import Playback

    out = tmp_path / "r.npz"
    assert main(["simulate", str(SCENES / "straight.yaml"), "--strokes", str(SCENES / "strokes" / "symmetric.yaml"),
                 "-o", str(out), "--set", "sim.steps_per_cycle=30", "--set", "sim.dt=0.0666"]) == 0
    run = load_run(out)
    save_run(out, {k: v for k, v in run.items() if k != "steps_per_cycle"})
    capsys.readouterr()
    assert main(["report", str(out), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)["advance_per_cycle_bl"]
    x, bl = run["position"], float(run["body_length"])
    assert got == pytest.approx(np.linalg.norm(np.diff(x[::30], axis=0), axis=1).mean() / bl, rel=1e-12)
    assert got != pytest.approx(np.linalg.norm(np.diff(x[::60], axis=0), axis=1).mean() / bl, rel=1e-3)
    pb = Playback(load_run(out), resolution=3)
    assert pb.steps_per_cycle == 30 and pb.info(45).cycle == 2


def test_the_live_players_run_after_some_cycles_is_a_from_scratch_build(appended):
    from controllers.adaptive import AdaptiveController
    from controllers.library import SHIPPED, load_library
    from torchagent.viz.backend import check_offscreen
    from torchagent.viz.frames import Playback
    from torchagent.viz.live import LivePlayer

    check_offscreen()
    world = build_world(load_scene(SCENES / "straight.yaml"))
    p = LivePlayer(world, AdaptiveController(world, load_library(SHIPPED), backend="eager"), off_screen=True,
                   size=(160, 120), resolution=3)
    try:
        for speed in (0.03, 0.0, 0.05):
            p.set_current(speed=speed, azimuth=60.0)
            assert p.next_cycle()
        run = p.run
        want = Run(appended(p.swim.runs[0], interrupted=False))
        want.source = run.source
        assert_same_fields(run, want)
        fresh = Playback(want, resolution=3)
        for key in ("n_frames", "position", "rotation", "phi", "time", "current"):
            a, b = getattr(p.pb, key), getattr(fresh, key)
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes() and np.shape(a) == np.shape(b), key
        assert p.pb.n_frames == 4 * 60 + 1
    finally:
        p.pl.close()


def test_report_names_the_field_and_the_water_the_centre_felt(tmp_path, capsys):
    """In a vortex the run's ``current`` is the water at the centre of mass, and report names the field."""
    out = tmp_path / "r.npz"
    vortex = "{field: vortex, center: [0, 0.6, 0], axis: [0, 0, 1], circulation: 0.2, core_radius: 0.4}"
    assert main(["simulate", str(SCENES / "straight.yaml"), "--strokes", str(SCENES / "strokes" / "symmetric.yaml"),
                 "-o", str(out), "--set", f"water.current={vortex}", "--dtype", "float64"]) == 0
    run = load_run(out)
    r = np.linalg.norm(run["position"][:, :2] - [0.0, 0.6], axis=1)
    speed = 0.2 / (2 * np.pi * r) * (1 - np.exp(-r ** 2 / 0.4 ** 2))  # Lamb-Oseen at the centre
    np.testing.assert_allclose(np.linalg.norm(run["current"], axis=1), speed, rtol=1e-9)
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    line = next(ln for ln in capsys.readouterr().out.splitlines() if "water felt" in ln)
    assert "a field: vortex" in line and f"{speed.mean():.4f} m/s on average" in line, line
