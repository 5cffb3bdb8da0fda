"""Action pruning from bounds (paper, "Action Pruning in Q-M") and zero-shot detection: the
prune rule and the zero-shot rule, each defined here once (:mod:`qmanip.bounds.settle` reads both).

A zero-shot claim is a proof with a stated ``epsilon``: where the greedy policy ``pi`` of the lower
bounds reaches, ``Q*(s, pi(s)) >= V*(s) - g`` with ``g`` the largest gap ``max_a ub(s, a) -
lb(s, pi(s))`` there, so ``V^pi >= V* - epsilon`` with ``epsilon = g / (1 - c)`` (the
performance-difference lemma; ``c`` is :attr:`Problem.contraction <qmanip.Problem>`, gamma when
the rows sum to exactly 1). It is made only when the bounds are sound, meet (``g`` within
:func:`zero_shot_tolerance`) *and* ``epsilon`` is at most :data:`ZERO_SHOT_RELATIVE` of the
problem's value scale (:func:`value_scale`); meeting bounds that fail the last test are
"unproven" (``Pruning.bounds_meet`` without ``Pruning.zero_shot``).

Action ``a`` is pruned at ``s`` when some ``a'`` has ``LB(s, a') - UB(s, a) > delta``
(:func:`prune_gaps`). With sound bounds an optimal action is never pruned (paper, Theorem
"Optimality"), and at least one action always survives. The bounds already carry their proven
error margins, so ``delta = 0`` is safe; ``delta > 0`` prunes less.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from qmanip import kernels
from qmanip.bounds.iteration import Bounds
from qmanip.bounds.start import target_range_start
from qmanip.model.problem import Problem

__all__ = ["Pruning", "action_mask", "prune", "prune_gaps", "zero_shot", "zero_shot_tolerance", "greedy_gaps",
           "policy_gaps", "greedy_bounds_meet", "bound_scale", "value_scale", "claim_epsilon", "ZERO_SHOT_RELATIVE"]

#: A zero-shot claim's ``epsilon`` may be at most this fraction of :func:`value_scale`.
ZERO_SHOT_RELATIVE = 1e-6


def prune_gaps(ub: np.ndarray, lb: np.ndarray) -> np.ndarray:
    """``G(s, a) = max_a' lb(s, a') - ub(s, a)`` ``(S, A)``: ``a`` is pruned at threshold ``delta``
    when ``G > delta``, i.e. when ``ub(s, a) < max_a' lb(s, a') - delta`` (:func:`action_mask`)."""
    return lb.max(axis=1, keepdims=True) - ub


def action_mask(ub: np.ndarray, lb: np.ndarray, delta: float = 0.0) -> np.ndarray:
    """Kept actions, bool ``(S, A)``: ``ub(s, a) >= max_a' lb(s, a') - delta`` (the prune rule of
    :func:`prune_gaps`, compared without the subtraction's rounding).

    The action with the largest ``ub`` is always kept, so no state is left without one
    even when (unsound) bounds cross.
    """
    ub = np.asarray(ub, dtype=np.float64)
    lb = np.asarray(lb, dtype=np.float64)
    if ub.shape != lb.shape or ub.ndim != 2:
        raise ValueError(f"ub, lb: expected equal (S, A) shapes, got {ub.shape} and {lb.shape}")
    delta = float(delta)
    if not (np.isfinite(delta) and delta >= 0):
        raise ValueError(f"delta: expected a finite number >= 0, got {delta!r}")
    keep = ub >= lb.max(axis=1, keepdims=True) - delta
    keep[np.arange(ub.shape[0]), ub.argmax(axis=1)] = True
    return keep


def bound_scale(ub: np.ndarray, lb: np.ndarray) -> float:
    """``max(1, |ub|, |lb|)``: the scale of the float-rounding slack in the zero-shot rule."""
    return max(1.0, float(np.abs(ub).max(initial=0.0)), float(np.abs(lb).max(initial=0.0)))


def zero_shot_tolerance(margin: float, residual: float, gamma: float, scale: float) -> float:
    """How far apart bounds may be and still be said to meet: ``4 margin + 2 gamma residual /
    (1 - gamma) + 1e-9 scale``. Each bound is widened by ``margin`` and its iterate may sit up to
    ``gamma residual / (1 - gamma)`` short of its fixed point."""
    return 4.0 * margin + 2.0 * gamma * residual / (1.0 - gamma) + 1e-9 * scale


def value_scale(problem: Problem, lite_model: np.ndarray | None = None) -> float:
    """The width of the range every Q* lies in: ``ub0 - lb0`` of Q-M's reward-range start over the
    reachable slots (``lite_model``, default the problem's; noise bounds included). 0 only when every
    reachable reward is 0, and then every policy is optimal."""
    u, lo = target_range_start(problem, problem.read_slots(lite_model))
    return float(u - lo)


def greedy_gaps(problem: Problem, ub: np.ndarray, lb: np.ndarray, keep: np.ndarray | None = None,
                lite_model: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(gaps, policy)``: ``policy(s) = argmax_a lb(s, a)`` over kept actions and
    ``max_a ub(s, a) - lb(s, policy(s))`` at every live state reachable from the start under
    ``policy`` through the lite model (default the problem's): :func:`policy_gaps`."""
    lite = problem.lite_model if lite_model is None else lite_model
    return policy_gaps(kernels.read_only(problem.next_state, lite, problem.terminal), problem.initial > 0, ub, lb,
                       keep)


def policy_gaps(reach: tuple, start: np.ndarray, ub: np.ndarray, lb: np.ndarray,
                keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`greedy_gaps` on ``reach`` ``(next_state, lite, terminal)`` (read-only, as
    :func:`qmanip.kernels.read_only` gives them) from the states ``start`` (bool ``(S,)``)."""
    lbk = lb if keep is None else np.where(keep, lb, -np.inf)
    policy = np.argmax(lbk, axis=1).astype(np.int64)
    seen = kernels.reachable_states(*reach, start, policy)
    live = seen & ~reach[2]
    gap = ub.max(axis=1) - lb[np.arange(lb.shape[0]), policy]
    return gap[live], policy


def greedy_bounds_meet(problem: Problem, ub: np.ndarray, lb: np.ndarray, tol: float, keep: np.ndarray | None = None,
                       lite_model: np.ndarray | None = None) -> tuple[bool, np.ndarray]:
    """``(meet, policy)``: whether ``max_a ub(s, a) - lb(s, policy(s)) <= tol`` at every state the
    greedy policy of ``lb`` reaches (:func:`greedy_gaps`)."""
    gaps, policy = greedy_gaps(problem, ub, lb, keep, lite_model)
    return _meet(gaps, tol), policy


def _meet(gaps: np.ndarray, tol: float) -> bool:
    """The bounds meet: every gap of the greedy policy is at most ``tol`` (one rule for
    :func:`greedy_bounds_meet` and :func:`prune`)."""
    return bool((gaps <= tol).all())


@dataclass(frozen=True, eq=False)
class Pruning:
    """A pruning result.

    ``keep``: bool ``(S, A)`` (all actions kept at terminal states); ``kept`` and
    ``total``: kept and all actions over non-terminal states; ``pruned_fraction``:
    ``1 - kept / total``; ``policy``: greedy policy of ``lb`` over kept actions, int64 ``(S,)``
    (the lowest index among equal lower bounds); ``decided``: bool ``(S,)``, True where pruning
    alone chose the action (one kept) and at terminal states. Where ``decided`` is False the bounds
    have not chosen, and ``policy`` there is only the lower bounds' best guess, not a decision;
    ``bounds_meet``: the bounds meet (within ``zero_shot_tol``) at every state the policy
    reaches from the start; ``zero_shot_epsilon``: the largest gap there over ``1 - c``
    (``c`` :attr:`Problem.contraction`), the policy's proven distance from optimal *if* the
    bounds are sound (``inf`` when nothing is reached); ``value_scale``: :func:`value_scale`; ``zero_shot``: the bounds meet, are proven
    sound, and ``zero_shot_epsilon <= ZERO_SHOT_RELATIVE * value_scale``, so the policy is
    ``zero_shot_epsilon``-optimal and that is small (see the module docstring). Meeting unsound
    bounds proves nothing, and a large epsilon (a loose ``tol``, a ``max_sweeps`` cut, gamma near 1)
    proves little: both leave ``zero_shot`` False.
    """

    keep: np.ndarray
    kept: int
    total: int
    pruned_fraction: float
    zero_shot: bool
    zero_shot_tol: float
    policy: np.ndarray
    delta: float
    bounds_meet: bool = False
    zero_shot_epsilon: float = np.inf
    value_scale: float = np.inf
    decided: np.ndarray | None = None


def zero_shot(problem: Problem, bounds: Bounds, keep: np.ndarray | None = None,
              lite_model: np.ndarray | None = None) -> tuple[bool, np.ndarray, float]:
    """Whether the bounds meet along their greedy policy: ``(meet, policy, tol)``.

    ``policy(s) = argmax_a lb(s, a)`` over kept actions; the bounds meet when
    ``max_a ub(s, a) - lb(s, policy(s)) <= tol`` at every state reachable from the start
    under ``policy`` (through the lite model), with ``tol`` from :func:`zero_shot_tolerance`.
    Whether that proves enough to claim is :func:`prune`'s rule (the module docstring).
    """
    ub, lb = bounds.ub, bounds.lb
    tol = zero_shot_tolerance(bounds.margin, bounds.residual, problem.gamma, bound_scale(ub, lb))
    meet, policy = greedy_bounds_meet(problem, ub, lb, tol, keep, lite_model)
    return meet, policy, tol


def claim_epsilon(problem: Problem, bounds: Bounds, keep: np.ndarray | None = None,
                  lite_model: np.ndarray | None = None) -> float:
    """``max gap / (1 - c)`` over the states the greedy policy reaches (:func:`greedy_gaps`):
    the proven suboptimality of that policy when the bounds are sound; ``inf`` if not finite."""
    gaps, _ = greedy_gaps(problem, bounds.ub, bounds.lb, keep, lite_model)
    return _epsilon(gaps, problem.contraction)


def _epsilon(gaps: np.ndarray, contraction: float) -> float:
    """:func:`claim_epsilon` from the greedy policy's gaps: ``max gap / (1 - contraction)``."""
    eps = max(float(gaps.max(initial=0.0)), 0.0) / (1.0 - contraction)
    return eps if np.isfinite(eps) else np.inf


def prune(problem: Problem, bounds: Bounds, delta: float = 0.0, lite_model: np.ndarray | None = None) -> Pruning:
    """Prune with ``bounds`` (see :func:`action_mask`) and test for zero-shot (reachability
    through ``lite_model``, default the problem's); a zero-shot claim follows the module's rule."""
    keep = action_mask(bounds.ub, bounds.lb, delta)
    keep[problem.terminal] = True
    live = ~problem.terminal
    kept = int(keep[live].sum())
    total = int(live.sum()) * problem.A
    # the greedy policy's gaps once (one reachability pass): whether they meet, and the claim's epsilon
    gaps, policy = greedy_gaps(problem, bounds.ub, bounds.lb, keep, lite_model)
    tol = zero_shot_tolerance(bounds.margin, bounds.residual, problem.gamma, bound_scale(bounds.ub, bounds.lb))
    meet = _meet(gaps, tol)
    eps = _epsilon(gaps, problem.contraction)
    scale = value_scale(problem, lite_model)
    small = eps <= ZERO_SHOT_RELATIVE * scale or scale == 0.0
    return Pruning(keep=keep, kept=kept, total=total, pruned_fraction=1.0 - kept / total if total else 0.0,
                   zero_shot=bool(meet and bounds.sound and small), zero_shot_tol=tol, policy=policy,
                   delta=float(delta), bounds_meet=meet, zero_shot_epsilon=eps, value_scale=scale,
                   decided=(keep.sum(axis=1) == 1) | problem.terminal)
