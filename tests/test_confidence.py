"""Confidence (controllers/confidence.py): the adaptive controller's confidence and its escalation
to a search."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from controllers.adaptive import POPULATION, AdaptiveConfig, AdaptiveController
from controllers.confidence import (SIGNALS, ConfidenceConfig, Reference, budget, entry_reference, lookahead_ratio,
                                   ratios, shortfall, swept_fastest)
from controllers.library import Library, load_library
from controllers.lookup import LibraryIndex
from controllers.swim import swim
from torchagent.cli import main
from torchagent.config import ConfigError, load_scene
from torchagent.runfile import escalation_summary, escalation_text
from torchagent.scene import build_world

from .adaptive_helpers import SHIPPED, adapt_run, lib  # noqa: F401 (lib: a fixture)
from .conftest import SCENES

NEVER = ConfidenceConfig(lookup=math.inf, penalty=math.inf, path=math.inf, spin=math.inf, current=math.inf)
SPEED = ConfidenceConfig(lookahead=0)  # the current signal by the believed current's speed alone


def test_a_situation_the_library_holds_does_not_escalate(lib):
    # cell 0 of the shipped library: still water, a straight 3 BL path, on it at rest; its first entry
    cell = 0
    entry = int(np.nonzero((lib["cell"] == cell) & (lib["cycle"] == 0))[0][0])
    assert np.linalg.norm(lib["cell_current"][cell]) == 0 and str(lib["cell_start"][cell]) == "on_path"
    path = lib["cell_path"][cell].tolist()
    run = adapt_run(lib, [f"path.control_points={path}", "water.current=[0, 0, 0]"], 1)
    ratio = run["coverage_ratio"][0]
    assert ratio[SIGNALS.index("lookup")] < 1e-3  # the very entry: the context matches
    assert ratio[SIGNALS.index("path")] == 0 and ratio[SIGNALS.index("current")] == 0
    assert ratio[SIGNALS.index("penalty")] < 1.0  # its own strokes do as well as they did in the build
    assert run["escalated"][0] == 0 and run["escalation_rollouts"][0] == 0
    assert float(lib["penalty"][entry]) < np.median(lib["penalty"])


@pytest.mark.parametrize("tail", [0, 1])
def test_a_current_twice_the_fastest_escalates_with_the_budget_the_rule_gives(lib, tail):
    fastest = float(np.linalg.norm(lib["cell_current"], axis=1).max())
    cfg = AdaptiveConfig(know_current=True, fallback=200, confidence=SPEED, fallback_tail=tail)
    run = adapt_run(lib, [f"water.current=[0, {2 * fastest}, 0]"], 3, config=cfg, tell=True)
    ratio = torch.tensor(run["coverage_ratio"])
    assert torch.allclose(ratio[:, SIGNALS.index("current")], torch.full((3,), 2 / cfg.confidence.current,
                                                                            dtype=ratio.dtype), rtol=1e-5)
    want = budget(shortfall(ratio), cfg.fallback, cfg.confidence, POPULATION)
    assert torch.all(want == cfg.fallback)  # short by more than `full`: the whole cap
    assert np.all(run["escalated"] == 1)
    # the search's generations (a candidate and its tail cost 1 + tail rollouts, so the budget buys
    # budget // (1 + tail) candidates), the verified choice scored so at the believed mean (1 + tail),
    # and with a tail the choice's own cycle scored once more (1)
    extra = 1 + tail + (1 if tail else 0)
    assert np.array_equal(run["escalation_rollouts"], want.numpy() + extra)
    assert np.array_equal(run["rollouts"], 12 * (np.arange(3) > 0) + 27 + want.numpy() + extra)


def test_the_budget_rule_grows_with_the_shortfall_in_whole_generations_up_to_the_cap():
    cfg = ConfidenceConfig(floor=0.25, full=1.0)
    got = budget(torch.tensor([0.0, 1e-6, 0.5, 1.0, 7.0], dtype=torch.float64), 1000, cfg, 20)
    assert got.tolist() == [0, 240, 620, 1000, 1000]
    assert budget(torch.tensor([0.01]), 30, cfg, 20).tolist() == [20]  # at least one generation
    r = torch.tensor([[0.2, 0.9, 0.5, 0.1, 0.3], [0.2, 1.4, 2.0, 0.1, 0.3]], dtype=torch.float64)
    assert shortfall(r).tolist() == pytest.approx([0.0, 1.0])


def test_ratios_read_each_signal_against_its_threshold():
    ref = Reference(lookup=2.0, spin=0.5, current=0.05)
    cfg = ConfidenceConfig(penalty=1.2, path=0.1, current=0.8)
    r = ratios(cfg, ref, distance=torch.tensor([1.0, 0.0]), penalty=torch.tensor([0.36, float("nan")]),
               entry_penalty=torch.tensor([0.3, 0.3], dtype=torch.float64), path_distance=torch.tensor([0.05, 0.3]),
               spin=torch.tensor([0.25, 1.0]), current=torch.tensor([[0.0, 0.02, 0.0], [0.04, 0.0, 0.0]]))
    assert r[0].tolist() == pytest.approx([0.5, 1.0, 0.5, 0.5, 0.5])
    assert r[1].tolist() == pytest.approx([0.0, 0.0, 3.0, 2.0, 1.0])  # NaN: not verified, not counted
    inf = ratios(cfg, ref, distance=torch.zeros(1), penalty=torch.tensor([math.inf]),
                 entry_penalty=torch.ones(1, dtype=torch.float64), path_distance=torch.zeros(1), spin=torch.zeros(1),
                 current=torch.zeros(1, 3))
    assert math.isinf(float(shortfall(inf)[0]))  # every candidate diverged: escalate


def test_the_lookup_reference_leaves_the_entrys_own_cell_out(lib):
    index = LibraryIndex(lib)
    ref = Reference.of(lib, index, 0.95)
    assert ref.lookup > 0  # an entry's own cell (and its mirror images) would give 0
    assert ref.current == pytest.approx(0.055)


def test_the_current_reference_is_the_sweeps_fastest_not_a_grown_cells():
    # grown cells faster than the sweep lie along a few cases' paths: the current signal keeps
    # the sweep's fastest, and a library of grown cells alone has its own fastest
    def library(speeds, origins):
        return Library({"cell_current": np.array([[0.0, s, 0.0] for s in speeds]), "cell_origin": np.array(origins),
                        "cell_seed": np.arange(len(speeds))})

    assert swept_fastest(library([0.0, 0.03, 0.05, 0.069], ["", "", "", "grow:grow.yaml:fast"])) == pytest.approx(0.05)
    assert swept_fastest(library([0.02, 0.069], ["grow:a.yaml:x", "grow:a.yaml:y"])) == pytest.approx(0.069)
    assert swept_fastest(library([], [])) == 0.0
    shipped = load_library(SHIPPED.parent / "jellyfish_grown.npz")
    grown = np.char.startswith(shipped["cell_origin"].astype(str), "grow:")
    speed = np.linalg.norm(shipped["cell_current"], axis=1)
    assert speed[grown].max() > 0.065 and swept_fastest(shipped) == pytest.approx(0.055)


def test_the_penalty_reference_weighs_the_neighbours_by_their_nearness():
    penalty = torch.tensor([[1.0, 2.0, 4.0]], dtype=torch.float64)
    near = torch.tensor([[1.0, 2.0, 4.0]], dtype=torch.float64)
    weighed = float(entry_reference(ConfidenceConfig(), penalty, near)[0])
    assert weighed == pytest.approx((1 / 1 + 2 / 2 + 4 / 4) / (1 + 1 / 2 + 1 / 4))  # 1 / distance weights
    assert float(entry_reference(ConfidenceConfig(reference="nearest"), penalty, near)[0]) == 1.0
    # the nearer neighbour weighs more: its penalty pulls the reference its way
    assert float(entry_reference(ConfidenceConfig(), penalty.flip(1), near)[0]) > 2.0 > weighed
    exact = torch.tensor([[0.0, 2.0, 4.0]], dtype=torch.float64)  # the situation is an entry's own
    assert float(entry_reference(ConfidenceConfig(), penalty, exact)[0]) == 1.0
    with pytest.raises(ConfigError, match="confidence.reference"):
        ConfidenceConfig(reference="nearst").check()


def test_fallback_0_is_the_controller_without_escalation_bit_for_bit(lib):
    over = ["water.current=[0, 0.03, 0]"]
    off = adapt_run(lib, over, 3, config=AdaptiveConfig(fallback=0))
    never = adapt_run(lib, over, 3, config=AdaptiveConfig(confidence=NEVER))
    for key in ("position", "orientation", "momentum", "angular_momentum", "strokes", "rollouts"):
        assert np.array_equal(off[key], never[key]), key
    assert "escalated" not in off and "coverage_ratio" not in off
    assert np.all(never["escalated"] == 0)
    assert np.array_equal(off["rollouts"], [27, 39, 39])


def test_an_escalated_cycle_searches_from_the_verified_choice_and_keeps_a_better_one(lib):
    # the first cycle, told a current twice the library's fastest: both controllers see the same
    # state and water and verify the same candidates; the escalated one then searches
    over = [f"water.current=[0, {2 * 0.055}, 0]"]
    plain = _swim_records(lib, over, AdaptiveConfig(fallback=0, robust=0, know_current=True))
    searched = _swim_records(lib, over, AdaptiveConfig(fallback=100, robust=0, know_current=True, confidence=SPEED,
                                                       fallback_tail=0))
    assert searched.choice.record["escalated"][0] == 1
    verified, found = float(plain.choice.info["penalty"][0]), float(searched.choice.info["penalty"][0])
    assert found < verified - 1e-3  # the search found a lower penalty at the believed mean ...
    assert not torch.equal(plain.choice.strokes, searched.choice.strokes)  # ... and swims it
    assert float(searched.penalty[0]) < float(plain.penalty[0])  # the truth is the belief here: better swum too


def test_an_escalated_search_with_a_tail_scores_each_candidate_with_the_lookups_next_cycle(lib):
    """With ``fallback_tail`` 1 a candidate's score is its own cycle's and the one the nearest key
    of its predicted end would swim after it; the search keeps the lowest such score, and the
    choice's penalty is its own cycle's, as a verified one's."""
    calls = []

    class Recording(AdaptiveController):
        def _tail_evaluator(self, obs, water, force_scale, tail):
            evaluate, own = super()._tail_evaluator(obs, water, force_scale, tail), self._evaluator(obs, water,
                                                                                                   force_scale)

            def recorded(genes):
                e = evaluate(genes)
                calls.append((genes, e, own(genes)))
                return e
            return recorded

    world = build_world(load_scene(SCENES / "straight.yaml", [f"water.current=[0, {2 * 0.055}, 0]",
                                                              "planner.max_cycles=1"]))
    cfg = AdaptiveConfig(fallback=100, robust=0, know_current=True, confidence=SPEED, fallback_tail=1)
    rec = swim(world, Recording(world, lib, config=cfg), tell_current=True).records[0]
    assert rec.choice.record["escalated"][0] == 1 and len(calls) > 2
    genes = torch.cat([g.reshape(-1, g.shape[-1]) for g, _, _ in calls])
    score, own = torch.cat([e.reshape(-1) for _, e, _ in calls]), torch.cat([o.reshape(-1) for _, _, o in calls])
    assert torch.all(score > own)  # the next cycle's eq. (13) and spin cost come on top of the candidate's own
    chosen = rec.choice.strokes.reshape(1, -1)
    at = torch.nonzero((genes == chosen).all(1))[:, 0]
    assert len(at) and float(score[at[0]]) == float(score.min())  # the lowest score found is swum
    assert float(rec.choice.info["penalty"][0]) == float(own[at[0]])  # its own cycle's penalty, as verified


