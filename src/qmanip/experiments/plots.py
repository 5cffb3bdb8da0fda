"""Figures drawn from stored tables only (matplotlib, Agg): never by rerunning anything.

Every method keeps one name (its registry name) in legends, tables and the CLI, one colour
and one line style (so that two methods with identical curves stay visible). Bands are
percentile-bootstrap intervals of the mean over seeds, which stay inside the values' range;
below :data:`FEW_SEEDS` seeds the seeds are drawn one by one instead.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .. import domains
from ..learn.methods import REGISTRY
from ..learn.metrics import THRESHOLD, normalised_score
from ..stats import mean_ci, median_ci

__all__ = ["convergence_grid", "heatmaps", "noise_bars", "sbf_lines", "color", "style", "FEW_SEEDS"]


def _pyplot():
    """matplotlib's pyplot on the Agg backend, loaded when a figure is first drawn (importing
    :mod:`qmanip.experiments` loads no matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _ticks(n: int | None = None):
    """A tick locator: at most ``n`` ticks, or integer ticks when ``n`` is None."""
    from matplotlib.ticker import MaxNLocator

    return MaxNLocator(integer=True) if n is None else MaxNLocator(n)

#: Below this many seeds, curves are drawn seed by seed instead of a mean and band.
FEW_SEEDS = 5
#: Curves are drawn at most at this many evaluations (evenly spaced; metrics use every one).
PLOT_POINTS = 400
_DASHES = ["-", "--", "-.", ":", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1)), (0, (1, 1)), (0, (8, 2, 2, 2))]
_MARKERS = ["o", "s", "^", "v", "D", "x", "P", "*", "<", ">"]


def color(method: str) -> str:
    """The method's colour (from the method registry)."""
    m = REGISTRY.get(method)
    return m.color if m is not None else "#000000"


def style(method: str) -> dict:
    """The method's line style and marker (by its place in the registry)."""
    i = list(REGISTRY).index(method) if method in REGISTRY else len(REGISTRY)
    return {"color": color(method), "ls": _DASHES[i % len(_DASHES)], "marker": _MARKERS[i % len(_MARKERS)]}


def _scores(g: pd.DataFrame):
    """``(steps (E,), scores (seeds, E))`` of one setting's unit rows."""
    ret = np.stack(g["returns"].to_list())
    score = normalised_score(ret, g.v_opt.to_numpy(), g.v_rand.to_numpy())
    steps = np.arange(ret.shape[1]) * int(g.eval_every.iloc[0])
    return steps, score


def _panels(df: pd.DataFrame, panels=None):
    keys = panels if panels is not None else sorted({(d, v) for d, v in zip(df.domain, df.options)})
    out = []
    for d, v in keys:
        for sbf in sorted(df[(df.domain == d) & (df.options == v)].sbf.unique()):
            out.append((d, v, int(sbf)))
    return out


