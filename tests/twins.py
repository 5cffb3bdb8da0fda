"""Dense NumPy twins of qmanip's operators (``qmanip.operators``), written from the paper's
equations in plain, vectorised NumPy, with no qmanip code: each is what the compiled sweep it
twins must compute. ``T`` dense transition probabilities ``(S, A, S)``, ``r`` the expected
reward ``(S, A)``; the bound operators read slots: ``next_state``, ``reach`` (the lite model)
and ``R`` ``(S, A, K)``; ``term`` the terminal states (value 0, never backed up)."""

from __future__ import annotations

import numpy as np


def state_values(Q: np.ndarray, term: np.ndarray, policy=None) -> np.ndarray:
    """``V(s) = max_a Q(s, a)`` (or ``sum_a policy(s, a) Q(s, a)``), 0 at terminal states."""
    V = Q.max(axis=1) if policy is None else (policy * Q).sum(axis=1)
    return np.where(term, 0.0, V)


def bellman(T, r, gamma, term, Q, policy=None):
    """``Q'(s, a) = r(s, a) + gamma sum_s' T(s, a, s') V(s')`` with ``r`` the expected reward
    ``(S, A)`` and ``T`` dense ``(S, A, S)``; terminal rows 0."""
    V = state_values(Q, term, policy)
    return np.where(term[:, None], 0.0, r + gamma * T @ V)


def source_pair(T, r, gamma, term, Q2):
    """The expectation sweep of ``r`` and of ``-r`` on ``Q2`` ``(2, S, A)``."""
    return np.stack([bellman(T, r, gamma, term, Q2[0]), bellman(T, -r, gamma, term, Q2[1])])


def qm(next_state, reach, R, gamma, term, UB, LB, high=0.0, low=0.0, monotone=False):
    """The Q-M operators (M-Q-M with ``monotone``) over the slots ``(S, A, K)``: ``UB' = max`` over
    reachable slots of ``R + high + gamma max_a UB(s')``, ``LB' = min`` of ``R + low + gamma max_a
    LB(s')``; a pair with no reachable slot keeps its bounds; M-Q-M clamps by ``UB``, ``LB``;
    terminal rows 0."""
    VU, VL = state_values(UB, term), state_values(LB, term)
    up = np.where(reach, R + high + gamma * VU[next_state], -np.inf).max(axis=2)
    down = np.where(reach, R + low + gamma * VL[next_state], np.inf).min(axis=2)
    none = ~reach.any(axis=2)
    up, down = np.where(none, UB, up), np.where(none, LB, down)
    if monotone:
        up, down = np.minimum(UB, up), np.maximum(LB, down)
    return np.where(term[:, None], 0.0, up), np.where(term[:, None], 0.0, down)


def _extreme(values, lo, hi, miss, miss_value, best):
    """``max`` (``best``) or ``min`` of ``sum_k p_k values_k + p_miss miss_value`` over
    ``lo <= p <= hi``, ``0 <= p_miss <= miss``, ``sum p + p_miss = 1``: the lower ends first, the
    rest of the mass to the best (worst) values first."""
    vals = np.append(values, miss_value)
    width = np.append(hi - lo, miss)
    order = np.argsort(-vals if best else vals, kind="stable")
    rest = 1.0 - lo.sum()
    total = float(lo @ values)
    for k in order:
        if rest <= 0:
            break
        give = min(width[k], rest)
        total += give * vals[k]
        rest -= give
    if rest > 0:
        total += rest * vals[order[0]]
    return total


def interval(p, iv, gamma, UB, LB, high=0.0, low=0.0, monotone=False):
    """Interval Q-M (M-Q-M with ``monotone``) on ``p``'s slots with intervals ``iv``: each pair's
    bounds are the best and worst expected backups over the distributions inside its intervals, an
    unseen successor worth ``r_hi + high + gamma max V_UB`` (``r_lo + low + gamma min V_LB``)."""
    S, A, K = p.next_state.shape
    term = p.terminal
    VU, VL = state_values(UB, term), state_values(LB, term)
    R = p.target_reward
    up, down = np.array(UB, dtype=float), np.array(LB, dtype=float)
    miss_u, miss_l = iv.r_hi + high + gamma * VU.max(), iv.r_lo + low + gamma * VL.min()
    for s in range(S):
        for a in range(A):
            if term[s]:
                continue
            on = iv.hi[s, a] > 0
            if not on.any() and iv.miss_hi[s, a] <= 0:
                continue
            j = p.next_state[s, a][on]
            xu = R[s, a][on] + high + gamma * VU[j]
            xl = R[s, a][on] + low + gamma * VL[j]
            lo, hi = iv.lo[s, a][on], iv.hi[s, a][on]
            up[s, a] = _extreme(xu, lo, hi, iv.miss_hi[s, a], miss_u, True)
            down[s, a] = _extreme(xl, lo, hi, iv.miss_hi[s, a], miss_l, False)
    if monotone:
        up, down = np.minimum(UB, up), np.maximum(LB, down)
    return np.where(term[:, None], 0.0, up), np.where(term[:, None], 0.0, down)


