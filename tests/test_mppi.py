"""MPPI over stroke cycles (controllers/mppi.py) and the pytorch-mppi package as a controller
(controllers/mppi_package.py): the update, repeatability, the two agreeing, evaluate's columns
and the settings' errors."""
from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import torch
import yaml

from torchagent.cli import main

from .conftest import ROOT, SCENES

TINY = ["samples=8", "horizon=2"]


def _world(cycles: int = 2, seed: int = 3):
    from torchagent.config import load_scene
    from torchagent.scene import build_world

    return build_world(load_scene(SCENES / "straight.yaml", [f"planner.max_cycles={cycles}", f"seed={seed}",
                                                             "water.current=[0, 0.03, 0]"]))


def test_the_update_converges_to_a_quadratics_optimum():
    """S(v) = a/2 |v - v*|^2: sampled around U with N(0, sigma^2), exp(-S/lambda) weights move the
    mean to the Gaussian posterior's, (U / sigma^2 + a v* / lambda) / (1 / sigma^2 + a / lambda);
    repeated, to v*."""
    from controllers.mppi import MPPIConfig, mppi_iterations, path_integral_weights, sample_sequences, update_mean

    sigma, lam, a = 0.05, 0.01, 4.0  # a / lambda = 1 / sigma^2: each round halves the error
    target = torch.tensor([[0.62, 0.41, 0.55], [0.47, 0.58, 0.43]], dtype=torch.float64)[:, None]  # [B=2, H=1, D=3]
    cost = lambda V: 0.5 * a * ((V - target[:, None]) ** 2).sum((-1, -2))  # noqa: E731
    gens = [torch.Generator().manual_seed(s) for s in (1, 2)]
    U = torch.full((2, 1, 3), 0.5, dtype=torch.float64)
    V = sample_sequences(U, sigma, 20000, gens)
    one = update_mean(U, V, path_integral_weights(cost(V), lam))
    closed = (U / sigma ** 2 + a * target / lam) / (1 / sigma ** 2 + a / lam)
    assert torch.allclose(one, closed, atol=2e-3)
    cfg = MPPIConfig(samples=4000, iterations=25, temperature=lam, sigma=sigma, horizon=1)
    mean, best = mppi_iterations(U, cost, cfg, gens)
    assert torch.allclose(mean, target, atol=3e-3) and best.shape == (2,)


def test_weights_ignore_diverged_samples_and_keep_the_mean_when_all_diverge():
    from controllers.mppi import path_integral_weights, update_mean

    w = path_integral_weights(torch.tensor([[1.0, float("inf"), 1.0], [float("inf")] * 3]), 0.1)
    assert torch.equal(w, torch.tensor([[0.5, 0.0, 0.5], [0.0, 0.0, 0.0]]))
    U = torch.rand(2, 1, 4, dtype=torch.float64)
    assert torch.equal(update_mean(U, torch.rand(2, 3, 1, 4, dtype=torch.float64), w.double())[1], U[1])


@pytest.mark.parametrize("which", ["mppi", "package"])
def test_a_seed_repeats_a_swim_bit_for_bit(which):
    from controllers.mppi import MPPIController, mppi_config
    from controllers.mppi_package import PackageMPPIController
    from controllers.swim import swim

    MPPI = MPPIController if which == "mppi" else PackageMPPIController
    runs = [swim(_world(seed=s), MPPI(_world(seed=s), config=mppi_config(TINY))).runs[0] for s in (3, 3, 4)]
    assert runs[0]["strokes"].shape == (2, 8, 2)
    for key in ("strokes", "position", "sequence", "current_estimate"):
        assert (runs[0][key] == runs[1][key]).all(), key
    assert not (runs[0]["strokes"] == runs[2]["strokes"]).all()  # another seed, other draws
    # samples x horizon x iterations (two rounds by default) + the filter's prediction
    assert (runs[0]["rollouts"][1:] == 8 * 2 * 2 + 12).all()


def test_the_package_and_ours_agree_on_one_sample_of_one_cycle():
    """One sample, one cycle, one round: both swim the centre plus the same draw, and the
    package's cost of it (less its control cost) is our sequence score."""
    from controllers.mppi import MPPIController, mppi_config
    from controllers.mppi_package import PackageMPPIController
    from controllers.swim import swim

    cfg = mppi_config(["samples=1", "horizon=1", "iterations=1", "sigma=0.2", "temperature=0.05"])
    ours = swim(_world(1), MPPIController(_world(1), config=cfg)).records[0]
    pkg = PackageMPPIController(_world(1), config=cfg)
    theirs = swim(_world(1), pkg).records[0]
    assert torch.allclose(ours.choice.strokes, theirs.choice.strokes, atol=1e-6)
    assert not torch.allclose(ours.choice.strokes[0, :, 1], torch.full((8,), 0.5), atol=1e-3)  # a draw, not the centre
    m = pkg.mppi[0]
    control = (0.5 * m.lambda_ * m.noise / cfg.sigma ** 2).sum()  # the package's lambda U^T Sigma^-1 eps
    assert float(m.cost_total[0] - control) == pytest.approx(float(ours.choice.info["penalty"][0]), rel=1e-5)


