"""``qmanip report DIR``: figures, tables and a paragraph per spec, from the stored tables only."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..stats import t_interval
from . import plots
from .paper import RUNTIME_SECONDS
from .specs import PAPER_METHODS, SPECS, units_for
from .store import Store, StoreError

__all__ = ["write_report", "summary_table"]


def _per_seed(df: pd.DataFrame) -> pd.DataFrame:
    """One row per learn unit with its scalar metrics."""
    cols = ["domain", "sbf", "method", "variant", "seed", "steps_to_threshold", "censored", "pruned_fraction",
            "zero_shot", "source_steps", "budget", "sound"]
    last = df.sort_values("step").groupby(["domain", "sbf", "method", "variant", "seed"], sort=False).tail(1)
    out = df[df.step == 0][cols].merge(last[["domain", "sbf", "method", "variant", "seed", "score"]],
                                       on=["domain", "sbf", "method", "variant", "seed"])
    return out.rename(columns={"score": "final_score"})


def summary_table(df: pd.DataFrame) -> pd.DataFrame:
    """Steps to threshold (mean, 95% t interval), ratio to QL, censored, pruned and zero-shot
    per (domain, sbf, variant, method)."""
    seeds = _per_seed(df)
    rows = []
    for (d, sbf, v, m), g in seeds.groupby(["domain", "sbf", "variant", "method"], sort=True):
        lo, hi = t_interval(g.steps_to_threshold.to_numpy())
        rows.append({"domain": d, "sbf": sbf, "variant": v, "method": m, "seeds": len(g),
                     "steps": g.steps_to_threshold.mean(), "ci_low": lo, "ci_high": hi,
                     "censored": int(g.censored.sum()), "pruned_pct": 100 * g.pruned_fraction.mean(),
                     "zero_shot_pct": 100 * g.zero_shot.mean(), "final_score": g.final_score.mean(),
                     "budget": int(g.budget.iloc[0]), "source_steps": g.source_steps.mean()})
    t = pd.DataFrame(rows)
    if t.empty:
        return t
    ql = t[t.method == "ql"].set_index(["domain", "sbf", "variant"]).steps
    t["ratio_to_ql"] = [r.steps / ql.get((r.domain, r.sbf, r.variant), np.nan) if ql.get((r.domain, r.sbf, r.variant), 0)
                        else np.nan for r in t.itertuples()]
    return t


def _md_summary(t: pd.DataFrame) -> str:
    head = ("| domain | SBF | variant | method | seeds | steps to threshold (95% CI) | ratio to QL | censored "
            "| pruned % | zero-shot % |\n|---|---|---|---|---|---|---|---|---|---|\n")
    lines = []
    for r in t.itertuples():
        ratio = "" if np.isnan(r.ratio_to_ql) else f"{r.ratio_to_ql:.2f}"
        lines.append(f"| {r.domain} | {r.sbf} | {r.variant or '-'} | {r.method} | {r.seeds} | {r.steps:.0f} "
                     f"({r.ci_low:.0f}-{r.ci_high:.0f}) | {ratio} | {r.censored} | {r.pruned_pct:.1f} "
                     f"| {r.zero_shot_pct:.0f} |")
    return head + "\n".join(lines) + "\n"


def _learn_paragraph(t: pd.DataFrame, main: str = "mqm") -> str:
    """What the numbers show: zero-shot at SBF 1, steps against QL, pruning against SBF."""
    out = []
    for (d, v), g in t.groupby(["domain", "variant"], sort=False):
        name = d + (f" ({v})" if v else "")
        m = g[g.method == main].sort_values("sbf")
        q = g[g.method == "ql"].set_index("sbf")
        if m.empty:
            continue
        parts = []
        one = m[m.sbf == 1]
        if not one.empty:
            zs = one.zero_shot_pct.iloc[0]
            parts.append(f"M-Q-M is zero-shot at SBF 1 in {zs:.0f}% of seeds")
        cmp_ = []
        for r in m.itertuples():
            if r.sbf in q.index:
                cmp_.append(f"SBF {r.sbf}: {r.steps:.0f} vs {q.loc[r.sbf].steps:.0f}")
        if cmp_:
            parts.append("steps to threshold of M-Q-M vs QL " + ", ".join(cmp_))
        prn = ", ".join(f"{r.pruned_pct:.0f}%" for r in m.itertuples())
        parts.append(f"actions pruned by SBF ({', '.join(str(s) for s in m.sbf)}): {prn}")
        better = [r for r in m.itertuples() if r.sbf in q.index and r.steps < q.loc[r.sbf].steps]
        parts.append(f"M-Q-M needs fewer steps than QL in {len(better)} of {len(m)} settings")
        out.append(f"- **{name}**: " + "; ".join(parts) + ".")
    return "\n".join(out)


def _runtime(df: pd.DataFrame) -> tuple[str, str]:
    rows, notes = [], []
    for (d, v), g in df.groupby(["domain", "variant"], sort=True):
        sbfs = sorted(g.sbf.unique())
        med = [g[g.sbf == s].seconds.median() for s in sbfs]
        its = [g[g.sbf == s].iterations.median() for s in sbfs]
        paper = RUNTIME_SECONDS.get((d, v))
        rows.append(f"| {d}{' ' + v if v else ''} | " + " | ".join(f"{m * 1e3:.2f} ms ({i:.0f} sweeps, SBF {s})"
                                                                     for m, i, s in zip(med, its, sbfs))
                    + f" | {', '.join(f'{x:.2f}' for x in paper) if paper else '-'} |")
        notes.append(max(med))
    table = ("| domain | SBF min | SBF mid | SBF max | paper (s; min, mid, max) |\n|---|---|---|---|---|\n"
             + "\n".join(rows) + "\n")
    text = (f"Every bound computation (source value iterations, M-Q-M initialisation and sweeps) takes at most "
            f"{1e3 * max(notes):.1f} ms here; the paper reports 0.03 to 1.2 s for the same domains.")
    return table, text


def _interval_paragraph(t: pd.DataFrame) -> str:
    """At each domain's largest SBF: pruned fraction and steps of the interval methods vs M-Q-M."""
    head = ("| domain | SBF | method | pruned % | x M-Q-M's pruned | steps to threshold (95% CI) | censored "
            "| ratio to QL |\n|---|---|---|---|---|---|---|---|\n")
    lines, ratios = [], []
    for d, g in t.groupby("domain", sort=False):
        top = g[g.sbf == g.sbf.max()].set_index("method")
        if "mqm" not in top.index:
            continue
        base = top.loc["mqm"].pruned_pct
        for m in ("mqm", "imqm", "imqm-practice", "ql"):
            if m not in top.index:
                continue
            r = top.loc[m]
            x = r.pruned_pct / base if base > 0 else np.nan
            if m == "imqm":
                ratios.append((d, x))
            ratio = "" if np.isnan(r.ratio_to_ql) else f"{r.ratio_to_ql:.2f}"
            lines.append(f"| {d} | {int(g.sbf.max())} | {m} | {r.pruned_pct:.1f} | {x:.2f} | {r.steps:.0f} "
                         f"({r.ci_low:.0f}-{r.ci_high:.0f}) | {int(r.censored)} | {ratio} |")
    txt = head + "\n".join(lines) + "\n\n"
    if ratios:
        txt += ("At the largest SBF, interval M-Q-M with probabilities known to within 0.05 prunes "
                + ", ".join(f"{x:.1f}x" for _, x in ratios) + " as many actions as M-Q-M ("
                + ", ".join(d for d, _ in ratios) + "); its bounds are proven sound (they contain Q* whenever the "
                "true probabilities lie in the intervals, which they do by construction here). The count-based "
                "variant (sources' transition counts, Clopper-Pearson intervals holding jointly with probability "
                ">= 0.95) is sound with that probability and prunes less.\n")
    return txt