def qm_start(R, reach, gamma, high=0.0, low=0.0):  # R, reach: slots
    """The reward-range start: with ``r`` the target reward over reachable transitions (``[0, 0]``
    when there are none), ``ub = r_max + high + gamma max(r_max + high, 0) / (1 - gamma)`` and
    ``lb = r_min + low + gamma min(r_min + low, 0) / (1 - gamma)``."""
    r = R[reach]
    hi, lo = (r.max(), r.min()) if r.size else (0.0, 0.0)
    hi, lo = hi + high, lo + low
    return hi + gamma * max(hi, 0) / (1 - gamma), lo + gamma * min(lo, 0) / (1 - gamma)


def mqm_start(c, Qstar, Qmu):
    """The Lemma: ``UB0 = sum_i c_i X_i``, ``LB0 = max_i [c_i X_i + sum_{j != i} c_j Y_j]``, with
    ``X, Y = Q*, Q^mu`` for ``c_i >= 0`` and ``Q^mu, Q*`` for ``c_i < 0``."""
    c = np.asarray(c, dtype=float)
    X = np.where(c[:, None, None] >= 0, Qstar, Qmu) * c[:, None, None]
    Y = np.where(c[:, None, None] >= 0, Qmu, Qstar) * c[:, None, None]
    ub0 = X.sum(axis=0)
    lb0 = np.max([X[i] + Y.sum(axis=0) - Y[i] for i in range(len(c))], axis=0)
    return ub0, lb0


def fixed_point(step, start, tol=1e-15, max_iter=200_000):
    """Iterate ``step`` from ``start`` (a tuple of arrays) until nothing changes by more than ``tol``."""
    x = start
    for _ in range(max_iter):
        y = step(*x)
        if max(float(np.abs(a - b).max(initial=0.0)) for a, b in zip(x, y)) <= tol:
            return y
        x = y
    raise AssertionError("the twin did not converge")


def keep(UB, LB, delta=0.0):
    """Kept actions: ``UB(s, a) >= max_a' LB(s, a') - delta`` (the action of largest UB always)."""
    out = UB >= LB.max(axis=1, keepdims=True) - delta
    out[np.arange(UB.shape[0]), UB.argmax(axis=1)] = True
    return out


def decision_margin(UB, LB, delta=0.0):
    """``|max_a' LB(s, a') - UB(s, a) - delta|`` per pair: how far each pruning decision is from flipping."""
    return np.abs(LB.max(axis=1, keepdims=True) - UB - delta)


def zero_shot_tolerance(margin, residual, gamma, UB, LB):
    """Bounds meet when apart by at most ``4 margin + 2 gamma residual / (1 - gamma) + 1e-9 scale``
    (each is widened by ``margin``, and sits up to ``gamma residual / (1 - gamma)`` from its fixed
    point), ``scale = max(1, |UB|, |LB|)``."""
    scale = max(1.0, np.abs(UB).max(), np.abs(LB).max())
    return 4 * margin + 2 * gamma * residual / (1 - gamma) + 1e-9 * scale


def zero_shot(p, UB, LB, kept, tol):
    """``(claim, policy, widest gap)``: the greedy policy of ``LB`` over kept actions, and whether
    ``max_a UB(s, a) - LB(s, policy(s)) <= tol`` at every live state it reaches from the start
    through the lite model (a breadth-first walk)."""
    policy = np.argmax(np.where(kept, LB, -np.inf), axis=1)
    seen = set(np.flatnonzero(p.initial > 0).tolist())
    todo = list(seen)
    while todo:
        s = todo.pop()
        if p.terminal[s]:
            continue
        for k in np.flatnonzero(p.lite_model[s, policy[s]]):
            j = int(p.next_state[s, policy[s], k])
            if j not in seen:
                seen.add(j)
                todo.append(j)
    live = [s for s in seen if not p.terminal[s]]
    gaps = [UB[s].max() - LB[s, policy[s]] for s in live]
    widest = max(gaps, default=-np.inf)
    return widest <= tol, policy, widest


