"""The shipped field scenes: what their water is, the grid file the tool makes,
a case's grid file, and a short swim in one."""
from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch
import yaml

from torchagent.config import ConfigError, load_scene
from torchagent.runfile import load_run
from torchagent.scene import build_world

from .cli_helpers import _run
from .conftest import ROOT, SCENES

GRID = SCENES / "fields" / "vortex_pair.npz"
LATTICE = ["--origin", "-0.4", "-1.2", "-0.4", "--spacing", "0.2", "0.2", "0.4", "--shape", "23", "13", "3"]


def _tool():
    spec = importlib.util.spec_from_file_location("make_flow_grid", ROOT / "tools" / "make_flow_grid.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _water(scene_name: str, points) -> np.ndarray:
    """The scene's water at ``points [N, 3]`` at t = 0 -> ``[N, 3]``."""
    world = build_world(load_scene(SCENES / scene_name), dtype="float64")
    pts = torch.as_tensor(np.asarray(points, dtype=np.float64))[:, None]
    return world.current.velocity_at(pts, torch.zeros(1, dtype=torch.float64))[:, 0].numpy()


def test_the_field_scenes_hold_the_water_their_comments_describe():
    # the vortex beside the path: a head current of about 4 cm/s where the path passes closest,
    # drawing towards the vortex (+y) before it and pushing away after
    v = _water("vortex_beside.yaml", [[1.6, 0, 0], [1.0, 0, 0], [2.2, 0, 0]])
    assert -0.042 < v[0, 0] < -0.036 and abs(v[0, 1]) < 1e-12
    assert v[1, 1] > 0.015 and v[2, 1] < -0.015 and v[1, 0] < 0 and v[2, 0] < 0
    # the jet across: 4.5 cm/s along +y on its axis, e^-1 of it a width along the path
    v = _water("jet_across.yaml", [[1.6, 0, 0], [1.95, 0, 0], [0.0, 0, 0]])
    np.testing.assert_allclose(v[:2], [[0, 0.045, 0], [0, 0.045 / np.e, 0]], atol=1e-12)
    assert np.abs(v[2]).max() < 1e-4
    # the shear layer: v_x = -0.02 + 0.06 y, v_y = 0.015 (x - 1.6)
    v = _water("shear_along.yaml", [[0, 0, 0], [3.2, 0.5, 0]])
    np.testing.assert_allclose(v, [[-0.02, -0.024, 0], [0.01, 0.024, 0]], atol=1e-12)


def test_the_grid_scene_reads_the_shipped_file_and_it_is_the_vortex_pair_it_was_made_from():
    scene = load_scene(SCENES / "grid_vortex_pair.yaml")
    (part,) = scene.water.current.flow.parts
    assert part.kind == "grid" and part.grid.file == str(GRID)
    with np.load(GRID) as f:
        origin, spacing, values = f["origin"], f["spacing"], f["velocity"]
    assert values.shape == (23, 13, 3, 3) and GRID.stat().st_size < 40_000
    # at the lattice points the scene's water is the file's numbers
    ijk = np.array([[0, 0, 0], [7, 9, 1], [15, 2, 2], [22, 12, 1]])
    np.testing.assert_allclose(_water("grid_vortex_pair.yaml", origin + ijk * spacing),
                               values[tuple(ijk.T)], rtol=0, atol=1e-15)
    # between them it is close to the analytic field (trilinear, 0.2 m cells), along the path
    tool = _tool()
    analytic = tool.read_source(SCENES / "fields" / "vortex_pair.yaml")
    pts = np.stack([np.linspace(0, 3.2, 33), 0.07 * np.ones(33), 0.1 * np.ones(33)], 1)
    exact = tool.sample(analytic, [0, 0.07, 0.1], [0.1, 1, 1], (33, 2, 2))[:, 0, 0]
    got = _water("grid_vortex_pair.yaml", pts)
    assert np.abs(exact).max() > 0.03  # the water matters on the path
    assert np.abs(got - exact).max() < 0.004


def test_the_tool_reproduces_the_shipped_grid_and_writes_vti_alike(tmp_path, capsys):
    tool = _tool()
    out = tmp_path / "again.npz"
    assert tool.main([str(SCENES / "fields" / "vortex_pair.yaml"), *LATTICE, "-o", str(out)]) == 0
    with np.load(GRID) as a, np.load(out) as b:
        for key in ("origin", "spacing", "velocity"):
            np.testing.assert_array_equal(a[key], b[key])
    pytest.importorskip("pyvista")
    from torchagent.flowconfig import load_grid
    vti = tmp_path / "again.vti"
    assert tool.main([str(SCENES / "fields" / "vortex_pair.yaml"), *LATTICE, "-o", str(vti)]) == 0
    for x, y in zip(load_grid(vti, "t", "file"), load_grid(GRID, "t", "file")):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-15)  # x fastest in the file, read back in place