def _curve(ax, steps, scores, method, few):
    st = style(method)
    pick = np.unique(np.linspace(0, steps.size - 1, min(PLOT_POINTS, steps.size)).round().astype(int))
    every = max(1, pick.size // 6)
    if few:
        for i, row in enumerate(scores):
            ax.plot(steps[pick], row[pick], color=st["color"], ls=st["ls"], lw=0.9, alpha=0.8,
                    label=method if i == 0 else None, marker=st["marker"], markevery=every, ms=3)
        return
    m, lo, hi = mean_ci(scores[:, pick], resamples=300)
    ax.plot(steps[pick], m, color=st["color"], ls=st["ls"], lw=1.3, label=method, marker=st["marker"],
            markevery=every, ms=3)
    ax.fill_between(steps[pick], lo, hi, color=st["color"], alpha=0.15, lw=0)


def convergence_grid(df: pd.DataFrame, path: Path, title: str, panels=None, ncols: int = 4) -> Path:
    """One panel per (domain[, options], SBF), wrapped into rows of ``ncols``: normalised score of
    every method, mean and bootstrap 95% band over seeds (or each seed, below :data:`FEW_SEEDS`)."""
    cells = _panels(df, panels)
    ncol = min(ncols, len(cells))
    nrow = int(np.ceil(len(cells) / ncol))
    plt = _pyplot()
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 2.7 * nrow + 0.9), squeeze=False)
    few = int(df.groupby(["domain", "options", "sbf", "method"]).size().min()) < FEW_SEEDS
    for i, (d, v, sbf) in enumerate(cells):
        ax = axes.flat[i]
        sub = df[(df.domain == d) & (df.options == v) & (df.sbf == sbf)]
        low = 0.0
        for method, g in sub.groupby("method", sort=False):
            steps, scores = _scores(g)
            low = min(low, float(np.nanmin(scores)))
            _curve(ax, steps, scores, method, few)
        ax.set_ylim(min(-0.05, low - 0.05), 1.08)
        ax.set_title(f"{d}{' ' + v if v else ''}, SBF {sbf}", fontsize=9)
        ax.axhline(THRESHOLD, color="k", lw=0.6, ls=":", label=f"threshold {THRESHOLD:g}")
        ax.xaxis.set_major_locator(_ticks(4))
        ax.tick_params(labelsize=7)
        if i % ncol == 0:
            ax.set_ylabel("normalised return", fontsize=8)
        ax.set_xlabel("training steps", fontsize=8)
    for ax in axes.flat[len(cells):]:
        ax.axis("off")
    handles, labels = {}, {}
    for ax in axes.flat[:len(cells)]:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(len(handles), 7), fontsize=8,
               frameon=False)
    note = f" (each of {int(df.seed.nunique())} seeds drawn)" if few else " (mean, bootstrap 95% band)"
    fig.suptitle(title + note, fontsize=10, wrap=True)
    # fixed margins (tight_layout costs as much as drawing): room for titles, labels and the legend
    h = fig.get_figheight()
    fig.subplots_adjust(left=0.07 if ncol > 2 else 0.14, right=0.98, wspace=0.3, hspace=0.55,
                        top=1 - 0.55 / h, bottom=0.85 / h)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# arrows: dx, dy per action name (screen coordinates, y down)
_ARROWS = {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0)}


def heatmaps(df: pd.DataFrame, path: Path, domain: str = "dollar-euro", seed: int = 0) -> Path:
    """Kept-action count per cell (mean over seeds) with arrows for seed ``seed``'s kept actions;
    one column per SBF, rows Q-M and M-Q-M; terminals (T) and the start (S) marked."""
    lay = domains.layout(domain)
    sbfs = sorted(df.sbf.unique())
    methods = [m for m in ("qm", "mqm") if m in set(df.method)]
    plt = _pyplot()
    fig, axes = plt.subplots(len(methods), len(sbfs), figsize=(3.6 * len(sbfs), 2.4 * len(methods)), squeeze=False)
    im = None
    for r, method in enumerate(methods):
        for c, sbf in enumerate(sbfs):
            ax = axes[r, c]
            sub = df[(df.method == method) & (df.sbf == sbf)]
            mean = sub.groupby("state").kept.mean().reindex(range(lay.rows * lay.cols)).to_numpy()
            grid = mean.reshape(lay.rows, lay.cols)
            term = sub.groupby("state").terminal.first().reindex(range(lay.rows * lay.cols)).to_numpy().astype(bool)
            im = ax.imshow(np.where(term.reshape(grid.shape), np.nan, grid), cmap="viridis", vmin=1,
                           vmax=len(lay.actions))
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
            ax.set_title(f"{method}, SBF {sbf}", fontsize=9)
    fig.colorbar(im, ax=axes, shrink=0.7, label="kept actions (mean over seeds)")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def noise_bars(df: pd.DataFrame, path: Path) -> Path:
    """Percentage of actions pruned against the noise half-width (learn unit rows)."""
    widths = sorted({float(v.split("=")[1]) for v in df.options})
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    x = np.arange(len(widths))
    present = [m for m in ("mqm", "qm") if m in set(df.method)]
    for i, method in enumerate(present):
        vals = [100 * df[(df.method == method) & (df.options == f"noise={w}")].pruned_fraction.mean() for w in widths]
        ax.bar(x + (i - (len(present) - 1) / 2) * 0.38, vals, 0.38, color=color(method), label=method,
               hatch=["", "//"][i % 2], edgecolor="white")
    ax.set_xticks(x, [f"{w:g}" for w in widths])
    ax.set_xlabel("noise half-width w (N uniform in [-w, w])")
    ax.set_ylabel("actions pruned (%)")
    ax.legend(frameon=False)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _err(mid, lo, hi):
    """Error-bar lengths around ``mid`` (a percentile interval need not contain its estimate)."""
    mid, lo, hi = (np.asarray(x, dtype=np.float64) for x in (mid, lo, hi))
    return [np.maximum(mid - lo, 0.0), np.maximum(hi - mid, 0.0)]