def count_intervals(counts, delta, support=None, known=None):
    """Clopper-Pearson intervals from transition counts ``(S, A, K)`` holding together with
    probability ``1 - delta`` (union bound over ``M`` intervals), by :func:`scipy.stats.binomtest`'s
    exact interval: ``(lo, hi, miss)``. With ``support`` every support slot of a tried pair gets an
    interval and an untried pair ``[0, 1]`` on its support; without it, each observed slot (of
    ``known``, default observed) gets one and a tried pair's unseen successors share the mass
    ``1 - (delta / M)^(1/n)`` plus the upper ends of observed slots outside ``known``."""
    from scipy import stats

    S, A, K = counts.shape
    n = counts.sum(axis=2)
    tried = n > 0
    observed = (support & tried[..., None]) if support is not None else counts > 0
    M = max(int(observed.sum() + (0 if support is not None else tried.sum())), 1)
    alpha = delta / M
    lo, hi, cp_hi = np.zeros((S, A, K)), np.zeros((S, A, K)), np.zeros((S, A, K))
    for s, a, k in zip(*np.nonzero(observed)):
        ci = stats.binomtest(int(counts[s, a, k]), int(n[s, a])).proportion_ci(1 - alpha, method="exact")
        lo[s, a, k], hi[s, a, k] = ci.low, ci.high
        cp_hi[s, a, k] = ci.high
    if support is not None:
        untried = support & ~tried[..., None]
        hi = np.where(untried, 1.0, hi)
        return lo, hi, np.zeros((S, A))
    seen = observed if known is None else observed & known
    lo, hi = np.where(seen, lo, 0.0), np.where(seen, hi, 0.0)
    unseen = np.where(tried, 1.0 - alpha ** (1.0 / np.maximum(n, 1)), 1.0)
    other = np.where(observed & ~seen, cp_hi, 0.0).sum(axis=2)
    return lo, hi, np.minimum(unseen + other, 1.0)



def variant_widening(target, source, i, q, err, eps, pick, lite=None, tol=1e-14, rows=0.0, gamma=None):
    """The dynamics shift's widening of source ``i``'s Q-variant ``q`` ``(S, A)`` (``pick``
    ``np.max`` for Q*, ``np.min`` for Q^mu; proven error ``err``; ``eps`` ``(S, A)`` L1 shifts),
    slot by slot from the simulation lemma: ``D`` is the least fixed point of ``D(s, a) =
    max_k [e(s, a) + gamma b(s'_k) + gamma max_a' D(s'_k, a')]`` over the target's support slots
    ``k`` (``lite``, default ``prob > 0``), 0 at the target's terminals. ``e(s, a)`` is the
    smaller of ``eps (span / 2 + gamma err)``, ``span`` the range of ``R_i + gamma V`` over both
    models' slots (infinite where the source has no slot or is terminal), and the support-only
    ``max(hi_t - q, q - lo_t) + (1 + gamma) err``; ``b = |V| + err`` at states terminal in the
    target only, else 0; ``V = pick_a q``, 0 at the source's terminals. Rows that sum to 1 only
    within ``rows`` (the two problems' row-sum errors together) add ``rows (max |g| + gamma err)``
    to ``e``, ``max |g|`` over both models' slots, and the fixed point's discount is ``gamma`` (the
    target's contraction; default its discount). At the sources' terminal rows ``D`` grows by
    ``|q|``, the distance from what the table holds to the source's value 0 there."""
    S, A = q.shape
    g = target.gamma
    c = g if gamma is None else gamma
    lite = target.prob > 0 if lite is None else lite
    V = np.array([0.0 if source.terminal[s] else pick(q[s]) for s in range(S)])
    b = np.where(target.terminal & ~source.terminal, np.abs(V) + err, 0.0)
    e = np.zeros((S, A))
    for s in range(S):
        if target.terminal[s]:
            continue
        for a in range(A):
            gt = [target.source_rewards[i, s, a, k] + g * V[target.next_state[s, a, k]]
                  for k in range(target.K) if lite[s, a, k]]
            gs = [] if source.terminal[s] else [source.source_rewards[i, s, a, k] + g * V[source.next_state[s, a, k]]
                                                for k in range(source.K) if source.prob[s, a, k] > 0]
            support_only = max(max(gt) - q[s, a], q[s, a] - min(gt)) + (1 + g) * err
            if source.terminal[s] or not gs:
                near = np.inf
            else:
                near = eps[s, a] * (0.5 * (max(gt + gs) - min(gt + gs)) + g * err)
            e[s, a] = min(near, support_only) + rows * (max(abs(x) for x in gt + gs) + g * err)
    live = lite & ~target.terminal[:, None, None]
    slot = np.where(live, e[:, :, None] + g * b[target.next_state], -np.inf)  # e + gamma b, per slot
    D = np.where(target.terminal[:, None], 0.0, max(slot.max(initial=0.0), 0.0) / (1 - c))
    for _ in range(1_000_000):
        Vd = np.where(target.terminal, 0.0, D.max(axis=1))
        new = np.where(target.terminal[:, None], 0.0, np.where(live, slot + c * Vd[target.next_state], -np.inf).max(axis=2))
        done = np.abs(new - D).max() <= tol * max(1.0, np.abs(new).max())
        D = new
        if done:
            return D + np.where(source.terminal[:, None] & ~target.terminal[:, None], np.abs(q), 0.0)
    raise AssertionError("the twin's widening did not converge")


