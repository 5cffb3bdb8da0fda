"""Million-state bounds end to end, sweeps against this machine's own floors, memory, learning.

Run:  python benchmarks/scale.py [--states 1000000] [--repeats 3] [--grid 100,316,1000]

Ends with the targets of issues #15 and #23, each printed as met or by how much not, against
the copy bandwidth and the gather-only kernel measured in the same run (#23's 10^7-cell grid
target needs ``--grid ...,3163``).

1. Copy bandwidth: a 2-thread numba copy and numpy's copy of a 1 GiB float64 array
   (bytes read + bytes written per second; the faster of the two is the reference).
2. ``domains.make("random", S, A=9, K=9)`` and a kernel that does nothing but a sweep's random
   loads of ``V(s')`` (the gather-only floor).
3. One sweep of value iteration, Q-M, M-Q-M, interval M-Q-M and the sources' value iteration
   (marginal time per sweep, medians over repeats) on the problem's uniform successors, against
   the gather-only floor, and on successors drawn within +-1,000 states (a grid-like, local
   family), against the copy bandwidth. The bytes a sweep must move are counted from the arrays
   it streams: per slot the successor index, the probability or reachability flag and the
   reward; per state-action the values read and written; per state the values read and written.
4. ``qm_bounds`` and ``mqm_bounds`` end to end (source value iterations included) with the
   default ``stop="decisions"`` and with ``stop="tolerance"`` (iterate to ``tol``): seconds,
   sweeps, kept sets compared pair by pair, and the bounds checked against Q* from value
   iteration (to its own proven error). Each runs first on a small problem of the same family.
5. The scalable gridworld (``domains.make("grid", n=...)``: Dollar-Euro's rules on an n x n
   grid, two sources, linear target) at 10^4, 10^5 and 10^6 cells: time and pruned fraction.
6. Peak memory (``VmHWM``) of ``Problem.load`` + bounds at S in a fresh child process, against
   the Problem's array bytes.
7. The batched learning loop's steps per second at S = 10^4 and S (4 seeds sharing the MDP):
   the loop time at two budgets, the difference over the extra steps, so the two exact
   finite-horizon evaluations of the greedy policy per seed do not count as learning time;
   then this process's peak resident memory (``resource.getrusage``).
"""

from __future__ import annotations

from qmanip._defaults import own_process

own_process()  # a process qmanip owns: numba's OpenMP threads wait passively, as under the CLI

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import warnings

import numba
import numpy as np
from numba import njit, prange

import qmanip as qm
from qmanip import domains
from qmanip import kernels
from qmanip.solve.solvers import DEFAULT_TOL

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
    _par_copy(src, dst)  # compiles, and touches dst: a first timed copy paid its page faults (1.4-1.7 GB/s)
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


def sweep_kernels(p, next_state, nch):
    """``{name: (run(n), bytes moved per sweep)}``: one compiled sweep of each kind on ``p``'s
    arrays with successors ``next_state``, started from touched, realistic tables (a table
    of zeros maps to one shared page and hides the random loads)."""
    S, A, K = p.S, p.A, p.K
    idx = next_state.dtype.itemsize
    slots, pairs = S * A * K, S * A
    rng = np.random.default_rng(3)
    r = p.target_reward
    lite = p.lite_model
    ub0 = 20.0 + rng.random((S, A))
    lb0 = -20.0 - rng.random((S, A))
    slot = kernels.slot_model(next_state, p.prob, r, p.terminal)
    q0 = rng.random((S, A))
    out = {"value iteration": (lambda n: kernels.expect_iterate(slot, p.gamma, q0, 0.0, n, nch),
                               slots * (idx + 8 + 8) + pairs * 16 + S * 16)}
    model = kernels.lite_model(next_state, lite, r, p.terminal)
    for name, mono in (("Q-M", False), ("M-Q-M", True)):
        params = kernels.BoundParams(p.gamma, 0.0, 0.0, mono)
        out[name] = ((lambda prm: lambda n: kernels.bound_iterate(model, prm, ub0, lb0, 0.0, n, nch, np.zeros(0)))(params),
                     slots * (idx + 1 + 8) + pairs * 32 + S * 32)
    lo = np.where(lite, np.maximum(p.prob - 0.05, 0.0), 0.0)
    hi = np.where(lite, np.minimum(p.prob + 0.05, 1.0), 0.0)
    iv = kernels.interval_arrays(next_state, lo, hi, np.zeros((S, A)), r, p.terminal)
    iparams = kernels.BoundParams(p.gamma, 0.0, 0.0, True, float(r.min()), float(r.max()))
    out["interval M-Q-M"] = (lambda n: kernels.interval_iterate(iv, iparams, ub0, lb0, 0.0, n, nch),
                             slots * (idx + 8 + 8 + 8) + pairs * 40 + S * 32)
    one = kernels.source_model(next_state, p.prob, p.source_rewards[:1], p.terminal)
    qs = rng.random((2, S, A))
    out["source VI (one source, +R and -R)"] = (lambda n: kernels.pm_iterate(one, p.gamma, 0.0, n, nch, q0=qs, evals=0),
                                                 slots * (idx + 8 + 8) + pairs * 32 + S * 32)
    return out


