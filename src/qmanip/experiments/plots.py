"""Figures drawn from stored tables only (matplotlib, Agg): never by rerunning anything.

Legends use each method's label from its registry record (the paper's names: M-Q-M, Q-M, QL,
SFQL, SQB, ...) in one stable order (:data:`ORDER`, then any other registered method in the
registry's order), the threshold last; each method keeps one colour and one line style (so that two
methods with identical curves stay visible). Curves are always the mean over seeds with a
percentile-bootstrap 95% band, which stays inside the values' range, never seed by seed. The
y-axis shows the informative range: where an early point (the untrained start) falls below it,
the panel says how far. A median that is never reached has a marker of its own.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from qmanip import domains
from qmanip.experiments.grid import UnitOptions
from qmanip.learning.methods import REGISTRY
from qmanip.learning.metrics import THRESHOLD, normalised_score
from qmanip.learning.stats import mean_ci, median_ci

__all__ = ["convergence_grid", "heatmaps", "noise_bars", "sbf_lines", "shift_lines", "across_tasks", "ccs_figure", "color", "style",
           "label", "ORDER"]

#: The order of the built-in methods in every legend (other registered methods follow).
ORDER = ("mqm", "qm", "ql", "gpi", "sqb", "sfql", "mqm-clip", "mqm-practice", "imqm", "imqm-practice")


#: The learners of the ``prefs`` units that are not registry methods: their legend and colour.
PREFS_LEGENDS = {"mqm-solved": ("M-Q-M from objectives + solved", "#7b3294"),
                  "moql-gpi": ("morl-baselines MOQL + GPI", "#e66101")}


def label(method: str) -> str:
    """The method's name in figures (its registry record's :attr:`~qmanip.learning.methods.Method.legend`;
    the name itself for a method not registered)."""
    m = REGISTRY.get(method)
    if m is None and method in PREFS_LEGENDS:
        return PREFS_LEGENDS[method][0]
    return m.legend if m is not None else method


def _ordered(methods) -> list:
    """``methods`` in :data:`ORDER`, then the other registered ones in the registry's order, then
    unknown ones by name."""
    registry = [m for m in REGISTRY if m not in ORDER]
    rank = {m: i for i, m in enumerate(ORDER + tuple(registry))}
    return sorted(dict.fromkeys(methods), key=lambda m: (rank.get(m, len(rank)), m))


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

#: Curves are drawn at most at this many evaluations (evenly spaced; metrics use every one).
PLOT_POINTS = 400
_DASHES = ["-", "--", "-.", ":", (0, (5, 1)), (0, (3, 1, 1, 1, 1, 1)), (0, (1, 1)), (0, (8, 2, 2, 2))]
_MARKERS = ["o", "s", "^", "v", "D", "x", "P", "*", "<", ">"]


def color(method: str) -> str:
    """The method's colour (from the method registry)."""
    m = REGISTRY.get(method)
    if m is None and method in PREFS_LEGENDS:
        return PREFS_LEGENDS[method][1]
    return m.color if m is not None else "#000000"


def style(method: str) -> dict:
    """The method's line style and marker (by its place in the registry)."""
    extra = list(PREFS_LEGENDS)
    i = (list(REGISTRY).index(method) if method in REGISTRY else
         len(REGISTRY) + 1 + extra.index(method) if method in extra else len(REGISTRY))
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


