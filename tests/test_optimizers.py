"""GA operators, MGG, CMA-ES (warm starts, the archive), the penalty and the path's closest point."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from controllers.base import minimize
from controllers.cmaes import CMAES
from controllers.ga import MGG, blx_alpha, uniform_mutation
from controllers.penalty import cycle_penalty
from torchagent.path import CubicPath

F64 = torch.float64


def test_blx_children_lie_in_the_widened_box_and_fill_it():
    g = torch.Generator().manual_seed(0)
    pa = torch.tensor([0.0, 1.0, -2.0], dtype=F64)
    pb = torch.tensor([1.0, 1.0, 2.0], dtype=F64)
    alpha = 0.1
    kids = blx_alpha(pa, pb, alpha, torch.rand(20000, 3, generator=g, dtype=F64))
    lo = torch.minimum(pa, pb) - alpha * (pa - pb).abs()
    hi = torch.maximum(pa, pb) + alpha * (pa - pb).abs()
    assert torch.all(kids >= lo - 1e-12) and torch.all(kids <= hi + 1e-12)
    width = hi - lo
    wide = width > 0
    # fills it: reaches within 1% of both ends, and is uniform (mean at the centre)
    assert torch.all((kids.min(0).values - lo)[wide] < 0.01 * width[wide])
    assert torch.all((hi - kids.max(0).values)[wide] < 0.01 * width[wide])
    np.testing.assert_allclose(kids.mean(0)[wide].numpy(), ((lo + hi) / 2)[wide].numpy(), atol=0.02 * width.max().item())
    assert torch.all(kids[:, 1] == 1.0)  # equal parents: no spread on that gene


def test_uniform_mutation_keeps_genes_in_range_at_the_rate():
    g = torch.Generator().manual_seed(1)
    low = torch.tensor([-0.5, 0.2], dtype=F64)
    high = torch.tensor([0.5, 0.8], dtype=F64)
    x = torch.full((50000, 2), 0.3, dtype=F64)
    y = uniform_mutation(x, 0.05, low, high, g)
    assert torch.all(y >= low) and torch.all(y <= high)
    changed = (y != x).double().mean().item()
    assert changed == pytest.approx(0.05, abs=0.005)


def _sphere(x, centre):
    return ((x - centre) ** 2).sum(-1)


def _bounds(G):
    return -torch.ones(G, dtype=F64), torch.ones(G, dtype=F64)


def test_mgg_keeps_size_and_never_loses_the_best():
    low, high = _bounds(6)
    g = torch.Generator().manual_seed(2)
    opt = MGG(low, high, 3, generator=g, population=20, children=10, generations=60, families=4)
    centre = torch.tensor([0.3, -0.2, 0.5, 0.1, -0.6, 0.0], dtype=F64)
    best_seen = []
    while not opt.done:
        x = opt.ask()
        opt.tell(x, _sphere(x, centre))
        pop, pen = opt.population
        assert pop.shape == (3, 20, 6) and pen.shape == (3, 20)
        assert torch.all(pop >= low) and torch.all(pop <= high)
        torch.testing.assert_close(pen.min(1).values, opt.best_penalty)  # the best is always in the population
        torch.testing.assert_close(_sphere(pop, centre), pen)  # penalties belong to their genes
        best_seen.append(opt.best_penalty.clone())
    hist = torch.stack(best_seen)
    assert torch.all(hist[1:] <= hist[:-1])


def test_mgg_step_changes_exactly_two_individuals_per_family():
    """Each MGG step writes the two parents' slots of every family, with the family's best and one
    other family member, and nothing else. Every call's penalties are made lower than any earlier
    one's, so the best of a family is always one of its children and its slot always changes; the
    roulette pick may be a parent again (a tie, counted as written: it is in the family)."""
    low, high = _bounds(4)
    P, F, C = 20, 4, 6
    opt = MGG(low, high, 1, generator=torch.Generator().manual_seed(3), population=P, children=C, generations=10 * F,
              families=F, crossover_rate=1.0, mutation_rate=0.0)
    calls = [0]

    def evaluate(x):  # later calls always better; _sphere <= 4 in the box
        calls[0] += 1
        return _sphere(x, 0.0) - 10.0 * calls[0]

    x = opt.ask()
    opt.tell(x, evaluate(x))
    second_changed = 0
    while not opt.done:
        before, before_e = (t[0].clone() for t in opt.population)
        kids = opt.ask()[0].view(F, C, -1)
        parents = opt._parents[0]  # [F, 2] population slots of each family's parents
        e = evaluate(kids.view(1, F * C, -1))
        opt.tell(kids.view(1, F * C, -1), e)
        after = opt.population[0][0]
        untouched = torch.ones(P, dtype=torch.bool)
        untouched[parents.flatten()] = False
        assert torch.equal(after[untouched], before[untouched])
        for f in range(F):
            i0, i1 = parents[f].tolist()
            fam_x = torch.cat([before[[i0, i1]], kids[f]])
            fam_e = torch.cat([before_e[[i0, i1]], e[0].view(F, C)[f]])
            best = int(fam_e.argmin())
            assert best >= 2 and torch.equal(after[i0], fam_x[best])  # the elite, a child
            assert not torch.equal(after[i0], before[i0])
            others = [m for m in range(2 + C) if m != best]
            assert any(torch.equal(after[i1], fam_x[m]) for m in others)  # the roulette pick
            second_changed += int(not torch.equal(after[i1], before[i1]))
    assert second_changed > 0.7 * F * (opt.asks - 1)  # the pick is mostly not the second parent itself


@pytest.mark.parametrize("cls", [MGG, CMAES])
def test_optimisers_find_the_minimum_of_a_sphere(cls):
    low, high = _bounds(6)
    g = torch.Generator().manual_seed(4)
    centre = torch.tensor([0.3, -0.2, 0.5, 0.1, -0.6, 0.0], dtype=F64)
    kw = dict(population=50, children=40, generations=500, families=5) if cls is MGG else \
        dict(population=40, generations=500)
    opt = cls(low, high, 2, generator=g, **kw)
    minimize(opt, lambda x: _sphere(x, centre))
    assert torch.all(opt.best_penalty < 1e-3), opt.best_penalty
    assert torch.allclose(opt.best_x, centre.expand(2, 6), atol=0.05)


@pytest.mark.parametrize("cls", [MGG, CMAES])
def test_non_finite_penalties_never_enter_the_population(cls):
    low, high = _bounds(3)
    g = torch.Generator().manual_seed(5)
    kw = dict(population=12, children=8, generations=40, families=2) if cls is MGG else dict(population=8, generations=40)
    opt = cls(low, high, 1, generator=g, **kw)

    def evaluate(x):
        e = _sphere(x, 0.2)
        return torch.where(x[..., 0] > 0.3, torch.full_like(e, float("nan")), e)  # "diverged" there

    minimize(opt, evaluate)
    assert torch.isfinite(opt.best_penalty).all() and opt.best_x[0, 0] <= 0.3
    if cls is MGG:
        pop, pen = opt.population
        assert torch.isfinite(pen).all() and torch.all(pop[..., 0] <= 0.3)


def test_a_seed_repeats_a_search_bit_for_bit():
    low, high = _bounds(5)

    def run(seed):
        opt = MGG(low, high, 2, generator=torch.Generator().manual_seed(seed), population=16, children=8,
                  generations=30, families=3)
        minimize(opt, lambda x: torch.sin(3 * x).sum(-1) + (x ** 2).sum(-1))
        return opt.population

    a, b, c = run(7), run(7), run(8)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0])


# ---------------------------------------------------------------- penalty


def _t(*v):
    return torch.tensor([v], dtype=F64)


def test_penalty_terms_on_a_straight_path():
    x0, p0, tan = _t(0, 0, 0), _t(0, 0, 0), _t(1, 0, 0)
    fwd, terms = cycle_penalty(x0, _t(0.5, 0, 0), _t(1, 0, 0), p0, tan, _t(0.5, 0, 0), tan)
    np.testing.assert_allclose(terms[0].numpy(), [0, 0, 0, math.exp(-0.5)], atol=1e-12)  # on the path: no NaN
    back, tb = cycle_penalty(x0, _t(-0.5, 0, 0), _t(-1, 0, 0), p0, tan, _t(0, 0, 0), tan)
    assert tb[0, 1] == pytest.approx(4.0) and tb[0, 2] == pytest.approx(4.0)  # wrong way: worst E2, E3
    assert back > fwd
    # farther along the path is better (E4), off the path is worse (E1)
    far, _ = cycle_penalty(x0, _t(1.0, 0, 0), _t(1, 0, 0), p0, tan, _t(1.0, 0, 0), tan)
    off, _ = cycle_penalty(x0, _t(0.5, 0.3, 0), _t(1, 0, 0), p0, tan, _t(0.5, 0, 0), tan)
    assert far < fwd < off


def test_penalty_steers_back_toward_the_path():
    """Off the path, heading back toward it (eq. 15) beats heading parallel to it."""
    x0, p0, tan = _t(0, 0.4, 0), _t(0, 0, 0), _t(1, 0, 0)
    s = 0.3 / math.sqrt(2)
    back, _ = cycle_penalty(x0, _t(s, 0.4 - s, 0), _t(1, -1, 0), p0, tan, _t(s, 0, 0), tan)
    parallel, _ = cycle_penalty(x0, _t(0.3, 0.4, 0), _t(1, 0, 0), p0, tan, _t(0.3, 0, 0), tan)
    assert back < parallel


def test_penalty_band_fades_the_return_direction():
    x0, tan = _t(0, 1e-8, 0), _t(1, 0, 0)
    p0 = _t(0, 0, 0)
    _, raw = cycle_penalty(x0, _t(0.2, 1e-8, 0), _t(1, 0, 0), p0, tan, _t(0.2, 0, 0), tan, band=0.0)
    _, banded = cycle_penalty(x0, _t(0.2, 1e-8, 0), _t(1, 0, 0), p0, tan, _t(0.2, 0, 0), tan, band=0.08)
    assert raw[0, 1] > 0.5  # rounding-sized offsets flip the literal formula
    assert banded[0, 1] < 1e-12


def test_penalty_of_a_diverged_rollout_is_inf():
    e, _ = cycle_penalty(_t(0, 0, 0), _t(float("nan"), 0, 0), _t(1, 0, 0), _t(0, 0, 0), _t(1, 0, 0),
                         _t(0, 0, 0), _t(1, 0, 0))
    assert torch.isinf(e).all()


# ---------------------------------------------------------------- path


def test_closest_point_is_accurate():
    path = CubicPath(torch.tensor([[0, 0, 0], [1, 2, 0], [2, -1, 1], [3, 0, 0]], dtype=F64))
    g = torch.Generator().manual_seed(6)
    x = torch.rand(200, 3, generator=g, dtype=F64) * torch.tensor([3.0, 2.0, 1.0]) - torch.tensor([0, 0.5, 0])
    cp = path.closest(x)
    dense = torch.linspace(0, 1, 200001, dtype=F64)[None]
    pts = path.point(dense)[0]
    d = torch.cdist(x, pts)
    u_ref = dense[0, d.argmin(1)]
    assert torch.allclose(cp.distance, d.min(1).values, atol=1e-9)
    ok = (cp.u - u_ref).abs() < 1e-5  # the dense grid's own resolution is 5e-6
    assert ok.float().mean() > 0.97  # (ties between two branches may pick either)
    # stationarity: the offset is perpendicular to the tangent, to 1e-6 in u
    inner = cp.u[(cp.u > 1e-9) & (cp.u < 1 - 1e-9)]
    assert inner.numel() > 100
    g_ = ((cp.point - x) * cp.tangent).sum(-1)[(cp.u > 1e-9) & (cp.u < 1 - 1e-9)]
    assert g_.abs().max() < 1e-9


def test_windowed_progress_does_not_jump_across_a_near_loop():
    # a hairpin: the path comes back near its start
    path = CubicPath(torch.tensor([[0, 0, 0], [4, 0, 0], [4, 1, 0], [0.1, 0.3, 0]], dtype=F64))
    x = torch.tensor([[0.3, 0.2, 0.0]], dtype=F64)  # between the start and the end branch
    anywhere = path.closest(x)
    assert anywhere.u > 0.8  # the end branch is nearer
    early = path.closest(x, 0.0, 0.3)
    assert early.u < 0.3


def test_every_optimizer_name_has_one_config_section_and_one_class():
    from controllers.search import OPTIMIZERS
    from torchagent.config import OPTIMIZER_SECTIONS, OptimizerConfig

    assert set(OPTIMIZERS) == set(OPTIMIZER_SECTIONS)
    cfg = OptimizerConfig()
    for name, section in OPTIMIZER_SECTIONS.items():
        assert isinstance(getattr(cfg, name), section)  # each method's defaults live in its own section
        assert hasattr(OPTIMIZERS[name], "from_config")


@pytest.mark.parametrize("problems,families,lookahead,per_problem", [(1, 1, 8, False), (2, 1, 8, True),
                                                                     (2, 2, 4, False), (1, 3, 8, True)])
def test_mgg_lookahead_is_the_one_round_search_exactly(problems, families, lookahead, per_problem):
    """Rounds evaluated ahead, several to a batch, give the same search as one round per ask:
    population, best, archive, history and evaluations equal bit for bit, in fewer asks; a batch
    with room for more rounds than were ready is padded by a step made for one batch size (the
    compiled step), the padding's penalties unused, and the initial population runs on its eager
    step; a step that takes any batch gets every ask as it is."""
    from torchagent.backends import CompiledStep, EagerStep
    low, high = _bounds(5)
    eager = EagerStep(None)  # the steps' batch rules only: minimize hands the step to evaluate, which runs none
    fixed = CompiledStep(None, 1, eager=eager)

    def run(la, step=fixed):
        gens = [torch.Generator().manual_seed(11 + s) for s in range(problems)] if per_problem else \
            torch.Generator().manual_seed(11)
        opt = MGG(low, high, problems, generator=gens, population=24, children=6, generations=90, families=families,
                  lookahead=la)
        sizes, asks = set(), [0]

        def evaluate(x, ran):
            asks[0] += 1
            e = torch.sin(3 * x).sum(-1) + (x ** 2).sum(-1)
            if opt.width is None:
                assert ran is eager and x.shape[1] == 24  # the initial population: eagerly, as it is
            else:
                assert ran is step
                sizes.add(x.shape[1])
                e = torch.where(x[..., 0] > 0.8, torch.full_like(e, float("nan")), e)  # some "diverge"
            return e

        minimize(opt, evaluate, step=step)
        return opt, asks[0], sizes

    one, asks1, sizes1 = run(1)
    ahead, asks8, sizes8 = run(lookahead)
    unpadded, _, sizes_free = run(lookahead, eager)
    assert torch.equal(unpadded.population[0], one.population[0]) and len(sizes_free) > 1
    for a, b in zip(one.population + (one.best_x, one.best_penalty) + one.runners_up,
                    ahead.population + (ahead.best_x, ahead.best_penalty) + ahead.runners_up):
        assert torch.equal(a, b)
    assert torch.equal(torch.stack(one.history), torch.stack(ahead.history))
    assert one.evaluations == ahead.evaluations == problems * (24 + 90 // families * families * 6)
    assert ahead.asks == one.asks == 1 + math.ceil(90 / families)
    W = min(lookahead, 24 // (2 * families), math.ceil(lookahead / problems))
    assert sizes1 == {families * 6} and sizes8 == {W * families * 6}  # one batch size: one compiled step
    assert asks8 < asks1 * (0.5 if (problems, families) == (1, 1) else 1.0), (asks8, asks1)


def test_roulette_draw_is_torch_multinomial():
    """Streams.multinomial draws what torch.multinomial draws from the same generator, so a seed
    repeats searches recorded before it drew its numbers in advance."""
    from controllers.base import Streams
    w = torch.rand(6, 42, dtype=F64, generator=torch.Generator().manual_seed(0))
    w[w < 0.4] = 0
    for seed in range(20):
        ref = torch.multinomial(w, 1, generator=torch.Generator().manual_seed(seed))[:, 0]
        got = Streams(torch.Generator().manual_seed(seed), 2).multinomial(w.view(2, 3, 42)).view(6)
        assert torch.equal(ref, got)


# ---------------------------------------------------------------- warm starts and the archive


def test_warm_starts_seed_both_optimisers():
    from controllers.cmaes import CMAES
    from controllers.ga import MGG

    low, high = -torch.ones(4, dtype=torch.float64), torch.ones(4, dtype=torch.float64)
    centre = torch.tensor([0.7, -0.3, 0.2, 0.9], dtype=torch.float64)
    sphere = lambda x: ((x - centre) ** 2).sum(-1)  # noqa: E731
    g = torch.Generator().manual_seed(0)
    mgg = MGG(low, high, 1, generator=g, population=10, children=4, generations=1, init=centre[None, None])
    pop = mgg.ask()
    assert torch.equal(pop[0, 0], centre)
    mgg.tell(pop, sphere(pop))
    assert float(mgg.best_penalty[0]) == 0.0
    cold = CMAES(low, high, 1, generator=torch.Generator().manual_seed(1), population=8, generations=3, sigma0=0.05)
    warm = CMAES(low, high, 1, generator=torch.Generator().manual_seed(1), population=8, generations=3, sigma0=0.05,
                 init=centre[None, None])
    for opt in (cold, warm):
        while not opt.done:
            x = opt.ask()
            opt.tell(x, sphere(x))
    assert float(warm.best_penalty[0]) < 0.01 < float(cold.best_penalty[0])


def test_the_archive_keeps_the_best_distinct_candidates_in_order():
    from controllers.cmaes import CMAES

    low, high = -torch.ones(3), torch.ones(3)
    opt = CMAES(low, high, 2, generator=torch.Generator().manual_seed(3), population=8, generations=5)
    seen_x, seen_e = [], []
    while not opt.done:
        x = opt.ask()
        e = (x ** 2).sum(-1)
        opt.tell(x, e)
        seen_x.append(x), seen_e.append(e)
    all_e = torch.cat(seen_e, 1)
    runners, runner_e = opt.runners_up
    for s in range(2):
        best4 = all_e[s].unique().sort().values[:4]
        assert torch.allclose(opt.archive_penalty[s], best4)
        assert torch.allclose(runner_e[s], best4[1:])
    assert torch.allclose(opt.archive_x[:, 0], opt.best_x)