def sbf_lines(df: pd.DataFrame, path: Path, title: str) -> Path:
    """Per domain: actions pruned (%; mean, bootstrap 95% interval) and steps to threshold
    (median, bootstrap 95% interval; censored seeds count as not reached, drawn at the budget
    with an open marker) against SBF, one line per method. ``df``: learn unit rows."""
    doms = list(dict.fromkeys(df.domain))
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(doms), figsize=(3.5 * len(doms), 5.6), squeeze=False)
    for c, d in enumerate(doms):
        sub = df[df.domain == d]
        budget = float(sub.budget.max())
        for method, g in sub.groupby("method", sort=False):
            st = style(method)
            sbfs = sorted(g.sbf.unique())
            if method != "ql":
                p = [mean_ci(100 * g[g.sbf == s].pruned_fraction.to_numpy()) for s in sbfs]
                m = np.array([x[0] for x in p])
                axes[0, c].errorbar(sbfs, m, yerr=_err(m, [x[1] for x in p], [x[2] for x in p]), color=st["color"],
                                    ls=st["ls"], marker=st["marker"], ms=4, lw=1.2, capsize=2, label=method)
            q = [median_ci(g[g.sbf == s].steps_to_threshold.to_numpy(), g[g.sbf == s].censored.to_numpy())
                 for s in sbfs]
            med = np.array([min(x[0], budget) for x in q])
            lo = np.array([min(x[1], budget) for x in q])
            hi = np.array([min(x[2], budget) for x in q])
            axes[1, c].errorbar(sbfs, med, yerr=_err(med, lo, hi), color=st["color"], ls=st["ls"],
                                marker=st["marker"], ms=4, lw=1.2, capsize=2, label=method)
            out = [s for s, x in zip(sbfs, q) if not np.isfinite(x[0])]
            if out:
                axes[1, c].plot(out, [budget] * len(out), ls="none", marker="o", mfc="white", mec=st["color"], ms=7)
        axes[0, c].set_title(d, fontsize=9)
        axes[0, c].set_ylabel("actions pruned (%)" if c == 0 else "", fontsize=8)
        axes[1, c].set_ylabel("steps to threshold (median)" if c == 0 else "", fontsize=8)
        axes[1, c].set_xlabel("SBF", fontsize=8)
        axes[1, c].axhline(budget, color="k", lw=0.5, ls=":")
        for r in range(2):
            axes[r, c].xaxis.set_major_locator(_ticks())
            axes[r, c].tick_params(labelsize=7)
        axes[0, c].set_ylim(0, 100)
    handles, labels = axes[1, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8, frameon=False)
    fig.suptitle(title + " (open circle: median not reached in the budget, dotted line)", fontsize=10, wrap=True)
    fig.tight_layout(rect=(0, 0.06, 1, 0.94))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