def end_to_end(p, warm):
    """Each bound method with stop="decisions" and "tolerance": rows and the kept-set check.
    ``warm`` is a small problem of the same family (same dtypes): each method and stop runs
    on it first, so no timed call pays for loading its compiled kernels."""
    rows = []
    for method in ("qm", "mqm"):
        for stop in ("decisions", "tolerance"):
            qm.compute_bounds(warm, method, stop=stop)
        res = {}
        for stop in ("decisions", "tolerance"):
            stage(f"{method}_bounds, stop={stop}, S = {p.S:,}")
            t = time.perf_counter()
            b = qm.compute_bounds(p, method, stop=stop)
            res[stop] = (time.perf_counter() - t, b, qm.prune(p, b))
        same = bool(np.array_equal(res["decisions"][2].keep, res["tolerance"][2].keep))
        subset = bool((res["decisions"][2].keep <= res["tolerance"][2].keep).all())
        for stop in ("decisions", "tolerance"):
            secs, b, pr = res[stop]
            rows.append(dict(method=method, stop=stop, seconds=secs, sweeps=b.iterations, margin=b.margin,
                             kept=pr.kept, total=pr.total, pruned=pr.pruned_fraction, same=same, subset=subset,
                             bounds=b))
    return rows


def contains(p, rows):
    """Whether every row's bounds contain Q* (value iteration, widened by its proven error)."""
    stage(f"Q* by value iteration for the containment check, S = {p.S:,}")
    sol = qm.value_iteration(p)
    live = ~p.terminal
    out = {}
    for r in rows:
        b = r["bounds"]
        out[(r["method"], r["stop"])] = bool((b.ub[live] >= sol.q[live] - sol.error).all()
                                             and (b.lb[live] <= sol.q[live] + sol.error).all())
    return out, sol.error


def memory_child(path, method):
    """Peak memory (``VmHWM``, bytes) of a fresh process after its imports, after loading
    ``path`` and after ``method``'s bounds (``ru_maxrss`` would carry this parent's peak
    across the child's exec)."""
    code = (
        "import sys, qmanip as qm\n"
        "def hwm():\n"
        "    for line in open('/proc/self/status'):\n"
        "        if line.startswith('VmHWM:'):\n"
        "            return int(line.split()[1]) * 1024\n"
        "w = qm.domains.make('random', S=50, A=9, K=9, seed=1); qm.compute_bounds(w, sys.argv[2])\n"
        "base = hwm(); p = qm.Problem.load(sys.argv[1]); load = hwm()\n"
        "qm.compute_bounds(p, sys.argv[2])\n"
        "print(base, load, hwm())\n")
    out = subprocess.run([sys.executable, "-c", code, path, method], check=True, capture_output=True, text=True)
    return [int(x) for x in out.stdout.split()]