def test_the_tail_is_a_whole_number_of_cycles_in_range():
    from torchagent.config import ConfigError

    for bad in (-1, 9, 1.5):
        with pytest.raises(ConfigError, match="fallback_tail"):
            AdaptiveConfig(fallback_tail=bad).check()
    # a cap must hold one generation of 4 candidates, each of 1 + tail rollouts (never spent past the cap)
    AdaptiveConfig(fallback=20, fallback_tail=4).check()
    with pytest.raises(ConfigError, match=r"fallback.*at least 24 rollouts"):
        AdaptiveConfig(fallback=20, fallback_tail=5).check()
    AdaptiveConfig(fallback=0, fallback_tail=8).check()  # never escalating: any tail


def _swim_records(lib, overrides, config):
    world = build_world(load_scene(SCENES / "straight.yaml", list(overrides) + ["planner.max_cycles=1"]))
    return swim(world, AdaptiveController(world, lib, config=config), tell_current=True).records[0]


def test_agents_batched_with_different_budgets_escalate_as_each_would_alone(lib):
    cfg = AdaptiveConfig(know_current=True, fallback=200, confidence=SPEED)
    currents = [0.0, 0.07, 0.11]
    scenes = [load_scene(SCENES / "straight.yaml", [f"water.current=[0, {c}, 0]", "planner.max_cycles=1"])
              for c in currents]
    worlds = [build_world(sc) for sc in scenes]
    together = swim(worlds, AdaptiveController(worlds, lib, config=cfg), tell_current=True).runs
    spent = [r["escalation_rollouts"][0] for r in together]
    assert spent[0] == 0 and 0 < spent[1] < spent[2]  # none, part of the cap, the whole cap (+1)
    for world, run in zip(worlds, together):
        alone = swim(world, AdaptiveController(world, lib, config=cfg), tell_current=True).runs[0]
        for key in ("strokes", "escalation_rollouts", "rollouts"):
            assert np.array_equal(alone[key], run[key]), key
        assert np.allclose(alone["position"], run["position"], atol=1e-6)  # a batch of 3 rounds otherwise


