"""One batched epsilon-greedy tabular Q-learning loop (numba), many seeds at once.

Every seed ``b`` has its own MDP arrays (the paper draws a new MDP per run), its own
random stream (xoshiro256** seeded from ``numpy.random.SeedSequence(seed)``), and runs on
its own thread slot, so a seed's curve is the same alone or in any batch, on any number of
threads. Per step: epsilon-greedy over the kept actions, a successor drawn from the true
dynamics, the TD target's max over kept actions only, an optional clip of the updated
value into ``[L, U]`` (static, or SQB's bounds refreshed from the empirical model every
``refresh`` steps). Epsilon decays once per episode. Every ``eval_every`` steps the greedy
policy's undiscounted return over ``horizon`` steps is evaluated exactly by finite-horizon
dynamic programming (only when the greedy policy has changed since the last evaluation),
or by Monte-Carlo rollouts with ``mc_rollouts > 0``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

CLIP_NONE, CLIP_STATIC, CLIP_SQB = 0, 1, 2


# ---- xoshiro256** ----------------------------------------------------------------------
@njit(inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(inline="always")
def _next(st):
    s0, s1, s2, s3 = st[0], st[1], st[2], st[3]
    out = _rotl(s1 * np.uint64(5), 7) * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    st[0], st[1], st[2], st[3] = s0, s1, s2, s3
    return out


@njit(inline="always")
def _uniform(st):
    return float(_next(st) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


def rng_states(seeds, stream: int = 0) -> np.ndarray:
    """Initial xoshiro256** states ``(B, 4)`` uint64 for integer seeds (``stream`` separates uses)."""
    out = np.empty((len(seeds), 4), dtype=np.uint64)
    for i, s in enumerate(seeds):
        out[i] = np.random.SeedSequence([int(s), int(stream)]).generate_state(4, dtype=np.uint64)
    return out


def cumulative(prob: np.ndarray) -> np.ndarray:
    """Cumulative slot probabilities for sampling: exactly 1 from the last non-zero slot on,
    so a draw ``u in [0, 1)`` never lands on a zero-probability slot."""
    prob = np.asarray(prob, dtype=np.float64)
    cum = np.cumsum(prob, axis=-1)
    K = prob.shape[-1]
    last = K - 1 - np.argmax((prob > 0)[..., ::-1], axis=-1)
    return np.where(np.arange(K) >= last[..., None], 1.0, cum)


# ---- helpers ---------------------------------------------------------------------------
@njit(inline="always")
def _sample(cum_row, u):
    K = cum_row.shape[0]
    for k in range(K):
        if u < cum_row[k]:
            return k
    return K - 1


@njit(inline="always")
def _advance(s2, done, t_ep, horizon, eps, eps_min, eps_decay, init_cum, st):
    """After a step into ``s2``: ``(state, episode step, epsilon, 1 if an episode ended)``. An
    episode ends on ``done`` or at ``horizon`` steps; the next starts from ``init_cum`` and
    epsilon decays once."""
    t_ep += 1
    if done or t_ep >= horizon:
        return _sample(init_cum, _uniform(st)), 0, max(eps_min, eps * eps_decay), 1
    return s2, t_ep, eps, 0


@njit(inline="always")
def _greedy(q, g, use_gpi, kept, n):
    best = kept[0]
    bv = q[best]
    if use_gpi and g[best] > bv:
        bv = g[best]
    for i in range(1, n):
        a = kept[i]
        v = q[a]
        if use_gpi and g[a] > v:
            v = g[a]
        if v > bv:
            bv = v
            best = a
    return best


@njit
def exact_return(next_state, prob, reward, terminal, init, policy, horizon, v0, v1):
    """Undiscounted expected return of ``policy`` over ``horizon`` steps from ``init`` (DP)."""
    S = next_state.shape[0]
    K = next_state.shape[2]
    # the policy's rows, gathered once: (S, K) successor, probability and reward
    js = np.empty((S, K), dtype=np.int64)
    ps = np.zeros((S, K))
    rs = np.zeros((S, K))
    for s in range(S):
        v0[s] = 0.0
        if terminal[s]:
            continue
        a = policy[s]
        for k in range(K):
            js[s, k] = next_state[s, a, k]
            ps[s, k] = prob[s, a, k]
            rs[s, k] = prob[s, a, k] * reward[s, a, k]
    for _ in range(horizon):
        for s in range(S):
            if terminal[s]:
                v1[s] = 0.0
                continue
            acc = 0.0
            for k in range(K):
                p = ps[s, k]
                if p != 0.0:
                    acc += rs[s, k] + p * v0[js[s, k]]
            v1[s] = acc
        for s in range(S):
            v0[s] = v1[s]
    total = 0.0
    for s in range(S):
        total += init[s] * v0[s]
    return total


@njit
def _mc_return(next_state, cum, reward, terminal, init_cum, policy, horizon, rollouts, st):
    total = 0.0
    for _ in range(rollouts):
        s = _sample(init_cum, _uniform(st))
        ret = 0.0
        for _t in range(horizon):
            a = policy[s]
            k = _sample(cum[s, a], _uniform(st))
            ret += reward[s, a, k]
            s = next_state[s, a, k]
            if terminal[s]:
                break
        total += ret
    return total / rollouts


@njit
def sqb_refresh(next_state, reward, terminal, counts, q, gamma, lo, hi):
    """SQB's bounds (Adamczyk et al. 2024) from the Bellman residual of ``q``, in place.

    The model is ``counts`` ``(S, A, K)`` (transition counts, or true probabilities):
    with ``T q`` its backup on visited pairs and ``delta = T q - q``,
    ``L = T q + gamma min(delta) / (1 - gamma)``, ``U = T q + gamma max(delta) / (1 - gamma)``;
    ``lo``/``hi`` keep the tightest seen (max of L, min of U). Terminal states count with
    residual 0. Unvisited pairs are untouched.
    """
    S, A, K = next_state.shape
    dmin = np.inf
    dmax = -np.inf
    backup = np.full((S, A), np.nan)
    for s in range(S):
        if terminal[s]:  # value 0 and backup 0: residual 0
            dmin = min(dmin, 0.0)
            dmax = max(dmax, 0.0)
            continue
        for a in range(A):
            n = 0.0
            for k in range(K):
                n += counts[s, a, k]
            if n == 0:
                continue
            acc = 0.0
            for k in range(K):
                c = counts[s, a, k]
                if c != 0.0:
                    j = next_state[s, a, k]
                    v = 0.0
                    if not terminal[j]:
                        v = q[j, 0]
                        for b in range(1, A):
                            if q[j, b] > v:
                                v = q[j, b]
                    acc += c * (reward[s, a, k] + gamma * v)
            t = acc / n
            backup[s, a] = t
            d = t - q[s, a]
            if d < dmin:
                dmin = d
            if d > dmax:
                dmax = d
    if dmin == np.inf:
        return
    for s in range(S):
        for a in range(A):
            t = backup[s, a]
            if t == t:  # visited
                low = t + gamma * dmin / (1.0 - gamma)
                high = t + gamma * dmax / (1.0 - gamma)
                if low > lo[s, a]:
                    lo[s, a] = low
                if high < hi[s, a]:
                    hi[s, a] = high


# ---- the loop --------------------------------------------------------------------------
@njit(parallel=True, cache=True)
def run_batch(next_state, prob, cum, reward, terminal, init, init_cum, kept, n_kept, q0, gpi, use_gpi,
              clip_lo, clip_hi, clip_mode, refresh, gamma, alpha, eps_decay, eps_min, steps, eval_every,
              horizon, mc_rollouts, rng, eval_rng):
    """Run ``B`` seeds. Arrays carry a leading batch axis of length ``B``, or 1 when shared by
    every seed (one Problem for all seeds: no per-seed copies of the ``(S, A, K)`` arrays):

    ``next_state, prob, cum, reward`` ``(B, S, A, K)``; ``terminal`` ``(B, S)``; ``init``,
    ``init_cum`` ``(B, S)``; ``kept`` ``(B, S, A)`` kept action indices first, ``n_kept``
    ``(B, S)``; ``q0, gpi, clip_lo, clip_hi`` ``(B, S, A)``; ``rng, eval_rng`` ``(B, 4)`` uint64.
    Returns ``(curves (B, E), q (B, S, A), episodes (B,), evaluations_computed (B,))`` with
    evaluations at steps ``0, eval_every, 2 eval_every, ... <= steps``.
    """
    B = rng.shape[0]
    S, A, K = next_state.shape[1:]
    n_eval = steps // eval_every + 1
    curves = np.zeros((B, n_eval))
    q_out = np.empty((B, S, A))
    episodes = np.zeros(B, dtype=np.int64)
    computed = np.zeros(B, dtype=np.int64)
    for b in prange(B):
        bb = np.int64(b)
        m = bb if next_state.shape[0] > 1 else np.int64(0)   # the MDP of seed b
        u = bb if kept.shape[0] > 1 else np.int64(0)         # its set-up
        ns = next_state[m]
        pr = prob[m]
        cm = cum[m]
        rw = reward[m]
        term = terminal[m]
        ini = init[m]
        ini_cum = init_cum[m]
        kp = kept[u]
        nk = n_kept[u]
        g = gpi[u]
        st = rng[b].copy()
        est = eval_rng[b].copy()
        q = q0[u].copy()
        lo = clip_lo[u].copy()
        hi = clip_hi[u].copy()
        for s in range(S):
            if term[s]:
                for a in range(A):
                    q[s, a] = 0.0
        counts = np.zeros((S, A, K)) if clip_mode == CLIP_SQB else np.zeros((1, 1, 1))
        policy = np.empty(S, dtype=np.int64)
        for s in range(S):
            policy[s] = _greedy(q[s], g[s], use_gpi, kp[s], nk[s])
        v0 = np.empty(S)
        v1 = np.empty(S)
        last = 0.0
        dirty = True
        eps = 1.0
        s = _sample(ini_cum, _uniform(st))
        t_ep = 0
        n_ep = 0
        e = 0
        for t in range(steps + 1):
            if t % eval_every == 0:
                if mc_rollouts > 0:
                    last = _mc_return(ns, cm, rw, term, ini_cum, policy, horizon, mc_rollouts, est)
                    computed[b] += 1
                elif dirty:
                    last = exact_return(ns, pr, rw, term, ini, policy, horizon, v0, v1)
                    computed[b] += 1
                    dirty = False
                curves[b, e] = last
                e += 1
            if t == steps:
                break
            # act
            n = nk[s]
            if _uniform(st) < eps:
                a = kp[s, int(_uniform(st) * n)]
            else:
                a = policy[s]
            k = _sample(cm[s, a], _uniform(st))
            s2 = ns[s, a, k]
            r = rw[s, a, k]
            # learn
            target = r
            if not term[s2]:
                target += gamma * q[s2, _greedy(q[s2], g[s2], False, kp[s2], nk[s2])]
            new = q[s, a] + alpha * (target - q[s, a])
            if clip_mode != CLIP_NONE:
                if clip_mode == CLIP_SQB:
                    counts[s, a, k] += 1.0
                    if (t + 1) % refresh == 0:
                        sqb_refresh(ns, rw, term, counts, q, gamma, lo, hi)
                if new < lo[s, a]:
                    new = lo[s, a]
                if new > hi[s, a]:
                    new = hi[s, a]
            q[s, a] = new
            ga = _greedy(q[s], g[s], use_gpi, kp[s], nk[s])
            if ga != policy[s]:
                policy[s] = ga
                dirty = True
            s, t_ep, eps, ended = _advance(s2, term[s2], t_ep, horizon, eps, eps_min, eps_decay, ini_cum, st)
            n_ep += ended
        q_out[b] = q
        episodes[b] = n_ep
    return curves, q_out, episodes, computed


@njit(cache=True)
def td_successor_features(next_state, cum, features, terminal, init_cum, policy, gamma, alpha, steps, horizon,
                          rng):
    """TD(0) learning of the successor features of a fixed ``policy`` along its own trajectories.

    ``features`` ``(n, S, A, K)``: ``phi(s, a, s')`` per slot. Returns ``psi`` ``(n, S, A)``
    with ``psi(s, a) = E[sum_t gamma^t phi_t | s, a, then policy]``. Actions are uniform at
    the first step of each episode and follow ``policy`` after, so every pair is learned.
    """
    n = features.shape[0]
    S, A, K = next_state.shape
    psi = np.zeros((n, S, A))
    st = rng.copy()
    s = _sample(init_cum, _uniform(st))
    a = int(_uniform(st) * A)
    t_ep = 0
    for _ in range(steps):
        k = _sample(cum[s, a], _uniform(st))
        s2 = next_state[s, a, k]
        a2 = policy[s2]
        for i in range(n):
            target = features[i, s, a, k]
            if not terminal[s2]:
                target += gamma * psi[i, s2, a2]
            psi[i, s, a] += alpha * (target - psi[i, s, a])
        t_ep += 1
        if terminal[s2] or t_ep >= horizon:
            s = int(_uniform(st) * S)
            while terminal[s]:
                s = int(_uniform(st) * S)
            a = int(_uniform(st) * A)
            t_ep = 0
        else:
            s = s2
            a = a2 if _uniform(st) > 0.3 else int(_uniform(st) * A)
    return psi
