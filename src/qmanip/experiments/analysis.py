"""Metrics of stored learn units, computed from their raw curves (nothing is rerun).

The store keeps every learn unit's whole curve (``returns``, one value per evaluation), so a
new metric or threshold is a new function here, not a new run.

- :func:`settings`: one row per ``(fidelity, domain, sbf, options, method)``: seeds, the median
  steps to threshold with a bootstrap 95% interval (censored seeds are "not reached", ``inf``,
  never the budget), censored seeds, pruned fraction (mean), zero-shot
  shares (proven, and met without proof), final score, the median's ratio to QL's, and the
  area-deficit ratio to QL's (:func:`qmanip.learning.metrics.deficit_ratio`).
- :func:`area_ratio_ci`: the bootstrap interval of one setting's area-deficit ratio.
- :func:`kept_summary`, :func:`pruned_by_option`, :func:`interval_table`, :func:`runtime_table`,
  :func:`shift_table`, :func:`pays_up_to` and :func:`learn_overview`: the numbers of the report's
  other parts (:mod:`qmanip.experiments.report` only formats them).
- :func:`run_scores` and :func:`across_tasks`: every run's sample efficiency (its mean normalised
  score over the whole budget) and the across-task statistics of Agarwal et al. (2021): IQM,
  performance profile and probability of improvement, each with a stratified bootstrap interval.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import pandas as pd

from qmanip.experiments.grid import UnitOptions
from qmanip.fidelity.labels import baseline_fidelity
from qmanip.learning.metrics import deficit_ratio, deficit_ratio_ci
from qmanip.learning.stats import median_ci

__all__ = ["SETTING", "settings", "curves_of", "area_ratio_ci", "with_ratios", "run_scores", "across_tasks", "TAUS",
           "kept_summary", "pruned_by_option", "interval_table", "runtime_table", "shift_table", "pays_up_to",
           "learn_overview", "with_area_ci"]

#: Thresholds of the performance profile: this many, from the runs' informative low end to 1.
TAUS = 41

SETTING = ["fidelity", "domain", "sbf", "options", "method"]


def curves_of(g: pd.DataFrame) -> np.ndarray:
    """The ``(seeds, E)`` returns of one setting's rows."""
    return np.stack(g["returns"].to_list())


def settings(df: pd.DataFrame) -> pd.DataFrame:
    """One row per setting (module docstring); ``df`` holds learn unit rows."""
    rows = []
    for key, g in df.groupby(SETTING, sort=True):
        med, lo, hi = median_ci(g.steps_to_threshold.to_numpy(), g.censored.to_numpy())
        rows.append({**dict(zip(SETTING, key)), "seeds": len(g), "median_steps": med, "steps_lo": lo, "steps_hi": hi,
                     "censored": int(g.censored.sum()), "pruned_pct": 100 * float(g.pruned_fraction.mean()),
                     "zero_shot_pct": 100 * g.zero_shot.mean(),
                     "unproven_pct": 100 * g.zero_shot_unproven.mean(), "consistent": bool(g.consistent.all()),
                     "final_score": g.final_score.mean(), "budget": int(g.budget.iloc[0]),
                     "eval_every": int(g.eval_every.iloc[0]), "source_steps": g.source_steps.mean(),
                     "v_rand": g.v_rand.mean()})
    return with_ratios(pd.DataFrame(rows), df)


def with_ratios(t: pd.DataFrame, df: pd.DataFrame) -> pd.DataFrame:
    """Add ``ratio_to_ql`` (of the medians) and ``area_ratio`` (area deficit against QL's, from
    the mean curves) to a :func:`settings` table."""
    if t.empty:
        return t
    base = SETTING[:-1]
    curves = {k: curves_of(g) for k, g in df.groupby(SETTING, sort=False)}
    ql = t[t.method == "ql"].set_index(base)
    ratios, areas = [], []
    for r in t.itertuples():
        k = tuple(getattr(r, c) for c in base)
        if k not in ql.index:  # a departure that leaves QL alone: the paper's QL is the baseline
            k = (baseline_fidelity(r.fidelity),) + k[1:]
        if k not in ql.index:
            ratios.append(np.nan)
            areas.append(np.nan)
            continue
        b = ql.loc[k]
        ratios.append(r.median_steps / b.median_steps if np.isfinite(r.median_steps) and np.isfinite(b.median_steps)
                      and b.median_steps > 0 else np.nan)
        floor = 0.5 * (r.v_rand + b.v_rand)
        own = tuple(getattr(r, c) for c in SETTING)
        areas.append(deficit_ratio(curves[own], curves[k + ("ql",)], floor, r.eval_every)[2])
    t = t.copy()
    t["ratio_to_ql"] = ratios
    t["area_ratio"] = areas
    return t


def area_ratio_ci(df: pd.DataFrame, fidelity: str, domain: str, sbf: int, options: str, method: str) -> tuple[float, float]:
    """Bootstrap 95% interval of one setting's area-deficit ratio to QL (``nan`` if undefined),
    paired when the two share their seeds: the interval ``qmanip learn`` gives for the same curves."""
    return _ci(_Frame(df), fidelity, domain, int(sbf), options, method)


