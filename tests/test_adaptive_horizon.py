"""The adaptive controller over a receding horizon of H cycles (``AdaptiveConfig.horizon``):
one cycle is the controller from before horizons bit for bit; over more, the library's stored
sequences (successors, through the symmetries), chained lookups and the warm start are verified
over the horizon, the first cycle swum and the sequence recorded."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from controllers.adaptive import AdaptiveConfig, AdaptiveController
from controllers.confidence import ConfidenceConfig
from controllers.library import successors
from controllers.lookup import LibraryIndex
from controllers.swim import swim
from torchagent.cli import main
from torchagent.config import load_scene
from torchagent.scene import build_world
from torchagent.symmetry import map_strokes

from .adaptive_helpers import SHIPPED, lib  # noqa: F401  (lib: the session fixture)
from .adaptive_reference import FIXTURE, flatten, reference_runs
from .conftest import SCENES

SIDE = "water.current=[0, 0.03, 0]"


def _swim(lib, cycles, config, overrides=(SIDE,), tell=False):
    world = build_world(load_scene(SCENES / "straight.yaml", list(overrides) + [f"planner.max_cycles={cycles}"]))
    controller = AdaptiveController(world, lib, config=config)
    return controller, swim(world, controller, tell_current=tell)


def test_one_cycle_is_the_controller_from_before_horizons_bit_for_bit(lib):
    want = dict(np.load(FIXTURE))
    # an escalation scoring its cycle alone, the penalty signal against the nearest entry alone
    got = flatten(reference_runs(lib, horizon=1, fallback_tail=0, confidence=ConfidenceConfig(reference="nearest")))
    # no field added at one cycle (no sequence, no horizon) but the coverage's look-ahead rollouts,
    # none here: these currents are within the library's, where nothing is predicted
    ahead = {key: got.pop(key) for key in [k for k in got if k.endswith("/lookahead_rollouts")]}
    assert sorted(ahead) == ["default/lookahead_rollouts"] and not ahead["default/lookahead_rollouts"].any()
    assert sorted(got) == sorted(want)
    for key, value in want.items():
        assert np.array_equal(got[key], value), key


def test_the_run_records_the_horizon_and_each_cycles_sequence_whose_first_cycle_is_swum(lib):
    _, result = _swim(lib, 3, AdaptiveConfig(horizon=2, fallback=0))
    run = result.runs[0]
    K = run["strokes"].shape[1]
    assert run["sequence"].shape == (3, 2, K, 2) and int(run["horizon"]) == 2
    assert np.array_equal(run["sequence"][:, 0], run["strokes"])
    assert np.isfinite(run["sequence"]).all()


def test_the_shifted_sequence_is_a_candidate_and_is_chosen_where_it_is_best(lib):
    seen = []

    class Recording(AdaptiveController):
        def _sequence_candidates(self, obs, idx, dist):
            cands, missing = super()._sequence_candidates(obs, idx, dist)
            if obs.cycle == 1:  # every candidate but the warm start made one that barely strokes
                cands[:, :-1] = torch.where(missing[:, :-1, :, None, None], cands[:, :-1], 0.01)
            seen.append((obs.cycle, cands.clone(), missing.clone()))
            return cands, missing

    world = build_world(load_scene(SCENES / "straight.yaml", [SIDE, "planner.max_cycles=2"]))
    controller = Recording(world, lib, config=AdaptiveConfig(horizon=3, fallback=0, robust=0))
    run = swim(world, controller).runs[0]
    (_, first, first_missing), (_, second, second_missing) = seen
    k = controller.cfg.k
    stored = 1 + k + lib["runners_up"].shape[1]  # the first stored sequence: the nearest entry's
    # a swim's first choice has no warm start: the nearest entry's stored sequence stands in for it
    assert torch.allclose(first[:, -1], first[:, stored], rtol=0, atol=0, equal_nan=True)
    assert torch.equal(first_missing[:, -1], first_missing[:, stored])
    # the next cycle's last candidate is the chosen sequence a cycle on, its last cycle looked up
    assert torch.equal(second[0, -1, :2], torch.as_tensor(run["sequence"][0, 1:]).to(second))
    assert second_missing[0, -1].tolist() == [False, False, True]
    assert np.array_equal(run["sequence"][1, :2], run["sequence"][0, 1:])  # and it is chosen


def test_a_new_swim_starts_without_the_warm_start(lib):
    world = build_world(load_scene(SCENES / "straight.yaml", [SIDE, "planner.max_cycles=1"]))
    controller = AdaptiveController(world, lib, config=AdaptiveConfig(horizon=2, fallback=0, robust=0))
    once = swim(world, controller).runs[0]
    assert bool(controller.warm[0])
    again = swim(world, controller).runs[0]  # the same controller, a new swim: as a fresh one
    assert np.array_equal(once["sequence"], again["sequence"])


def test_the_successor_is_the_same_cells_next_cycle_and_none_at_a_cells_end():
    cell = np.array([2, 0, 0, 1, 0, 1, 3, 3])
    cycle = np.array([0, 1, 0, 0, 2, 1, 0, 2])  # cell 3 lost its cycle 1
    assert successors(cell, cycle).tolist() == [-1, 4, 1, 5, -1, -1, -1, -1]


def test_the_shipped_librarys_successors_are_made_once_and_follow_each_cell(lib):
    after = lib.successor
    assert after is lib.successor  # a table of the library, made once
    has = after >= 0
    assert has.any() and (~has).any()
    assert np.array_equal(lib["cell"][after[has]], lib["cell"][has])
    assert np.array_equal(lib["cycle"][after[has]], lib["cycle"][has] + 1)
    last = np.zeros(lib.n_cells, dtype=np.int64)
    np.maximum.at(last, lib["cell"], lib["cycle"])
    assert (after[lib["cycle"] == last[lib["cell"]]] == -1).all()


def test_a_mirrored_entrys_continuation_is_the_mirror_of_the_entrys(lib):
    index = LibraryIndex.of(lib, dtype=torch.float64)
    syms = lib.agent_config().symmetries
    assert syms, "the shipped agent has symmetries"
    n, follow = lib.n_entries, lib.successor
    for image, sym in enumerate(syms, start=1):
        keys = torch.arange(image * n, (image + 1) * n)
        after = index.successor[keys]
        has = torch.as_tensor(follow >= 0)
        assert torch.equal(after[has], image * n + torch.as_tensor(follow[follow >= 0]))
        assert (after[~has] == -1).all()
        mirrored = map_strokes(lib["strokes"][follow[follow >= 0]], sym)
        assert np.array_equal(index.strokes[after[has]].numpy(), mirrored)
    strokes, there = index.continuation(torch.tensor([[int(np.nonzero(follow < 0)[0][0])]]), 2)
    assert there.tolist() == [[[False, False]]] and torch.isnan(strokes).all()


def test_rollouts_count_a_cycle_of_every_candidate_sequence(lib):
    one, plain = _swim(lib, 1, AdaptiveConfig(fallback=0))
    two, ahead = _swim(lib, 1, AdaptiveConfig(horizon=2, fallback=0))
    draws = one.draws
    assert plain.runs[0]["rollouts"][0] == one.candidates * draws
    predicted = float(ahead.records[0].choice.info["prediction_rollouts"][0])
    assert predicted >= 1 + one.cfg.k  # the blend's, the neighbours' and more tails are looked up
    assert ahead.runs[0]["rollouts"][0] == two.candidates * 2 * draws + predicted
    assert two.candidates == one.candidates + one.cfg.k + 1  # the stored sequences and the warm start


def test_an_escalated_sequence_search_counts_h_rollouts_a_candidate(lib):
    # twice the library's fastest current, read by its speed: short by more than `full`, the whole cap
    cfg = AdaptiveConfig(horizon=2, fallback=40, robust=0, know_current=True,
                         confidence=ConfidenceConfig(lookahead=0))
    _, result = _swim(lib, 1, cfg, overrides=["water.current=[0, 0.11, 0]"], tell=True)
    run = result.runs[0]
    assert run["escalated"][0] == 1
    assert run["escalation_rollouts"][0] == 40 + 2  # 20 sequences of 2 cycles, and the start's score
    assert run["sequence"].shape[1] == 2 and np.array_equal(run["sequence"][:, 0], run["strokes"])


def test_a_seed_repeats_a_swim_over_two_cycles_exactly(lib):
    runs = [_swim(lib, 2, AdaptiveConfig(horizon=2, fallback=40))[1].runs[0] for _ in range(2)]
    for key, value in runs[0].items():
        if key != "controller_ms":
            assert np.array_equal(np.asarray(value), np.asarray(runs[1][key])), key


@pytest.mark.parametrize("command", [["adapt", str(SCENES / "straight.yaml")], ["evaluate", "adaptive"],
                                     ["play", "--live", str(SCENES / "straight.yaml")],
                                     ["library", "grow", str(SHIPPED), "grow"]])
@pytest.mark.parametrize("horizon", ["0", "9"])
def test_a_horizon_out_of_range_is_one_line_naming_the_option(command, horizon, tmp_path, capsys):
    code = main([*command, "-o", str(tmp_path / "out"), "--horizon", horizon])
    err = capsys.readouterr().err
    assert code == 2 and "--horizon" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_evaluate_horizon_sets_the_adaptive_methods_horizon(tmp_path, capsys):
    cases = tmp_path / "cases.yaml"
    cases.write_text(f"cases:\n  - {{name: side, scene: {SCENES / 'straight.yaml'}, current: [0, 0.03, 0]}}\n")
    out = tmp_path / "ev"
    code = main(["evaluate", str(cases), "-o", str(out), "--methods", "adaptive", "--horizon", "2",
                 "--set", "planner.max_cycles=2", "--fallback", "0", "-q"])
    capsys.readouterr()
    run = np.load(out / "runs" / "side_adaptive.npz")
    assert code == 0 and int(run["horizon"]) == 2 and run["sequence"].shape[:2] == (2, 2)
