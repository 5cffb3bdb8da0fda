"""A method against a baseline on the same seeds: steps to threshold and area deficit."""

from __future__ import annotations

import numpy as np

from qmanip.learning.metrics import deficit_ratio, deficit_ratio_ci
from qmanip.learning.train import LearnResult

__all__ = ["compare"]


def compare(res: LearnResult, base: LearnResult) -> dict:
    """Summary of ``res`` against ``base`` (JSON-ready; ``None`` where undefined).

    Steps to threshold: the median over seeds with a bootstrap 95% interval, censored seeds
    counted as "not reached" (``None``), never as the budget. Area deficit (steps lost to the
    better plateau of the two mean curves, :func:`~qmanip.learning.metrics.area_deficit`) and its
    ratio to the baseline's, with a bootstrap 95% interval over seeds, paired when the two ran on
    the same seeds.
    """
    fin = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
    med, lo, hi = res.steps_summary()
    bmed, blo, bhi = base.steps_summary()
    floor = float(np.concatenate([res.v_rand, base.v_rand]).mean())
    every = int(res.hyper.eval_every)
    d, db, ratio = deficit_ratio(res.returns, base.returns, floor, every)
    rlo, rhi = deficit_ratio_ci(res.returns, base.returns, floor, every, paired=_same_seeds(res, base))
    return {
        "domain": res.domain, "sbf": res.sbf, "seeds": int(len(res.seeds)), "method": res.method,
        "baseline": base.method, "fidelity": res.fidelity, "protocol": res.protocol,
        "steps_to_threshold": fin(med), "steps_to_threshold_ci": [fin(lo), fin(hi)],
        "baseline_steps_to_threshold": fin(bmed), "baseline_steps_to_threshold_ci": [fin(blo), fin(bhi)],
        "ratio": fin(med / bmed) if np.isfinite(med) and np.isfinite(bmed) and bmed > 0 else None,
        "censored": int(res.censored.sum()), "baseline_censored": int(base.censored.sum()),
        "area_deficit": d, "baseline_area_deficit": db, "area_ratio": fin(ratio), "area_ratio_ci": [fin(rlo), fin(rhi)],
        "pruned_fraction": float(res.pruned_fraction.mean()), "zero_shot": float(res.zero_shot.mean()),
        "zero_shot_unproven": float(res.zero_shot_unproven.mean()), "bounds_match_learner": bool(res.consistent),
        "final_score": float(res.score[:, -1].mean()), "budget": int(res.hyper.steps),
        "source_steps": int(res.source_steps.mean()), "seconds": res.seconds + (0 if base is res else base.seconds),
        "mdps": res.note or "built by qmanip",
    }


def _same_seeds(a: LearnResult, b: LearnResult) -> bool:
    return a.seeds.shape == b.seeds.shape and bool((a.seeds == b.seeds).all())