def policy_values(T, r, gamma, term, policy, v):
    """One evaluation backup of ``policy`` ``(S,)``: ``gamma (r_pi + T_pi v)`` ``(S,)``, 0 at terminal
    states (``v`` holds gamma times the values, as the sources' evaluation keeps them)."""
    S = len(policy)
    rows = np.arange(S)
    out = gamma * (r[rows, policy] + T[rows, policy] @ v)
    return np.where(term, 0.0, out)


def _ball_extreme(values, p, radius, unseen_value, best):
    """``max`` (``best``) or ``min`` of ``sum_k q_k values_k (+ q_u unseen_value)`` over ``q >= 0``,
    ``sum q = 1`` and ``sum_k |q_k - p_k| + q_u <= radius`` (``q_u`` only when ``unseen_value`` is
    not None), solved as a linear program (SciPy's HiGHS), not by the kernel's closed form."""
    from scipy.optimize import linprog

    n = len(values)
    free = max(1.0 - float(np.sum(p)), 0.0)   # a centre row's missing mass: anywhere, at no distance
    if free > 0:
        p = np.append(p, free)
        values = np.append(values, (np.max(values) if best else np.min(values)) if n else 0.0)
        if unseen_value is not None:
            values[-1] = max(values[-1], unseen_value) if best else min(values[-1], unseen_value)
        n += 1
    vals = np.append(values, [] if unseen_value is None else [unseen_value])
    m = len(vals)
    # variables: q (m), d (n) with d_k >= |q_k - p_k|
    c = np.concatenate([-vals if best else vals, np.zeros(n)])
    a_ub, b_ub = [], []
    for k in range(n):
        row = np.zeros(m + n); row[k] = 1; row[m + k] = -1; a_ub.append(row); b_ub.append(p[k])
        row = np.zeros(m + n); row[k] = -1; row[m + k] = -1; a_ub.append(row); b_ub.append(-p[k])
    row = np.zeros(m + n); row[m:] = 1
    if m > n:
        row[n] = 1   # the unseen mass counts in the distance (its centre is 0)
    a_ub.append(row); b_ub.append(radius)
    a_eq = [np.concatenate([np.ones(m), np.zeros(n)])]
    res = linprog(c, A_ub=np.array(a_ub), b_ub=np.array(b_ub), A_eq=np.array(a_eq), b_eq=[1.0],
                  bounds=[(0, None)] * (m + n), method="highs")
    assert res.status == 0, res.message
    return float(vals @ res.x[:m])


def ball(p, prob, reach, radius, unseen, r_lo, r_hi, gamma, UB, LB, high=0.0, low=0.0, monotone=False):
    """L1-ball Q-M (M-Q-M with ``monotone``) on ``p``'s slots: each pair's bounds are the best and
    worst expected backups over the rows within L1 ``radius`` of ``prob`` on the slots ``reach``
    (and, where ``unseen``, mass on a state the slots do not list, worth ``r_hi + high + gamma max
    V_UB`` or ``r_lo + low + gamma min V_LB``)."""
    S, A, K = p.next_state.shape
    term = p.terminal
    VU, VL = state_values(UB, term), state_values(LB, term)
    R = p.target_reward
    up, down = np.array(UB, dtype=float), np.array(LB, dtype=float)
    far_u, far_l = r_hi + high + gamma * VU.max(), r_lo + low + gamma * VL.min()
    for s in range(S):
        for a in range(A):
            if term[s]:
                continue
            on = reach[s, a]
            if not on.any() and not unseen[s, a]:
                continue
            j = p.next_state[s, a][on]
            xu = R[s, a][on] + high + gamma * VU[j]
            xl = R[s, a][on] + low + gamma * VL[j]
            w = prob[s, a][on]
            up[s, a] = _ball_extreme(xu, w, radius[s, a], far_u if unseen[s, a] else None, True)
            down[s, a] = _ball_extreme(xl, w, radius[s, a], far_l if unseen[s, a] else None, False)
    if monotone:
        up, down = np.minimum(UB, up), np.maximum(LB, down)
    return np.where(term[:, None], 0.0, up), np.where(term[:, None], 0.0, down)
