"""An alternative slot layout for the M-Q-M sweep, measured against the shipped kernel (not used by qmanip).

Run:  python benchmarks/layouts.py [--states 1000000] [--tile-pairs 32768] [--bucket-bits 10]

The shipped sweep reads the slots in state order and loads ``V(s')`` for each, at random
over the whole ``(S, 2)`` value table. The *destination-sorted* layout built here cuts the
states into tiles of ``tile-pairs / A`` states, and sorts each tile's reachable slots by
successor bucket (``2^bucket-bits`` states). Within a bucket the loads hit a small part of
the table. Each slot carries its successor (int32), the index of its state-action pair in
the tile (uint16) and its reward. The per-pair max / min go into a tile buffer that stays in
L2, and a finishing pass applies the M-Q-M clamp with the shipped sweep's own helpers.
The script checks that both sweeps give bit-identical results, then prints the layout's
build time and the median time of one sweep of each.
"""

from __future__ import annotations

from qmanip._defaults import own_process

own_process()  # a process qmanip owns: numba's OpenMP threads wait passively, as under the CLI

import argparse
import resource
import statistics
import time

import numpy as np
from numba import njit, prange

from qmanip import domains
from qmanip import kernels


@njit(parallel=True, cache=True)
def build_layout(next_state, reach, reward, tile, bucket_bits):
    """``(start (n_tiles + 1,), successor, pair, reward)`` of the destination-sorted layout."""
    S, A, K = next_state.shape
    n_tiles = (S + tile - 1) // tile
    n_buckets = ((S - 1) >> bucket_bits) + 1
    counts = np.zeros(n_tiles + 1, np.int64)
    for t in prange(n_tiles):
        c = 0
        for s in range(t * tile, min(S, (t + 1) * tile)):
            for a in range(A):
                for k in range(K):
                    if reach[s, a, k]:
                        c += 1
        counts[t + 1] = c
    start = np.cumsum(counts)
    n = start[-1]
    succ = np.empty(n, np.int32)
    pair = np.empty(n, np.uint16)
    rew = np.empty(n)
    for t in prange(n_tiles):
        lo, hi = t * tile, min(S, (t + 1) * tile)
        fill = np.zeros(n_buckets + 1, np.int64)
        for s in range(lo, hi):
            for a in range(A):
                for k in range(K):
                    if reach[s, a, k]:
                        fill[(next_state[s, a, k] >> bucket_bits) + 1] += 1
        for b in range(n_buckets):
            fill[b + 1] += fill[b]
        for s in range(lo, hi):
            for a in range(A):
                for k in range(K):
                    if reach[s, a, k]:
                        j = next_state[s, a, k]
                        b = j >> bucket_bits
                        i = start[t] + fill[b]
                        fill[b] += 1
                        succ[i] = j
                        pair[i] = (s - lo) * A + a
                        rew[i] = reward[s, a, k]
    return start, succ, pair, rew


@njit(parallel=True, cache=True, error_model="numpy")
def sorted_sweep(tile, start, succ, pair, rew, terminal, gamma, ub_shift, lb_shift, monotone,
                 ub_in, lb_in, v_in, ub_out, lb_out, v_out):
    """One M-Q-M (or Q-M) sweep over the destination-sorted layout; returns the sup-norm change."""
    S, A = ub_in.shape
    n_tiles = start.shape[0] - 1
    changes = np.zeros(n_tiles)
    for t in prange(n_tiles):
        lo, hi = t * tile, min(S, (t + 1) * tile)
        n_pairs = (hi - lo) * A
        buf = np.empty((n_pairs, 2))
        for q in range(n_pairs):
            buf[q, 0] = -np.inf
            buf[q, 1] = np.inf
        for i in range(start[t], start[t + 1]):
            j = succ[i]
            q = pair[i]
            r = rew[i]
            buf[q, 0] = max(buf[q, 0], (r + ub_shift) + v_in[j, 0])
            buf[q, 1] = min(buf[q, 1], (r + lb_shift) + v_in[j, 1])
        change = 0.0
        for s in range(lo, hi):  # finish as the shipped sweep does, with its helpers
            if terminal[s]:
                kernels._zero_state(s, ub_out, lb_out, v_out)
                continue
            vu = -np.inf
            vl = -np.inf
            for a in range(A):
                q = (s - lo) * A + a
                u = buf[q, 0]
                low = buf[q, 1]
                if u == -np.inf:
                    u = ub_in[s, a]
                    low = lb_in[s, a]
                change, vu, vl = kernels._settle(u, low, s, a, monotone, ub_in, lb_in, ub_out, lb_out, change,
                                                  vu, vl)
            v_out[s, 0] = gamma * vu
            v_out[s, 1] = gamma * vl
        changes[t] = change
    return changes.max()


def _median_time(fn, repeats):
    fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=1_000_000)
    ap.add_argument("--tile-pairs", type=int, default=32768, help="state-action pairs per tile (<= 65536)")
    ap.add_argument("--bucket-bits", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    if not 0 < args.tile_pairs <= 65536:
        raise SystemExit("--tile-pairs: expected 1..65536 (the pair index is uint16)")
    S, A, K = args.states, 9, 9
    p = domains.make("random", S=S, A=A, K=K, seed=0)
    r, lite = p.target_reward, p.lite_model
    tile = max(1, args.tile_pairs // A)
    small = domains.make("random", S=200, A=A, K=K, seed=1)  # compile on a small problem of the same types
    build_layout(small.next_state, small.lite_model, small.target_reward, tile, args.bucket_bits)
    t = time.perf_counter()
    layout = build_layout(p.next_state, lite, r, tile, args.bucket_bits)
    t_build = time.perf_counter() - t

    z = np.zeros((S, A))
    ub, lb, v = z + 50.0, z - 50.0, np.zeros((S, 2))
    kernels._bound_start(ub, lb, v, p.terminal, p.gamma)
    shipped = [np.empty_like(ub), np.empty_like(lb), np.empty_like(v)]
    alt = [np.empty_like(ub), np.empty_like(lb), np.empty_like(v)]
    nch = kernels.chunks_for(S, A, K)
    args_in = (p.terminal, p.gamma, 0.0, 0.0, True, ub, lb, v)
    model = kernels.lite_model(p.next_state, lite, r, p.terminal)
    params = kernels.BoundParams(p.gamma, 0.0, 0.0, True)
    c1 = kernels._bound_par(nch, model, params, ub, lb, v, *shipped)
    c2 = sorted_sweep(tile, *layout, *args_in, *alt)
    same = c1 == c2 and all(np.array_equal(x, y) for x, y in zip(shipped, alt))
    t_shipped = _median_time(lambda: kernels._bound_par(nch, model, params, ub, lb, v, *shipped), args.repeats)
    t_alt = _median_time(lambda: sorted_sweep(tile, *layout, *args_in, *alt), args.repeats)
    print(f"S = {S:,}, A = {A}, K = {K}; tiles of {tile:,} states, buckets of {2 ** args.bucket_bits:,} states")
    print("| M-Q-M sweep | layout build s | one sweep s |\n|---|---|---|")
    print(f"| shipped (state order) | - | {t_shipped:.3f} |")
    print(f"| destination-sorted | {t_build:.2f} | {t_alt:.3f} |")
    print(f"\nbit-identical results: {same}; sweeps to recover the build: "
          f"{t_build / max(t_shipped - t_alt, 1e-12):.1f}" if t_alt < t_shipped else
          f"\nbit-identical results: {same}; the sorted layout is not faster")
    print(f"peak resident memory of this process: {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.2f} GB")


if __name__ == "__main__":
    main()
