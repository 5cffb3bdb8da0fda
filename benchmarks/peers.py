"""qmanip's value iteration against pymdptoolbox's ``ValueIteration`` on the same random MDPs.

Run:  python benchmarks/peers.py [--sizes 1000 10000 100000] [--epsilon 1e-6]

pymdptoolbox is installed on first use into ``benchmarks/.peers`` (``pip install --target``),
never as a dependency of qmanip. qmanip stops when a sweep changes Q by at most
``epsilon (1 - gamma) / gamma`` in sup-norm; pymdptoolbox's own rule (the *span* of the
change in V below that number) stops after about 20 sweeps here with V still far from V*
(it targets an epsilon-optimal policy, not accurate values), so it is given the same number
of sweeps instead: both run synchronous value iteration from V = 0 for the same sweeps, and
so reach the same tolerance. Each result is then checked independently:
one more Bellman backup of each solution bounds its distance to Q* (``||Q - Q*|| <= gamma /
(1 - gamma) ||T V - V||``), and the two Q tables must agree within the sum of those bounds.
Times are the solve alone (median of repeats), not building the inputs.
"""

from __future__ import annotations

from qmanip._defaults import own_process

own_process()  # a process qmanip owns: numba's OpenMP threads wait passively, as under the CLI

import argparse
import importlib
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

import qmanip as qm
from qmanip import domains

PEERS = Path(__file__).resolve().parent / ".peers"


def load_mdptoolbox():
    """pymdptoolbox's ``mdp`` module, with two set-up steps replaced (see below)."""
    if not (PEERS / "mdptoolbox").exists():
        subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(PEERS),
                        "pymdptoolbox"], check=True)
    sys.path.insert(0, str(PEERS))
    mdp = importlib.import_module("mdptoolbox.mdp")
    # Its constructor validates P by summing sparse rows into an (S, S) dense array (74 GiB at
    # S = 1e5 with numpy 2) and bounds the iteration count by a Python loop over states that
    # takes minutes at S = 1e4. Our inputs are valid by construction (a qmanip Problem), and
    # the stopping rule does not depend on that bound, so both are skipped: only run(), the
    # algorithm itself, is timed.
    mdp._util.check = lambda *a, **k: None

    def no_bound(self, epsilon):
        pass  # keep the max_iter given to the constructor

    mdp.ValueIteration._boundIter = no_bound
    return mdp


def to_sparse(p):
    """pymdptoolbox inputs: ``A`` sparse ``(S, S)`` matrices and expected rewards ``(S, A)``."""
    S, A, K = p.next_state.shape
    rows = np.repeat(np.arange(S), K)
    P = []
    for a in range(A):
        m = sp.csr_matrix((p.prob[:, a, :].ravel(), (rows, p.next_state[:, a, :].ravel())), shape=(S, S))
        P.append(m)
    R = (p.prob * p.target_reward).sum(axis=2)
    return P, R


def backup_gap(P, R, V, gamma):
    """``||T V - V||_inf`` and ``Q = R + gamma P V``."""
    Q = np.stack([R[:, a] + gamma * (P[a] @ V) for a in range(len(P))], axis=1)
    return float(np.abs(Q.max(axis=1) - V).max()), Q


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1_000, 10_000, 100_000])
    ap.add_argument("--epsilon", type=float, default=1e-6)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    mdp = load_mdptoolbox()
    gamma = 0.9
    thresh = args.epsilon * (1 - gamma) / gamma
    qm.value_iteration(domains.make("random", S=50, A=9, K=3, seed=0))  # load the kernels
    rows = []
    for S in args.sizes:
        # no terminal states: pymdptoolbox has no notion of them
        p = domains.make("random", S=S, A=9, K=9, terminals=0, seed=1, gamma=gamma)
        P, R = to_sparse(p)
        t_ours, t_peer = [], []
        for _ in range(args.repeats):
            t = time.perf_counter()
            ours = qm.value_iteration(p, tol=thresh)
            t_ours.append(time.perf_counter() - t)
            # the same number of synchronous sweeps from V = 0: the same accuracy by construction
            vi = mdp.ValueIteration(P, R, gamma, epsilon=1e-300, max_iter=ours.sweeps)
            t = time.perf_counter()
            vi.run()
            t_peer.append(time.perf_counter() - t)
        V_peer = np.asarray(vi.V, dtype=np.float64)
        gap_peer, Q_peer = backup_gap(P, R, V_peer, gamma)
        gap_ours, _ = backup_gap(P, R, ours.v, gamma)
        err_peer = gamma / (1 - gamma) * gap_peer
        err_ours = max(ours.error, gamma / (1 - gamma) * gap_ours)
        diff = float(np.abs(ours.q - Q_peer).max())
        assert diff <= err_ours + err_peer + 1e-12, (S, diff, err_ours, err_peer)
        rows.append((S, ours.sweeps, statistics.median(t_ours), vi.iter, statistics.median(t_peer), diff,
                     err_ours + err_peer))
    print("| S | qmanip sweeps | qmanip s | pymdptoolbox iterations | pymdptoolbox s | ratio | max |Q diff| "
          "| allowed (sum of proven errors) |\n|---|---|---|---|---|---|---|---|")
    for S, sw, to, it, tp, d, allowed in rows:
        print(f"| {S:,} | {sw} | {to:.4f} | {it} | {tp:.4f} | {tp / to:.1f}x | {d:.2e} | {allowed:.2e} |")
    print(f"\nA = 9, K = 9 successors, gamma = {gamma}, epsilon = {args.epsilon} (tolerance {thresh:.2e}); "
          f"peak resident memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.2f} GB")


if __name__ == "__main__":
    main()