def _heatmap_section(name, df, figs) -> str:
    f = plots.heatmaps(df, figs / f"{name}.png")
    s = df.groupby(["method", "sbf"]).agg(pruned=("pruned_fraction", "mean"), zs=("zero_shot", "mean"))
    lines = [f"- {'Q-M' if m == 'qm' else 'M-Q-M'}, SBF {sbf}: {100 * r.pruned:.0f}% of actions pruned, "
             f"zero-shot in {100 * r.zs:.0f}% of seeds" for (m, sbf), r in s.iterrows()]
    return (f"![{name}](figures/{f.name})\n\nArrows show the kept actions of seed 0; colour the mean number kept "
            "per cell.\n\n" + "\n".join(lines) + "\n")


def _runtime_section(df) -> str:
    table, text = _runtime(df)
    return (table + "\n" + text + " Times are wall-clock medians of three runs after loading the compiled kernels, "
            "so they vary between runs; every other number in this report is exact and reproducible from the "
            "seeds.\n")


def _noise_section(spec, sub, t, figs) -> str:
    f = plots.noise_bars(sub, figs / "noise_pruned.png")
    panels = sorted({(d, v) for d, v in zip(sub.domain, sub.variant)}, key=lambda x: float(x[1].split("=")[1]))
    g = plots.convergence_grid(sub, figs / "noise_curves.png", spec.title, panels=panels)
    pr = t[t.method.isin(["mqm", "qm"])].pivot_table(index="variant", columns="method", values="pruned_pct")
    widths = sorted(pr.index, key=lambda x: float(x.split("=")[1]))
    text = "Actions pruned by noise half-width: " + "; ".join(
        f"{v.split('=')[1]}: " + ", ".join(f"{m} {pr.loc[v, m]:.0f}%" for m in pr.columns) for v in widths) + ".\n"
    return f"![noise pruned](figures/{f.name})\n\n![noise curves](figures/{g.name})\n\n{text}\n{_learn_paragraph(t)}\n"


