"""Every command, given bad input, prints one line naming the file and exits 2: no traceback."""
from __future__ import annotations

import pytest

from torchagent.cli import main

from .conftest import SCENES

STRAIGHT = str(SCENES / "straight.yaml")


def _bad(tmp_path):
    (tmp_path / "broken.yaml").write_text("water: {density: -1}\n")
    (tmp_path / "garbage.npz").write_bytes(b"not a zip at all")
    (tmp_path / "cases.yaml").write_text("cases: []\n")
    (tmp_path / "spec.yaml").write_text("sweep: {sample: -3}\n")
    return {
        "simulate": ["simulate", str(tmp_path / "broken.yaml"), "--strokes", str(SCENES / "strokes" / "symmetric.yaml"),
                     "-o", str(tmp_path / "r.npz")],
        "plan": ["plan", str(tmp_path / "broken.yaml"), "-o", str(tmp_path / "r.npz")],
        "replay": ["replay", STRAIGHT, "--run", str(tmp_path / "garbage.npz"), "-o", str(tmp_path / "r.npz")],
        "adapt": ["adapt", STRAIGHT, "--library", str(tmp_path / "garbage.npz"), "-o", str(tmp_path / "r.npz")],
        "evaluate": ["evaluate", str(tmp_path / "cases.yaml"), "-o", str(tmp_path / "ev")],
        "library build": ["library", "build", str(tmp_path / "spec.yaml"), "-o", str(tmp_path / "l.npz")],
        "library info": ["library", "info", str(tmp_path / "missing.npz")],
        "library grow": ["library", "grow", str(tmp_path / "garbage.npz"), str(SCENES / "cases" / "grow.yaml"),
                         "-o", str(tmp_path / "l.npz")],
        "report": ["report", str(tmp_path / "garbage.npz")],
        "play": ["play", str(tmp_path / "missing.npz")],
        "play --live": ["play", "--live", str(tmp_path / "broken.yaml")],
        "render": ["render", str(tmp_path / "garbage.npz"), "-o", str(tmp_path / "x.png")],
        "export": ["export", str(tmp_path / "garbage.npz"), "-o", str(tmp_path / "pv")],
        "plot": ["plot", str(tmp_path / "missing.npz"), "-o", str(tmp_path / "pl")],
        "scenes": ["scenes", "--copy", str(tmp_path / "garbage.npz")],
    }


COMMANDS = ["simulate", "plan", "replay", "adapt", "evaluate", "library build", "library info", "library grow", "report",
            "play", "play --live", "render", "export", "plot", "scenes"]


@pytest.mark.parametrize("command", COMMANDS)
def test_bad_input_gives_one_line_and_exit_2(tmp_path, capsys, command):
    argv = _bad(tmp_path)[command]
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err and lines[0].startswith(f"torchagent {command.split(' --')[0]}")
    assert any(name in lines[0] for name in ("broken.yaml", "garbage.npz", "missing.npz", "cases.yaml", "spec.yaml"))


def test_every_command_is_covered():
    from torchagent.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    names = set(sub.choices) - {"library"} | {"library build", "library info", "library grow"}
    assert names <= {c.split(" --")[0] for c in COMMANDS}


@pytest.fixture(scope="module")
def a_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run.npz"
    assert main(["simulate", STRAIGHT, "--strokes", str(SCENES / "strokes" / "symmetric.yaml"), "-o", str(out)]) == 0
    return str(out)


def _under_a_file(run: str, blocker) -> dict:
    """Every command that writes, with good input and its output under ``blocker``, a file."""
    from controllers.library import SHIPPED

    strokes, lib = str(SCENES / "strokes" / "symmetric.yaml"), str(SHIPPED)
    o = str(blocker / "x.npz")
    return {
        "simulate": ["simulate", STRAIGHT, "--strokes", strokes, "-o", o],
        "plan": ["plan", STRAIGHT, "-o", o],
        "replay": ["replay", STRAIGHT, "--run", run, "-o", o],
        "adapt": ["adapt", STRAIGHT, "-o", o],
        "evaluate": ["evaluate", str(SCENES / "cases" / "adaptive.yaml"), "-o", str(blocker / "ev")],
        "library build": ["library", "build", str(SCENES / "library" / "jellyfish.yaml"), "-o", o],
        "library merge": ["library", "merge", lib, lib, "-o", o],
        "library grow": ["library", "grow", lib, str(SCENES / "cases" / "grow.yaml"), "-o", o],
        "render": ["render", run, "-o", str(blocker / "x.png")],
        "export": ["export", run, "-o", str(blocker / "pv")],
        "plot": ["plot", run, "-o", str(blocker / "pl")],
        "scenes": ["scenes", "--copy", str(blocker / "mine")],
        "play": ["play", "--live", STRAIGHT, "-o", o],
    }


WRITERS = ["simulate", "plan", "replay", "adapt", "evaluate", "library build", "library merge", "library grow", "render",
           "export", "plot", "scenes", "play"]


@pytest.mark.parametrize("command", WRITERS)
def test_an_output_under_a_file_gives_one_line_before_any_work(tmp_path, capsys, a_run, command):
    blocker = tmp_path / "FILE"
    blocker.write_text("a file, not a folder")
    code = main(_under_a_file(a_run, blocker)[command])
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err and err.startswith(f"torchagent {command}: error: ")
    assert f"{blocker} is a file, not a folder" in err
    assert blocker.read_text() == "a file, not a folder"


def test_every_command_that_writes_is_covered():
    from torchagent.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    writes = {name for name, p in sub.choices.items() if any(a.dest in ("output", "copy") for a in p._actions)}
    lib = next(a for a in sub.choices["library"]._actions if a.dest == "library_command")
    writes |= {f"library {name}" for name, p in lib.choices.items() if any(a.dest == "output" for a in p._actions)}
    assert writes == set(WRITERS)
