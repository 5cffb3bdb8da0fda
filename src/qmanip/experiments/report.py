"""``qmanip report DIR``: figures, tables and a paragraph per spec, from the stored tables only.

Each spec gets a section per fidelity the store was run at (the paper's text, the authors'
code); with both, a side-by-side table sets them against each other and against the authors'
published numbers, and the ``departures`` spec gets a table of each departure's effect. A
quick store is reported as such: fewer seeds and settings, with every interval shown.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np
import pandas as pd

from qmanip._defaults import PAPER_SEEDS
from qmanip.experiments import analysis, plots
from qmanip.experiments.grid import KINDS, UnitOptions
from qmanip.experiments.paper import AUTHORS_AREA_RATIO, RUNTIME_SECONDS
from qmanip.experiments.specs import PAPER_METHODS, SPECS, units_for
from qmanip.experiments.store import Store, StoreError
from qmanip.fidelity.labels import DEPARTURES
from qmanip.learning.metrics import PLATEAU_TAIL, THRESHOLD
from qmanip.learning.stats import fmt_range, fmt_steps

__all__ = ["write_report", "summary_table"]


def summary_table(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (fidelity, domain, sbf, options, method) of learn unit rows
    (:func:`qmanip.experiments.analysis.settings`)."""
    return analysis.settings(df)


def _ratio(x: float) -> str:
    return "" if not np.isfinite(x) else f"{x:.2f}"


def _method(name: str) -> str:
    """A method as the tables name it: its legend label (the figures' name), with the registry
    name the command line and the stored tables use when the two differ."""
    label = plots.label(name)
    return name if label == name else f"{label} (`{name}`)"


