"""Real-coded GA: BLX-alpha crossover, uniform mutation, Minimal Generation Gap (MODEL.md section 5).

MGG (Sato, Ono, Kobayashi 1997), as in the public UNDX+MGG implementations: pick two parents
at random, make children, and let the best of the family (parents and children) and one
roulette pick from the rest of the family replace the two parents, so exactly two individuals
change per MGG step. **[decision]** Penalties are not fitnesses: the roulette weights are by rank
(best of the rest gets n, worst gets 1), which holds under any scaling of the penalty; a
non-finite penalty gets weight 0 and can never enter the population.

``families`` disjoint parent pairs may be drawn per round and their children evaluated in one
batch: each family still follows the MGG rule on its own two parents; ``generations`` counts
MGG steps (families), as in the paper's 500.
"""
from __future__ import annotations

import math

import torch

from .base import Optimizer, Streams, as_streams


def blx_alpha(pa: torch.Tensor, pb: torch.Tensor, alpha: float, u: torch.Tensor) -> torch.Tensor:
    """BLX-alpha (Eshelman & Schaffer 1993): uniform in the parents' box widened by ``alpha`` of
    its width on each side. ``pa, pb: [..., G]``, ``u: [..., n, G]`` uniform(0, 1) -> ``[..., n, G]``."""
    lo = torch.minimum(pa, pb)[..., None, :]
    width = (pa - pb).abs()[..., None, :]
    return lo - alpha * width + (1 + 2 * alpha) * width * u


def uniform_mutation(x: torch.Tensor, rate: float, low: torch.Tensor, high: torch.Tensor,
                     generator: torch.Generator | Streams) -> torch.Tensor:
    """Per gene, with probability ``rate``, a fresh uniform value in ``[low, high]``. ``x: [S, ..., G]``
    (with per-problem streams, row ``s`` draws from problem ``s``'s generator)."""
    streams = as_streams(generator, x.shape[0])
    r = streams.rand(*x.shape, dtype=x.dtype).to(x.device)
    fresh = low + (high - low) * streams.rand(*x.shape, dtype=x.dtype).to(x.device)
    return torch.where(r < rate, fresh, x)


