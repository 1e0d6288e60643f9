"""The controller library file: its errors, the settings and agent it refuses, what info says, and merging."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controllers.library import FORMAT, load_library
from torchagent.backends import build_of, describe_build
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.runfile import save_run
from torchagent.scene import build_world

from .conftest import FAST_STEP, SCENES
from .library_helpers import _tampered


def test_bad_libraries_fail_with_one_line(tmp_path, small_library, capsys):
    _, lib_path = small_library
    data = lib_path.read_bytes()
    cases = {}
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    cases["trunc.npz"] = "not a library file"
    run_like = save_run(tmp_path / "run.npz", {"position": np.zeros((2, 3)), "scene": "x"})
    cases[run_like.name] = "not a torchagent controller library (it looks like a run file)"
    for name, change, message in [
        ("version", {"version": np.int64(99)}, "format version 99; this torchagent reads version 1"),
        ("nan", {"penalty": np.full(16, np.nan)}, "penalty: holds non-finite values"),
        ("missing", {"strokes": None}, "strokes: missing from the library"),
        ("shape", {"cell": np.zeros(3, dtype=np.int64)}, "cell: has 3 along N"),
    ]:
        p = _tampered(tmp_path, lib_path, **change)
        p = p.rename(tmp_path / f"{name}.npz")
        cases[p.name] = message
    for name, message in cases.items():
        code = main(["library", "info", str(tmp_path / name)])
        err = capsys.readouterr().err
        assert code == 2 and message in err and name in err and len(err.strip().splitlines()) == 1, (name, err)


def test_a_library_refuses_another_agent_or_other_settings(small_library):
    _, lib_path = small_library
    lib = load_library(lib_path)
    world = build_world(load_scene(SCENES / "straight.yaml"))
    lib.check_world(world)
    from torchagent.config import ConfigError

    with pytest.raises(ConfigError, match="settings.dt: built for 0.0333"):
        lib.check_world(build_world(load_scene(SCENES / "straight.yaml", ["sim.dt=0.02"])))
    heavy = build_world(load_scene(SCENES / "straight.yaml", [f"agent={SCENES / 'agents' / 'jellyfish.yaml'}"]))
    lib2 = load_library(_tampered(Path(lib_path).parent, lib_path, agent_checksum=np.array("0123456789abcdef")))
    with pytest.raises(ConfigError, match="built for another agent"):
        lib2.check_world(heavy)


def test_library_info_names_what_is_covered(small_library, capsys):
    _, lib_path = small_library
    assert main(["library", "info", str(lib_path)]) == 0
    out = capsys.readouterr().out
    assert "16 entries from 8 cells" in out and "left (curvature 0.5 /BL)" in out and "7 symmetries" in out
    assert main(["library", "info", str(lib_path), "--json"]) == 0
    import json

    s = json.loads(capsys.readouterr().out)
    assert s["current_speeds_m_s"] == [0.0, 0.05] and s["starts"] == {"on_path": 4, "perturbed": 4}
    assert str(FORMAT) == "torchagent-library"


def test_merged_libraries_hold_every_entry_with_its_own_cell(tmp_path, small_library, cruise_library, capsys):
    from controllers.library import specs

    a, b = load_library(small_library[1]), load_library(cruise_library[1])
    out = tmp_path / "merged.npz"
    assert main(["library", "merge", str(small_library[1]), str(cruise_library[1]), "-o", str(out)]) == 0
    assert f"{a.n_entries + b.n_entries} entries from {a.n_cells + b.n_cells} cells of 2 libraries" in capsys.readouterr().out
    m = load_library(out)
    for key in ("context", "strokes", "penalty", "cell_current", "cell_start", "cell_seed"):
        np.testing.assert_array_equal(m[key], np.concatenate([a[key], b[key]]))
    # every entry still points at the cell it came from
    np.testing.assert_array_equal(m["cell_current"][m["cell"]], np.concatenate([a["cell_current"][a["cell"]],
                                                                                b["cell_current"][b["cell"]]]))
    assert [sp["sweep"]["starts"] for sp in specs(m)] == [specs(a)[0]["sweep"]["starts"], specs(b)[0]["sweep"]["starts"]]
    assert main(["library", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["starts"] == {"cruise": 2, "on_path": 4, "perturbed": 4} and info["merged_from"] == 2
    assert str(a["step"]) == str(m["step"]) == FAST_STEP  # what built both, and says so
    assert info["made_with"] == describe_build(build_of(a)) and info["made_with"].startswith(f"the {FAST_STEP} step")


def test_libraries_made_by_different_steps_are_not_mixed(tmp_path, small_library, cruise_library, capsys):
    """Entries of a C step built for another target or width differ in their last bits: such
    libraries are refused in one line naming the key; one that records no build (from before
    builds were recorded) is merged with a warning, and the merged file records none."""
    import warnings
    from controllers.library import merge_libraries

    def saved(name, lib_path, **changes):
        (tmp_path / name).mkdir()
        return _tampered(tmp_path / name, lib_path, **changes)

    c_step = {"step": np.array("native"), "step_target": np.array("x86-64-v3"), "step_vec_bytes": np.int64(32)}
    mine = saved("mine", small_library[1], **c_step)
    other = saved("other", cruise_library[1], **(c_step | {"step_vec_bytes": np.int64(64)}))
    code = main(["library", "merge", str(mine), str(other), "-o", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "step_target: was made with the native step for " \
        "x86-64-v3 with 64-byte vectors" in err and "with 32-byte vectors: entries made by different code" in err
    same = saved("same", cruise_library[1], **c_step)
    assert str(merge_libraries([load_library(mine), load_library(same)])["step_target"]) == "x86-64-v3"
    from controllers.grow import check_base_build
    from torchagent.config import ConfigError
    with pytest.raises(ConfigError, match=r"step_target: was made with the native step for x86-64-v3 with 32-byte "
                       r"vectors, this grow runs the eager step: grow it with the step that built it"):
        check_base_build(load_library(mine), {"step": "eager", "step_target": "", "step_vec_bytes": 0})
    check_base_build(load_library(mine), {k: (v.item() if hasattr(v, "item") else v) for k, v in c_step.items()})
    old = saved("old", cruise_library[1], step=None, step_target=None, step_vec_bytes=None)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fields = merge_libraries([load_library(mine), load_library(old)])
    assert "step" not in fields and any(f"{old} records no step build" in str(w.message) for w in caught)


def test_libraries_of_other_settings_or_onto_themselves_are_not_merged(tmp_path, small_library, cruise_library, capsys):
    other = _tampered(tmp_path, cruise_library[1], settings=np.array("dt: 0.02\n"))
    code = main(["library", "merge", str(small_library[1]), str(other), "-o", str(tmp_path / "m.npz")])
    err = capsys.readouterr().err
    assert code == 2 and "settings: differs from" in err and len(err.strip().splitlines()) == 1
    code = main(["library", "merge", str(small_library[1]), str(cruise_library[1]), "-o", str(cruise_library[1])])
    err = capsys.readouterr().err
    assert code == 2 and "is one of the libraries being merged" in err