def test_a_signal_that_cannot_be_measured_reads_zero_and_never_hides_another():
    ref = Reference(lookup=math.inf, spin=0.0, current=0.0)  # one cell, no spin, still water only
    r = ratios(ConfidenceConfig(), ref, distance=torch.ones(1), penalty=torch.tensor([0.9]),
               entry_penalty=torch.tensor([0.3], dtype=torch.float64), path_distance=torch.zeros(1),
               spin=torch.ones(1), current=torch.ones(1, 3))
    assert torch.isfinite(r).all() and r[0, SIGNALS.index("lookup")] == 0 and r[0, SIGNALS.index("current")] == 0
    assert float(shortfall(r)[0]) == pytest.approx(0.9 / (1.15 * 0.3) - 1)  # the penalty still escalates


@pytest.mark.parametrize("change, key", [({"quantile": 1.5}, "confidence.quantile"), ({"path": 0.0}, "confidence.path"),
                                         ({"floor": 2.0}, "confidence.floor"), ({"full": -1.0}, "confidence.full"),
                                         ({"lookahead": 9}, "confidence.lookahead"),
                                         ({"lookahead": 2.5}, "confidence.lookahead")])
def test_bad_confidence_settings_are_refused_naming_the_setting(lib, change, key):
    from torchagent.config import ConfigError

    world = build_world(load_scene(SCENES / "straight.yaml"))
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        AdaptiveController(world, lib, config=AdaptiveConfig(confidence=replace(ConfidenceConfig(), **change)))


