"""Shipped scenes by name (torchagent/shipped.py): names for files, the scenes command and its copies, the
default agent."""
from __future__ import annotations

import pytest

from torchagent.config import ConfigError, load_scene
from torchagent.runfile import load_run

from .cli_helpers import STROKES, _run
from .conftest import SCENES


def test_a_shipped_name_stands_for_its_file_where_no_file_has_that_name(tmp_path, monkeypatch):
    from torchagent.shipped import resolve
    monkeypatch.chdir(tmp_path)
    assert resolve("paper_sharp", "scene") == SCENES / "paper_sharp.yaml"
    assert resolve("paper_sharp.yaml", "scene") == SCENES / "paper_sharp.yaml"
    assert resolve("adaptive", "cases") == SCENES / "cases" / "adaptive.yaml"
    assert resolve("jellyfish_cruise", "spec") == SCENES / "library" / "jellyfish_cruise.yaml"
    assert resolve("symmetric", "strokes") == STROKES
    (tmp_path / "straight.yaml").write_text("path: {control_points: [[0,0,0],[1,0,0],[2,0,0],[3,0,0]]}\n")
    assert resolve("straight.yaml", "scene").resolve() == tmp_path / "straight.yaml"  # a file of that name comes first
    for wrong, kind in (("adaptive", "scene"), ("elsewhere/paper_sharp", "scene"), ("nothing", "spec")):
        with pytest.raises(ConfigError, match=rf"^{wrong}: no such file, nor a shipped {kind} of that name "
                                              r"\(shipped [a-z ]+: [a-z_, ]+; torchagent scenes lists them\)$"):
            resolve(wrong, kind)


def test_shipped_names_are_the_files_there_found_by_glob(tmp_path, monkeypatch):
    from torchagent import shipped
    (tmp_path / "cases").mkdir()
    (tmp_path / "bay.yaml").write_text("# A bay.\n")
    (tmp_path / "cases" / "robust.yaml").write_text("cases: []\n")
    monkeypatch.setattr(shipped, "root", lambda: tmp_path)
    assert list(shipped.names("scene")) == ["bay"] and list(shipped.names("cases")) == ["robust"]
    assert shipped.files() == [tmp_path.joinpath("bay.yaml").relative_to(tmp_path),
                               tmp_path.joinpath("cases", "robust.yaml").relative_to(tmp_path)]
    assert shipped.summary(tmp_path / "bay.yaml") == "A bay."


def test_plan_takes_a_shipped_scenes_name(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, stdout, err = _run(["plan", "straight", "-o", "r.npz", "-q", "--set", "planner.max_cycles=1",
                              "--set", "optimizer.method=cmaes", "--set", "optimizer.cmaes.generations=1"], capsys)
    assert code == 0, err
    assert f"{SCENES / 'straight.yaml'}: " in stdout and len(load_run(tmp_path / "r.npz")["strokes"]) == 1


def test_scenes_lists_what_is_shipped_and_copies_it_to_edit(tmp_path, capsys):
    from controllers.evaluate import load_cases
    from controllers.sweep import load_spec
    from torchagent import shipped
    code, stdout, _ = _run(["scenes"], capsys)
    assert code == 0 and str(SCENES) in stdout
    import re
    for kind in shipped.KINDS:
        for name in shipped.names(kind):
            assert re.search(rf"^  {name} ", stdout, re.M), name
    assert "The paper's second experiment" in stdout  # each file's first comment line describes it
    dest = tmp_path / "mine"
    code, stdout, _ = _run(["scenes", "--copy", dest], capsys)
    assert code == 0 and sorted(p.relative_to(dest) for p in dest.rglob("*") if p.is_file()) == shipped.files()
    assert (dest / "fields" / "vortex_pair.npz").is_file()  # the grid files scenes read come too
    grid = load_scene(dest / "grid_vortex_pair.yaml").water.current.flow.parts[0].grid
    assert grid.file == str(dest / "fields" / "vortex_pair.npz")  # read beside the copied scene
    scene = load_scene(dest / "paper_sharp.yaml")
    assert scene.agent.source == str(dest / "agents" / "jellyfish.yaml")  # the copies refer to each other
    assert {c.scene.parent for c in load_cases(dest / "cases" / "adaptive.yaml").cases} == {dest / "cases" / ".."}
    load_spec(dest / "library" / "jellyfish.yaml")
    (dest / "straight.yaml").write_text("# mine now\n")
    code, _, err = _run(["scenes", "--copy", dest], capsys)
    assert code == 2 and err.count("\n") == 1 and "is there already" in err
    assert (dest / "straight.yaml").read_text() == "# mine now\n"  # nothing overwritten


def test_a_scene_without_an_agent_swims_the_shipped_default_agent(tmp_path):
    from torchagent.shipped import DEFAULT_AGENT
    (tmp_path / "bare.yaml").write_text("path: {control_points: [[0,0,0],[1,0,0],[2,0,0],[3,0,0]]}\n")
    scene = load_scene(tmp_path / "bare.yaml")  # no agents/ folder beside it
    assert scene.agent.source == str(DEFAULT_AGENT) and DEFAULT_AGENT.is_file()