def verdict(value, target, lower_is_better=True):
    if (value <= target) if lower_is_better else (value >= target):
        return "yes"
    return f"no ({value / target:.2f}x the target)" if lower_is_better else f"no ({value / target:.0%} of the target)"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sweeps", type=int, default=5)
    ap.add_argument("--grid", default="100,316,1000", help="grid sides n (n*n cells), comma-separated")
    ap.add_argument("--sweeps-only", action="store_true", help="stop after the sweep tables")
    ap.add_argument("--no-learning", action="store_true", help="skip the learning loop")
    args = ap.parse_args()
    targets = []  # issue #15's
    later = []  # issue #23's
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
    warm = domains.make("random", S=50, A=A, K=K, seed=1)
    qm.value_iteration(warm, max_sweeps=2)  # compile or load the kernels before any timing
    qm.mqm_bounds(warm)
    qm.qm_bounds(warm)
    nch = kernels.chunks_for(S, A, K)
    slots = S * A * K

    # the floor: the random loads of V(s') alone
    v = np.random.default_rng(2).random((S, 2))
    _gathers_only(nch, p.next_state[:10], v)
    stage("gather-only kernel")
    gather_s = statistics.median(_timed(lambda: _gathers_only(nch, p.next_state, v)) for _ in range(args.repeats))
    rng = np.random.default_rng(1)
    own = np.broadcast_to(np.arange(S, dtype=p.next_state.dtype)[:, None, None], p.next_state.shape)
    local = np.clip(own + rng.integers(-1000, 1001, size=own.shape), 0, S - 1).astype(p.next_state.dtype)
    del own
    print(f"\nS = {S:,}, A = {A}, K = {K} ({slots:,} slots, {p.next_state.dtype.itemsize}-byte indices), built in "
          f"{t_make:.1f} s; {numba.get_num_threads()} threads; the {2 * slots / 1e6:.0f} M random loads of V(s') "
          f"alone (gather-only kernel): {gather_s:.3f} s")
    print("\n| sweep | GB moved | uniform successors s | x gather-only | local (+-1,000) successors s | "
          "of copy bandwidth, local |\n|---|---|---|---|---|---|")
    uni = sweep_kernels(p, p.next_state, nch)
    loc = sweep_kernels(p, local, nch)
    for name, (fn, nbytes) in uni.items():
        stage(f"{name} sweeps")
        fn(1)
        ts = sweep_time(fn, args.sweeps, args.repeats)
        fl = loc[name][0]
        fl(1)
        tl = sweep_time(fl, args.sweeps, args.repeats)
        share = nbytes / tl / GB / ref
        print(f"| {name} | {nbytes / GB:.2f} | {ts:.3f} | {ts / gather_s:.2f} | {tl:.3f} | {100 * share:.0f}% |")
        targets.append((f"{name} sweep within 1.2x of the gather-only kernel (uniform)",
                        f"{ts / gather_s:.2f}x", verdict(ts / gather_s, 1.2)))
        targets.append((f"{name} sweep >= 50% of copy bandwidth (local)", f"{100 * share:.0f}%",
                        verdict(share, 0.5, lower_is_better=False)))
        if name == "interval M-Q-M":
            later.append((f"{name} sweep >= 25% of copy bandwidth (local)", f"{100 * share:.0f}%",
                          verdict(share, 0.25, lower_is_better=False)))
    del uni, loc, local
    if args.sweeps_only:
        _targets(targets, later)
        return

    print("\nwhole qm_bounds / mqm_bounds calls, source value iterations included; 'same kept' compares "
          "the two stops pair by pair")
    rows = end_to_end(p, domains.make("random", S=1000, A=A, K=K, seed=1))  # >= SETTLE_MIN_SLOTS: the settling path warms too
    ok, err = contains(p, rows)
    print(f"\n| method | stop | seconds | sweeps | margin | kept | pruned pairs | same kept | contains Q* "
          f"(+-{err:.1e}) |\n|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['method']} | {r['stop']} | {r['seconds']:.1f} | {r['sweeps']} | {r['margin']:.1e} | "
              f"{r['kept']:,} | {r['total'] - r['kept']:,} | {'yes' if r['same'] else 'no'} | "
              f"{'yes' if ok[(r['method'], r['stop'])] else 'NO'} |")
        if r["stop"] == "decisions":
            targets.append((f"{r['method']}_bounds at S = {S:,} end to end <= 15 s", f"{r['seconds']:.1f} s "
                            f"({r['seconds'] / gather_s:.0f} gather-only sweeps)", verdict(r["seconds"], 15.0)))
            later.append((f"{r['method']}_bounds at S = {S:,} end to end <= 15 s, same kept set as full precision",
                          f"{r['seconds']:.1f} s, {'same' if r['same'] else 'NOT the same'} kept set",
                          verdict(r["seconds"], 15.0) if r["same"] else "no"))
            targets.append((f"{r['method']}_bounds: kept set as stop='tolerance' (or smaller), Q* contained",
                            "same" if r["same"] else ("smaller" if r["subset"] else "LARGER"),
                            "yes" if r["subset"] and ok[(r["method"], "decisions")] else "no"))
    del rows

    sides = [int(x) for x in args.grid.split(",") if x]
    print("\nthe gridworld, domains.make('grid', n=...): two sources, target R1 + R2, reward cells every 16 cells")
    print("| cells | method | decisions s | tolerance s | pruned % | same kept |\n|---|---|---|---|---|---|")
    for n in sides:
        stage(f"grid n = {n}")
        g = domains.make("grid", n=n)
        rows = end_to_end(g, domains.make("grid", n=100))
        for dec, full in zip(rows[0::2], rows[1::2]):
            print(f"| {g.S:,} | {dec['method']} | {dec['seconds']:.2f} | {full['seconds']:.2f} | "
                  f"{100 * dec['pruned']:.1f} | {'yes' if dec['same'] else 'no'} |")
            if g.S >= 10**6:
                targets.append((f"grid, {g.S:,} cells: {dec['method']}_bounds end to end <= 15 s",
                                f"{dec['seconds']:.1f} s, {100 * dec['pruned']:.1f}% pruned", verdict(dec["seconds"], 15.0)))
            if g.S >= 10**7:
                later.append((f"grid, {g.S:,} cells: {dec['method']}_bounds end to end <= 60 s",
                              f"{dec['seconds']:.1f} s, {100 * dec['pruned']:.1f}% pruned", verdict(dec["seconds"], 60.0)))
        del g

    stage(f"memory: Problem.load + bounds in a fresh process, S = {S:,}")
    arrays = sum(a.nbytes for a in (p.next_state, p.prob, p.source_rewards, p.terminal, p.initial))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "random.npz")
        p.save(path)
        print(f"\n| peak memory, fresh process | GB | x the Problem's {arrays / GB:.2f} GB of arrays |\n|---|---|---|")
        for method in ("qm", "mqm"):
            base, load, peak = memory_child(path, method)
            if method == "qm":
                print(f"| interpreter + imports | {base / GB:.2f} | |")
                print(f"| after Problem.load | {load / GB:.2f} | {load / arrays:.2f} |")
            print(f"| after {method}_bounds (load + bounds) | {peak / GB:.2f} | {peak / arrays:.2f} |")
            targets.append((f"peak memory of load + {method}_bounds <= 1.5x the arrays", f"{peak / arrays:.2f}x",
                            verdict(peak / arrays, 1.5)))
            later.append(targets[-1])
    if args.no_learning:
        _targets(targets, later)
        return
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
          f"(the S = {S:,} problem's own arrays: {(p.next_state.nbytes + p.prob.nbytes + p.source_rewards.nbytes + p.target_reward.nbytes + p.lite_model.nbytes) / GB:.2f} GB)")
    _targets(targets, later)


def _targets(targets, later):
    """Print issue #15's targets and then #23's, each ``(name, measured, met)``."""
    for issue, rows in (("#15", targets), ("#23", later)):
        print(f"\n## issue {issue} targets, this run\n\n| target | measured | met |\n|---|---|---|")
        for name, value, ok in rows:
            print(f"| {name} | {value} | {ok} |")



if __name__ == "__main__":
    main()
