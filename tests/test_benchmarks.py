"""The benchmarks' baseline (tools/baseline.py): another revision's own code, in a worktree made and removed."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
import baseline  # noqa: E402


def _have(rev: str) -> bool:
    return subprocess.run(["git", "-C", str(ROOT), "cat-file", "-e", f"{rev}^{{commit}}"],
                          capture_output=True).returncode == 0


@pytest.mark.skipif(not _have(baseline.BASELINE), reason="a clone without the baseline revision's history")
def test_the_baseline_runs_the_revisions_own_code_and_leaves_no_worktree():
    with baseline.checkout(baseline.BASELINE) as tree:
        assert not (tree / "torchagent" / "native.py").exists()  # the toolkit before the C step
        row = baseline.measure_at(tree, "measure_rollout", scene=str(tree / "scenes" / "straight.yaml"),
                                  dtype="float64", device="cpu", batch=2, backend="eager", unroll=1)
        assert row["rate"] > 0 and row["compile"] is None
    assert not tree.exists()
    listed = subprocess.run(["git", "-C", str(ROOT), "worktree", "list"], capture_output=True, text=True).stdout
    assert str(tree) not in listed


def test_a_revision_git_cannot_check_out_is_a_one_line_error():
    with pytest.raises(SystemExit, match=r"--baseline no-such-rev: git cannot check it out beside .*: fatal"):
        with baseline.checkout("no-such-rev"):
            pass


def test_a_benchmark_ended_by_sigterm_still_removes_its_worktree():
    code = (f"import os, signal, sys\nsys.path.insert(0, {str(ROOT / 'tools')!r})\nimport baseline\n"
            "with baseline.checkout('HEAD') as tree:\n    print(tree, flush=True)\n"
            "    os.kill(os.getpid(), signal.SIGTERM)\n    signal.pause()\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    tree = Path(done.stdout.strip())
    assert done.returncode == 128 + 15, done.stderr
    assert tree.name == "tree" and not tree.exists() and not tree.parent.exists()
    listed = subprocess.run(["git", "-C", str(ROOT), "worktree", "list"], capture_output=True, text=True).stdout
    assert str(tree) not in listed
