"""Compute one group of units (same kind, domain, SBF, method, options and fidelity; many seeds).

Every function returns ``[(unit, DataFrame), ...]``: one table per unit. A unit's numbers
depend only on the unit (its seed included), never on the group it ran in.

A ``learn`` unit is one row: its metrics, and its whole learning curve as the list column
``returns`` (one entry per evaluation, every ``eval_every`` steps from step 0), so that any
metric can be computed later from the stored curve (:func:`curves` makes it tidy).
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import pandas as pd

from qmanip import domains
from qmanip.bounds.front import compute_bounds
from qmanip.bounds.pruning import prune
from qmanip.errors import ApproximateBoundsWarning
from qmanip.experiments.grid import Unit
from qmanip.fidelity.labels import fidelity
from qmanip.learning import learn

__all__ = ["run_group", "curves"]


def _meta(u: Unit) -> dict:
    return u.columns()


def _published(u: Unit, published):
    """The clone of the authors' repository a ``published`` unit reads (None for the others)."""
    if u.fidelity != "published":
        return None
    if published is None:
        raise ValueError(f"{u.key}: a 'published' unit reads the authors' stored MDPs; give published= (--published)")
    return published


def _learn(units: list[Unit], published=None):
    u0 = units[0]
    r = learn(u0.domain, u0.method, seeds=[u.seed for u in units], sbf=u0.sbf, fidelity=fidelity(u0.fidelity),
              domain_options=u0.options.domain_overrides(u0.domain), published=_published(u0, published),
              target_shift=u0.options.target_shift)
    out = []
    for i, u in enumerate(units):
        row = {**_meta(u), "steps_to_threshold": int(r.steps_to_threshold[i]), "censored": bool(r.censored[i]),
               "pruned_fraction": float(r.pruned_fraction[i]), "zero_shot": bool(r.zero_shot[i]),
               "zero_shot_unproven": bool(r.zero_shot_unproven[i]), "sound": bool(r.sound[i]),
               "consistent": r.consistent, "source_steps": int(r.source_steps[i]), "v_opt": float(r.v_opt[i]),
               "v_rand": float(r.v_rand[i]), "budget": int(r.hyper.steps), "eval_every": int(r.hyper.eval_every),
               "final_score": float(r.score[i, -1]), "returns": [r.returns[i]]}
        out.append((u, pd.DataFrame({k: (v if k == "returns" else [v]) for k, v in row.items()})))
    return out


def curves(df: pd.DataFrame) -> pd.DataFrame:
    """The tidy curve table of learn rows: one row per unit and evaluation, with ``step``,
    ``return`` and ``score`` (``(return - v_rand) / (v_opt - v_rand)``)."""
    from qmanip.learning.metrics import normalised_score

    if df.empty:
        return pd.DataFrame()
    n = df["returns"].map(len).to_numpy()
    keys = [c for c in df.columns if c != "returns"]
    out = df.loc[df.index.repeat(n), keys].reset_index(drop=True)
    out["step"] = np.concatenate([np.arange(k) for k in n]) * out["eval_every"].to_numpy()
    ret = np.concatenate(df["returns"].to_list())
    out["return"] = ret
    out["score"] = normalised_score(ret[:, None], out["v_opt"].to_numpy(), out["v_rand"].to_numpy())[:, 0]
    return out


def _problem(u: Unit, published=None):
    options = u.options.domain_overrides(u.domain)
    root = _published(u, published)
    if root is not None:
        return domains.published(root, u.domain, u.seed, u.sbf, **options).problem
    return domains.make(u.domain, sbf=u.sbf, seed=u.seed, fidelity=fidelity(u.fidelity).domain, **options)


def _bounds(units: list[Unit], published=None):
    out = []
    for u in units:
        p = _problem(u, published)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ApproximateBoundsWarning)
            b = compute_bounds(p, u.method)
        pr = prune(p, b)
        lay = domains.layout(u.domain)
        rows, cols = np.divmod(np.arange(p.S), lay.cols)
        bits = (pr.keep * (1 << np.arange(p.A))).sum(axis=1)
        out.append((u, pd.DataFrame({
            **{k: [v] * p.S for k, v in _meta(u).items()},
            "state": np.arange(p.S), "row": rows, "col": cols, "kept": pr.keep.sum(axis=1), "kept_bits": bits,
            "terminal": p.terminal, "pruned_fraction": np.full(p.S, pr.pruned_fraction),
            "zero_shot": np.full(p.S, pr.zero_shot), "iterations": np.full(p.S, b.iterations),
        })))
    return out


