"""The figures of the experiments, drawn like the paper's (§6): matplotlib, Agg backend, PNG.

- `plot_q_space`: the Q state space over situations x actions as a surface, original and
  splined side by side (Figs. 4-8); values updated fewer than ``min_count`` times are hidden
  (the remedy of Fig. 6), so the surface has holes where the agent has not looked.
- `plot_series`: a learning curve such as TDerr(t) (Fig. 4) or Smoothness(t) (Figs. 5, 7, 8),
  one line per run.
- `plot_counts`: update-count maps, one panel per run, log colour scale (Fig. 9's point: which
  actions were ever tried).
- `plot_drives`: lateral offset over the evaluation drives, learned policy beside the baseline.
- `plot_xy`: a plain scatter/line of one measure against another (learning time vs situations).

Every function writes one PNG and returns its path; nothing here computes a finding.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LogNorm  # noqa: E402

DPI = 100


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _surface(ax: Any, z: np.ndarray, title: str, labels: Sequence[str] | None) -> None:
    n_states, n_actions = z.shape
    # x = action 1..11 as in the paper, y = situation
    xx, yy = np.meshgrid(np.arange(1, n_actions + 1), np.arange(n_states))
    zz = np.ma.masked_invalid(z)
    if n_states >= 2 and np.isfinite(z).any():
        lo = float(np.nanmin(z))
        hi = float(np.nanmax(z))
        ax.plot_surface(
            xx,
            yy,
            zz,
            cmap="viridis",
            vmin=lo,
            vmax=hi if hi > lo else lo + 1e-9,
            linewidth=0.2,
            edgecolor="k",
            rstride=1,
            cstride=1,
        )
    ok = np.isfinite(z)
    if ok.any():
        # isolated visible values have no surface patch around them: show every value as a dot
        ax.scatter(xx[ok], yy[ok], z[ok], s=4 if n_states <= 20 else 1, c="k", depthshade=False)
    ax.set_xlabel("action")
    ax.set_ylabel("situation")
    ax.set_zlabel("Q")
    ax.set_title(title, fontsize=9)
    if labels is not None and 0 < len(labels) <= 25:
        ax.set_yticks(np.arange(len(labels)))
        ax.set_yticklabels(labels, fontsize=6)


def plot_q_space(
    path: Path,
    q: np.ndarray,
    splined: np.ndarray,
    counts: np.ndarray,
    min_count: int,
    *,
    title: str,
    labels: Sequence[str] | None = None,
) -> Path:
    """Original (hidden values removed) and splined Q state space, side by side."""
    q = np.asarray(q, dtype=np.float64)
    shown = np.where(np.asarray(counts) >= min_count, q, np.nan)
    fig = plt.figure(figsize=(11, 4.5))
    ax1 = fig.add_subplot(1, 2, 1, projection="3d")
    _surface(ax1, shown, f"original state space (values updated < {min_count}x hidden)", labels)
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    _surface(ax2, np.asarray(splined, dtype=np.float64), "splined state space", labels)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_series(
    path: Path,
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    *,
    title: str,
    ylabel: str,
    smooth_window: int = 0,
) -> Path:
    """One line per run: ``series[label] = (steps, values)``; optional running mean overlay."""
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for i, (label, (x, y)) in enumerate(series.items()):
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        ok = np.isfinite(y)
        x, y = x[ok], y[ok]
        if x.size == 0:
            continue
        if smooth_window > 1 and y.size > smooth_window:
            ax.plot(x, y, lw=0.4, alpha=0.35, color=f"C{i}")
            kernel = np.ones(smooth_window) / smooth_window
            ax.plot(
                x[smooth_window - 1 :],
                np.convolve(y, kernel, mode="valid"),
                lw=1.2,
                color=f"C{i}",
                label=f"{label} (running mean of {smooth_window})",
            )
        else:
            ax.plot(x, y, lw=1.0, color=f"C{i}", label=label)
    ax.set_xlabel("actions")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    if series:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def plot_counts(
    path: Path,
    panels: Mapping[str, np.ndarray],
    *,
    title: str,
    min_count: int,
    labels: Mapping[str, Sequence[str]] | None = None,
) -> Path:
    """Update counts per (situation, action), one panel per run; zeros shown in white."""
    n = max(1, len(panels))
    fig, axes = plt.subplots(1, n, figsize=(4.8 * n, 4.2), squeeze=False)
    vmax = max([int(np.max(c)) for c in panels.values() if np.size(c)] + [1])
    for ax, (label, counts) in zip(axes[0], panels.items(), strict=False):
        c = np.asarray(counts, dtype=np.float64)
        if c.size == 0:
            ax.set_title(f"{label}: empty", fontsize=9)
            continue
        img = ax.imshow(
            np.ma.masked_less(c, 1),
            aspect="auto",
            origin="lower",
            norm=LogNorm(vmin=1, vmax=max(vmax, 2)),
            cmap="magma_r",
            extent=(0.5, c.shape[1] + 0.5, -0.5, c.shape[0] - 0.5),
        )
        rare = c < min_count
        ys, xs = np.nonzero(rare)
        ax.scatter(
            xs + 1, ys, marker="x", s=8, c="tab:blue", lw=0.6, label=f"< {min_count} updates"
        )
        ax.set_xlabel("action")
        ax.set_ylabel("situation")
        ax.set_title(label, fontsize=9)
        names = None if labels is None else labels.get(label)
        if names is not None and 0 < len(names) <= 25:
            ax.set_yticks(np.arange(len(names)))
            ax.set_yticklabels(names, fontsize=6)
        ax.legend(fontsize=7, loc="upper right")
        fig.colorbar(img, ax=ax, label="updates")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_drives(
    path: Path,
    drives: Mapping[str, np.ndarray],
    *,
    title: str,
    half_width_m: float,
    limit_m: float,
) -> Path:
    """Lateral offset [m] over the evaluation drives; road edges and the target band marked."""
    fig, ax = plt.subplots(figsize=(9, 3.8))
    for i, (label, d) in enumerate(drives.items()):
        d = np.asarray(d, dtype=np.float64)
        ax.plot(np.arange(d.size), d, lw=0.8, color=f"C{i}", label=label)
    for y, style in ((half_width_m, "-"), (-half_width_m, "-"), (limit_m, ":"), (-limit_m, ":")):
        ax.axhline(y, ls=style, c="k", lw=0.7)
    ax.set_xlabel("step (40 ms)")
    ax.set_ylabel("lateral offset d [m] (+ = left)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def plot_xy(
    path: Path,
    x: Sequence[float],
    ys: Mapping[str, Sequence[float]],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
) -> Path:
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for i, (label, y) in enumerate(ys.items()):
        ax.plot(list(x), list(y), marker="o", color=f"C{i}", label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)