def _curve(ax, steps, scores, method) -> np.ndarray:
    """Draw one method's mean curve and band; returns the mean at the drawn points."""
    st = style(method)
    pick = np.unique(np.linspace(0, steps.size - 1, min(PLOT_POINTS, steps.size)).round().astype(int))
    every = max(1, pick.size // 6)
    m, lo, hi = mean_ci(scores[:, pick], resamples=300)
    ax.plot(steps[pick], m, color=st["color"], ls=st["ls"], lw=1.3, label=label(method), marker=st["marker"],
            markevery=every, ms=3)
    ax.fill_between(steps[pick], lo, hi, color=st["color"], alpha=0.15, lw=0)
    return m


def _informative_floor(means: list) -> float:
    """The lower y-limit of a score panel: 0 (the random policy) or, when the mean curves after their
    first evaluations go lower, their 2nd percentile there, less a margin."""
    late = np.concatenate([m[max(1, m.size // 20):] for m in means]) if means else np.zeros(1)
    return min(0.0, float(np.quantile(late, 0.02))) - 0.08


def _note_below(means: list, floor: float) -> str:
    """A title suffix saying how far the points below ``floor`` go (they are not drawn), or ''."""
    low = min(float(m.min()) for m in means) if means else floor
    return f"\n(points below the axis, down to {low:.2g})" if low < floor else ""


def convergence_grid(df: pd.DataFrame, path: Path, title: str, panels=None, ncols: int = 4, sbf: bool = True) -> Path:
    """One panel per (domain[, options], SBF), wrapped into rows of ``ncols``: normalised score of
    every method, mean and bootstrap 95% band over seeds, on the informative y-range (``sbf``:
    whether the panels' titles name the SBF)."""
    cells = _panels(df, panels)
    ncol = min(ncols, len(cells))
    nrow = int(np.ceil(len(cells) / ncol))
    plt = _pyplot()
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol, 2.7 * nrow + 0.9), squeeze=False)
    for i, (d, v, b) in enumerate(cells):
        ax = axes.flat[i]
        sub = df[(df.domain == d) & (df.options == v) & (df.sbf == b)]
        means = []
        for method in _ordered(sub.method):
            steps, scores = _scores(sub[sub.method == method])
            means.append(_curve(ax, steps, scores, method))
        floor = _informative_floor(means)
        ax.set_ylim(floor, 1.06)
        ax.set_title(f"{d}{' ' + v if v else ''}{f', SBF {b}' if sbf else ''}{_note_below(means, floor)}",
                     fontsize=8.5)
        ax.axhline(THRESHOLD, color="k", lw=0.6, ls=":", label=f"threshold {THRESHOLD:g}")
        ax.xaxis.set_major_locator(_ticks(4))
        ax.tick_params(labelsize=7)
        if i % ncol == 0:
            ax.set_ylabel("normalised return", fontsize=8)
        ax.set_xlabel("training steps", fontsize=8)
    for ax in axes.flat[len(cells):]:
        ax.axis("off")
    _legend(fig, axes.flat[:len(cells)])
    fig.suptitle(f"{title} (mean of {int(df.seed.nunique())} seeds, bootstrap 95% band)", fontsize=10, wrap=True)
    # fixed margins (tight_layout costs as much as drawing): room for titles, labels and the legend
    h = fig.get_figheight()
    fig.subplots_adjust(left=0.07 if ncol > 2 else 0.14, right=0.98, wspace=0.3, hspace=0.75,
                        top=1 - 0.75 / h, bottom=0.85 / h)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _legend(fig, axes) -> None:
    """One legend for the figure: the methods in :data:`ORDER`, then every other entry (the threshold)."""
    handles = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    names = {label(m): i for i, m in enumerate(ORDER)}
    keys = sorted(handles, key=lambda k: (names.get(k, len(ORDER)), k))
    fig.legend([handles[k] for k in keys], keys, loc="lower center", ncol=min(len(keys), 7), fontsize=8,
               frameon=False)


# arrows: dx, dy per action name (screen coordinates, y down)
_ARROWS = {"up": (0, -1), "down": (0, 1), "left": (-1, 0), "right": (1, 0)}


def heatmaps(df: pd.DataFrame, path: Path, domain: str = "dollar-euro", seed: int = 0) -> Path:
    """Kept-action count per cell (mean over seeds; light = few kept, dark = many, readable in
    greyscale) with arrows for seed ``seed``'s kept actions (black on light cells, white on dark);
    one column per SBF, rows Q-M and M-Q-M; terminal cells (T) hatched, the start cell outlined."""
    from matplotlib.patches import Rectangle

    lay = domains.layout(domain)
    sbfs = sorted(df.sbf.unique())
    methods = [m for m in ("qm", "mqm") if m in set(df.method)]
    plt = _pyplot()
    aspect = lay.rows / lay.cols
    fig, axes = plt.subplots(len(methods), len(sbfs), squeeze=False, layout="constrained",
                             figsize=(3.9 * len(sbfs) + 1.2, 3.9 * aspect * len(methods) + 0.9))
    im = None
    top = len(lay.actions)
    for r, method in enumerate(methods):
        for c, sbf in enumerate(sbfs):
            ax = axes[r, c]
            sub = df[(df.method == method) & (df.sbf == sbf)]
            mean = sub.groupby("state").kept.mean().reindex(range(lay.rows * lay.cols)).to_numpy()
            grid = mean.reshape(lay.rows, lay.cols)
            term = sub.groupby("state").terminal.first().reindex(range(lay.rows * lay.cols)).to_numpy().astype(bool)
            im = ax.imshow(np.where(term.reshape(grid.shape), np.nan, grid), cmap="Greys", vmin=0.5, vmax=top + 0.5)
            one = sub[sub.seed == seed].set_index("state")
            for s in range(lay.rows * lay.cols):
                y, x = divmod(s, lay.cols)
                if term[s]:
                    ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1, 1, fill=False, hatch="///", ec="0.55", lw=0))
                    ax.text(x, y, "T", ha="center", va="center", fontsize=8, color="k", weight="bold")
                    continue
                ink = "w" if grid[y, x] > (top + 1) / 2 else "k"
                bits = int(one.kept_bits.get(s, 0)) if s in one.index else 0
                for a, name in enumerate(lay.actions):
                    if bits >> a & 1 and name in _ARROWS:
                        dx, dy = _ARROWS[name]
                        ax.arrow(x, y, 0.26 * dx, 0.26 * dy, head_width=0.13, head_length=0.1, fc=ink, ec=ink, lw=0.7)
            sy, sx = lay.start
            ax.add_patch(Rectangle((sx - 0.47, sy - 0.47), 0.94, 0.94, fill=False, ec="#d62728", lw=1.8))
            ax.text(sx - 0.42, sy - 0.42, "S", ha="left", va="top", fontsize=6.5, color="#d62728", weight="bold")
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{label(method)}, SBF {sbf}", fontsize=9)
    fig.colorbar(im, ax=axes, shrink=0.7, ticks=range(1, top + 1), label="kept actions (mean over seeds)")
    fig.suptitle(f"Kept actions on {domain}: Q-M and M-Q-M by SBF (arrows: seed {seed}'s kept actions; "
                 f"S: start, T: terminal)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def noise_bars(df: pd.DataFrame, path: Path) -> Path:
    """Percentage of actions pruned against the noise half-width (learn unit rows)."""
    widths = sorted({UnitOptions.parse(v).noise for v in df.options})
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    x = np.arange(len(widths))
    present = [m for m in ("mqm", "qm") if m in set(df.method)]
    for i, method in enumerate(present):
        vals = [100 * df[(df.method == method) & (df.options == UnitOptions(noise=w).label)].pruned_fraction.mean() for w in widths]
        ax.bar(x + (i - (len(present) - 1) / 2) * 0.38, vals, 0.38, color=color(method), label=label(method),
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
    (median, bootstrap 95% interval; censored seeds count as not reached) against SBF, one line
    per method. A median never reached gets its own marker above the budget line, and the line
    breaks there. ``df``: learn unit rows."""
    from matplotlib.lines import Line2D

    doms = list(dict.fromkeys(df.domain))
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(doms), figsize=(3.5 * len(doms), 5.6), squeeze=False)
    missed = False
    for c, d in enumerate(doms):
        sub = df[df.domain == d]
        budget = float(sub.budget.max())
        for method in _ordered(sub.method):
            g = sub[sub.method == method]
            st = style(method)
            sbfs = sorted(g.sbf.unique())
            if method != "ql":
                p = [mean_ci(100 * g[g.sbf == s].pruned_fraction.to_numpy()) for s in sbfs]
                m = np.array([x[0] for x in p])
                axes[0, c].errorbar(sbfs, m, yerr=_err(m, [x[1] for x in p], [x[2] for x in p]), color=st["color"],
                                    ls=st["ls"], marker=st["marker"], ms=4, lw=1.2, capsize=2, label=label(method))
            q = [median_ci(g[g.sbf == s].steps_to_threshold.to_numpy(), g[g.sbf == s].censored.to_numpy())
                 for s in sbfs]
            reached = np.array([np.isfinite(x[0]) for x in q])
            med = np.array([x[0] if ok else np.nan for x, ok in zip(q, reached)])
            lo = np.array([min(x[1], budget) for x in q])
            hi = np.array([min(x[2], budget) for x in q])
            axes[1, c].errorbar(sbfs, med, yerr=_err(np.nan_to_num(med, nan=budget), lo, hi), color=st["color"],
                                ls=st["ls"], marker=st["marker"], ms=4, lw=1.2, capsize=2, label=label(method))
            if not reached.all():
                missed = True
                out = [s for s, ok in zip(sbfs, reached) if not ok]
                axes[1, c].plot(out, [budget * 1.06] * len(out), ls="none", marker="^", mfc="white",
                                mec=st["color"], mew=1.5, ms=8)
        axes[0, c].set_title(d, fontsize=9)
        axes[0, c].set_ylabel("actions pruned (%)" if c == 0 else "", fontsize=8)
        axes[1, c].set_ylabel("steps to threshold (median)" if c == 0 else "", fontsize=8)
        axes[1, c].set_xlabel("SBF", fontsize=8)
        axes[1, c].axhline(budget, color="k", lw=0.5, ls=":")
        axes[1, c].set_ylim(0, budget * 1.12)
        for r in range(2):
            axes[r, c].xaxis.set_major_locator(_ticks())
            axes[r, c].tick_params(labelsize=7)
        axes[0, c].set_ylim(0, 100)
    handles, labels = axes[1, 0].get_legend_handles_labels()
    extra = [Line2D([], [], ls=":", color="k", lw=0.5)]
    names = ["step budget"]
    if missed:
        extra.append(Line2D([], [], ls="none", marker="^", mfc="white", mec="k", ms=8))
        names.append("median not reached")
    fig.legend(list(handles) + extra, list(labels) + names, loc="lower center", ncol=len(labels) + len(names),
               fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10, wrap=True)
    fig.tight_layout(rect=(0, 0.06, 1, 0.94))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def across_tasks(summary: dict, path: Path, title: str, main: str = "mqm") -> Path:
    """Three panels from :func:`qmanip.experiments.analysis.across_tasks`: the IQM of every method's
    sample efficiency with its stratified bootstrap 95% interval, the performance profiles with
    bands, and the probability that ``main`` improves on each other method."""
    plt = _pyplot()
    methods = _ordered(summary["iqm"])
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 3.6), layout="constrained")
    ax = axes[0]
    for i, m in enumerate(methods):
        v, lo, hi = summary["iqm"][m]
        ax.errorbar([v], [i], xerr=[[max(v - lo, 0)], [max(hi - v, 0)]], fmt=style(m)["marker"], color=color(m),
                    capsize=3, ms=6)
    ax.set_yticks(range(len(methods)), [label(m) for m in methods])
    ax.set_ylim(len(methods) - 0.5, -0.5)
    ax.set_xlabel("IQM of the mean normalised score (95% CI)", fontsize=8)
    ax.set_title("interquartile mean over all runs", fontsize=9)
    ax = axes[1]
    taus = summary["taus"]
    for m in methods:
        v, lo, hi = summary["profile"][m]
        st = style(m)
        ax.plot(taus, v, color=st["color"], ls=st["ls"], lw=1.3, label=label(m))
        ax.fill_between(taus, lo, hi, color=st["color"], alpha=0.15, lw=0)
    ax.set_xlabel("normalised score tau", fontsize=8)
    ax.set_ylabel("share of runs with score > tau", fontsize=8)
    ax.set_title("performance profile (tasks weigh alike)", fontsize=9)
    ax.legend(fontsize=7, frameon=False)
    ax = axes[2]
    others = [m for m in methods if m in summary["improvement"]]
    for i, m in enumerate(others):
        v, lo, hi = summary["improvement"][m]
        ax.errorbar([v], [i], xerr=[[max(v - lo, 0)], [max(hi - v, 0)]], fmt="o", color=color(m), capsize=3, ms=6)
    ax.axvline(0.5, color="k", lw=0.6, ls=":")
    ax.set_yticks(range(len(others)), [f"{label(main)} > {label(m)}" for m in others])
    ax.set_ylim(max(len(others), 1) - 0.5, -0.5)
    ax.set_xlim(0, 1)
    ax.set_xlabel("probability of improvement (95% CI)", fontsize=8)
    ax.set_title(f"P({label(main)} scores above the other)", fontsize=9)
    for a in axes:
        a.tick_params(labelsize=7)
    fig.suptitle(f"{title}: {len(summary['tasks'])} settings (domain, SBF)", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: The lines of :func:`shift_lines`' top row: column of the shift rows, legend, colour of the method.
SHIFT_SERIES = (("pruned_fraction", "M-Q-M, sources from the unshifted model", "mqm"),
                ("ball_pruned_fraction", "the same, L1-ball sweep", "imqm"),
                ("stated_ball_pruned_fraction", "L1-ball, any target within the shift", "mqm-clip"),
                ("oracle_pruned_fraction", "M-Q-M, sources solved in the target (oracle)", "sqb"),
                ("qm_pruned_fraction", "Q-M (no sources)", "qm"))


def shift_lines(shift_rows: pd.DataFrame, ratios: pd.DataFrame, path: Path, title: str) -> Path:
    """Per ``(domain, SBF)`` panel, against the L1 shift (symmetric-log axis): actions pruned (%;
    mean, bootstrap 95% interval) of :data:`SHIFT_SERIES` from the ``shift`` rows, and below it
    each learner's area ratio to QL from ``ratios`` (its rows of a
    :func:`~qmanip.experiments.analysis.settings` table with ``area_ratio`` and its bootstrap 95%
    interval ``area_lo``, ``area_hi``: :func:`~qmanip.experiments.analysis.with_area_ci`; 1 = no
    better than QL)."""
    panels = list(dict.fromkeys(zip(shift_rows.domain, shift_rows.sbf)))
    plt = _pyplot()
    fig, axes = plt.subplots(2, len(panels), figsize=(3.2 * len(panels), 5.4), squeeze=False)
    for c, (d, sbf) in enumerate(panels):
        sub = shift_rows[(shift_rows.domain == d) & (shift_rows.sbf == sbf)]
        x = sorted({UnitOptions.parse(o).shift for o in sub.options})
        for col, name, like in SHIFT_SERIES:
            if col not in sub:   # a store written before the series existed
                continue
            p = [mean_ci(100 * sub[sub.options == UnitOptions(shift=e).label][col].to_numpy()) for e in x]
            m = np.array([v[0] for v in p])
            st = style(like)
            axes[0, c].errorbar(x, m, yerr=_err(m, [v[1] for v in p], [v[2] for v in p]), color=st["color"],
                                ls=st["ls"], marker=st["marker"], ms=4, lw=1.2, capsize=2, label=name)
        axes[0, c].set_title(f"{d}, SBF {sbf}", fontsize=9)
        axes[0, c].set_ylim(0, 100)
        for method in dict.fromkeys(ratios.method):   # each learner's area ratio, with its band
            r = ratios[(ratios.domain == d) & (ratios.sbf == sbf) & (ratios.method == method)]
            if r.empty:
                continue
            xs = np.array([UnitOptions.parse(o).shift for o in r.options])
            order = np.argsort(xs)
            st = style(method)
            axes[1, c].plot(xs[order], r.area_ratio.to_numpy()[order], color=st["color"], ls=st["ls"],
                            marker=st["marker"], ms=4, lw=1.2, label=label(method))
            lo, hi = r.area_lo.to_numpy()[order], r.area_hi.to_numpy()[order]
            ok = np.isfinite(lo) & np.isfinite(hi)
            axes[1, c].fill_between(xs[order][ok], lo[ok], hi[ok], color=st["color"], alpha=0.15, lw=0)
        axes[1, c].axhline(1.0, ls=":", color="k", lw=0.6)
        for row in (0, 1):
            axes[row, c].set_xscale("symlog", linthresh=0.005, linscale=0.5)
            axes[row, c].set_xlim(0, 1.3 * max(x))
            axes[row, c].set_xticks(x, [f"{e:g}" for e in x], rotation=60)
            axes[row, c].minorticks_off()
            axes[row, c].tick_params(labelsize=7)
        axes[1, c].set_xlabel("L1 shift of the dynamics", fontsize=8)
    axes[0, 0].set_ylabel("actions pruned (%)", fontsize=8)
    axes[1, 0].set_ylabel("area ratio to QL", fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    more, names = axes[1, 0].get_legend_handles_labels()
    handles, labels = handles + more, labels + [f"{n}: area ratio to QL" for n in names]
    fig.legend(handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=10, wrap=True)
    fig.tight_layout(rect=(0, 0.06, 1, 0.94))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def ccs_figure(problem, c, path: Path, points: int = 101) -> Path:
    """A two-objective coverage set ``c`` (:func:`qmanip.ccs`) of ``problem``: left, its value
    vectors in objective space with the upper surface's segments; right, against the preference
    ``w = (1 - t, t)``, the set's value ``max_k w . v_k`` and the bounds' envelope, M-Q-M's proven
    upper bound of ``V*_w`` at the start from the objectives and the set's own preferences
    (solved again here), which it touches wherever the set is optimal."""
    from qmanip.bounds.front import mqm_bounds
    from qmanip.bounds.preferences import solve_preferences

    if problem.n_sources != 2 or c.vectors.shape[1] != 2:
        raise ValueError(f"ccs figure: draws two objectives, got {problem.n_sources}")
    plt = _pyplot()
    solved = solve_preferences(problem, c.weights)
    t = np.linspace(0.0, 1.0, points)
    W = np.stack([1 - t, t], axis=1)
    value = (c.vectors @ W.T).max(axis=0)
    live = ~problem.terminal
    upper = np.array([float(problem.initial @ np.where(live, mqm_bounds(problem.with_weights(w), solved=solved)
                                                       .ub.max(axis=1), 0.0)) for w in W])
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(9.6, 3.8))
    order = np.argsort(c.vectors[:, 0])
    ax.plot(c.vectors[order, 0], c.vectors[order, 1], color="#7f7f7f", lw=0.8, ls=":")
    ax.scatter(c.vectors[:, 0], c.vectors[:, 1], color=color("mqm"), zorder=3, s=18)
    ax.set_xlabel("objective 1 (value at the start)", fontsize=8)
    ax.set_ylabel("objective 2", fontsize=8)
    ax.set_title(f"{len(c.vectors)} value vectors", fontsize=9)
    bx.plot(t, value, color=color("mqm"), lw=1.2, label="the set's value, max_k w . v_k")
    bx.plot(t, upper, color=color("qm"), ls="--", lw=1.2, label="proven upper bound of V*_w (M-Q-M)")
    bx.set_xlabel("preference weight of objective 2, t (w = (1 - t, t))", fontsize=8)
    bx.legend(fontsize=7, frameon=False)
    for a in (ax, bx):
        a.tick_params(labelsize=7)
    fig.suptitle(f"Convex coverage set of {problem.name} (eps = {c.eps:g})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
