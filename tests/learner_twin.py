"""A pure-Python twin of the compiled learning loop (:func:`qmanip.learning.loop.run_batch` for one
seed), written from its docstring: the same random stream (xoshiro256**), the same float
operations in the same order, one Python statement per step of the loop. The tests run both
for a few hundred steps under each protocol switch and compare them bit for bit, so a change to
the compiled loop that changes a single number shows.
"""

from __future__ import annotations

import math

import numpy as np

from qmanip.learning import loop

MASK = (1 << 64) - 1


class Rng:
    """xoshiro256** on Python integers (:mod:`qmanip.kernels.sampling`)."""

    def __init__(self, state):
        self.s = [int(x) for x in state]

    def next(self) -> int:
        s0, s1, s2, s3 = self.s
        out = (_rotl((s1 * 5) & MASK, 7) * 9) & MASK
        t = (s1 << 17) & MASK
        s2 ^= s0
        s3 ^= s1
        s1 ^= s2
        s0 ^= s3
        s2 ^= t
        s3 = _rotl(s3, 45)
        self.s = [s0, s1, s2, s3]
        return out

    def uniform(self) -> float:
        return float(self.next() >> 11) * (1.0 / 9007199254740992.0)


def _rotl(x: int, k: int) -> int:
    return ((x << k) | (x >> (64 - k))) & MASK


def sample_slot(cum_row, u: float) -> int:
    for k in range(len(cum_row)):
        if u < cum_row[k]:
            return k
    return len(cum_row) - 1


