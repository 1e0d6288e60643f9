"""How well a controller library covers a cycle's situation, and how much search to spend
where it does not (MODEL.md section 8, "Confidence and escalation").

Five ratios per agent and cycle (``SIGNALS``), each 1 at its threshold and larger the worse:

- ``lookup``: the distance (z-scored context units) to the nearest library key, over the
  library's own spread: the ``quantile`` of the distances from its entries to the nearest key of
  *another cell* (a situation as new to the library as one of its own cells is to the rest);
- ``penalty``: the score the verified choice is expected to get (eq. 13 plus the spin charge),
  over ``penalty`` times what the library's entries achieved in their own searches (where the
  library knows the situation, its strokes do about as well here as they did there): with
  ``reference`` ``neighbours`` (the default) the k neighbours' own penalties weighted by the
  inverse of their lookup distances (:func:`entry_reference`; one entry's penalty is one
  search's outcome in one situation, and the nearest can be a lucky one), with ``nearest`` the
  nearest entry's alone;
- ``path``: the distance to the path at the cycle's start over ``path`` body lengths;
- ``spin``: the body's spin at the cycle's start (rad per cycle) over the ``quantile`` of the
  entries' spins;
- ``current``: the believed current's speed over the fastest the library's sweep was built for
  (its contexts see the water relative to the body, so a current beyond the sweep can look
  near). Grown cells (``library grow``) do not move it: they extend the library along the
  cases they were grown from, not over every path shape and direction the sweep crossed.
  With ``lookahead`` L >= 2 (the default 2), where that speed is past its threshold the signal
  reads what the next L - 1 cycles are predicted to be instead (:func:`lookahead_ratio`): the
  verified choice, then at each predicted end the best of the candidates verification would
  weigh there (and the strokes before), each rolled out from the belief; the worst of their
  ``penalty`` and ``path`` ratios. A strong current then
  escalates where the choices are predicted to fall short, not at every cycle.

The shortfall is the largest ratio less 1 (0 where all are within their thresholds). A cycle
with a shortfall escalates: a warm-started search whose budget grows linearly with the
shortfall from a ``floor`` share of the cap to the whole cap at ``full`` (:func:`budget`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from .context import block_slices
from .library import Library
from .lookup import LibraryIndex, blend_idw

SIGNALS = ("lookup", "penalty", "path", "spin", "current")
REFERENCES = ("neighbours", "nearest")  # what the penalty signal's entry penalty is (entry_reference)
MAX_LOOKAHEAD = 8  # cycles
_SAMPLE = 2000  # entries whose leave-one-cell-out distance sets the lookup reference
_CHUNK = 256


@dataclass(frozen=True)
class ConfidenceConfig:
    quantile: float = 0.95  # of the library's own lookup distances and spins: their thresholds
    lookup: float = 1.0  # factor on the lookup threshold
    penalty: float = 1.15  # the verified penalty over the entries' own (reference), at most
    path: float = 0.1  # body lengths from the path at a cycle's start
    spin: float = 1.0  # factor on the spin threshold
    current: float = 0.8  # factor on the fastest current of the library's sweep (its built cells)
    floor: float = 0.25  # share of the cap a shortfall just above 0 gets
    full: float = 1.0  # the shortfall that gets the whole cap
    lookahead: int = 2  # cycles a current past its threshold is judged over (0 or 1: by its speed alone)
    reference: str = "neighbours"  # REFERENCES: the penalty signal's entry penalty (entry_reference)

    def check(self) -> None:
        """Raise ConfigError naming the first setting out of range."""
        from torchagent.config import ConfigError

        if self.reference not in REFERENCES:
            raise ConfigError("confidence.reference", "", f"must be one of {', '.join(REFERENCES)}, "
                              f"got {self.reference!r}")
        if not 0.0 < self.quantile <= 1.0:
            raise ConfigError("confidence.quantile", "", f"must be in (0, 1], got {self.quantile}")
        for name in ("lookup", "penalty", "path", "spin", "current", "full"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"confidence.{name}", "", f"must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.floor <= 1.0:
            raise ConfigError("confidence.floor", "", f"must be in [0, 1], got {self.floor}")
        if not (isinstance(self.lookahead, int) and 0 <= self.lookahead <= MAX_LOOKAHEAD):
            raise ConfigError("confidence.lookahead", "", f"must be a whole number of cycles in [0, {MAX_LOOKAHEAD}], "
                              f"got {self.lookahead}")


@dataclass(frozen=True)
class Reference:
    """The library's own scale of each signal (the thresholds before ``ConfidenceConfig``'s factors)."""

    lookup: float  # z-scored context units
    spin: float  # rad per cycle
    current: float  # m/s

    @staticmethod
    def kept(lib: Library, quantile: float, *, symmetries: bool, dtype, device) -> "Reference":
        """:meth:`of` the library's shared index (:meth:`LibraryIndex.of`) with these settings,
        made once per library (``lib.tables``; about a second and a half for the shipped one)."""
        index = LibraryIndex.of(lib, symmetries=symmetries, dtype=dtype, device=device)
        return lib.tables.get("reference", (quantile, symmetries, str(dtype), str(device)),
                              lambda: Reference.of(lib, index, quantile))

    @staticmethod
    def of(lib: Library, index: LibraryIndex, quantile: float) -> "Reference":
        """The ``quantile`` of: each entry's distance to the nearest key of another cell (every
        entry up to ``_SAMPLE``, else an even stride of them; the cells grown from one case's
        swims count as one, since they lie along one trajectory) and the entries' spins (the
        context's spin block): the lookup and spin thresholds before their factors; and the
        fastest current of the library's built cells (:func:`swept_fastest`)."""
        n = lib.n_entries
        cell = torch.as_tensor(_groups(lib)[lib["cell"]], device=index.keys.device)[index.entry]  # [N'] per key
        pick = torch.arange(0, n, max(1, -(-n // _SAMPLE)), device=index.keys.device)
        nearest = []
        for part in pick.split(_CHUNK):  # the plain entries are the first n keys
            d = torch.cdist(index.keys[part], index.keys, compute_mode="donot_use_mm_for_euclid_dist")
            d.masked_fill_(cell[None, :] == cell[part][:, None], float("inf"))
            nearest.append(d.min(1).values)
        near = torch.cat(nearest)
        near = near[torch.isfinite(near)]
        lookup = float(torch.quantile(near.double(), quantile)) if len(near) else float("inf")
        spin = np.linalg.norm(lib["context"][:, block_slices()["spin"]], axis=1)
        return Reference(lookup, float(np.quantile(spin, quantile)), swept_fastest(lib))


def swept_fastest(lib: Library) -> float:
    """The fastest current (m/s) of the cells a spec's sweep built (``cell_origin`` ""), or of
    every cell where none was built so (a library of grown cells alone); 0 without cells. A
    grown library's cells faster than its sweep lie along the few paths and directions of the
    cases they were grown from, so the sweep's fastest stays the speed up to which every shape
    and direction is covered."""
    if not lib.n_cells:
        return 0.0
    speed = np.linalg.norm(lib["cell_current"], axis=1)
    built = np.array([not str(o) for o in lib["cell_origin"]]) if "cell_origin" in lib else np.ones(len(speed), bool)
    return float(speed[built].max() if built.any() else speed.max())


def _groups(lib: Library) -> np.ndarray:
    """Per cell ``[C]`` the group it is left out with: built cells alone, grown cells by the case
    they came from (``cell_origin``)."""
    origin = [str(o) for o in lib["cell_origin"]] if "cell_origin" in lib else [""] * lib.n_cells
    names = {o: lib.n_cells + k for k, o in enumerate(sorted(set(origin) - {""}))}
    return np.array([names[o] if o else c for c, o in enumerate(origin)], dtype=np.int64)


def ratios(cfg: ConfidenceConfig, ref: Reference, *, distance: torch.Tensor, penalty: torch.Tensor | None,
           entry_penalty: torch.Tensor, path_distance: torch.Tensor, spin: torch.Tensor,
           current: torch.Tensor) -> torch.Tensor:
    """The ratios ``[B, 5]`` (``SIGNALS`` order) of ``distance: [B]`` to the nearest key, the
    verified ``penalty: [B]`` against the nearest entry's ``entry_penalty: [B]``,
    ``path_distance: [B]`` (body lengths), ``spin: [B]`` (rad per cycle) and the believed
    ``current: [B, 3]`` (m/s). An infinite penalty (every candidate diverged) is infinitely short;
    a signal that cannot be measured (no verified penalty: None or NaN; a library of one cell or
    of still water alone: its reference is not finite and positive) reads 0."""
    if penalty is None:
        pen = torch.zeros(distance.shape, dtype=torch.float64, device=distance.device)
    else:
        pen = torch.nan_to_num(penalty, nan=0.0, posinf=float("inf")).to(torch.float64)
    entry = entry_penalty.to(pen)
    by_entry = torch.where(entry > 0, pen / (cfg.penalty * entry.clamp_min(1e-30)), torch.zeros_like(pen))
    return torch.stack([_over(distance, cfg.lookup * ref.lookup), by_entry, _over(path_distance, cfg.path),
                        _over(spin, cfg.spin * ref.spin), _over(current.norm(dim=-1), cfg.current * ref.current)],
                       1).to(torch.float64)


def entry_reference(cfg: ConfidenceConfig, penalty: torch.Tensor, distance: torch.Tensor) -> torch.Tensor:
    """The penalty signal's reference ``[B]`` from the k neighbours' own search penalties
    ``penalty [B, k]`` at lookup distances ``distance [B, k]`` (nearest first): with
    ``cfg.reference`` ``nearest`` the first's; with ``neighbours`` their mean weighted by
    ``1 / distance`` (:func:`~controllers.lookup.blend_idw` at power 1), an exact match its own
    penalty alone."""
    if cfg.reference == "nearest":
        return penalty[:, 0]
    return blend_idw(penalty[:, :, None, None], distance.to(penalty), power=1.0)[:, 0, 0]


def lookahead_ratio(cfg: ConfidenceConfig, *, penalty: torch.Tensor, entry_penalty: torch.Tensor,
                    path_distance: torch.Tensor) -> torch.Tensor:
    """The ``current`` signal of agents in a current past its threshold, from the cycles predicted
    after the verified choice (:func:`~controllers.sequences.chained_prediction`): the worst, over
    those cycles ``[B, L - 1]``, of each one's ``penalty`` against ``cfg.penalty`` times its
    looked-up entry's own ``entry_penalty``, and of its ``path_distance`` (body lengths, at its
    start) against ``cfg.path``: the ``penalty`` and ``path`` signals as they would read then.
    ``[B]``; infinite where a predicted cycle diverged (its penalty not finite, NaN included)."""
    pen = penalty.to(torch.float64)
    entry = entry_penalty.to(pen)
    by_entry = torch.where(entry > 0, pen / (cfg.penalty * entry.clamp_min(1e-30)), torch.zeros_like(pen))
    by_entry = torch.where(torch.isfinite(pen), by_entry, torch.full_like(pen, float("inf")))
    return torch.maximum(by_entry, path_distance.to(pen) / cfg.path).max(1).values


def _over(x: torch.Tensor, scale: float) -> torch.Tensor:
    """``x / scale`` in float64, 0 where ``scale`` is not finite and positive (not measurable)."""
    x = x.to(torch.float64)
    return x / scale if math.isfinite(scale) and scale > 0 else torch.zeros_like(x)


def shortfall(r: torch.Tensor) -> torch.Tensor:
    """How far the worst ratio of ``r: [B, 5]`` is past its threshold ``[B]`` (0: covered)."""
    return (r.max(1).values - 1.0).clamp_min(0.0)


def budget(short: torch.Tensor, cap: int, cfg: ConfidenceConfig, population: int) -> torch.Tensor:
    """Rollouts of the escalated search for shortfalls ``[B]``: 0 where covered, else
    ``cap * (floor + (1 - floor) * min(1, shortfall / full))`` in whole generations of
    ``population``, at least one generation and at most ``cap``. ``[B]`` int64."""
    share = cfg.floor + (1.0 - cfg.floor) * (short / cfg.full).clamp(max=1.0)
    gens = torch.floor(cap * share / population).clamp(min=1, max=max(1, cap // population))
    return torch.where(short > 0, gens * population, torch.zeros_like(gens)).to(torch.int64)
