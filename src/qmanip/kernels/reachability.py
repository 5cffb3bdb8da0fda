"""The states a policy reaches from the start through the lite model (breadth first).
"""

from __future__ import annotations

import numpy as np

from qmanip.kernels.jitcache import njit
from qmanip.kernels.prefetch import prefetch, prefetch_row

__all__ = ["reachable_states"]


#: How far down its queue :func:`reachable_states` hints a state's slot rows into the caches.
REACH_AHEAD = 16


@njit(cache=True)
def reachable_states(next_state, reach, terminal, start, policy):
    """States reachable from ``start`` (bool ``(S,)``) following ``policy`` (``(S,)`` ints, or
    ``-1`` everywhere for all actions) through reachable slots; terminal states end paths.

    Breadth first, so that the states to expand next are known a while ahead: the slot rows of
    the state ``REACH_AHEAD`` places down the queue are hinted into the caches, its policy entry
    twice as far (10^6 random states and a policy: 0.14 s a call, against 0.30 s depth first
    without hints; benchmarks/RESULTS.md)."""
    S, A, K = next_state.shape
    seen = start.copy()
    queue = np.empty(S, dtype=np.int64)  # each state enters at most once
    tail = 0
    for s in range(S):
        if seen[s]:
            queue[tail] = s
            tail += 1
    head = 0
    while head < tail:
        if head + 2 * REACH_AHEAD < tail:
            prefetch(policy, queue[head + 2 * REACH_AHEAD])
        if head + REACH_AHEAD < tail:
            ahead = queue[head + REACH_AHEAD]
            b = policy[ahead]
            prefetch_row(next_state, ahead, max(b, 0))
            prefetch_row(reach, ahead, max(b, 0))
        s = queue[head]
        head += 1
        if terminal[s]:
            continue
        for a in range(A):
            if policy[s] >= 0 and a != policy[s]:
                continue
            for k in range(K):
                if reach[s, a, k]:
                    j = next_state[s, a, k]
                    if not seen[j]:
                        seen[j] = True
                        queue[tail] = j
                        tail += 1
    return seen