def _md_table(t: pd.DataFrame, df: pd.DataFrame, with_ci: bool) -> str:
    head = ("| domain | SBF | options | method | seeds | steps to threshold, median (95% CI) | censored | "
            "ratio to QL | area ratio to QL" + (" (95% CI)" if with_ci else "") + " | pruned % | zero-shot % |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in t.itertuples():
        area = _ratio(r.area_ratio)
        if with_ci and area and r.method != "ql":
            lo, hi = analysis.area_ratio_ci(df, r.fidelity, r.domain, r.sbf, r.options, r.method)
            if np.isfinite(lo):
                area += f" ({lo:.2f} to {hi:.2f})"
        zs = f"{r.zero_shot_pct:.0f}" + (f" (+{r.unproven_pct:.0f} unproven)" if r.unproven_pct > 0 else "")
        lines.append(f"| {r.domain} | {r.sbf} | {r.options or '-'} | {_method(r.method)} | {r.seeds} | "
                     f"{fmt_steps(r.median_steps)} ({fmt_range(r.steps_lo, r.steps_hi)}) | {r.censored} | "
                     f"{_ratio(r.ratio_to_ql)} | {area} | {r.pruned_pct:.1f} | {zs} |")
    return head + "\n".join(lines) + "\n"


def _learn_paragraph(t: pd.DataFrame, quick: bool, main: str = "mqm") -> str:
    """Per domain: zero-shot at SBF 1, M-Q-M against QL, pruning against SBF."""
    out = []
    for o in analysis.learn_overview(t, main):
        m, q = o["rows"], o["ql"]
        parts = []
        one = m[m.sbf == 1]
        if not one.empty:
            r = one.iloc[0]
            parts.append(f"M-Q-M is proven zero-shot at SBF 1 in {r.zero_shot_pct:.0f}% of seeds"
                         + (f" (the bounds met without proof in {r.unproven_pct:.0f}% more)" if r.unproven_pct else ""))
        cmp_ = [f"SBF {r.sbf}: {fmt_steps(r.median_steps)} vs {fmt_steps(q.loc[r.sbf].median_steps)}"
                + (f" (area ratio {r.area_ratio:.2f})" if np.isfinite(r.area_ratio) else "")
                for r in m.itertuples() if r.sbf in q.index]
        if cmp_:
            parts.append("median steps to threshold of M-Q-M vs QL " + ", ".join(cmp_))
        parts.append(f"actions pruned by SBF ({', '.join(str(s) for s in m.sbf)}): "
                     + ", ".join(f"{r.pruned_pct:.0f}%" for r in m.itertuples()))
        parts.append(f"M-Q-M loses fewer steps than QL (area ratio < 1) in {o['better']} of {len(m)} settings")
        if not o["consistent"]:
            parts.append("the bounds read another problem than the learner meets (rewards or gamma differ), so its "
                         "pruning is not proven sound for the learner")
        d, v = o["domain"], o["options"]
        out.append(f"- **{d + (f' ({v})' if v else '')}**: " + "; ".join(parts) + ".")
    return "\n".join(out)


def _runtime_section(df: pd.DataFrame) -> str:
    rows = []
    rt = analysis.runtime_table(df)
    for (d, v), g in rt.groupby(["domain", "options"], sort=True):
        paper = RUNTIME_SECONDS.get((d, v))
        rows.append(f"| {d}{' ' + v if v else ''} | " + " | ".join(f"{r.seconds * 1e3:.2f} ms ({r.iterations:.0f} sweeps, "
                                                                     f"SBF {r.sbf})" for r in g.itertuples())
                    + f" | {', '.join(f'{x:.2f}' for x in paper) if paper else '-'} |")
    return ("| domain | SBF min | SBF mid | SBF max | paper (s; min, mid, max) |\n|---|---|---|---|---|\n"
            + "\n".join(rows) + f"\n\nEvery bound computation (source value iterations, M-Q-M initialisation and "
            f"sweeps) takes at most {1e3 * rt.seconds.max():.1f} ms here; the paper reports 0.03 to 1.2 s for the same "
            "domains. Times are wall-clock medians of three runs after loading the compiled kernels, so they vary "
            "between runs; every other number in this report is exact and reproducible from the seeds.\n")


@dataclass
class _Part:
    """What a part of a spec's section is drawn from: the spec, its stored rows at one fidelity
    (``df``), where figures go (``figs``, file suffix ``tag``) and whether the store is a quick run."""

    name: str
    spec: object
    df: pd.DataFrame
    figs: Path
    tag: str
    quick: bool
    ratios: pd.DataFrame | None = None  # the section's learn settings (with area ratios), for parts of other kinds
    learn: pd.DataFrame | None = None   # the section's learn unit rows, for parts of other kinds

    @cached_property
    def table(self) -> pd.DataFrame:
        return summary_table(self.df)

    def figure(self, stem: str) -> Path:
        return self.figs / f"{stem}-{self.tag}.png"


def _heatmaps(x: _Part) -> str:
    f = plots.heatmaps(x.df, x.figure(x.name))
    s = analysis.kept_summary(x.df)
    lines = [f"- {m}, SBF {sbf}: {100 * r.pruned:.0f}% of actions pruned, bounds meet (zero-shot) in "
             f"{100 * r.zero_shot:.0f}% of seeds" for (m, sbf), r in s.iterrows()]
    return (f"![{x.name}](figures/{f.name})\n\nArrows show the kept actions of seed 0; colour the mean number kept "
            "per cell.\n\n" + "\n".join(lines) + "\n")


def _noise(x: _Part) -> str:
    sub, t = x.df, x.table
    f = plots.noise_bars(sub, x.figure("noise_pruned"))
    panels = sorted({(d, v) for d, v in zip(sub.domain, sub.options)}, key=lambda v: UnitOptions.parse(v[1]).noise)
    g = plots.convergence_grid(sub, x.figure("noise_curves"), x.spec.title, panels=panels)
    pr = analysis.pruned_by_option(t, ["mqm", "qm"], "noise")
    text = "Actions pruned by noise half-width: " + "; ".join(
        f"{UnitOptions.parse(v).noise}: " + ", ".join(f"{m} {pr.loc[v, m]:.0f}%" for m in pr.columns)
        for v in pr.index) + ".\n"
    return f"![noise pruned](figures/{f.name})\n\n![noise curves](figures/{g.name})\n\n{text}"


def _practice(x: _Part) -> str:
    t = x.table
    pp = t[t.method == "mqm-practice"]
    ref = t.set_index(["domain", "sbf", "options", "method"])
    parts = []
    for r in pp.itertuples():
        e, q = ref.loc[(r.domain, r.sbf, r.options, "mqm")], ref.loc[(r.domain, r.sbf, r.options, "ql")]
        parts.append(f"{r.domain} SBF {r.sbf}: {fmt_steps(r.median_steps)} vs {fmt_steps(e.median_steps)} vs "
                     f"{fmt_steps(q.median_steps)} ({r.censored} censored, {r.pruned_pct:.0f}% pruned vs "
                     f"{e.pruned_pct:.0f}%; {r.source_steps:,.0f} source steps for a target budget of {r.budget:,})")
    return ("M-Q-M in practice against exact M-Q-M and QL (median steps to threshold): " + "; ".join(parts)
            + ". Practice-mode bounds are estimates, not proven sound.\n")


def _intervals(x: _Part) -> str:
    """At each domain's largest SBF: pruned fraction and steps of the interval methods vs M-Q-M."""
    head = ("| domain | SBF | method | pruned % | x M-Q-M's pruned | steps to threshold, median (95% CI) | censored "
            "| area ratio to QL |\n|---|---|---|---|---|---|---|---|\n")
    lines = [f"| {r.domain} | {int(r.sbf)} | {_method(r.method)} | {r.pruned_pct:.1f} | {_ratio(r.pruned_vs_mqm)} | "
             f"{fmt_steps(r.median_steps)} ({fmt_range(r.steps_lo, r.steps_hi)}) | {int(r.censored)} "
             f"| {_ratio(r.area_ratio)} |" for r in analysis.interval_table(x.table).itertuples()]
    return (head + "\n".join(lines) + "\n\nInterval M-Q-M with probabilities known to within 0.05 is proven sound "
            "(its bounds contain Q* whenever the true probabilities lie in the intervals, which they do by "
            "construction here). The count-based variant (Clopper-Pearson intervals from the sources' transition "
            "counts, holding jointly with probability >= 0.95) is sound with that probability.\n")


def _pays_up_to(rows: pd.DataFrame, better) -> str:
    """The largest shift up to which ``better(group)`` holds at every smaller shift (text)."""
    last = analysis.pays_up_to(rows, better)
    return "at no shift" if last is None else f"up to {last:g}"


def _shift_bounds(x: _Part) -> str:
    """The dynamics-shift section's bounds: per (domain, SBF, shift) the measured shift, pruning of
    shifted M-Q-M against Q-M and the oracle, and the widening against the true change."""
    df = x.df
    head = ("| domain | SBF | shift (max L1, measured) | pruned %: M-Q-M shifted, support sweep | L1-ball sweep | "
            "L1-ball, any target within the shift | oracle | Q-M | widening / true change of the variants | "
            "mean gap / oracle's | bounds contain Q* |\n|---|---|---|---|---|---|---|---|---|---|---|\n")

    def pct(x):
        return "-" if not np.isfinite(x) else f"{100 * x:.1f}"
    lines = [f"| {r.domain} | {r.sbf} | {r.shift:g} ({r.shift_max:.3g}) | {pct(r.pruned)} | {pct(r.ball_pruned)} | "
             f"{pct(r.stated_ball_pruned)} | {pct(r.oracle_pruned)} | {pct(r.qm_pruned)} | {_ratio(r.tightness)} | "
             f"{_ratio(r.gap_ratio)} | {r.contains}/{r.seeds}"
             + (f", L1-ball {r.ball_contains}/{r.seeds}" if r.ball_contains >= 0 else "") + " |"
             for r in analysis.shift_table(df).itertuples()]
    pays = [f"{d} SBF {sbf}: {_pays_up_to(g, lambda h: h.pruned_fraction.mean() > h.qm_pruned_fraction.mean() + 1e-12)}"
            for (d, sbf), g in df.groupby(["domain", "sbf"], sort=False)]
    f = plots.shift_lines(df, _shift_ratios(x.ratios, x.learn), x.figure(x.name), x.spec.title) \
        if x.ratios is not None else None
    fig = f"![{x.name}](figures/{f.name})\n\n" if f is not None else ""
    return (fig + head + "\n".join(lines) + "\n\nThe sources still pay (shifted M-Q-M prunes more than Q-M, mean "
            "over seeds, at this shift and every smaller one): " + "; ".join(pays) + ". 'widening / true change' is "
            "the proven bound on how far the sources' Q* and Q^mu move (the largest over pairs and sources) over "
            "the largest true move, computed by solving the sources in the target (1 = exact); 'mean gap / "
            "oracle's' compares the final bounds' width with M-Q-M's from sources solved in the target. Shift 0 is "
            "M-Q-M itself. The L1-ball sweep reads the sources' probabilities, never the target's: each target row "
            "lies within the measured shift of the source's row, and the sweep backs up the best and worst rows "
            "of that ball on both models' successors; it may prune more than the oracle, whose sweep reads the "
            "support only. 'any target within the shift' sweeps the ball of the nominal shift on the sources' "
            "successors: bounds that hold for every such target at once (docs/SHIFT.md).\n")


#: The learners of the shift spec's learning runs, and how the report names them.
_SHIFT_LEARNERS = (("mqm", "M-Q-M (sources solved in the unshifted model)"),
                   ("imqm-practice", "Interval M-Q-M from sources learned by interaction in the unshifted model "
                                     "(count intervals widened by the shift)"))


def _shift_ratios(t: pd.DataFrame, learn: pd.DataFrame) -> pd.DataFrame:
    """The shift learners' rows of a settings table with their area ratios' bootstrap intervals."""
    parts = [analysis.with_area_ci(t, learn, m) for m, _ in _SHIFT_LEARNERS if (t.method == m).any()]
    return pd.concat(parts) if parts else t.iloc[:0]


def _shift_learning(x: _Part) -> str:
    ratios = _shift_ratios(x.table, x.df)
    out = []
    for method, who in _SHIFT_LEARNERS:
        rows = ratios[ratios.method == method]
        if rows.empty:
            continue
        pays = [f"{d} SBF {sbf}: mean {_pays_up_to(g, lambda h: (h.area_ratio < 1).all())}, interval "
                f"{_pays_up_to(g, lambda h: (h.area_hi < 1).all())}"
                for (d, sbf), g in rows.groupby(["domain", "sbf"], sort=False)]
        out.append(f"{who} learns faster than QL on the shifted target, at this shift and every smaller one, "
                   "by its mean area ratio (below 1) and by the whole bootstrap 95% interval of it: "
                   + "; ".join(pays) + ".")
    return "\n\n".join(out) + "\n"


def _curves(x: _Part) -> str:
    f = plots.convergence_grid(x.df, x.figure(x.name), x.spec.title)
    return f"![{x.name}](figures/{f.name})\n"


def _sbf_lines(x: _Part) -> str:
    f = plots.sbf_lines(x.df, x.figure(x.name), x.spec.title)
    return f"![{x.name}](figures/{f.name})\n"


#: The parts a spec's section can be made of (``Spec.report``): the kind of stored rows each reads,
#: and how it draws them.
PARTS = {
    "curves": ("learn", _curves),
    "sbf_lines": ("learn", _sbf_lines),
    "heatmaps": ("bounds", _heatmaps),
    "noise": ("learn", _noise),
    "paragraph": ("learn", lambda x: _learn_paragraph(x.table, x.quick) + "\n"),
    "practice": ("learn", _practice),
    "intervals": ("learn", _intervals),
    "table": ("learn", lambda x: _md_table(x.table, x.df, with_ci=False)),
    "summary_table": ("learn", lambda x: _md_table(x.table[x.table.method.isin(PAPER_METHODS)], x.df,
                                                   with_ci=True)),
    "runtime": ("runtime", lambda x: _runtime_section(x.df)),
    "across": ("learn", lambda x: _across(x)),
    "shift_bounds": ("shift", _shift_bounds),
    "shift_learning": ("learn", _shift_learning),
    "ccs_work": ("ccs", lambda x: _ccs_work(x.df)),
    "prefs_learning": ("prefs", lambda x: _prefs_learning(x)),
}


def _prefs_learning(x: _Part) -> str:
    """The learning study of new preferences: per environment and learner the median steps to
    threshold, the zero-shot and pruned shares, and the area under the normalised curve with its
    paired difference to scalarised Q-learning (same seeds: same preferences, same draws)."""
    from qmanip.learning.stats import bootstrap_ci, median_ci

    df = x.df
    if df.empty:
        return ""
    scores = analysis.run_scores(df)
    f = plots.convergence_grid(df, x.figure("prefs_curves"), "Learning a new preference from solved ones", sbf=False)
    rows, claims, versus = [], {}, []
    for d, g in df.groupby("domain", sort=True):
        sc = scores[scores.domain == d]
        base = sc[sc.method == "ql"].sort_values("seed")
        ours, theirs = (sc[sc.method == m].sort_values("seed") for m in ("mqm-solved", "moql-gpi"))
        if len(ours) and len(theirs) and ours.seed.tolist() == theirs.seed.tolist():
            v, a, b = bootstrap_ci(lambda p, q: (p - q).mean(axis=-1), ours.score.to_numpy(), theirs.score.to_numpy(),
                                   paired=True)
            versus.append(f"{d} {v:+.3f} ({a:+.3f} to {b:+.3f})")
        for m in plots._ordered(g.method):
            u = g[g.method == m]
            med, lo, hi = median_ci(u.steps_to_threshold.to_numpy(), u.censored.to_numpy())
            mine = sc[sc.method == m].sort_values("seed")
            auc = float(mine.score.mean())
            diff = "-"
            if m != "ql" and not base.empty and mine.seed.tolist() == base.seed.tolist():
                v, a, b = bootstrap_ci(lambda p, q: (p - q).mean(axis=-1), mine.score.to_numpy(),
                                       base.score.to_numpy(), paired=True)
                diff = f"{v:+.3f} ({a:+.3f} to {b:+.3f})"
                if a > 0:
                    claims.setdefault(d, []).append(f"`{m}`")
            rows.append(f"| {d} | {_method(m)} | {len(u)} | {fmt_steps(med)} ({fmt_range(lo, hi)}) | "
                        f"{int(u.censored.sum())} | {100 * u.zero_shot.mean():.0f}% | {100 * u.pruned_fraction.mean():.0f}% "
                        f"| {auc:.3f} | {diff} |")
    from qmanip.experiments.specs import PREFS_HYPER

    head = ("| environment | learner | seeds | steps to threshold: median (95% CI) | not reached | zero-shot | "
            "pruned | area under the normalised curve | paired difference to QL (95% CI) |\n"
            "|---|---|---|---|---|---|---|---|---|\n")
    said = ("The paired interval to QL lies above 0 for " + "; ".join(f"{d} ({', '.join(m)})" for d, m in claims.items())
            + "." if claims else "No learner's paired interval to QL lies above 0.")
    if versus:
        said += (" M-Q-M from objectives + solved against morl-baselines' MO Q-learning with GPI, the paired "
                 "difference of their areas (95% CI): " + "; ".join(versus) + ".")
    return (f"### Learning a new preference\n\n![prefs curves](figures/{f.name})\n\n" + head + "\n".join(rows)
            + f"\n\nEach seed draws a new preference and two solved ones uniformly on the simplex "
            f"(`qmanip.experiments.tasks.preference_draws`); every learner of a seed meets the same preference and "
            f"the same draws. Budget {PREFS_HYPER['steps']:,} steps, evaluated every {PREFS_HYPER['eval_every']} "
            f"steps by the greedy policy's exact undiscounted return over the episode cap. The area is the mean "
            f"normalised score over the budget (1: optimal from the first step); its difference to scalarised "
            f"Q-learning is paired by seed, with a bootstrap 95% interval. {said} M-Q-M from the objectives "
            f"starts from the objectives' Q* alone; from objectives + solved it also starts from the solved "
            f"preferences' Q* and their policies' successor features (docs/theory/preferences.md). morl-baselines' "
            f"MO Q-learning acts by generalised policy improvement over the solved policies (their exact successor "
            f"features as fixed tables) and its own, epsilon falling linearly from 1 to 0.01 over half the budget "
            f"(`qmanip.experiments.morl.moql_gpi_learn`; present where the `morl` extra is installed).\n")


def _ccs_work(df: pd.DataFrame) -> str:
    """The coverage sets' work, qmanip's optimistic linear support beside plain OLS and (where
    stored) morl-baselines' OLS, all with the same exact solver."""
    rows = []
    for d, g in df.groupby("domain", sort=True):
        by = {r.method: r for r in g.itertuples()}
        if "qmanip" not in by or "ols" not in by:
            continue
        a, b, c = by["qmanip"], by["ols"], by.get("morl-ols")
        done = "complete" if a.complete else f"first {a.corners} corners"
        morl = "-" if c is None else f"{c.solves}" + ("" if c.complete else " (capped)")
        secs = f"{a.seconds:.2f} / {b.seconds:.2f} / " + ("-" if c is None else f"{c.seconds:.2f}")
        rows.append(f"| {d} | {a.gamma:g} | {a.states} | {a.objectives} | {a.vectors} ({done}) | {a.solves} + "
                    f"{a.evaluations} | {b.solves} | {morl} | {a.skipped_by_bound} | {a.zero_shot} | {a.sweeps} | "
                    f"{b.sweeps} | {secs} |")
    head = ("| environment | gamma | states | objectives | vectors | qmanip: solves + evaluations | OLS: solves | "
            "morl-baselines OLS: solves | corners skipped by proof | zero-shot corners | qmanip sweeps | OLS sweeps | "
            "seconds: qmanip / OLS / morl-baselines |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")
    return (head + "\n".join(rows) + "\n\nThe convex coverage set of each environment by optimistic linear support "
            "(eps = 1e-6): qmanip tries each corner with M-Q-M's bounds from the objectives and every preference "
            "handled so far, skips the corners they prove cannot improve the set, and only evaluates the policy "
            "at those they prove solved; plain OLS solves every corner its own optimistic bound does not rule out "
            "(docs/theory/preferences.md). morl-baselines' OLS is its `LinearSupport` (the weight selection of its "
            "tabular `MPMOQLearning`) with each weight it asks for solved by the same value iteration "
            "(`qmanip.experiments.morl.morl_ols`; '-' where the `morl` extra is not installed). Solves are value "
            "iterations of a scalarised target, qmanip's solves of the objectives' Q* included (OLS solves the "
            "same corners first). Where they complete, they find the same set within eps (tests/test_ccs.py, "
            "tests/test_morl.py). Seconds are the wall time of one run after a warm-up (the machine's load "
            "included): on these small models a solve costs well under a millisecond, so the counts, not the "
            "times, are what carries to large ones; morl-baselines' time is mostly its linear programs (cvxpy) "
            "and vertex enumeration (pycddlib).\n")


def _across(x: _Part) -> str:
    """The across-domain summary (Agarwal et al. 2021) of a section's learn units."""
    scores = analysis.run_scores(x.df[x.df.options == ""])
    if scores.empty:
        return ""
    s = analysis.across_tasks(scores)
    f = plots.across_tasks(s, x.figure(f"{x.name}_across"), "Across domains")
    rows = [f"| {_method(m)} | {v:.3f} ({lo:.3f} to {hi:.3f}) | "
            + (f"{s['improvement'][m][0]:.2f} ({s['improvement'][m][1]:.2f} to {s['improvement'][m][2]:.2f})"
               if m in s["improvement"] else "-") + " |"
            for m in plots._ordered(s["iqm"]) for v, lo, hi in [s["iqm"][m]]]
    return ("### Across domains\n\n"
            f"Every run's sample efficiency is its mean normalised score over the whole budget (1: optimal from "
            f"the first step; 0: the random policy throughout). Over the {len(s['tasks'])} settings (domain, SBF) "
            "every method ran, in the manner of Agarwal et al. (2021, the rliable library's statistics): the "
            "interquartile mean of all runs, the performance profile (the share of runs above each score, "
            "settings weighing alike) and the probability that M-Q-M scores above each other method on a "
            "setting, all with stratified bootstrap 95% intervals (each setting's seeds resampled on their "
            "own, 1,000 resamples), computed as the rliable library defines them.\n\n"
            f"![across domains](figures/{f.name})\n\n"
            "| method | IQM (95% CI) | P(M-Q-M > method) (95% CI) |\n|---|---|---|\n" + "\n".join(rows) + "\n")


def _section(name: str, fid: str, tables: dict, figs: Path, seeds: int, quick: bool) -> str:
    """One spec's part of the report at one fidelity, from the stored tables only."""
    spec = SPECS[name]
    units = spec.units(seeds, quick, fid)
    tag = fid.replace("+", "_")
    rows = {kind: _Part(name, spec, _select(tables[kind], units), figs, tag, quick)   # one per kind: one summary
            for kind in {PARTS[part][0] for part in spec.report}}
    if "learn" in rows:
        for kind in rows:
            rows[kind].ratios = rows["learn"].table if not rows["learn"].df.empty else None
            rows[kind].learn = rows["learn"].df
    parts = []
    for part in spec.report:
        kind, draw = PARTS[part]
        if not rows[kind].df.empty:
            parts.append(draw(rows[kind]))
    body = "\n".join(parts) if parts else "No stored units.\n"
    return f"## {name} ({fid}): {spec.title}\n\n{body}"


#: The side-by-side table's columns: fidelity -> heading.
_SIDE_BY_SIDE = {"paper": "paper's text", "reference": "authors' code, regenerated MDPs",
                 "published": "authors' code, their stored MDPs"}
#: What the published column says when the store holds no published units.
HOW_TO_PUBLISH = ("run `qmanip reproduce --fidelity reference --published ROOT` with ROOT a clone of "
                  "kevin-jatin-vora/Reward-Adaptation-Via-QM (the guide's 'Reproducing the paper' says how to get one)")


def _side_by_side(learn: pd.DataFrame, t: pd.DataFrame, quick: bool) -> str:
    """M-Q-M on the paper's text, on the authors' code with regenerated MDPs and on their stored
    MDPs, with the authors' published ratios."""
    m = t[(t.method == "mqm") & (t.options == "") & t.fidelity.isin(list(_SIDE_BY_SIDE))]
    if "reference" not in set(m.fidelity):
        return ""
    have_published = "published" in set(m.fidelity)
    rows = []
    for (d, sbf), g in m.groupby(["domain", "sbf"], sort=True):
        cells = []
        for fid in _SIDE_BY_SIDE:
            r = g[g.fidelity == fid]
            if r.empty:
                cells.append("- | -" if fid != "published" or have_published else "see below | see below")
                continue
            r = r.iloc[0]
            area = _ratio(r.area_ratio)
            if area:
                lo, hi = analysis.area_ratio_ci(learn, fid, d, sbf, "", "mqm")
                area += f" ({lo:.2f} to {hi:.2f})" if np.isfinite(lo) else ""
            cells.append(f"{r.pruned_pct:.1f} | {area}")
        pub = AUTHORS_AREA_RATIO.get((d, int(sbf)))
        rows.append(f"| {d} | {sbf} | " + " | ".join(cells) + f" | {'' if pub is None else f'{pub:.2f}'} |")
    heads = " | ".join(f"{h}: pruned % | {h}: area ratio" for h in _SIDE_BY_SIDE.values())
    missing = "" if have_published else f"\nThe stored-MDP columns are empty: {HOW_TO_PUBLISH}.\n"
    return ("## The paper's text against the authors' code\n\nM-Q-M against QL: actions pruned and the ratio of area "
            "deficits (steps lost to the better plateau of the two mean curves, the plateau being the mean of the last "
            f"{PLATEAU_TAIL:.0%} of evaluations; lower is better; bootstrap 95% interval over seeds), on the paper's "
            "text, on the authors' code with MDPs qmanip regenerates, and on the authors' code with the MDPs they stored "
            "(read from a clone of their repository; seed s is their run folder s, and Frozen Lake is their folder 10 "
            "for every seed, as their code does). The last column is the area ratio from their stored result curves "
            "(the authors' repository, `kevin-jatin-vora/Reward-Adaptation-Via-QM`).\n\n"
            f"| domain | SBF | {heads} | authors' area ratio |\n|---|---|" + "---|" * (2 * len(_SIDE_BY_SIDE) + 1) + "\n"
            + "\n".join(rows) + "\n" + missing)


def _departures_section(t: pd.DataFrame) -> str:
    """Each departure alone: pruned % and the area ratio to QL, on the paper's text and with the departure, per SBF."""
    rows = []
    for name, dep in DEPARTURES.items():
        method = dep.methods[0] if dep.methods else "mqm"
        for d in dep.domains:
            base = t[(t.fidelity == "paper") & (t.domain == d) & (t.method == method) & (t.options == "")]
            dep = t[(t.fidelity == f"paper+{name}") & (t.domain == d) & (t.method == method) & (t.options == "")]
            if dep.empty:
                continue
            cells = []
            for r in dep.sort_values("sbf").itertuples():
                b = base[base.sbf == r.sbf]
                bp = f"{b.iloc[0].pruned_pct:.0f}%" if not b.empty else "n/a"
                ba = (_ratio(b.iloc[0].area_ratio) if not b.empty else "") or "n/a"
                prune = f"pruned {bp} to {r.pruned_pct:.0f}%, " if method == "mqm" else ""
                cells.append(f"SBF {r.sbf}: {prune}area ratio {ba} to {_ratio(r.area_ratio) or 'n/a'}")
            rows.append(f"| {name} | {d} | {_method(method)} | " + "; ".join(cells) + " |")
    return ("## departures: each departure of the authors' code, switched on alone\n\nStarting from the paper's "
            "text, one departure at a time (`paper+NAME`); for the baselines' departures the departed baseline's "
            "own area ratio to QL. What each changes:\n\n" + "\n".join(f"- `{n}`: {d.summary}" for n, d in DEPARTURES.items())
            + "\n\n| departure | domain | method | the paper's text, then with the departure |\n|---|---|---|---|\n" + "\n".join(rows) + "\n")


def _stored_runs(man: dict, seeds: int, quick: bool) -> tuple[list[str], list[str]]:
    """The specs and fidelities of every recorded run with this store's seeds and quick setting
    (``StoreError`` naming the plugins to load when a spec is unknown here)."""
    specs, fids, unknown, plugins = [], [], [], []
    for run in man.get("runs", []):
        if bool(run.get("quick")) == quick and int(run.get("seeds", 0)) == seeds:
            specs += [s for s in run.get("specs", []) if s in SPECS and s not in specs]
            unknown += [s for s in run.get("specs", []) if s not in SPECS and s not in unknown]
            plugins += [p for p in run.get("plugins", []) if p not in plugins]
            fids += [f for f in run.get("fidelities", ["paper"]) if f not in fids]
    if unknown:
        hint = f"pass --plugins {','.join(plugins)}" if plugins else "load the plugins that registered them"
        raise StoreError(f"the store's runs include specs unknown here ({', '.join(unknown)}): {hint}")
    return specs, fids


def _earlier_runs(man: dict) -> str:
    """The store's earlier runs, when it holds several (each run adds the units it computed)."""
    runs = man.get("runs", [])
    if len(runs) < 2:
        return ""
    said = [f"{r.get('computed', 0):,} units at {r.get('at', '?')}"
            + (f" (commit `{str(r['git_commit'])[:12]}`)" if r.get("git_commit") else "") for r in runs[:-1]]
    return " Earlier runs into this store computed " + "; ".join(said) + "."


def _header(man: dict, cfg: dict, seeds: int, quick: bool, fids: list[str]) -> str:
    v = man["versions"]
    commit = man.get("git_commit") or "not a git checkout"
    kind = (f"**Quick run**: {seeds} seeds at the paper's step budgets, on fewer settings than the full run (on "
            f"the paper's grid M-Q-M and QL only; the first SBFs of the practice, interval and departure grids). "
            f"It is sized so that M-Q-M's area ratio to QL points the same way as the full run's wherever the full "
            f"run's 95% interval lies on one side of 1; its own intervals are wider, and a ratio whose interval "
            f"straddles 1 is no finding.") if quick else \
        f"Full run: {seeds} seeds, the paper's budgets."
    return ("# qmanip reproduction report\n\n"
            f"{kind} Fidelities: {', '.join(fids)}. qmanip {v.get('qmanip')}, git commit `{commit}`, numpy "
            f"{v.get('numpy')}, numba {v.get('numba')}. Last run: {cfg.get('units')} units, {cfg.get('computed')} "
            f"computed, {cfg.get('skipped')} already stored, {cfg.get('seconds', 0):.1f} s on {cfg.get('workers')} "
            f"{cfg.get('backend')} workers.{_earlier_runs(man)}\n\n"
            "Curves show the normalised return `(V - V_rand) / (V_opt - V_rand)` of the greedy policy: exact "
            "evaluation in the paper's protocol, the mean of 30 sampled episodes in the authors'. Steps to "
            f"threshold is the first evaluation from which the score stays >= {THRESHOLD:g}; a seed that never "
            "gets there is censored (\"not reached\"), and the median over seeds with a bootstrap 95% interval "
            "counts it as such, never as the budget. The area deficit is the number of steps a method's mean "
            "curve loses to the better plateau of it and QL's; its ratio to QL's is the authors' summary.\n")


def write_report(root: str | Path, progress=None, force: bool = False, plugins=()) -> Path:
    """Write ``root/REPORT.md`` and ``root/figures/*.png`` from the store at ``root``.
    ``progress(done, total, what)``, if given, is called after each section. ``plugins``: the
    modules that registered the run's own methods and specs (:mod:`qmanip.experiments.plugins`).

    An existing report is replaced only with ``force`` (else :class:`FileExistsError`). The new
    figures are drawn in a folder of their own and swapped in with the report only once all of it
    is written, and REPORT.md is written atomically: an error or a full disk midway leaves the old
    report and figures as they were."""
    import shutil
    import tempfile

    from qmanip._atomic import atomic_write
    from qmanip.experiments.plugins import load

    load(plugins)
    store = Store(root)
    man = store.manifest()
    if not man:
        raise StoreError(f"{Path(root) / 'manifest.json'}: missing; run 'qmanip reproduce --out {root}' first")
    out = Path(root) / "REPORT.md"
    figs = Path(root) / "figures"
    if not force and (out.exists() or any(figs.glob("*.png"))):
        raise FileExistsError(f"{out if out.exists() else figs}: a report is there; pass --force to replace it")
    cfg = man.get("config", {})
    seeds, quick = int(cfg.get("seeds", PAPER_SEEDS)), bool(cfg.get("quick", False))
    specs, fids = _stored_runs(man, seeds, quick)
    new = Path(tempfile.mkdtemp(dir=root, prefix=".figures-"))
    try:
        keys = {u.key for u in units_for(specs, seeds, quick, tuple(fids))} & store.done()
        tables = {kind: store.read(kind, keys) for kind in KINDS}
        plain = [s for s in specs if s != "departures"]
        # a spec whose units carry their own fidelity is drawn once, at that fidelity
        jobs = [(n, f) for f in fids for n in plain if SPECS[n].own_fidelities is None]
        jobs += [(n, f) for n in plain if SPECS[n].own_fidelities is not None for f in SPECS[n].own_fidelities]
        md = [_header(man, cfg, seeds, quick, fids)]
        for i, (name, fid) in enumerate(jobs):
            md.append(_section(name, fid, tables, new, seeds, quick))
            if progress:
                progress(i + 1, len(jobs) + 1, f"{name} ({fid})")
        if not tables["learn"].empty:
            t = summary_table(tables["learn"])
            md.append(_side_by_side(tables["learn"], t, quick))
            if "departures" in specs:
                md.append(_departures_section(t))
        if progress:
            progress(len(jobs) + 1, len(jobs) + 1, "comparison tables")
        text = "\n".join(x for x in md if x)
        os.chmod(new, 0o777 & ~_umask())
        old = Path(tempfile.mkdtemp(dir=root, prefix=".figures-old-"))
        if figs.exists():
            os.replace(figs, old / "figures")
        os.replace(new, figs)
        atomic_write(out, lambda tmp: Path(tmp).write_text(text))
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(new, ignore_errors=True)
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_GROUP = ["kind", "domain", "sbf", "method", "options", "seed", "quick", "fidelity"]


def _select(df: pd.DataFrame, units) -> pd.DataFrame:
    """Rows of ``df`` that belong to ``units``."""
    if df.empty:
        return df
    want = pd.DataFrame([tuple(u.columns()[c] for c in _GROUP) for u in units],
                        columns=_GROUP).astype(df[_GROUP].dtypes.to_dict())
    return df.merge(want, on=_GROUP, how="inner")