def test_the_tool_samples_a_scenes_water_and_refuses_bad_input_in_one_line(tmp_path, capsys):
    tool = _tool()
    out = tmp_path / "jet.npz"
    assert tool.main([str(SCENES / "jet_across.yaml"), "--origin", "1.6", "-1", "0", "--spacing", "0.35", "1", "1",
                      "--shape", "2", "2", "2", "-o", str(out)]) == 0
    with np.load(out) as f:
        np.testing.assert_allclose(f["velocity"][:, 1, 0], [[0, 0.045, 0], [0, 0.045 / np.e, 0]], atol=1e-12)
    capsys.readouterr()
    (tmp_path / "nothing.yaml").write_text("speed: 3\n")
    for args in ([str(tmp_path / "nothing.yaml"), *LATTICE, "-o", str(out)],
                 [str(SCENES / "fields" / "vortex_pair.yaml"), *LATTICE[:-3], "1", "13", "3", "-o", str(out)],
                 [str(SCENES / "fields" / "vortex_pair.yaml"), *LATTICE, "-o", str(tmp_path / "x.csv")]):
        assert tool.main(args) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1


def test_a_cases_grid_file_is_found_beside_the_cases_file(tmp_path):
    from controllers.evaluate import case_scene, load_cases
    (tmp_path / "flow.npz").write_bytes(GRID.read_bytes())
    cases = tmp_path / "cases.yaml"
    cases.write_text(yaml.safe_dump({"cases": [{"name": "g", "scene": str(SCENES / "straight.yaml"),
                                                "current": {"field": "grid", "file": "flow.npz"}}]}))
    loaded = load_cases(cases)
    scene = case_scene(loaded, loaded.cases[0])
    assert scene.water.current.flow.parts[0].grid.file == str(tmp_path / "flow.npz")
    (tmp_path / "flow.npz").unlink()
    with pytest.raises(ConfigError, match=r"cases\[0\]\.current\.file: .*flow\.npz: no such file"):
        load_cases(cases)


def test_the_shipped_field_cases_load():
    from controllers.evaluate import case_scene, load_cases
    cases = load_cases(SCENES / "cases" / "fields.yaml")
    assert all(not case_scene(cases, c).water.current.flow.empty for c in cases.cases)


def test_a_short_plan_in_the_jet_goes_towards_the_end_and_feels_the_jet(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _, err = _run(["plan", "jet_across", "-o", "r.npz", "-q", "--set", "planner.max_cycles=3",
                         "--set", "start.position=[1.15, 0.0, 0.0]",
                         "--set", "optimizer={method: cmaes, cmaes: {population: 6, generations: 2}}"], capsys)
    assert code == 0, err
    run = load_run(tmp_path / "r.npz")
    x, felt = np.asarray(run["position"]), np.asarray(run["current"])
    end = np.array([3.2, 0.0, 0.0])
    assert np.linalg.norm(x[-1] - end) < np.linalg.norm(x[0] - end) - 0.04  # on its way (from rest)
    assert felt[-1, 1] > felt[0, 1] + 0.003 > 0.008  # into the jet: the side current it feels grows
