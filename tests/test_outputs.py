"""Where plan writes: checked before any work, every finished cycle kept (replay, adapt and
library build use the same writable_file check; tests/test_bad_input.py covers their bad input)."""
from __future__ import annotations

import numpy as np

from controllers.planner import plan
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.runfile import load_run
from torchagent.scene import build_world

from .conftest import SCENES

TINY = ["path.control_points=[[0,0,0],[0.15,0,0],[0.3,0,0],[0.45,0,0]]", "planner.max_cycles=1",
        "optimizer.method=cmaes", "optimizer.cmaes.population=4", "optimizer.cmaes.generations=1"]


def _plan_args(*scenes, out):
    return ["plan", *map(str, scenes), "-o", str(out), "--no-compile", "-q"] + sum((["--set", s] for s in TINY), [])


def test_plan_into_an_existing_folder_writes_the_run_inside_it(tmp_path, capsys):
    assert main(_plan_args(SCENES / "straight.yaml", out=tmp_path)) == 0
    run = load_run(tmp_path / "straight.npz")
    assert len(run["strokes"]) == 1 and not list(tmp_path.glob(".*tmp*"))  # no temporary file left


def test_plan_makes_missing_folders(tmp_path):
    out = tmp_path / "a" / "b" / "r.npz"
    assert main(_plan_args(SCENES / "straight.yaml", out=out)) == 0
    assert out.is_file()


def test_an_output_under_a_file_fails_before_the_work(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code = main(_plan_args(SCENES / "straight.yaml", out=blocker / "r.npz"))
    err = capsys.readouterr().err
    assert code == 2 and "cannot be written" in err and "cycles" not in err and len(err.strip().splitlines()) == 1


def test_two_scenes_of_the_same_name_are_refused(tmp_path, capsys):
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "straight.yaml").write_text((SCENES / "straight.yaml").read_text().replace("agents/", f"{SCENES}/agents/"))
    code = main(_plan_args(SCENES / "straight.yaml", other / "straight.yaml", out=tmp_path / "runs"))
    err = capsys.readouterr().err
    assert code == 2 and "give the scenes different names" in err


def test_each_scene_is_searched_with_its_own_seed():
    a = build_world(load_scene(SCENES / "straight.yaml", TINY + ["seed=5"]))
    b = build_world(load_scene(SCENES / "straight.yaml", TINY + ["seed=6", "water.current=[0, 0.01, 0]"]))
    together = plan([a, b], backend="eager").runs
    alone = [plan(w, backend="eager").runs[0] for w in (a, b)]
    for t, s in zip(together, alone):  # the batch is shared, the draws are not
        np.testing.assert_allclose(t["strokes"], s["strokes"], atol=1e-5)
    assert not np.allclose(together[0]["strokes"], together[1]["strokes"])


def test_scenes_that_cannot_share_a_batch_fail_with_one_line(tmp_path, capsys):
    fine = SCENES / "straight.yaml"
    code = main(_plan_args(fine, SCENES / "climb.yaml", out=tmp_path / "runs") + ["--set", "sim.dt=0.03"])
    assert code == 0  # both get the same override: fine
    (tmp_path / "other.yaml").write_text((SCENES / "straight.yaml").read_text().replace("agents/", f"{SCENES}/agents/")
                                         .replace("dt: 0.0333", "dt: 0.02"))
    code = main(_plan_args(fine, tmp_path / "other.yaml", out=tmp_path / "runs2"))
    err = capsys.readouterr().err
    assert code == 2 and "other.yaml: sim.dt: differs from" in err and len(err.strip().splitlines()) == 1


def test_a_killed_plan_keeps_every_finished_cycle(tmp_path):
    import signal
    import subprocess
    import sys

    from .conftest import ROOT, file_mark, wait_for_file

    out = tmp_path / "r.npz"
    # end_distance 0.01 BL: the end is not reached in 30 cycles, so the kill always comes first
    args = [sys.executable, "-m", "torchagent.cli", "plan", str(SCENES / "straight.yaml"), "-o", str(out),
            "--no-compile", "-q", "--set", "planner.max_cycles=30", "--set", "planner.end_distance=0.01",
            "--set", "optimizer.method=cmaes", "--set", "optimizer.cmaes.population=6",
            "--set", "optimizer.cmaes.generations=3"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wait_for_file(proc, out, timeout=120)  # the first checkpoint
    wait_for_file(proc, out, timeout=120, changed_from=file_mark(out))  # a later one: killed during or after it
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    run = load_run(out)  # whatever moment the kill came, the file loads
    assert bool(run["interrupted"]) and 1 <= len(run["strokes"]) < 30
    assert len(run["position"]) == len(run["strokes"]) * 60 + 1


def test_the_cycle_bar_closes_at_the_cycles_swum_when_the_end_comes_early(tmp_path, capsys):
    import re
    args = _plan_args(SCENES / "straight.yaml", out=tmp_path / "r.npz") + ["--set", "planner.max_cycles=40"]
    args.remove("-q")
    args.remove("--no-compile")  # the C step: quicker
    assert main(args) == 0
    cycles = len(load_run(tmp_path / "r.npz")["strokes"])
    shown = [part for part in re.split(r"[\r\n]", capsys.readouterr().err) if part.startswith("cycles:")]
    assert cycles < 40 and re.search(r"(\d+)/(\d+)", shown[-1]).groups() == (str(cycles), str(cycles)), shown[-1]