class MGG(Optimizer):
    """MGG real-coded GA over S problems. Settings are the paper's by default (Table 1, section 5)."""

    def __init__(self, low, high, problems, *, generator, population=50, children=40, generations=500,
                 crossover_rate=0.85, mutation_rate=0.05, alpha=0.1, families=1, init_retries=10,
                 init: torch.Tensor | None = None, keep: int = 4):
        """``init: [S, n, G]`` (n <= population) warm start: the first n individuals of the initial
        population (clipped to the bounds); the rest are drawn uniformly as usual."""
        super().__init__(low, high, problems, generator=generator, keep=keep)
        if 2 * families > population:
            raise ValueError("each family takes two parents: 2 * families must be <= population")
        self.P, self.C, self.F = population, children, families
        self.pc, self.pm, self.alpha = crossover_rate, mutation_rate, alpha
        self.rounds = math.ceil(generations / families)
        self.budget = 1 + self.rounds
        self.init_retries = init_retries
        self.pop: torch.Tensor | None = None  # [S, P, G]
        self.pen: torch.Tensor | None = None  # [S, P]
        self._parents: torch.Tensor | None = None  # [S, F, 2]
        self._retries = 0
        self._mode = "init"
        if init is not None and not (init.dim() == 3 and init.shape[0] == problems and init.shape[1] <= population
                                     and init.shape[2] == self.G):
            raise ValueError(f"init must be [{problems}, n <= {population}, {self.G}], got {list(init.shape)}")
        self.init = init

    @classmethod
    def from_config(cls, low, high, problems, *, generator, cfg, init=None, keep: int = 4) -> "MGG":
        """From an :class:`~torchagent.config.MGGConfig`."""
        return cls(low, high, problems, generator=generator, population=cfg.population, children=cfg.children,
                   generations=cfg.generations, crossover_rate=cfg.crossover_rate,
                   mutation_rate=cfg.mutation_rate, alpha=cfg.alpha, families=cfg.families, init=init, keep=keep)

    @property
    def one_off(self) -> bool:
        return self._mode == "init"  # the pending ask (re)draws the initial population

    # -------------------------------------------------------------------- ask
    def _ask(self) -> torch.Tensor:
        if self.pop is None:
            self._mode = "init"
            pop = self.uniform(self.S, self.P)
            if self.init is not None:
                n = self.init.shape[1]
                warm = torch.minimum(torch.maximum(self.init.to(pop), self.low), self.high)
                pop = torch.cat([warm, pop[:, n:]], 1)
            return pop
        if not torch.isfinite(self.pen).all():  # re-draw the individuals whose rollout diverged
            self._mode = "init"
            self.budget += 1
            bad = ~torch.isfinite(self.pen)
            return torch.where(bad[..., None], self.uniform(self.S, self.P), self.pop)
        self._mode = "mgg"
        S, F, C, G = self.S, self.F, self.C, self.G
        order = self.streams.rand(S, self.P).argsort(1)[:, : 2 * F].view(S, F, 2).to(self.low.device)
        self._parents = order
        ar = torch.arange(S, device=order.device)[:, None]
        pa, pb = self.pop[ar, order[..., 0]], self.pop[ar, order[..., 1]]  # [S, F, G]
        u = self.streams.rand(S, F, C, G, dtype=self.low.dtype).to(self.low.device)
        crossed = blx_alpha(pa, pb, self.alpha, u)
        pick_a = (self.streams.rand(S, F, C, 1) < 0.5).to(self.low.device)
        copies = torch.where(pick_a, pa[:, :, None], pb[:, :, None])
        do_cross = (self.streams.rand(S, F, C, 1) < self.pc).to(self.low.device)
        kids = torch.where(do_cross, crossed, copies)
        kids = uniform_mutation(kids, self.pm, self.low, self.high, self.streams)
        kids = torch.minimum(torch.maximum(kids, self.low), self.high)
        return kids.reshape(S, F * C, G)

    # -------------------------------------------------------------------- tell
    def _tell(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        if self._mode == "init":
            self._tell_init(x, penalty)
            return
        S, F, C, G = self.S, self.F, self.C, self.G
        par = self._parents
        self._parents = None
        ar = torch.arange(S, device=par.device)[:, None]
        fam_x = torch.cat([self.pop[ar, par[..., 0]][:, :, None], self.pop[ar, par[..., 1]][:, :, None],
                           x.view(S, F, C, G)], 2)  # [S, F, 2+C, G]
        fam_e = torch.cat([self.pen[ar, par[..., 0]][..., None], self.pen[ar, par[..., 1]][..., None],
                           penalty.view(S, F, C)], 2)  # [S, F, 2+C]
        elite = fam_e.argmin(-1)  # [S, F]
        rest = fam_e.scatter(-1, elite[..., None], float("inf"))
        n = rest.shape[-1]
        rank = rest.argsort(-1).argsort(-1)  # 0 = best of the rest
        weight = torch.where(torch.isfinite(rest), (n - rank).to(rest.dtype), torch.zeros_like(rest))
        pick = self.streams.multinomial(weight.view(S, F, n).cpu().double()).to(par.device)
        take = lambda t, i: t.gather(2, i[..., None, None].expand(S, F, 1, G))[:, :, 0] if t.dim() == 4 else \
            t.gather(2, i[..., None])[..., 0]
        self.pop[ar, par[..., 0]] = take(fam_x, elite)
        self.pen[ar, par[..., 0]] = take(fam_e, elite)
        self.pop[ar, par[..., 1]] = take(fam_x, pick)
        self.pen[ar, par[..., 1]] = take(fam_e, pick)

    def _tell_init(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        if self.pop is None:
            self.pop, self.pen = x.clone(), penalty.clone()
        else:
            bad = ~torch.isfinite(self.pen)
            self.pop = torch.where(bad[..., None], x, self.pop)
            self.pen = torch.where(bad, penalty, self.pen)
            self._retries += 1
        if not torch.isfinite(self.pen).all() and self._retries >= self.init_retries:
            raise RuntimeError(f"every stroke drawn for some individuals diverged {self.init_retries} times: "
                               "the simulation is unstable (try a smaller sim.dt)")

    @property
    def population(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(genes [S, P, G], penalties [S, P])``."""
        return self.pop, self.pen
