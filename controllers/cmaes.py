"""CMA-ES (Hansen's (mu/mu_w, lambda) with rank-one and rank-mu updates), batched over problems.

The alternative beside the GA. It searches in the unit box (each gene scaled to ``[0, 1]``);
candidates are clipped into the box for evaluation and ranked with a small quadratic penalty
on how far they fell outside it, so the mean is pulled back in. Only ranks are used, so any
scaling of the penalty (and inf for a diverged rollout) is safe. Standard default constants,
from Hansen's "The CMA Evolution Strategy: A Tutorial" (2016), table 1.
"""
from __future__ import annotations

import math

import torch

from .base import Optimizer


class CMAES(Optimizer):
    def __init__(self, low, high, problems, *, generator, population: int = 40, generations: int = 25,
                 sigma0: float = 0.3, init: torch.Tensor | None = None, keep: int = 4):
        """``generations`` of ``population`` (lambda) candidates. ``init: [S, n, G]`` warm start: the
        search mean starts at ``init[:, 0]`` (else the box's centre), with step ``sigma0`` in the
        unit box."""
        super().__init__(low, high, problems, generator=generator, keep=keep)
        n = self.G
        lam = max(4, int(population))
        self.lam, self.mu = lam, lam // 2
        w = math.log(self.mu + 0.5) - torch.log(torch.arange(1, self.mu + 1, dtype=torch.float64))
        w = w / w.sum()
        self.weights = w.to(low.dtype).to(low.device)
        mueff = float(1.0 / (w ** 2).sum())
        self.mueff = mueff
        self.cs = (mueff + 2) / (n + mueff + 5)
        self.ds = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + self.cs
        self.cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
        self.c1 = 2 / ((n + 1.3) ** 2 + mueff)
        self.cmu = min(1 - self.c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
        self.chi = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
        opts = dict(dtype=low.dtype, device=low.device)
        self.mean = torch.full((problems, n), 0.5, **opts)
        if init is not None:
            if not (init.dim() == 3 and init.shape[0] == problems and init.shape[2] == n):
                raise ValueError(f"init must be [{problems}, n, {n}], got {list(init.shape)}")
            self.mean = ((init[:, 0].to(**opts) - low) / (high - low)).clamp(0.0, 1.0)
        self.sigma = torch.full((problems,), sigma0, **opts)
        self.C = torch.eye(n, **opts).expand(problems, n, n).clone()
        self.ps = torch.zeros(problems, n, **opts)
        self.pc = torch.zeros(problems, n, **opts)
        self.budget = int(generations)
        self.generation = 0
        self._y: torch.Tensor | None = None

    @classmethod
    def from_config(cls, low, high, problems, *, generator, cfg, init=None, keep: int = 4) -> "CMAES":
        """From a :class:`~torchagent.config.CMAESConfig`."""
        return cls(low, high, problems, generator=generator, population=cfg.population,
                   generations=cfg.generations, sigma0=cfg.sigma0, init=init, keep=keep)

    @property
    def width(self) -> int:
        """Every ask is one generation of lambda candidates."""
        return self.lam

    def _ask(self) -> torch.Tensor:
        S, n = self.S, self.G
        evals, evecs = torch.linalg.eigh(self.C)
        self._D = evals.clamp_min(1e-20).sqrt()
        self._B = evecs
        z = self.streams.randn(S, self.lam, n, dtype=self.low.dtype).to(self.low.device)
        y = (self._B[:, None] @ (self._D[:, None, :, None] * z[..., None]))[..., 0]  # B D z
        self._y = y
        u = self.mean[:, None] + self.sigma[:, None, None] * y
        self._u = u
        return self.low + (self.high - self.low) * u.clamp(0.0, 1.0)

    def _tell(self, x: torch.Tensor, penalty: torch.Tensor) -> None:
        S, n, mu = self.S, self.G, self.mu
        outside = ((self._u - self._u.clamp(0.0, 1.0)) ** 2).sum(-1)
        ranked = torch.where(torch.isfinite(penalty), penalty + 1e-3 * outside, torch.full_like(penalty, float("inf")))
        order = ranked.argsort(1)[:, :mu]
        y_sel = self._y.gather(1, order[..., None].expand(S, mu, n))  # [S, mu, n]
        yw = (self.weights[None, :, None] * y_sel).sum(1)
        self.mean = self.mean + self.sigma[:, None] * yw
        # C^-1/2 yw = B D^-1 B^T yw
        inv_sqrt = (self._B @ ((self._B.transpose(1, 2) @ yw[..., None]) / self._D[..., None]))[..., 0]
        self.ps = (1 - self.cs) * self.ps + math.sqrt(self.cs * (2 - self.cs) * self.mueff) * inv_sqrt
        self.generation += 1
        ps_norm = self.ps.norm(dim=-1)
        hsig = (ps_norm / math.sqrt(1 - (1 - self.cs) ** (2 * self.generation)) / self.chi
                < 1.4 + 2 / (n + 1)).to(yw.dtype)
        self.pc = (1 - self.cc) * self.pc + hsig[:, None] * math.sqrt(self.cc * (2 - self.cc) * self.mueff) * yw
        rank_one = self.pc[:, :, None] * self.pc[:, None, :]
        rank_mu = torch.einsum("m,smi,smj->sij", self.weights, y_sel, y_sel)
        delta = ((1 - hsig) * self.cc * (2 - self.cc))[:, None, None]
        self.C = ((1 - self.c1 - self.cmu) * self.C + self.c1 * (rank_one + delta * self.C) + self.cmu * rank_mu)
        self.C = 0.5 * (self.C + self.C.transpose(1, 2))
        self.sigma = self.sigma * torch.exp((self.cs / self.ds) * (ps_norm / self.chi - 1)).clamp(max=1e3)