def _runtime(units: list[Unit], published=None, repeats: int = 3):
    out = []
    for u in units:
        p = _problem(u, published)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ApproximateBoundsWarning)
            compute_bounds(p, u.method)  # load the compiled kernels
            times, b = [], None
            for _ in range(repeats):
                t = time.perf_counter()
                b = compute_bounds(p, u.method)
                times.append(time.perf_counter() - t)
        out.append((u, pd.DataFrame({**{k: [v] for k, v in _meta(u).items()}, "seconds": [float(np.median(times))],
                                     "iterations": [b.iterations], "sound": [b.sound]})))
    return out


def _shift(units: list[Unit], published=None):
    """Per unit (``shift=EPS``): the seed's SBF model as the sources' and its shifted target
    (:func:`qmanip.learning.train.shifted_target`); the measured shift, the kept sets of shifted
    M-Q-M (the support sweep; the L1-ball sweep around the sources' rows with the measured shift;
    the L1-ball sweep that holds for every target within EPS of the sources' model), Q-M and M-Q-M with the sources solved in
    the target itself (the oracle), the widening against the true change of the sources'
    Q-variants, and whether the bounds contain Q*."""
    from qmanip.bounds.front import mqm_bounds, qm_bounds
    from qmanip.bounds.shift import dynamics_shift, variant_widening
    from qmanip.learning.train import shifted_target
    from qmanip.solve.solvers import source_variants, value_iteration

    out = []
    for u in units:
        src = _problem(u, published)
        tgt = shifted_target(src, u.options.target_shift, u.seed)
        eps = dynamics_shift(src, tgt)
        live = ~tgt.terminal
        b = mqm_bounds(tgt, source_problem=src, stop="tolerance")
        ball = mqm_bounds(tgt, source_problem=src, stop="tolerance", sweep="ball")
        stated = mqm_bounds(src, shift=u.options.target_shift, stop="tolerance", sweep="ball")
        pr, q, oracle = prune(tgt, b), prune(tgt, qm_bounds(tgt)), mqm_bounds(tgt, stop="tolerance")
        v_s, v_t = source_variants(src), source_variants(tgt)
        d_star, d_mu = variant_widening(tgt, v_s, eps, src)
        true = np.maximum(np.abs(v_t.q_star - v_s.q_star), np.abs(v_t.q_mu - v_s.q_mu))[:, live]
        star = value_iteration(tgt)
        def contain(x):
            return bool((x.ub[live] >= star.q[live] - star.error).all() and (x.lb[live] <= star.q[live] + star.error).all())
        out.append((u, pd.DataFrame({**{k: [v] for k, v in _meta(u).items()},
                                     "shift_max": [float(eps[live].max(initial=0.0))],
                                     "shift_mean": [float(eps[live].mean()) if live.any() else 0.0],
                                     "pruned_fraction": [pr.pruned_fraction], "qm_pruned_fraction": [q.pruned_fraction],
                                     "oracle_pruned_fraction": [prune(tgt, oracle).pruned_fraction],
                                     "zero_shot": [pr.zero_shot], "shift_margin": [b.shift_margin],
                                     "widening_max": [float(np.maximum(d_star, d_mu)[:, live].max(initial=0.0))],
                                     "variant_change_max": [float(true.max(initial=0.0))],
                                     "gap_mean": [float(b.gap[live].mean())],
                                     "oracle_gap_mean": [float(oracle.gap[live].mean())],
                                     "contains_q_star": [contain(b)],
                                     "ball_pruned_fraction": [prune(tgt, ball).pruned_fraction],
                                     "stated_ball_pruned_fraction": [prune(src, stated).pruned_fraction],
                                     "ball_contains_q_star": [contain(ball) and contain(stated)]})))
    return out


#: The work counts a ``ccs`` unit stores (:attr:`qmanip.bounds.ccs.CCS.work`).
CCS_WORK = ("solves", "evaluations", "sweeps", "corners", "skipped_by_bound", "zero_shot")


def _ccs(units: list[Unit], published=None):
    from qmanip.bounds.ccs import ccs
    from qmanip.experiments.specs import MO_GAMMA, MO_MAX_CORNERS
    from qmanip.model.mo_gymnasium import from_mo_gymnasium

    out = []
    for u in units:
        p = from_mo_gymnasium(u.domain, gamma=MO_GAMMA.get(u.domain, 0.99))
        if u.method == "morl-ols":   # morl-baselines' OLS, each weight solved exactly (the morl extra)
            from qmanip.experiments.morl import morl_ols

            morl_ols(p, max_corners=2)
            r = morl_ols(p, max_corners=MO_MAX_CORNERS)
            vectors, complete, work = r["vectors"], r["complete"], r["work"]
        else:
            ccs(p, method=u.method, max_corners=2)   # the kernels loaded before the clock starts
            c = ccs(p, method=u.method, max_corners=MO_MAX_CORNERS)
            vectors, complete, work = c.vectors, c.complete, c.work
        row = {**_meta(u), "gamma": p.gamma, "states": p.S, "objectives": p.n_sources, "vectors": len(vectors),
               "complete": complete, **{k: int(work[k]) for k in CCS_WORK}, "seconds": float(work["seconds"])}
        out.append((u, pd.DataFrame({k: [v] for k, v in row.items()})))
    return out