class _Frame:
    """A DataFrame hashed by identity, so that :func:`_ci` can cache per table."""

    def __init__(self, df):
        self.df = df

    def __hash__(self):
        return id(self.df)

    def __eq__(self, other):
        return self.df is other.df


@lru_cache(maxsize=4096)
def _ci(frame, fidelity, domain, sbf, options, method):
    df = frame.df
    sel = (df.fidelity == fidelity) & (df.domain == domain) & (df.sbf == sbf) & (df.options == options)
    a, b = df[sel & (df.method == method)], df[sel & (df.method == "ql")]
    if b.empty:
        base = (df.fidelity == baseline_fidelity(fidelity)) & (df.domain == domain) & (df.sbf == sbf) & \
            (df.options == options)
        b = df[base & (df.method == "ql")]
    if a.empty or b.empty:
        return float("nan"), float("nan")
    a, b = a.sort_values("seed"), b.sort_values("seed")
    floor = 0.5 * (a.v_rand.mean() + b.v_rand.mean())
    paired = a.seed.tolist() == b.seed.tolist()
    return deficit_ratio_ci(curves_of(a), curves_of(b), floor, int(a.eval_every.iloc[0]), paired=paired)


def run_scores(df: pd.DataFrame) -> pd.DataFrame:
    """One row per learn unit: its setting, seed and ``score``, the mean normalised score over every
    evaluation of its curve (the area under the learning curve over the budget: 1 is optimal from the
    first step, 0 the random policy throughout)."""
    from qmanip.learning.metrics import normalised_score

    if df.empty:
        return pd.DataFrame(columns=SETTING + ["seed", "score"])
    ret = df["returns"].to_list()
    score = [float(normalised_score(np.asarray(r)[None], np.array([o]), np.array([z])).mean())
             for r, o, z in zip(ret, df.v_opt, df.v_rand)]
    out = df[SETTING + ["seed"]].copy()
    out["score"] = score
    return out.reset_index(drop=True)


def across_tasks(scores: pd.DataFrame, main: str = "mqm", taus: np.ndarray | None = None) -> dict:
    """The across-task summary of one fidelity's :func:`run_scores` (tasks = (domain, SBF, options)
    settings that every method ran): per method ``iqm`` ``(value, low, high)`` and ``profile``
    ``(value, low, high)`` over ``taus`` (default :data:`TAUS` thresholds from the runs' 2nd
    percentile, rounded down to 0.05 and at least 0, to 1), and ``improvement[m]``: P(``main`` > m)
    with its interval."""
    from qmanip.learning import stats

    if taus is None:
        low = np.floor(float(np.quantile(scores.score, 0.02)) * 20) / 20 if len(scores) else 0.0
        taus = np.linspace(min(max(low, 0.0), 0.95), 1.0, TAUS)
    keys = ["domain", "sbf", "options"]
    methods = sorted(set(scores.method))
    common = set.intersection(*(set(map(tuple, scores[scores.method == m][keys].drop_duplicates().to_numpy()))
                                for m in methods)) if methods else set()
    tasks = sorted(common)

    def of(m):
        g = scores[scores.method == m]
        return [g[(g.domain == d) & (g.sbf == b) & (g.options == o)].sort_values("seed").score.to_numpy()
                for d, b, o in tasks]
    by = {m: of(m) for m in methods}
    out = {"tasks": tasks, "taus": taus, "iqm": {}, "profile": {}, "improvement": {}}
    for m in methods:
        out["iqm"][m] = tuple(float(x) for x in stats.iqm_ci(by[m]))
        out["profile"][m] = stats.profile_ci(taus, by[m], resamples=300)
    if main in by:
        for m in methods:
            if m != main:
                out["improvement"][m] = tuple(float(x) for x in stats.improvement_ci(by[main], by[m]))
    return out


def _option_value(label: str, name: str) -> float:
    return getattr(UnitOptions.parse(label), name)


def kept_summary(bounds_rows: pd.DataFrame) -> pd.DataFrame:
    """Per ``(method, sbf)`` of ``bounds`` unit rows: ``pruned`` (mean pruned fraction) and
    ``zero_shot`` (share of seeds whose bounds meet)."""
    return bounds_rows.groupby(["method", "sbf"]).agg(pruned=("pruned_fraction", "mean"), zero_shot=("zero_shot", "mean"))


def pruned_by_option(t: pd.DataFrame, methods, option: str = "noise") -> pd.DataFrame:
    """The ``pruned_pct`` of a :func:`settings` table's ``methods``, one row per options label
    (ordered by its ``option`` value), one column per method."""
    pr = t[t.method.isin(list(methods))].pivot_table(index="options", columns="method", values="pruned_pct")
    return pr.loc[sorted(pr.index, key=lambda v: _option_value(v, option))]


