"""``torchagent library grow``: situations collected from the adaptive controller's swims,
searched as new cells from exactly those states, added to the library; resumable after a kill,
the same on Ray; exact starts in scenes; bad input in one line."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import yaml

from controllers.build import build_backend
from controllers.grow import BAND, collect_shard, grow_library, load_job
from controllers.library import load_library
from torchagent.bezier import split3
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.path import CubicPath
from torchagent.scene import build_world

from .conftest import FAST_STEP, ROOT, SCENES, kill_when_there
from .library_helpers import _tampered

PLAIN = ("built", "build_seconds")  # fields that say when, not what


@pytest.fixture(scope="module")
def cases_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("cases")
    (d / "short.yaml").write_text(yaml.safe_dump({
        "agent": str(SCENES / "agents" / "jellyfish.yaml"),
        "path": {"control_points": [[0, 0, 0], [0.3, 0, 0], [0.6, 0.05, 0], [0.9, 0.1, 0]]},
        "sim": {"dt": 0.0333, "steps_per_cycle": 60, "resolution": 4}, "planner": {"max_cycles": 3}, "seed": 0}))
    path = d / "cases.yaml"
    path.write_text(yaml.safe_dump({"cases": [{"name": "side", "scene": "short.yaml", "current": [0.0, 0.04, 0.0]},
                                              {"name": "below", "scene": "short.yaml", "current": [0.01, 0.0, -0.035]}]}))
    return path


def _args(lib, cases, out):
    return ["library", "grow", str(lib), str(cases), "-o", str(out), "--perturbations", "1", "--cycles", "2",
            "--shard-size", "1", "--fallback", str(FALLBACK), "-q"]


FALLBACK = 40  # a small escalation cap for the collecting swims: the tests' grows stay quick


@pytest.fixture(scope="module")
def grown(small_library, cases_file, tmp_path_factory):
    _, lib = small_library
    out = tmp_path_factory.mktemp("grown") / "grown.npz"
    job = load_job(lib, cases_file, perturbations=1, cycles=2, shard_size=1, fallback=FALLBACK)
    result = grow_library(job, out)
    assert result["done"] == result["shards"] and not (out.parent / "grown.npz.parts").exists()
    return job, out


def _same(a_path, b_path, exact: bool = True):
    """The same library, bit for bit; not ``exact``: numbers to 1e-5, as a Ray worker's torch may
    round a matmul's last bit otherwise than this process (its kernel depends on the batch's size
    on some processors: an AVX2 machine)."""
    a, b = load_library(a_path), load_library(b_path)
    assert set(a) == set(b)
    for key in a:
        if key in PLAIN:
            continue
        if not exact and np.issubdtype(np.asarray(a[key]).dtype, np.floating):
            np.testing.assert_allclose(a[key], b[key], rtol=1e-5, atol=1e-9, err_msg=key)  # float32 last bits
        else:
            assert np.array_equal(a[key], b[key]), key


def test_the_grown_library_holds_the_library_and_cells_from_the_collected_states(grown, small_library):
    job, out = grown
    lib, old = load_library(out), load_library(small_library[1])
    new = lib["cell_origin"] != ""
    assert not new[:old.n_cells].any() and new[old.n_cells:].all() and new.sum() >= 2
    for key in ("strokes", "position", "penalty", "cell"):  # the library's own entries first, unchanged
        assert np.array_equal(lib[key][:old.n_entries], old[key])
    for key in ("cell_current", "cell_path", "cell_seed"):
        assert np.array_equal(lib[key][:old.n_cells], old[key])
    # the collected situations, made again: every grown cell's first entry starts from one, bit for bit
    groups = job.groups()
    kind = build_backend(job.base)  # the step the grow collected with (eager here: the spec does not compile);
    shards = [collect_shard(job.library, g, kind, job.fallback) for g in groups]  # another one rounds otherwise
    origins = [f"grow:{job.cases.source}:{c.name}" for c, s in zip(job.cases.cases, shards) for _ in s["time"]]
    assert list(lib["cell_origin"][new]) == origins
    first = np.nonzero((lib["cycle"] == 0) & new[lib["cell"]])[0]
    assert list(lib["cell"][first]) == list(np.nonzero(new)[0])
    for key in ("position", "orientation", "momentum", "angular_momentum"):
        want = np.concatenate([s[key] for s in shards])
        assert lib[key].dtype == np.float64 and np.array_equal(lib[key][first], want), key
    assert np.array_equal(lib["cell_current"][new], np.concatenate([s["current"] for s in shards]))
    assert np.array_equal(lib["cell_origin_time"][new], np.concatenate([s["time"] for s in shards]))
    assert np.all(lib["cycle"][new[lib["cell"]]] <= 1)  # --cycles 2: at most two entries a cell
    # collected where the swim began a cycle more than 0.1 BL off the path: check one against its run
    bl = float(lib["body_length"])
    for s, path in zip(shards, (np.asarray(g[0].path) for g in groups)):
        n = len(s["time"])
        d = CubicPath(torch.tensor(path[None]).expand(n, 4, 3)).closest(torch.tensor(s["position"]), samples=256)
        assert np.all((d.distance.numpy() > BAND * bl - 1e-9) | (s["escalated"] > 0))
    # each grown cell's path is the case's path from just before the progress to its end, exactly
    cell, sit = int(np.nonzero(new)[0][0]), {k: v[0] for k, v in shards[0].items() if np.ndim(v)}
    cut = lib["cell_path"][cell]
    np.testing.assert_array_equal(cut[3], sit["path"][3])
    u = CubicPath(torch.tensor(sit["path"][None])).closest(torch.tensor(cut[None, 0]), samples=2048).u
    assert float(u) <= sit["progress"] + 1e-9
    np.testing.assert_allclose(split3(sit["path"], float(u))[1], cut, atol=1e-3)
    spec = yaml.safe_load(str(lib["spec"]))["merged"]
    assert spec[-1]["grow"]["cycles"] == 2 and spec[-1]["grow"]["perturbations"] == 1
    assert spec[-1]["grow"]["cases"] == str(job.cases.source) and spec[-1]["grow"]["collected"] == int(new.sum())


def test_a_grown_library_loads_indexes_and_swims(grown, cases_file):
    from controllers.adaptive import AdaptiveController
    from controllers.lookup import LibraryIndex
    from controllers.swim import swim

    lib = load_library(grown[1])
    world = build_world(load_scene(cases_file.parent / "short.yaml", ["planner.max_cycles=1",
                                                                       "water.current=[0, 0.04, 0]"]))
    lib.check_world(world)
    index = LibraryIndex(lib)
    assert len(index) == lib.n_entries * 8  # folded out by the jellyfish's 7 symmetries
    run = swim(world, AdaptiveController(world, lib, backend=FAST_STEP)).runs[0]
    assert len(run["strokes"]) == 1 and np.all(np.isfinite(run["position"]))


def test_library_info_reports_what_was_grown(grown, capsys):
    lib = load_library(grown[1])
    n_cells = int((lib["cell_origin"] != "").sum())
    n_entries = int((lib["cell_origin"][lib["cell"]] != "").sum())
    assert main(["library", "info", str(grown[1])]) == 0
    said = capsys.readouterr().out
    assert f"grown: {n_entries} entries from {n_cells} cells, from " in said
    assert f"{grown[0].cases.source}:side (" in said
    assert main(["library", "info", str(grown[1]), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["grown_cells"] == n_cells and s["grown_entries"] == n_entries and s["merged_from"] == 1
    assert sum(v["cells"] for v in s["grown_from"].values()) == n_cells


def test_older_libraries_without_origins_load_as_built(small_library):
    lib = load_library(small_library[1])
    assert "cell_origin" not in np.load(small_library[1]).files
    assert list(lib["cell_origin"]) == [""] * lib.n_cells and np.all(lib["cell_origin_time"] == 0)


def test_a_killed_grow_resumes_to_the_same_library(grown, small_library, cases_file, tmp_path):
    out = tmp_path / "grown.npz"
    parts = tmp_path / "grown.npz.parts"
    cmd = [sys.executable, "-m", "torchagent.cli"] + _args(small_library[1], cases_file, out)
    kill_when_there(cmd, parts / "search-00000.npz", timeout=120)
    assert not out.exists() and (parts / "collect-00001.npz").exists() and (parts / "search-00000.npz").exists()
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert not parts.exists()
    _same(out, grown[1])


def test_a_rerun_skips_the_finished_shards(small_library, cases_file, tmp_path, capsys, monkeypatch):
    import controllers.grow as grow

    out = tmp_path / "g.npz"
    job = load_job(small_library[1], cases_file, perturbations=1, cycles=2, shard_size=1, fallback=FALLBACK)
    calls = []
    assert grow_library(job, out, stop=lambda: True)["interrupted"]  # stopped after the first collection shard
    monkeypatch.setattr(grow, "collect_shard", lambda *a: calls.append(1) or collect_shard(*a))
    assert main(_args(small_library[1], cases_file, out)) == 0
    said = capsys.readouterr().out
    assert "resuming: 1 of 2 collect shards already done" in said and len(calls) == 1
    lib, old = load_library(out), load_library(small_library[1])
    assert (f"this grow added {lib.n_entries - old.n_entries} entries from {lib.n_cells - old.n_cells} cells"
            in said)


def test_grow_on_ray_gives_the_same_library(grown, small_library, cases_file, tmp_path):
    pytest.importorskip("ray")
    out = tmp_path / "ray.npz"
    assert main(_args(small_library[1], cases_file, out) + ["--engine", "ray"]) == 0
    _same(out, grown[1], exact=False)


def test_escalated_cycles_are_collected(small_library, cases_file, monkeypatch):
    """Where the adaptive controller records that it escalated, those cycles are collected too,
    on the path or not."""
    import controllers.grow as grow
    from controllers.adaptive import AdaptiveConfig, AdaptiveController

    class Plain(AdaptiveController):  # the controller without escalation: it records no `escalated`
        def __init__(self, *args, config=None, **kw):
            super().__init__(*args, config=AdaptiveConfig(fallback=0), **kw)

    class Escalating(Plain):  # ... and one that says it escalated in cycle 1
        def choose(self, obs):
            choice = super().choose(obs)
            choice.record["escalated"] = torch.full((len(obs.rows),), float(obs.cycle == 1))
            return choice

    job = load_job(small_library[1], cases_file, perturbations=0)
    monkeypatch.setattr(grow, "AdaptiveController", Plain)
    plain = collect_shard(job.library, job.groups()[0], False)
    monkeypatch.setattr(grow, "AdaptiveController", Escalating)
    marked = collect_shard(job.library, job.groups()[0], False)
    assert 1 in marked["cycle"] and set(plain["cycle"]) | {1} == set(marked["cycle"])


def test_a_scene_starts_from_an_exact_state(tmp_path):
    q = [0.9238795325112867, 0.0, 0.0, 0.3826834323650898]
    scene = load_scene(SCENES / "straight.yaml", [f"start={{position: [0.1, 0.2, 0.3], orientation: {q}, "
                                                  "momentum: [0.01, -0.02, 0.003], angular_momentum: [1e-4, 2e-4, -3e-4]}",
                                                  "sim.dtype=float64"])
    st = build_world(scene).start()
    assert st.x.tolist() == [[0.1, 0.2, 0.3]] and st.q.tolist() == [q]
    assert st.P.tolist() == [[0.01, -0.02, 0.003]] and st.L.tolist() == [[1e-4, 2e-4, -3e-4]]


def test_bad_grow_input_fails_with_one_line(small_library, cases_file, tmp_path, capsys):
    lib = small_library[1]
    other = _tampered(tmp_path, lib, agent_checksum=np.array("0123456789abcdef"))
    for args, message in (
            ([str(lib), str(tmp_path / "none.yaml")], "none.yaml: no such file"),
            ([str(lib), str(cases_file), "--cycles", "0"], "--cycles: must be >= 1, got 0"),
            ([str(other), str(cases_file)], "agent_checksum: built for another agent"),
            ([str(lib), str(cases_file), "--perturbations", "-1"], "--perturbations: must be >= 0"),
            ([str(tmp_path / "no.npz"), str(cases_file)], "library file not found")):
        code = main(["library", "grow", *args, "-o", str(tmp_path / "out.npz"), "-q"])
        err = capsys.readouterr().err
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (args, err)
        assert not (tmp_path / "out.npz").exists()
    code = main(["library", "grow", str(lib), str(cases_file), "-o", str(lib), "-q"])
    assert code == 2 and "is the library being grown" in capsys.readouterr().err


def test_the_shipped_growth_cases_fit_the_shipped_library_and_are_not_evaluation_cases():
    from controllers.evaluate import load_cases
    from controllers.library import SHIPPED

    job = load_job(SHIPPED, SCENES / "cases" / "grow.yaml")  # every case's scene fits the library
    files = ("adaptive", "adaptive_validation", "robust", "coverage", "lookahead", "lookahead_blind", "strong_blind",
             "noise_seeds")
    seen = {(case.scene.resolve(), str(case.current)) for name in files
            for case in load_cases(SCENES / "cases" / f"{name}.yaml").cases}
    for case in job.cases.cases:
        assert (case.scene.resolve(), str(case.current)) not in seen, case.name
        speeds = [np.linalg.norm(v["velocity"] if isinstance(v, dict) else case.current)
                  for v in (case.current if isinstance(case.current[0], dict) else [case.current])]
        assert all(0.03 <= s <= 0.065 for s in speeds), case.name