def preference_draws(d: int, seed: int, solved: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """A ``prefs`` unit's new preference ``(d,)`` and the ``solved`` preferences ``(m, d)`` it
    starts from, uniform on the simplex (Dirichlet(1)), drawn from the seed alone (paired across
    methods)."""
    w = np.random.default_rng(np.random.SeedSequence([int(seed), 7])).dirichlet(np.ones(d))
    ws = np.random.default_rng(np.random.SeedSequence([int(seed), 8])).dirichlet(np.ones(d), size=solved)
    return w, ws


#: The learners of a ``prefs`` unit (:func:`_prefs`).
PREFS_LEARNERS = ("ql", "mqm", "mqm-solved", "moql-gpi")


def _prefs(units: list[Unit], published=None):
    """Learning a new preference (drawn per seed, :func:`preference_draws`) of an MO-Gymnasium
    environment: ``ql`` (scalarised Q-learning), ``mqm`` (M-Q-M-pruned from the objectives),
    ``mqm-solved`` (M-Q-M-pruned from the objectives and the solved preferences) and ``moql-gpi``
    (morl-baselines' MO Q-learning with GPI over the solved preferences' policies,
    :func:`qmanip.experiments.morl.moql_gpi_learn`). Rows as a ``learn`` unit's, plus the
    preferences."""
    from qmanip.bounds.preferences import solve_preferences
    from qmanip.experiments.specs import MO_GAMMA, PREFS_HYPER
    from qmanip.learning.metrics import THRESHOLD, normalised_score, steps_to_threshold
    from qmanip.model.mo_gymnasium import from_mo_gymnasium

    u0 = units[0]
    if u0.method not in PREFS_LEARNERS:
        raise ValueError(f"method: a prefs unit's learner is one of {', '.join(PREFS_LEARNERS)}, got {u0.method!r}")
    base = from_mo_gymnasium(u0.domain, gamma=MO_GAMMA.get(u0.domain, 0.99))
    steps, every = PREFS_HYPER["steps"], PREFS_HYPER["eval_every"]
    out = []
    for u in units:
        w, ws = preference_draws(base.n_sources, u.seed)
        p = base.with_weights(w)
        row = {**_meta(u), "weights": [w.tolist()], "solved_weights": [ws.tolist()]}
        if u.method == "moql-gpi":
            from qmanip.experiments.morl import moql_gpi_learn

            r = moql_gpi_learn(p, solve_preferences(p, ws), seed=u.seed, steps=steps, eval_every=every)
            ret = r["returns"]
            v_opt, v_rand = r["v_opt"], r["v_rand"]
            extra = {"pruned_fraction": 0.0, "zero_shot": False, "sound": True}
        else:
            kw = {"solved": ws} if u.method == "mqm-solved" else {}
            r = learn(p, "mqm" if u.method == "mqm-solved" else u.method, seeds=[u.seed], steps=steps,
                      eval_every=every, **kw)
            ret, v_opt, v_rand = r.returns[0], float(r.v_opt[0]), float(r.v_rand[0])
            extra = {"pruned_fraction": float(r.pruned_fraction[0]), "zero_shot": bool(r.zero_shot[0]),
                     "sound": bool(r.sound[0])}
        score = normalised_score(np.asarray(ret)[None], np.array([v_opt]), np.array([v_rand]))
        stt, cens = steps_to_threshold(score, np.arange(score.shape[1]) * every, steps, THRESHOLD)
        row.update({"steps_to_threshold": int(stt[0]), "censored": bool(cens[0]), **extra, "v_opt": v_opt,
                    "v_rand": v_rand, "budget": steps, "eval_every": every, "final_score": float(score[0, -1]),
                    "returns": [np.asarray(ret, dtype=np.float64)]})
        out.append((u, pd.DataFrame({k: (v if isinstance(v, list) else [v]) for k, v in row.items()})))
    return out


_KINDS = {"learn": _learn, "bounds": _bounds, "runtime": _runtime, "shift": _shift, "ccs": _ccs, "prefs": _prefs}


def run_group(units: list[Unit], published=None):
    """Compute a group of units (all with the same :attr:`Unit.group`); ``published``: the clone of
    the authors' repository that units of fidelity ``published`` read."""
    if len({u.group for u in units}) != 1:
        raise ValueError("units: a group must share kind, domain, sbf, method, options and fidelity")
    return _KINDS[units[0].kind](list(units), published)