def test_evaluate_writes_the_mppi_columns(tmp_path, capsys):
    from controllers.evaluate import COLUMNS

    cases = tmp_path / "cases.yaml"
    cases.write_text(yaml.safe_dump({"cases": [{"name": "side", "scene": str(SCENES / "straight.yaml"),
                                                "current": [0.0, 0.03, 0.0]}]}))
    code = main(["evaluate", str(cases), "-o", str(tmp_path / "ev"), "-q", "--set", "planner.max_cycles=2",
                 "--methods", "mppi", "pytorch-mppi", "--mppi", "samples=6", "--mppi", "horizon=1"])
    assert code == 0, capsys.readouterr().err
    rows = json.loads((tmp_path / "ev" / "table.json").read_text())["rows"]
    assert [r["method"] for r in rows] == ["mppi", "pytorch-mppi"]
    for r in rows:
        # two rounds of 6 samples a cycle, the second cycle's prediction 12 more
        assert set(COLUMNS) <= set(r) and r["cycles"] == 2 and r["rollouts_per_cycle"] == (12 + 24) / 2
        assert r["estimate_error_m_s"] is not None and r["ms_per_cycle"] > 0
    assert {p.name for p in (tmp_path / "ev" / "runs").glob("*.npz")} == {"side_mppi.npz", "side_pytorch-mppi.npz"}


@pytest.mark.parametrize("setting, says", [
    ("samples=0", "--mppi: samples: must be >= 1, got 0"),
    ("temperature=0", "--mppi: temperature: must be > 0"),
    ("sigma=2", "--mppi: sigma: must be <= 1"),
    ("horizon=x", "--mppi: horizon: must be an integer"),
    ("lambda=1", "--mppi: lambda: unknown key"),
    ("samples", "--mppi: samples: an override must look like key=value"),
])
def test_bad_settings_give_one_clear_line(setting, says, tmp_path, capsys):
    code = main(["adapt", str(SCENES / "straight.yaml"), "--controller", "mppi", "--mppi", setting,
                 "-o", str(tmp_path / "r.npz"), "-q"])
    err = capsys.readouterr().err
    assert code != 0 and says in err and len(err.strip().splitlines()) == 1, err


def test_a_config_made_in_python_is_checked_too():
    from torchagent.config import ConfigError

    from controllers.mppi import MPPIConfig, MPPIController

    with pytest.raises(ConfigError, match="--mppi: iterations: must be >= 1, got 0"):
        MPPIController(_world(), config=MPPIConfig(iterations=0))


def test_a_missing_extra_is_one_line_naming_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pytorch_mppi", None)  # import pytorch_mppi raises ImportError
    cases = tmp_path / "cases.yaml"
    cases.write_text(yaml.safe_dump({"cases": [{"scene": str(SCENES / "straight.yaml")}]}))
    code = main(["evaluate", str(cases), "-o", str(tmp_path / "ev"), "-q", "--methods", "pytorch-mppi"])
    err = capsys.readouterr().err
    assert code != 0 and "[mppi]" in err and len(err.strip().splitlines()) == 1, err


def test_play_live_swims_mppi(tmp_path, monkeypatch):
    """``play --live --controller mppi`` hands the live player our MPPI, whose record the overlay reads."""
    pytest.importorskip("pyvista", reason="the viz extra is not installed")
    from controllers.mppi import MPPIController
    from torchagent.viz import live

    made = {}

    class Player(live.LivePlayer):
        def __init__(self, world, controller, **kw):
            super().__init__(world, controller, off_screen=True, size=(320, 240), resolution=3, worker=False)
            made["player"] = self

        def show(self):
            self.next_cycle()

    monkeypatch.setattr(live, "LivePlayer", Player)
    monkeypatch.setattr("torchagent.viz.backend.has_display", lambda: True)
    code = main(["play", "--live", str(SCENES / "straight.yaml"), "--controller", "mppi", "--mppi", "samples=4",
                 "--mppi", "horizon=2"])
    p = made["player"]
    assert code == 0 and isinstance(p.swim.controller, MPPIController) and p.swim.n_cycles == 2
    assert "estimate     (" in p.overlay_text() and "force scale" in p.overlay_text()
    # its horizon's predicted trail, each cycle's predicted as it is taken in, in the belief it chose in
    assert p.pb.prediction.centres.shape[:2] == (2, 2 * 6 + 1) and p.stage.prediction_actor.GetVisibility()
    np.testing.assert_allclose(np.array(p.stage.prediction.points), p.pb.predicted(p.frame))
    np.testing.assert_allclose(p.pb.prediction.centres[:, 0], p.run["believed_position"], atol=1e-12)
    p.pl.close()


def test_the_side_by_side_buys_the_budget_it_names_and_counts_the_band():
    """tools/bench_mppi.py: a budget of B rollouts a cycle is MPPI's samples x horizon x iterations
    plus the filter's 12, as the controller counts them; a case is in the band only when it
    reached the end within both distances."""
    from controllers.mppi import mppi_config

    sys.path.insert(0, str(ROOT / "tools"))
    import bench_mppi

    for budget, horizon, iterations in [(268, 2, 2), (150, 2, 2), (1000, 3, 1), (57.4, 2, 2)]:
        args = bench_mppi.mppi_args("adaptive", budget, horizon, iterations)
        cfg = mppi_config([a for a in args if "=" in a])
        assert (cfg.horizon, cfg.iterations) == (horizon, iterations)
        assert abs(cfg.rollouts + bench_mppi.PREDICTION - budget) <= horizon * iterations / 2
    row = {"reached": True, "mean_distance_bl": 0.02, "max_distance_bl": 0.2, "cycles": 10,
           "rollouts_per_cycle": 50.0, "ms_per_cycle": 4.0}
    rows = [row, dict(row, reached=False, cycles=30, rollouts_per_cycle=150.0)]
    tight, loose = bench_mppi.summary(rows, tight=True), bench_mppi.summary(rows, tight=False)
    assert (tight["held"], loose["held"], loose["reached"]) == (0, 1, 1)
    assert bench_mppi.spend(rows) == (10 * 50 + 30 * 150) / 40  # over every cycle swum, not a case's mean