def interval_table(t: pd.DataFrame, methods=("mqm", "imqm", "imqm-practice", "ql")) -> pd.DataFrame:
    """At each domain's largest SBF, the :func:`settings` rows of ``methods`` with
    ``pruned_vs_mqm``, the pruned share over M-Q-M's (``nan`` where M-Q-M prunes nothing);
    domains without M-Q-M are left out."""
    out = []
    for d, g in t.groupby("domain", sort=False):
        top = g[g.sbf == g.sbf.max()].set_index("method")
        if "mqm" not in top.index:
            continue
        base = top.loc["mqm"].pruned_pct
        for m in methods:
            if m in top.index:
                r = top.loc[m]
                out.append({**r.to_dict(), "method": m, "pruned_vs_mqm": r.pruned_pct / base if base > 0 else np.nan})
    return pd.DataFrame(out)


def runtime_table(runtime_rows: pd.DataFrame) -> pd.DataFrame:
    """Per ``(domain, options, sbf)`` of ``runtime`` unit rows: the median ``seconds`` and sweeps
    (``iterations``) over seeds."""
    return (runtime_rows.groupby(["domain", "options", "sbf"], sort=True)
            .agg(seconds=("seconds", "median"), iterations=("iterations", "median")).reset_index())


def shift_table(shift_rows: pd.DataFrame) -> pd.DataFrame:
    """Per ``(domain, sbf, shift)`` of ``shift`` unit rows (means over seeds): the allowed and
    measured shift, pruned fractions of shifted M-Q-M (the support sweep; ``ball_pruned``, the
    L1-ball sweep with the measured shift; ``stated_ball_pruned``, the L1-ball sweep for every
    target within the shift), the oracle and Q-M, ``tightness`` (the proven widening over the true change
    of the variants), ``gap_ratio`` (mean gap over the oracle's), and how many seeds' bounds
    contained Q* (``contains``, ``ball_contains``, of ``seeds``)."""
    out = []
    for (d, sbf), g in shift_rows.groupby(["domain", "sbf"], sort=False):
        for e, h in sorted(g.groupby("options"), key=lambda kv: _option_value(kv[0], "shift")):
            true = h.variant_change_max.mean()
            oracle_gap = h.oracle_gap_mean.mean()
            out.append({"domain": d, "sbf": sbf, "options": e, "shift": _option_value(e, "shift"),
                        "shift_max": h.shift_max.mean(), "pruned": h.pruned_fraction.mean(),
                        "oracle_pruned": h.oracle_pruned_fraction.mean(), "qm_pruned": h.qm_pruned_fraction.mean(),
                        "tightness": h.widening_max.mean() / true if true > 0 else np.nan,
                        "gap_ratio": h.gap_mean.mean() / oracle_gap if oracle_gap > 0 else np.nan,
                        "contains": int(h.contains_q_star.sum()), "seeds": len(h),
                        # the L1-ball sweeps (stores written before them have no such columns)
                        "ball_pruned": _mean(h, "ball_pruned_fraction"),
                        "stated_ball_pruned": _mean(h, "stated_ball_pruned_fraction"),
                        "ball_contains": int(h["ball_contains_q_star"].sum()) if "ball_contains_q_star" in h else -1})
    return pd.DataFrame(out)


def with_area_ci(t: pd.DataFrame, df: pd.DataFrame, method: str = "mqm") -> pd.DataFrame:
    """``method``'s rows of a :func:`settings` table with ``area_lo``, ``area_hi``: the bootstrap 95%
    interval of each one's area ratio to QL (:func:`area_ratio_ci`, from the learn rows ``df``)."""
    rows = t[t.method == method].copy()
    cis = [area_ratio_ci(df, r.fidelity, r.domain, r.sbf, r.options, method) for r in rows.itertuples()]
    rows["area_lo"] = [c[0] for c in cis]
    rows["area_hi"] = [c[1] for c in cis]
    return rows


def _mean(rows: pd.DataFrame, column: str) -> float:
    return float(rows[column].mean()) if column in rows else float("nan")


def pays_up_to(rows: pd.DataFrame, better) -> float | None:
    """The largest shift up to which ``better(rows of one shift)`` holds at that shift and every
    smaller one (rows with ``shift=EPS`` options), or None when it fails at the smallest."""
    last = None
    for e, g in sorted(rows.groupby("options"), key=lambda kv: _option_value(kv[0], "shift")):
        if not better(g):
            break
        last = _option_value(e, "shift")
    return last


def learn_overview(t: pd.DataFrame, main: str = "mqm") -> list[dict]:
    """Per ``(domain, options)`` of a :func:`settings` table where ``main`` ran: its rows by SBF
    (``rows``), QL's by SBF (``ql``), ``better`` (how many of its settings have an area ratio
    below 1) and ``consistent`` (whether the bounds read the problem the learner met)."""
    out = []
    for (d, v), g in t.groupby(["domain", "options"], sort=False):
        m = g[g.method == main].sort_values("sbf")
        if m.empty:
            continue
        q = g[g.method == "ql"].set_index("sbf")
        better = sum(1 for r in m.itertuples() if r.sbf in q.index and np.isfinite(r.area_ratio) and r.area_ratio < 1)
        out.append({"domain": d, "options": v, "rows": m, "ql": q, "better": better,
                    "consistent": bool(m.consistent.all())})
    return out