def test_escalation_without_verification_searches_from_the_blend(lib):
    cfg = AdaptiveConfig(know_current=True, fallback=40, verify=False)
    run = adapt_run(lib, [f"water.current=[0, {2 * 0.055}, 0]"], 1, config=cfg, tell=True)
    assert run["escalated"][0] == 1 and np.isfinite(run["strokes"]).all()


def test_report_and_the_overlay_say_why_a_cycle_escalated(lib, tmp_path, capsys):
    out = tmp_path / "a.npz"
    code = main(["adapt", str(SCENES / "straight.yaml"), "-o", str(out), "--set", "water.current=[0, 0.11, 0]",
                 "--set", "planner.max_cycles=2", "--fallback", "40", "--know-current", "-q"])
    assert code == 0
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    text = capsys.readouterr().out
    assert "escalated in 2 of 2 cycles (100%; short in: " in text and "current 2)" in text
    from torchagent.runfile import load_run

    run = load_run(out)
    ratio = run["coverage_ratio"][1, SIGNALS.index("current")]  # twice the fastest: the look-ahead's, far short
    assert escalation_text(run, 1).startswith("escalated (") and f"current {ratio:.2f}" in escalation_text(run, 1)
    cfg, L = AdaptiveConfig(), ConfidenceConfig().lookahead  # the first cycle, then each predicted one's candidates
    assert ratio > 1 and np.all(run["lookahead_rollouts"] == 1 + (cfg.k + 2 + lib["runners_up"].shape[1]) * (L - 1))
    assert escalation_summary(run)["escalated_share"] == 1.0


