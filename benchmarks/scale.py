"""Million-state sweeps against this machine's memory bandwidth, and learning at scale.

Run:  python benchmarks/scale.py [--states 1000000] [--repeats 3]

1. Copy bandwidth: a 2-thread numba copy and numpy's copy of a 1 GiB float64 array
   (bytes read + bytes written per second; the faster of the two is the reference).
2. ``domains.make("random", S, A=9, K=9)``: one sweep of value iteration, of Q-M and of
   M-Q-M (marginal time per sweep, medians over repeats). The bytes a sweep must move are counted
   from the arrays it streams: per slot the successor index, the probability (VI) or the
   reachability flag (Q-M / M-Q-M) and the reward; per state-action the values read and
   written; per state the (gamma-scaled) values read and written. Achieved GB/s is that
   count over the sweep time, reported as a fraction of the copy bandwidth.
3. Where the M-Q-M sweep's time goes: the same compiled sweep on the same arrays with every
   successor index replaced by the state itself (the same bytes streamed, no random access:
   the streaming ceiling), with successors drawn within +-1,000 states (a grid-like, local
   problem), and a kernel that does nothing but the sweep's random loads of ``V(s')``.
4. The batched learning loop's steps per second at S = 10^4 and S (4 seeds sharing the MDP):
   the loop time at two budgets, the difference over the extra steps, so the two exact
   finite-horizon evaluations of the greedy policy per seed (at the first and last step; 100
   sweeps each) do not count as learning time.
5. Peak resident memory of the process (``resource.getrusage``).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import sys
import time

import numba
import numpy as np
from numba import njit, prange

import qmanip as qm
from qmanip import _kernels, domains
from qmanip.solve import DEFAULT_TOL

GB = 1e9


@njit(parallel=True, cache=True)
def _par_copy(src, dst):
    n = src.shape[0]
    chunks = 64
    for c in prange(chunks):
        for i in range(c * n // chunks, (c + 1) * n // chunks):
            dst[i] = src[i]


def copy_bandwidth(repeats):
    n = (1 << 30) // 8
    src = np.random.default_rng(0).random(n)
    dst = np.empty_like(src)
    _par_copy(src[:1000], dst[:1000])
    res = {}
    for name, fn in (("numba 2-thread copy", lambda: _par_copy(src, dst)), ("numpy copy", lambda: np.copyto(dst, src))):
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        res[name] = 2 * src.nbytes / statistics.median(times) / GB
    return res


@njit(parallel=True, cache=True)
def _gathers_only(nchunks, next_state, v):
    """The loads of ``V(s')`` an M-Q-M sweep makes (both values of every successor), and nothing else."""
    S, A, K = next_state.shape
    out = np.zeros(nchunks)
    for c in prange(nchunks):
        acc = 0.0
        for s in range(c * S // nchunks, (c + 1) * S // nchunks):
            for a in range(A):
                u = -np.inf
                l = np.inf
                for k in range(K):
                    j = next_state[s, a, k]
                    u = max(u, v[j, 0])
                    l = min(l, v[j, 1])
                acc += u - l
        out[c] = acc
    return out.sum()


_T0 = time.perf_counter()


def stage(what: str) -> None:
    """A progress line on stderr: the stage that starts and the time so far."""
    print(f"[scale.py {time.perf_counter() - _T0:6.0f} s] {what}", file=sys.stderr, flush=True)


def _timed(fn):
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def sweep_time(fn, sweeps, repeats):
    """Marginal seconds per sweep: (time of 1 + sweeps calls' sweeps - time of 1) / sweeps, so
    the per-call set-up (copies of the start, allocation of the output) is not counted."""
    def timed(n):
        t = time.perf_counter()
        fn(n)
        return time.perf_counter() - t
    one = statistics.median(timed(1) for _ in range(repeats))
    many = statistics.median(timed(1 + sweeps) for _ in range(repeats))
    return (many - one) / sweeps


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sweeps", type=int, default=5)
    ap.add_argument("--sweeps-only", action="store_true", help="skip the whole mqm_bounds call and learning")
    args = ap.parse_args()
    stage("copy bandwidth")
    bw = copy_bandwidth(args.repeats)
    ref = max(bw.values())
    print("| copy | GB/s |\n|---|---|")
    for k, v in bw.items():
        print(f"| {k} | {v:.1f} |")

    S, A, K = args.states, 9, 9
    stage(f"building the random problem, S = {S:,}")
    t = time.perf_counter()
    p = domains.make("random", S=S, A=A, K=K, seed=0)
    t_make = time.perf_counter() - t
    r = p.target_reward
    lite = p.lite_model
    warm = domains.make("random", S=50, A=A, K=K, seed=1)
    qm.value_iteration(warm, max_sweeps=2)  # compile or load the kernels before any timing
    qm.mqm_bounds(warm)
    idx = p.next_state.dtype.itemsize
    slots, pairs = S * A * K, S * A
    nch = _kernels.chunks_for(S, A, K)

    def vi(n):
        qm.value_iteration(p, max_sweeps=n)

    def bound(monotone, next_state=p.next_state):
        z = np.zeros((S, A))
        ub0, lb0 = z + 50.0, z - 50.0
        tr = np.zeros(0)

        model = _kernels.lite_model(next_state, lite, r, p.terminal)
        params = _kernels.BoundParams(p.gamma, 0.0, 0.0, monotone)

        def run(n):
            _kernels.bound_iterate(model, params, ub0, lb0, 0.0, n, nch, tr)
        return run

    rows = []
    vi_bytes = slots * (idx + 8 + 8) + pairs * 16 + S * 16
    b_bytes = slots * (idx + 1 + 8) + pairs * 32 + S * 32
    for name, fn, nbytes in (("value iteration", vi, vi_bytes), ("Q-M", bound(False), b_bytes),
                             ("M-Q-M", bound(True), b_bytes)):
        stage(f"{name} sweeps")
        fn(1)
        ts = sweep_time(fn, args.sweeps, args.repeats)
        rows.append((name, nbytes / GB, ts, nbytes / ts / GB))
    print(f"\nS = {S:,}, A = {A}, K = {K} ({slots:,} slots, {idx}-byte indices), built in {t_make:.1f} s; "
          f"{numba.get_num_threads()} threads")
    print("| sweep | GB moved | seconds | GB/s | of copy bandwidth |\n|---|---|---|---|---|")
    for name, gb, ts, rate in rows:
        print(f"| {name} | {gb:.2f} | {ts:.3f} | {rate:.1f} | {100 * rate / ref:.0f}% |")

    # where the M-Q-M sweep's time goes
    own = np.broadcast_to(np.arange(S, dtype=p.next_state.dtype)[:, None, None], p.next_state.shape).copy()
    rng = np.random.default_rng(1)
    local = np.clip(own + rng.integers(-1000, 1001, size=own.shape), 0, S - 1).astype(p.next_state.dtype)
    v = np.random.default_rng(2).random((S, 2))
    _gathers_only(nch, p.next_state[:10], v)
    gather_s = statistics.median(_timed(lambda: _gathers_only(nch, p.next_state, v)) for _ in range(args.repeats))
    print("\n| M-Q-M sweep variant | seconds | GB/s of the sweep's bytes | of copy bandwidth |\n|---|---|---|---|")
    for name, ns_ in (("successors uniform over all states (the problem)", p.next_state),
                      ("successors within +-1,000 states (local)", local),
                      ("successor = the state itself (streaming only)", own)):
        fn = bound(True, ns_)
        fn(1)
        ts = sweep_time(fn, args.sweeps, args.repeats)
        print(f"| {name} | {ts:.3f} | {b_bytes / ts / GB:.1f} | {100 * b_bytes / ts / GB / ref:.0f}% |")
    print(f"| only the {2 * slots / 1e6:.0f} M random loads of V(s') (nothing else) | {gather_s:.3f} | | |")
    print(f"\n50% of copy bandwidth for the M-Q-M sweep means {b_bytes / (0.5 * ref * GB):.3f} s per sweep.")
    del own, local
    if args.sweeps_only:
        return
    print("\nwhole mqm_bounds call (source value iterations + M-Q-M to convergence); tol also stops the sources'")
    print("| tol | seconds | M-Q-M sweeps | margin | actions pruned |\n|---|---|---|---|---|")
    for tol in (DEFAULT_TOL, 1e-6):
        stage(f"whole mqm_bounds, tol {tol:g}")
        t = time.perf_counter()
        b = qm.mqm_bounds(p, tol=tol)
        elapsed = time.perf_counter() - t
        pr = qm.prune(p, b)
        print(f"| {tol:g} | {elapsed:.1f} | {b.iterations} | {b.margin:.1e} | {pr.total - pr.kept:,} |")

    # learning: two budgets, so the steps' own rate is separated from the fixed cost of the two
    # exact finite-horizon evaluations per seed (steps 0 and the last), which dominate at 10^6
    print("\n| learning | S | seeds | loop s, 200,000 steps/seed | loop s, 2,200,000 steps/seed | "
          "steps/s (marginal) |\n|---|---|---|---|---|---|")
    stage("learning")
    small = domains.make("random", S=10_000, A=A, K=K, seed=0)
    qm.learn(small, "ql", seeds=range(2), steps=1000, eval_every=1000, horizon=100)  # compile
    for prob in (small, p):
        loops = []
        for steps in (200_000, 2_200_000):
            res = qm.learn(prob, "ql", seeds=range(4), steps=steps, eval_every=steps, horizon=100)
            loops.append(res.loop_seconds)
        rate = 4 * 2_000_000 / (loops[1] - loops[0])
        print(f"| ql, epsilon-greedy | {prob.S:,} | 4 | {loops[0]:.2f} | {loops[1]:.2f} | {rate / 1e6:.1f} M |")
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(f"\npeak resident memory of this process: {peak:.2f} GB "
          f"(the S = {S:,} problem's own arrays: {(p.next_state.nbytes + p.prob.nbytes + p.source_rewards.nbytes + r.nbytes + lite.nbytes) / GB:.2f} GB)")


if __name__ == "__main__":
    main()
