"""Figures drawn from stored tables only (matplotlib, Agg): never by rerunning anything."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from .. import domains  # noqa: E402
from ..learn.methods import REGISTRY  # noqa: E402
from ..learn.metrics import THRESHOLD  # noqa: E402
from ..stats import t_band  # noqa: E402

__all__ = ["convergence_grid", "heatmaps", "noise_bars", "sbf_lines", "color"]


def color(method: str) -> str:
    """The method's colour (from the method registry)."""
    m = REGISTRY.get(method)
    return m.color if m is not None else "#000000"


def _curves(df: pd.DataFrame):
    """``{method: (steps, seeds x steps scores)}`` for one panel."""
    out = {}
    for method, g in df.groupby("method", sort=False):
        piv = g.pivot_table(index="seed", columns="step", values="score", aggfunc="first")
        out[method] = (piv.columns.to_numpy(), piv.to_numpy())
    return out


def convergence_grid(df: pd.DataFrame, path: Path, title: str, panels=None, methods=None) -> Path:
    """One panel per (domain[, variant], SBF): normalised score, mean and 95% t band over seeds."""
    if panels is None:
        panels = sorted({(d, v) for d, v in zip(df["domain"], df["variant"])})
    rows = []
    for d, v in panels:
        sbfs = sorted(df[(df.domain == d) & (df.variant == v)].sbf.unique())
        rows.append(((d, v), sbfs))
    ncol = max(len(s) for _, s in rows)
    fig, axes = plt.subplots(len(rows), ncol, figsize=(3.2 * ncol, 2.6 * len(rows)), squeeze=False)
    for r, ((d, v), sbfs) in enumerate(rows):
        for c in range(ncol):
            ax = axes[r, c]
            if c >= len(sbfs):
                ax.axis("off")
                continue
            sub = df[(df.domain == d) & (df.variant == v) & (df.sbf == sbfs[c])]
            for method, (steps, scores) in _curves(sub).items():
                if methods and method not in methods:
                    continue
                m, lo, hi = t_band(scores)
                col = color(method)
                ax.plot(steps, m, color=col, lw=1.3, label=method)
                ax.fill_between(steps, lo, hi, color=col, alpha=0.2, lw=0)
            ax.set_title(f"{d}{' ' + v if v else ''}, SBF {sbfs[c]}", fontsize=9)
            ax.set_ylim(-0.1, 1.08)
            ax.axhline(THRESHOLD, color="k", lw=0.5, ls=":")
            ax.tick_params(labelsize=7)
            if c == 0:
                ax.set_ylabel("normalised return", fontsize=8)
            if r == len(rows) - 1:
                ax.set_xlabel("training steps", fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 6), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# arrows: dx, dy per action name (screen coordinates, y down)
_ARROWS = {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0)}


def heatmaps(df: pd.DataFrame, path: Path, domain: str = "dollar-euro", seed: int = 0) -> Path:
    """Kept-action count per cell (mean over seeds) with arrows for seed ``seed``'s kept actions;
    one column per SBF, rows Q-M and M-Q-M; start (S) and terminals (T) marked."""
    lay = domains.layout(domain)
    sbfs = sorted(df.sbf.unique())
    methods = [m for m in ("qm", "mqm") if m in set(df.method)]
    fig, axes = plt.subplots(len(methods), len(sbfs), figsize=(3.6 * len(sbfs), 2.4 * len(methods)), squeeze=False)
    for r, method in enumerate(methods):
        for c, sbf in enumerate(sbfs):
            ax = axes[r, c]
            sub = df[(df.method == method) & (df.sbf == sbf)]
            mean = sub.groupby("state").kept.mean().reindex(range(lay.rows * lay.cols)).to_numpy()
            grid = mean.reshape(lay.rows, lay.cols)
            term = sub.groupby("state").terminal.first().reindex(range(lay.rows * lay.cols)).to_numpy().astype(bool)
            shown = np.where(term.reshape(grid.shape), np.nan, grid)
            im = ax.imshow(shown, cmap="viridis", vmin=1, vmax=len(lay.actions))
            one = sub[sub.seed == seed].set_index("state")
            for s in range(lay.rows * lay.cols):
                y, x = divmod(s, lay.cols)
                if term[s]:
                    ax.text(x, y, "T", ha="center", va="center", fontsize=8, color="k")
                    continue
                bits = int(one.kept_bits.get(s, 0)) if s in one.index else 0
                for a, name in enumerate(lay.actions):
                    if bits >> a & 1 and name in _ARROWS:
                        dx, dy = _ARROWS[name]
                        ax.arrow(x, y, 0.28 * dx, 0.28 * dy, head_width=0.12, head_length=0.1, fc="w", ec="w", lw=0.6)
            sy, sx = lay.start
            ax.text(sx, sy + 0.38, "S", ha="center", va="center", fontsize=7, color="orange", weight="bold")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{'Q-M' if method == 'qm' else 'M-Q-M'}, SBF {sbf}", fontsize=9)
    fig.colorbar(im, ax=axes, shrink=0.7, label="kept actions (mean over seeds)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def noise_bars(df: pd.DataFrame, path: Path) -> Path:
    """Percentage of actions pruned against the noise half-width, M-Q-M and Q-M."""
    first = df[df.step == 0]
    widths = sorted({float(v.split("=")[1]) for v in first.variant})
    fig, ax = plt.subplots(figsize=(5, 3))
    x = np.arange(len(widths))
    for i, method in enumerate([m for m in ("mqm", "qm") if m in set(first.method)]):
        vals = [100 * first[(first.method == method) & (first.variant == f"noise={w}")].pruned_fraction.mean()
                for w in widths]
        ax.bar(x + (i - 0.5) * 0.38, vals, 0.38, color=color(method), label=method)
    ax.set_xticks(x, [str(w) for w in widths])
    ax.set_xlabel("noise half-width (N uniform in [-w, w])")
    ax.set_ylabel("actions pruned (%)")
    ax.legend(frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sbf_lines(seeds: pd.DataFrame, path: Path, title: str) -> Path:
    """Per domain: actions pruned (%) and steps to threshold against SBF, one line per method
    (mean and 95% t interval over seeds). ``seeds``: one row per learn unit."""
    doms = list(dict.fromkeys(seeds.domain))
    fig, axes = plt.subplots(2, len(doms), figsize=(3.4 * len(doms), 5.2), squeeze=False)
    for c, d in enumerate(doms):
        sub = seeds[seeds.domain == d]
        for method, g in sub.groupby("method", sort=False):
            sbfs = sorted(g.sbf.unique())
            for r, col, scale in ((0, "pruned_fraction", 100.0), (1, "steps_to_threshold", 1.0)):
                bands = [t_band(scale * g[g.sbf == s_][col].to_numpy()) for s_ in sbfs]
                m = np.array([b[0] for b in bands])
                half = np.array([b[2] - b[0] for b in bands])
                if r == 0 and method == "ql":
                    continue
                axes[r, c].errorbar(sbfs, m, yerr=half, color=color(method), marker="o", ms=3, lw=1.2,
                                    capsize=2, label=method)
        axes[0, c].set_title(d, fontsize=9)
        axes[0, c].set_ylabel("actions pruned (%)" if c == 0 else "", fontsize=8)
        axes[1, c].set_ylabel("steps to threshold" if c == 0 else "", fontsize=8)
        axes[1, c].set_xlabel("SBF", fontsize=8)
        for r in range(2):
            axes[r, c].tick_params(labelsize=7)
    handles, labels = axes[1, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.96))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