def test_a_fallback_below_one_generation_is_refused_in_one_line(capsys):
    code = main(["adapt", str(SCENES / "straight.yaml"), "-o", "/tmp/never.npz", "--fallback", "5", "-q"])
    err = capsys.readouterr().err
    assert code != 0 and "--fallback" in err and "at least" in err and "Traceback" not in err


def test_the_look_ahead_reads_the_predicted_cycles_penalty_and_path_signals():
    cfg = ConfidenceConfig(penalty=1.2, path=0.1)
    entry = torch.tensor([[0.3, 0.5], [0.3, 0.0], [0.3, 0.3]], dtype=torch.float64)
    pen = torch.tensor([[0.36, 0.3], [0.18, 9.0], [0.1, math.nan]])
    off = torch.tensor([[0.02, 0.05], [0.02, 0.25], [0.0, 0.0]])
    got = lookahead_ratio(cfg, penalty=pen, entry_penalty=entry, path_distance=off)
    # row 0: the first cycle's penalty at its threshold (0.36 = 1.2 x 0.3) is the worst; row 1:
    # an entry without a penalty is not read, the second cycle's distance is 2.5 thresholds;
    # row 2: a predicted cycle that diverged is infinitely short
    assert got[:2].tolist() == pytest.approx([1.0, 2.5]) and math.isinf(float(got[2]))


def test_a_strong_current_escalates_as_its_predicted_cycles_say(lib):
    """Past the library's currents the current signal is the look-ahead's: ``lookahead`` cycles
    predicted a cycle's rollouts each, their ratios recorded; at 0 it is the speed's, bit for bit."""
    over = [f"water.current=[0, {1.2 * 0.055}, 0]"]
    base = dict(know_current=True, fallback=100, robust=0)
    ahead = adapt_run(lib, over, 2, config=AdaptiveConfig(**base), tell=True)
    speed = adapt_run(lib, over, 2, config=AdaptiveConfig(**base, confidence=SPEED), tell=True)
    L, cfg = ConfidenceConfig().lookahead, AdaptiveConfig()
    # the first cycle, then each predicted one's candidates: the k neighbours, their blend, the runners-up, the
    # strokes before
    per = 1 + (cfg.k + 1 + lib["runners_up"].shape[1] + 1) * (L - 1)
    assert np.all(ahead["lookahead_rollouts"] == per) and np.all(speed["lookahead_rollouts"] == 0)
    c = SIGNALS.index("current")
    assert speed["coverage_ratio"][0, c] == pytest.approx(1.2 / 0.8, rel=1e-5)  # the speed over 0.8 x the fastest
    assert ahead["coverage_ratio"][0, c] != pytest.approx(1.2 / 0.8, rel=1e-3)  # the predicted cycles' instead
    # the first cycle is the same situation for both: the same verified choice, only the current's ratio differs
    keep = [i for i in range(len(SIGNALS)) if i != c]
    assert np.array_equal(ahead["coverage_ratio"][0, keep], speed["coverage_ratio"][0, keep])
    escalated = ahead["escalated"][0] == 1
    assert escalated == (shortfall(torch.tensor(ahead["coverage_ratio"][:1]))[0] > 0)
    assert ahead["rollouts"][0] == speed["rollouts"][0] - speed["escalation_rollouts"][0] \
        + ahead["escalation_rollouts"][0] + per