def _practice_paragraph(t) -> str:
    pp = t[t.method == "mqm-practice"]
    ref = t.set_index(["domain", "sbf", "variant", "method"])
    out = ("M-Q-M in practice against exact M-Q-M and QL (steps to threshold; censored seeds; pruned): " + "; ".join(
        f"{r.domain} SBF {r.sbf}: {r.steps:.0f} vs {ref.loc[(r.domain, r.sbf, r.variant, 'mqm')].steps:.0f}"
        f" vs {ref.loc[(r.domain, r.sbf, r.variant, 'ql')].steps:.0f} ({r.censored} censored, "
        f"{r.pruned_pct:.0f}% pruned vs {ref.loc[(r.domain, r.sbf, r.variant, 'mqm')].pruned_pct:.0f}%)"
        for r in pp.itertuples()) + ".\n")
    return out + "\nPractice mode used " + ", ".join(
        f"{r.source_steps:.0f} source steps on {r.domain} SBF {r.sbf} (target budget {r.budget})"
        for r in pp.itertuples()) + "; its bounds are estimates, not proven sound.\n"


def _learn_section(name, spec, sub, figs) -> str:
    t = summary_table(sub)
    if name == "summary":
        return _md_summary(t[t.method.isin(PAPER_METHODS)])
    if name == "intervals":
        f = plots.sbf_lines(_per_seed(sub), figs / f"{name}.png", spec.title)
        return f"![{name}](figures/{f.name})\n\n" + _interval_paragraph(t)
    if name == "noise":
        return _noise_section(spec, sub, t, figs)
    f = plots.convergence_grid(sub, figs / f"{name}.png", spec.title)
    out = f"![{name}](figures/{f.name})\n\n{_learn_paragraph(t)}\n"
    if name == "practice":
        out += "\n" + _practice_paragraph(t)
    if name == "ours":
        out += "\n" + _md_summary(t)
    return out


def _section(name: str, tables: dict, figs: Path, seeds: int, quick: bool) -> str:
    """One spec's part of the report, from the stored tables only."""
    spec = SPECS[name]
    kind = {"heatmaps": "bounds"}.get(spec.figure, "runtime" if name == "runtime" else "learn")
    df = _select(tables[kind], spec.units(seeds, quick)) if kind != "runtime" else tables["runtime"]
    body = "No stored units.\n"
    if not df.empty:
        if kind == "bounds":
            body = _heatmap_section(name, df, figs)
        elif kind == "runtime":
            body = _runtime_section(df)
        else:
            body = _learn_section(name, spec, df, figs)
    return f"## {name}: {spec.title}\n\n{body}"


def _stored_specs(man: dict, seeds: int, quick: bool) -> list[str]:
    """The specs of every recorded run with this store's seeds and quick setting."""
    specs = []
    for run in man.get("runs", []):
        if bool(run.get("quick")) == quick and int(run.get("seeds", 0)) == seeds:
            specs += [s for s in run.get("specs", []) if s in SPECS and s not in specs]
    return specs


def _header(man: dict, cfg: dict, seeds: int, quick: bool) -> str:
    v = man["versions"]
    return ("# qmanip reproduction report\n\n"
            f"{'Quick run' if quick else 'Full run'}: {seeds} seeds; qmanip {v.get('qmanip')}, git commit "
            f"`{man.get('git_commit')}`, numpy {v.get('numpy')}, numba {v.get('numba')}. Last run: "
            f"{cfg.get('units')} units, {cfg.get('computed')} computed, {cfg.get('skipped')} already stored, "
            f"{cfg.get('seconds', 0):.1f} s on {cfg.get('workers')} {cfg.get('backend')} workers.\n\n"
            "Curves show the normalised return `(V - V_rand) / (V_opt - V_rand)` of the greedy policy (exact "
            "evaluation), mean and 95% Student-t band over seeds; steps to threshold is the first evaluation from "
            "which it stays >= 0.99 (the budget, counted as censored, if never).\n")


def write_report(root: str | Path) -> Path:
    """Write ``root/REPORT.md`` and ``root/figures/*.png`` from the store at ``root``."""
    store = Store(root)
    man = store.manifest()
    if not man:
        raise StoreError(f"{Path(root) / 'manifest.json'}: missing; run 'qmanip reproduce --out {root}' first")
    cfg = man.get("config", {})
    seeds, quick = int(cfg.get("seeds", 30)), bool(cfg.get("quick", False))
    specs = _stored_specs(man, seeds, quick)
    figs = Path(root) / "figures"
    figs.mkdir(parents=True, exist_ok=True)
    for old in figs.glob("*.png"):
        old.unlink()
    keys = {u.key for u in units_for(specs, seeds, quick)} & store.done()
    tables = {kind: store.read(kind, keys) for kind in ("learn", "bounds", "runtime")}
    md = [_header(man, cfg, seeds, quick)] + [_section(name, tables, figs, seeds, quick) for name in specs]
    out = Path(root) / "REPORT.md"
    out.write_text("\n".join(md))
    return out


_GROUP = ["kind", "domain", "sbf", "method", "variant", "seed", "quick"]


def _select(df: pd.DataFrame, units) -> pd.DataFrame:
    """Rows of ``df`` that belong to ``units``."""
    if df.empty:
        return df
    want = pd.DataFrame([(u.kind, u.domain, u.sbf, u.method, u.variant, u.seed, u.quick) for u in units],
                        columns=_GROUP).astype(df[_GROUP].dtypes.to_dict())
    return df.merge(want, on=_GROUP, how="inner")
