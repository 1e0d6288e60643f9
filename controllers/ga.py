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

**Looking ahead, exactly.** Every random number a round uses (its parents, crossover, mutation
and roulette draws) is drawn from the stream in the round's order and never depends on a
penalty, so the rounds to come are known in advance up to their parents' genes. A round whose
parents are disjoint from those of every earlier round not yet told reads population slots that
no pending round will write: it can be evaluated now, in the same batch. With ``lookahead`` > 1
each ask holds up to that many such rounds (``width`` candidates at most, so that a step made for
one batch size can pad every ask to it) and ``tell`` applies them in order: the population, best, archive and history after
every round are those of the one-round-at-a-time search, bit for bit (tests/test_optimizers.py).
With one family per round (the paper's GA) about 7.4 of 8 slots are filled on average.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .base import Optimizer, Streams, as_streams, finite_or_inf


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
    return mutate(x, rate, low, high, r, streams.rand(*x.shape, dtype=x.dtype).to(x.device))


def mutate(x: torch.Tensor, rate: float, low: torch.Tensor, high: torch.Tensor, r: torch.Tensor,
           u: torch.Tensor) -> torch.Tensor:
    """:func:`uniform_mutation` with its uniform draws given: gene ``i`` becomes
    ``low + (high - low) u_i`` where ``r_i < rate``. ``x, r, u: [..., G]``."""
    return torch.where(r < rate, low + (high - low) * u, x)


@dataclass(eq=False)
class _Round:
    """One MGG round drawn ahead: ``index`` in the search, ``parents: [S, F, 2]`` population slots,
    ``busy: [S, P]`` those slots as a mask, every random draw it makes (in the stream's order), and
    its children once they are made."""

    index: int
    parents: torch.Tensor
    busy: torch.Tensor
    u: torch.Tensor
    pick_a: torch.Tensor
    do_cross: torch.Tensor
    r: torch.Tensor
    fresh: torch.Tensor
    q: torch.Tensor
    kids: torch.Tensor | None = None


class MGG(Optimizer):
    """MGG real-coded GA over S problems. Settings are the paper's by default (Table 1, section 5)."""

    def __init__(self, low, high, problems, *, generator, population=50, children=40, generations=500,
                 crossover_rate=0.85, mutation_rate=0.05, alpha=0.1, families=1, init_retries=10,
                 init: torch.Tensor | None = None, keep: int = 4, lookahead: int = 1):
        """``init: [S, n, G]`` (n <= population) warm start: the first n individuals of the initial
        population (clipped to the bounds); the rest are drawn uniformly as usual. ``lookahead``:
        rounds evaluated together at most (see the module docstring); 1 is one round per ask."""
        super().__init__(low, high, problems, generator=generator, keep=keep)
        if 2 * families > population:
            raise ValueError("each family takes two parents: 2 * families must be <= population")
        if lookahead < 1:
            raise ValueError(f"lookahead must be >= 1, got {lookahead}")
        self.P, self.C, self.F = population, children, families
        self.pc, self.pm, self.alpha = crossover_rate, mutation_rate, alpha
        self.rounds = math.ceil(generations / families)
        self.W = in_flight(population, families, lookahead, problems)
        self.budget = 1 + self.rounds
        self.init_retries = init_retries
        self.pop: torch.Tensor | None = None  # [S, P, G]
        self.pen: torch.Tensor | None = None  # [S, P]
        self._parents: torch.Tensor | None = None  # [S, F, 2] of the last ask's first round
        self._drawn: list[_Round] = []  # rounds drawn, not yet told, in order
        self._asked: list[_Round] = []  # the rounds of the pending ask
        self._told: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}  # told, waiting for earlier rounds
        self._next_draw = 0  # index of the next round to draw
        self._next_record = 0  # index of the next round whose bookkeeping is due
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
                   mutation_rate=cfg.mutation_rate, alpha=cfg.alpha, families=cfg.families, init=init, keep=keep,
                   lookahead=cfg.lookahead)

    @property
    def width(self) -> int | None:
        """W rounds of F families of C children; None while the pending ask (re)draws the initial
        population, which is made once."""
        return None if self._mode == "init" else self.W * self.F * self.C

    # -------------------------------------------------------------------- ask
    def ask(self) -> torch.Tensor:
        if self._mode == "mgg" or (self.pop is not None and torch.isfinite(self.pen).all()):
            self._mode = "mgg"  # asks are counted as rounds when told (a batch may hold several)
            return self._ask_rounds()
        return super().ask()

    def _ask(self) -> torch.Tensor:
        """The initial population, or a re-draw of the individuals whose rollout diverged."""
        self._mode = "init"
        if self.pop is None:
            pop = self.uniform(self.S, self.P)
            if self.init is not None:
                n = self.init.shape[1]
                warm = torch.minimum(torch.maximum(self.init.to(pop), self.low), self.high)
                pop = torch.cat([warm, pop[:, n:]], 1)
            return pop
        self.budget += 1
        bad = ~torch.isfinite(self.pen)
        return torch.where(bad[..., None], self.uniform(self.S, self.P), self.pop)

    def _draw_round(self) -> _Round:
        """Every random number of the next round, in the order the one-round loop draws them."""
        S, F, C, G, dev, dt = self.S, self.F, self.C, self.G, self.low.device, self.low.dtype
        st = self.streams
        parents = st.rand(S, self.P).argsort(1)[:, : 2 * F].view(S, F, 2).to(dev)
        u = st.rand(S, F, C, G, dtype=dt).to(dev)
        pick_a = (st.rand(S, F, C, 1) < 0.5).to(dev)
        do_cross = (st.rand(S, F, C, 1) < self.pc).to(dev)
        r = st.rand(S, F, C, G, dtype=dt).to(dev)
        fresh = st.rand(S, F, C, G, dtype=dt).to(dev)
        q = st.exponential(S, F, 2 + C)  # the roulette's draw (Streams.multinomial)
        busy = torch.zeros(S, self.P, dtype=torch.bool, device=dev)
        busy.scatter_(1, parents.view(S, 2 * F), True)
        self._next_draw += 1
        return _Round(self._next_draw - 1, parents, busy, u, pick_a, do_cross, r, fresh, q)

    def _ready_rounds(self) -> list[_Round]:
        """Up to ``W`` rounds, in order, whose parents no earlier untold round touches."""
        ready: list[_Round] = []
        busy = torch.zeros(self.S, self.P, dtype=torch.bool, device=self.low.device)
        k = 0
        while len(ready) < self.W:
            if k == len(self._drawn):
                if self._next_draw == self.rounds:
                    break
                self._drawn.append(self._draw_round())
            rd = self._drawn[k]
            if not bool((busy & rd.busy).any()):
                ready.append(rd)
            busy |= rd.busy
            k += 1
            if self.W == 1 or bool(busy.all()):
                break
        return ready

    def _children(self, rd: _Round) -> torch.Tensor:
        """The children of round ``rd`` from its parents' current genes -> ``[S, F*C, G]``."""
        S, F, C, G = self.S, self.F, self.C, self.G
        ar = torch.arange(S, device=rd.parents.device)[:, None]
        pa, pb = self.pop[ar, rd.parents[..., 0]], self.pop[ar, rd.parents[..., 1]]  # [S, F, G]
        crossed = blx_alpha(pa, pb, self.alpha, rd.u)
        copies = torch.where(rd.pick_a, pa[:, :, None], pb[:, :, None])
        kids = torch.where(rd.do_cross, crossed, copies)
        kids = mutate(kids, self.pm, self.low, self.high, rd.r, rd.fresh)
        kids = torch.minimum(torch.maximum(kids, self.low), self.high)
        return kids.reshape(S, F * C, G)

    def _ask_rounds(self) -> torch.Tensor:
        if self._asked:
            raise RuntimeError("ask() twice without tell()")
        ready = self._ready_rounds()
        if not ready:
            raise RuntimeError("ask() after the search is done")
        for rd in ready:
            rd.kids = self._children(rd)
        self._asked = ready
        self._parents = ready[0].parents
        return torch.cat([rd.kids for rd in ready], 1)

    # -------------------------------------------------------------------- tell
    def tell(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        if self._mode == "init":
            super().tell(x, penalty)
            return
        if not self._asked:
            raise RuntimeError("tell() without ask()")
        n = self.F * self.C
        penalty = finite_or_inf(penalty)
        for j, rd in enumerate(self._asked):
            e = penalty[:, j * n:(j + 1) * n]
            self._select(rd, rd.kids, e)
            self._told[rd.index] = (rd.kids, e)
            self._drawn.remove(rd)
        self._asked = []
        while self._next_record in self._told:  # bookkeeping in the rounds' order
            kids, e = self._told.pop(self._next_record)
            self._record(kids, e)
            self.history.append(self.best_penalty.clone())
            self.asks += 1
            self._next_record += 1

    def _select(self, rd: _Round, x: torch.Tensor, penalty: torch.Tensor) -> None:
        """The MGG rule for every family of round ``rd``: its best member and one roulette pick
        from the rest replace its two parents. ``x: [S, F*C, G]``, ``penalty: [S, F*C]``."""
        S, F, C, G = self.S, self.F, self.C, self.G
        par = rd.parents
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
        pick = self.streams.multinomial(weight.view(S, F, n).cpu().double(), rd.q).to(par.device)
        take = lambda t, i: t.gather(2, i[..., None, None].expand(S, F, 1, G))[:, :, 0] if t.dim() == 4 else \
            t.gather(2, i[..., None])[..., 0]
        self.pop[ar, par[..., 0]] = take(fam_x, elite)
        self.pen[ar, par[..., 0]] = take(fam_e, elite)
        self.pop[ar, par[..., 1]] = take(fam_x, pick)
        self.pen[ar, par[..., 1]] = take(fam_e, pick)

    def _tell(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        """The initial population (or its re-drawn individuals) told: keep the finite."""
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


def in_flight(population: int, families: int, lookahead: int, problems: int = 1) -> int:
    """Rounds one ask holds (padded): ``lookahead``, but no more than have room for disjoint
    parents, and ``ceil(lookahead / problems)`` for several problems, since a round runs ahead
    only when it is ready in every problem: with 50 parents and one family, a batch of 8 fills
    7.4 rounds for one problem, while 2 and 5 problems fill 3.8 of 4 and 1.9 of 2 (8 would be
    filled half)."""
    return max(1, min(lookahead, population // (2 * families), -(-lookahead // problems)))
