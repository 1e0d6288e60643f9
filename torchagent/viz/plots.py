"""Plots of a run, saved as PNG: each cycle's best-penalty history, the distance to the path and
the water felt along the trajectory (the run's ``current``: the water at the centre of mass)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import MissingExtra
from ..durable import write_file
from ..runfile import Run
from ..runfile import cycle_starts
from .backend import INSTALL_VIZ


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise MissingExtra(f"matplotlib is not installed: {INSTALL_VIZ}") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _save(plt, fig, path: Path) -> Path:
    fig.tight_layout()
    write_file(path, fig.savefig)  # the format from the suffix, which the temporary name keeps
    plt.close(fig)
    return path


def plot(run: Run, out_dir: str | Path) -> list[Path]:
    plt = _pyplot()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if "history" in run:
        hist = run["history"]
        fig, ax = plt.subplots(figsize=(7, 4.5), dpi=100)
        cmap = plt.get_cmap("viridis")
        for c, h in enumerate(hist):
            ax.plot(np.arange(len(h)), h, color=cmap(c / max(len(hist) - 1, 1)), lw=1.2,
                    label=f"cycle {c + 1}" if len(hist) <= 10 else None)
        ax.set_xlabel("optimiser step (ask / tell)")
        ax.set_ylabel("best penalty so far, E (eq. 13)")
        ax.set_title("Best penalty per cycle search")
        if len(hist) <= 10:
            ax.legend(fontsize=8)
        else:
            sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(1, len(hist)))
            fig.colorbar(sm, ax=ax, label="cycle")
        ax.grid(alpha=0.3)
        written.append(_save(plt, fig, out / "penalty.png"))
    if "distance" in run:
        bl = float(run["body_length"]) if "body_length" in run else 1.0
        fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
        ax.plot(run["time"], run["distance"] / bl, color="tab:orange")
        for t in run["time"][cycle_starts(run)]:
            ax.axvline(t, color="0.85", lw=0.6, zorder=0)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("distance to path (body lengths)")
        ax.set_title("Distance to the path (cycle starts in grey)")
        ax.grid(alpha=0.3)
        written.append(_save(plt, fig, out / "distance.png"))
    felt = np.asarray(run["current"])
    if np.any(felt != 0):
        fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
        for c, (name, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"))):
            ax.plot(run["time"], felt[:, c], color=color, lw=1.0, label=f"$v_{name}$")
        ax.plot(run["time"], np.linalg.norm(felt, axis=1), color="black", lw=1.4, label="speed")
        for t in run["time"][cycle_starts(run)]:
            ax.axvline(t, color="0.85", lw=0.6, zorder=0)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("water at the centre of mass (m/s)")
        ax.set_title("The water felt along the trajectory")
        ax.legend(fontsize=8, ncol=2, loc="best")
        ax.grid(alpha=0.3)
        written.append(_save(plt, fig, out / "water.png"))
    if not written:
        from ..config import ConfigError
        raise ConfigError(run.source, "", "nothing to plot: the run has no penalty history, no distance and "
                                          "still water (plot needs a run from torchagent plan, or water)")
    return written
