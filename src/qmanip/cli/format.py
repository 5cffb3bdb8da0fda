"""The text and JSON every command prints about bounds and pruning.
"""

from __future__ import annotations

import json
import math


def _bounds_summary(problem, b, pr) -> dict:
    out = {"problem": problem.name, "method": b.method, "states": problem.S, "actions": problem.A,
           "kept": pr.kept, "total": pr.total, "pruned_fraction": pr.pruned_fraction,
           "zero_shot": pr.zero_shot, "zero_shot_epsilon": pr.zero_shot_epsilon, "value_scale": pr.value_scale,
           "bounds_meet": pr.bounds_meet, "iterations": b.iterations, "residual": b.residual,
           "margin": b.margin, "sound": b.sound, "seconds": b.seconds, "delta": pr.delta}
    if b.shift is not None:
        out.update(shift=b.shift, shift_margin=b.shift_margin, shift_support=b.shift_support)
    return out


def _format_bounds(problem, b, pr) -> str:
    name = {"qm": "Q-M", "mqm": "M-Q-M", "iqm": "interval Q-M", "imqm": "interval M-Q-M"}[b.method]
    lines = [
        f"{name} on {problem.name} (S={problem.S}, A={problem.A}, K={problem.K}, gamma={problem.gamma})",
        f"  {b.iterations} sweeps in {b.seconds:.3f} s, last change {b.residual:.2g}, margin {b.margin:.2g}, "
        f"{'sound' if b.sound else 'NOT proven sound'}",
        f"  kept {pr.kept} of {pr.total} actions ({100 * pr.pruned_fraction:.1f}% pruned)",
        "  zero-shot: " + _zero_shot_text(b, pr),
    ]
    if b.shift is not None:
        where = {"listed": "among the successors the problem lists", "any": "to any state",
                 "measured": "as measured between the two models"}[b.shift_support]
        lines.insert(2, f"  dynamics shift: up to {b.shift:.3g} (L1), {where}; the sources' start widened by up "
                        f"to {b.shift_margin:.3g}")
    return "\n".join(lines)


def _zero_shot_text(b, pr) -> str:
    """The zero-shot line: a claim always with its epsilon; meeting bounds that prove too little are 'unproven'."""
    from qmanip.bounds.pruning import ZERO_SHOT_RELATIVE

    eps = f"epsilon = {pr.zero_shot_epsilon:.3g}, value range {pr.value_scale:.3g}"
    if pr.zero_shot:
        return f"yes, the greedy policy of the bounds is within epsilon of optimal ({eps})"
    if not pr.bounds_meet:
        return f"no, the bounds do not meet along their greedy policy ({eps})"
    if not b.sound:
        return f"unproven: the bounds meet, but they are not proven sound ({eps})"
    return (f"unproven: the bounds meet only within {eps}, more than {ZERO_SHOT_RELATIVE:g} of the range "
            f"(a smaller --tol may prove it; a discount close to 1 may not)")


def _json(obj) -> str:
    """Strict JSON (RFC 8259): a non-finite float, which JSON cannot hold, is written as null."""
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(obj), allow_nan=False)
