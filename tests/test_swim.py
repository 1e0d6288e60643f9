"""The swim loop and the search controller (controllers/swim.py, controllers/search.py): the golden
plan, the C step's exact repeat, what a controller is told and shown."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from controllers.planner import plan
from controllers.replay import ReplayController
from controllers.search import SearchController
from controllers.swim import swim
from torchagent.config import load_scene
from torchagent.scene import build_world

from .conftest import SCENES
from .library_helpers import SHORT


def test_swimming_with_the_search_controller_gives_the_golden_plan():
    # Planned in float64. The float32 record of the planner before the controller seam existed (same
    # seed, same settings) held here at 1e-6 until commit b8e49cf, where these float64 values were
    # recorded. float32 is not kept: a BLAS or torch update may sum a matmul or a reduction in another
    # order, a change of ~1e-7 relative, and over 3 cycles of 60 GA generations one such change can
    # flip the choice between two near-equal candidates and so change the whole plan (float32 and
    # float64 plans of the same seed share no stroke). In float64 a reordered sum moves a rollout by
    # ~1e-13; 1e-9 leaves room for that while any real change (a sign, a wrong index, another draw or
    # selection) moves a stroke or a penalty by far more than 1e-6.
    run = plan(build_world(load_scene(SCENES / "straight.yaml", SHORT), dtype="float64"), backend="eager").runs[0]
    golden_first = [[0.4777610048350914, 0.43152243747715535], [0.1364722766518554, 0.4364384124597054],
                    [0.3937640207257962, 0.20590492170662214], [-0.041887340678837856, 0.4517450380781146],
                    [0.3746838737346271, 0.7093782699620024], [-0.12931655203893497, 0.5524455495605147],
                    [0.24467305162441078, 0.7144744493283417], [-0.15990122968689868, 0.5665002329513164]]
    assert run["strokes"].dtype == np.float64 and len(run["strokes"]) == 3
    np.testing.assert_allclose(run["strokes"][0], golden_first, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run["penalty"], [0.2878604540443632, 0.29723392302019297, 0.304180521154934],
                               rtol=1e-9)
    np.testing.assert_allclose(run["position"][-1], [0.1303781277602373, 0.004859836121634488,
                                                     -0.002735683204362786], atol=1e-9)


def test_the_planner_searches_with_the_c_step_on_a_cpu_and_repeats_exactly():
    """On a CPU with a C compiler ``plan``'s default is the C step from the first cycle on, the
    GA's one-off initial population included (no compile to wait for, no padding), and a seed
    repeats the run bit for bit."""
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    started = []
    ctl = SearchController(world, background=True)
    ctl.step.in_background(lambda: started.append(1))
    assert ctl.step.made_with == "native" and started == []  # nothing to compile
    genes = torch.zeros(1, world.scene.optimizer.mgg.population, 2 * world.model.n_groups)
    for width in (None, 320):  # the one-off initial population and a regular ask: as they come, this step
        batch, ran = ctl.step.batch(genes, width)
        assert batch is genes and ran is ctl.step
    run = swim(world, ctl, tell_current=True).runs[0]
    again = plan(world).runs[0]
    assert np.array_equal(run["strokes"], again["strokes"]) and np.array_equal(run["position"], again["position"])


def test_the_search_controller_must_be_told_the_current():
    world = build_world(load_scene(SCENES / "straight.yaml", SHORT))
    with pytest.raises(ValueError, match="tell_current"):
        swim(world, SearchController(world, backend="eager"), max_cycles=1)


def test_the_controller_sees_the_previous_cycle_as_it_happened():
    world = build_world(load_scene(SCENES / "straight.yaml"))
    seen = []

    class Spy(ReplayController):
        def choose(self, obs):
            seen.append(obs)
            return super().choose(obs)

    strokes = np.tile(np.array([[0.5, 0.25]]), (3, 8, 1))
    result = swim(world, Spy(strokes), max_cycles=3)
    assert seen[0].previous is None and seen[0].told is None
    for c in (1, 2):
        prev = seen[c].previous
        assert torch.equal(prev.end.x, seen[c].state.x) and torch.equal(prev.start.x, seen[c - 1].state.x)
        np.testing.assert_allclose(prev.strokes.numpy(), strokes[None, c - 1].astype(np.float32))
        assert prev.t0 == pytest.approx(seen[c - 1].t0)
    assert seen[2].t0 == pytest.approx(2 * world.sim.dt * world.sim.steps_per_cycle)
    assert len(result.records) == 3