class Twin:
    """One seed's run: ``mdp`` (the loop's :class:`~qmanip.learning.loop.Mdp` of one MDP), the kept
    action order ``kept`` ``(S, A)`` and counts ``n_kept``, ``gpi``, ``q0``, the clipping bounds and
    the :class:`~qmanip.learning.loop.Schedule`."""

    def __init__(self, mdp, kept, n_kept, q0, gpi, clip_lo, clip_hi, sc):
        self.ns, self.prob, self.cum, self.rw = (np.asarray(x) for x in mdp[:4])
        self.term, self.init, self.init_cum = (np.asarray(x) for x in mdp[4:])
        self.kept, self.n_kept, self.gpi, self.sc = np.asarray(kept), np.asarray(n_kept), np.asarray(gpi), sc
        self.q = np.array(q0, dtype=np.float64)
        S, A, K = self.ns.shape
        sqb = sc.clip_mode in (loop.CLIP_SQB, loop.CLIP_SQB_REFERENCE)
        self.counts = np.zeros((S, A, K) if sqb else (1, 1, 1))
        self.rtab = np.zeros((S, A) if sqb else (1, 1))
        self.lo, self.hi = np.array(clip_lo, dtype=np.float64), np.array(clip_hi, dtype=np.float64)

    # ---- greedy actions ----
    def value(self, s, a, use_gpi):
        return max(self.q[s, a], self.gpi[s, a]) if use_gpi else self.q[s, a]

    def greedy(self, s, use_gpi):
        best = self.kept[s, 0]
        bv = self.value(s, best, use_gpi)
        for i in range(1, self.n_kept[s]):
            a = self.kept[s, i]
            v = self.value(s, a, use_gpi)
            if v > bv:
                bv, best = v, a
        return best

    def greedy_random(self, s, rng):
        use = self.sc.use_gpi
        best = self.greedy(s, use)
        bv = self.value(s, best, use)
        ties = [self.kept[s, i] for i in range(self.n_kept[s]) if self.value(s, self.kept[s, i], use) == bv]
        if len(ties) == 1:
            return best
        return ties[int(rng.uniform() * len(ties))]

    def act_greedy(self, s, policy_s, random_ties, rng):
        return self.greedy_random(s, rng) if random_ties else policy_s

    # ---- evaluation ----
    def mixed_return(self, acts):
        S, K = self.ns.shape[0], self.ns.shape[2]
        v0 = [0.0] * S
        rows = []
        for s in range(S):
            if self.term[s]:
                rows.append([])
                continue
            w = 1.0 / len(acts[s])
            row = []
            for a in acts[s]:
                for k in range(K):
                    p = w * self.prob[s, a, k]
                    row.append((self.ns[s, a, k], p, p * self.rw[s, a, k]))
            rows.append(row)
        for _ in range(self.sc.horizon):
            v1 = [0.0] * S
            for s in range(S):
                if self.term[s]:
                    continue
                acc = 0.0
                for j, p, r in rows[s]:
                    if p != 0.0:
                        acc += r + p * v0[j]
                v1[s] = acc
            v0 = v1
        total = 0.0
        for s in range(S):
            total += self.init[s] * v0[s]
        return total

    def tied_acts(self):
        out = []
        for s in range(self.ns.shape[0]):
            bv = self.value(s, self.greedy(s, self.sc.use_gpi), self.sc.use_gpi)
            out.append([self.kept[s, i] for i in range(self.n_kept[s])
                        if self.value(s, self.kept[s, i], self.sc.use_gpi) == bv])
        return out

    def mc_return(self, policy, rng):
        sc = self.sc
        total = 0.0
        for _ in range(sc.mc_rollouts):
            s = sample_slot(self.init_cum, rng.uniform())
            ret = 0.0
            for _t in range(sc.horizon):
                a = self.act_greedy(s, policy[s], sc.ties_eval, rng)
                k = sample_slot(self.cum[s, a], rng.uniform())
                ret += self.rw[s, a, k]
                s = self.ns[s, a, k]
                if self.term[s]:
                    break
            total += ret
        return total / sc.mc_rollouts

    # ---- SQB ----
    def sqb_refresh(self):
        S, A, K = self.ns.shape
        g = self.sc.gamma
        dmin = dmax = 0.0
        backup = {}
        for s in range(S):
            if self.term[s]:
                continue
            for a in range(A):
                n = 0.0
                for k in range(K):
                    n += self.counts[s, a, k]
                if n == 0:
                    continue
                acc = 0.0
                for k in range(K):
                    c = self.counts[s, a, k]
                    if c != 0.0:
                        j = self.ns[s, a, k]
                        v = 0.0
                        if not self.term[j]:
                            v = self.q[j, 0]
                            for b in range(1, A):
                                if self.q[j, b] > v:
                                    v = self.q[j, b]
                        acc += c * (self.rw[s, a, k] + g * v)
                t = acc / n
                backup[s, a] = t
                d = t - self.q[s, a]
                dmin, dmax = min(dmin, d), max(dmax, d)
        for s in range(S):
            for a in range(A):
                if (s, a) in backup:
                    self.lo[s, a] = backup[s, a] + g * dmin / (1.0 - g)
                    self.hi[s, a] = backup[s, a] + g * dmax / (1.0 - g)
                else:
                    self.lo[s, a], self.hi[s, a] = -math.inf, math.inf

    def sqb_reference(self):
        S, A, K = self.ns.shape
        g, beta, q = self.sc.gamma, self.sc.sqb_beta, self.q
        base = 0.5 * (q.max() + q.min())
        into = [0.0] * S
        for s in range(S):
            for a in range(A):
                n = 0.0
                for k in range(K):
                    n += self.counts[s, a, k]
                if n == 0.0:
                    continue
                w = math.exp(beta * (q[s, a] - base)) / n
                for k in range(K):
                    c = self.counts[s, a, k]
                    if c != 0.0:
                        into[self.ns[s, a, k]] += c * w
        delta = np.zeros((S, A))
        for s in range(S):
            if self.term[s]:
                continue
            m = q[s].max()
            z = 0.0
            for a in range(A):
                z += math.exp(beta * (q[s, a] - m))
            for a in range(A):
                pi = math.exp(beta * (q[s, a] - m)) / z
                qj = math.log(pi * into[s] + 1e-12) / beta
                delta[s, a] = self.rtab[s, a] + g * qj - q[s, a]
        dmin, dmax = delta.min(), delta.max()
        rlo, rhi = self.rtab.min() / (1.0 - g), self.rtab.max() / (1.0 - g)
        for s in range(S):
            for a in range(A):
                self.lo[s, a] = max(q[s, a] + delta[s, a] + g * dmin / (1.0 - g), rlo)
                self.hi[s, a] = min(q[s, a] + delta[s, a] + g * dmax / (1.0 - g), rhi)

    def clip(self, t, s, a, k, r, td, new):
        sc = self.sc
        if sc.clip_mode in (loop.CLIP_SQB, loop.CLIP_SQB_REFERENCE):
            self.counts[s, a, k] += 1.0
            self.rtab[s, a] = r
            if (t + 1) % sc.refresh == 0 and t + 1 > sc.refresh_after:
                self.sqb_refresh() if sc.clip_mode == loop.CLIP_SQB else self.sqb_reference()
        if sc.clip_mode == loop.CLIP_SQB_REFERENCE and not (self.lo[s, a] > -math.inf and self.hi[s, a] < math.inf
                                                            and td > sc.clip_gate):
            return new
        if new < self.lo[s, a]:
            new = self.lo[s, a]
        if new > self.hi[s, a]:
            new = self.hi[s, a]
        return new

    # ---- the run ----
    def run(self, rng_state, eval_state):
        sc, q, term = self.sc, self.q, self.term
        S, A, _ = self.ns.shape
        rng, eval_rng = Rng(rng_state), Rng(eval_state)
        if not sc.terminal_init:
            q[term] = 0.0
        policy = [self.greedy(s, sc.use_gpi) for s in range(S)]
        curve, last, dirty, computed = [], 0.0, True, 0
        eps = 1.0
        cap = sc.horizon if sc.train_cap else 0
        s = sample_slot(self.init_cum, rng.uniform())
        t_ep = n_ep = 0
        for t in range(sc.steps + 1):
            if t % sc.eval_every == 0:
                if sc.mc_rollouts > 0:
                    last = self.mc_return(policy, eval_rng)
                    computed += 1
                elif dirty:
                    last = self.mixed_return(self.tied_acts() if sc.ties_eval else [[a] for a in policy])
                    computed += 1
                    dirty = False
                curve.append(last)
            if t == sc.steps:
                break
            if rng.uniform() < eps:
                a = self.kept[s, int(rng.uniform() * self.n_kept[s])]
            else:
                a = self.act_greedy(s, policy[s], sc.ties_train, rng)
            k = sample_slot(self.cum[s, a], rng.uniform())
            s2, r = self.ns[s, a, k], self.rw[s, a, k]
            target = r
            if not term[s2]:
                target += sc.gamma * (q[s2].max() if sc.td_all else q[s2, self.greedy(s2, False)])
            elif sc.terminal_init:
                target += sc.gamma * q[s2].max()
            new = q[s, a] + sc.alpha * (target - q[s, a])
            if sc.clip_mode != loop.CLIP_NONE:
                new = self.clip(t, s, a, k, r, target - q[s, a], new)
            if sc.ties_eval and new != q[s, a]:
                dirty = True
            q[s, a] = new
            ga = self.greedy(s, sc.use_gpi)
            if ga != policy[s]:
                policy[s] = ga
                dirty = True
            # after_step (qmanip.kernels.sampling)
            t_ep += 1
            if term[s2] or (cap > 0 and t_ep >= cap):
                s, t_ep, eps = sample_slot(self.init_cum, rng.uniform()), 0, max(sc.eps_min, eps * sc.eps_decay)
                n_ep += 1
            else:
                s = s2
        return np.array(curve), q, n_ep, computed
