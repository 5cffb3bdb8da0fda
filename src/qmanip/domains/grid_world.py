"""A scalable gridworld: Dollar-Euro's rules on an ``n x n`` grid with many reward cells.

``n * n`` states, 4 actions (0 up, 1 down, 2 left, 3 right). A move goes the intended way
with probability ``intended`` (0.8) and veers a quarter turn clockwise with the rest (up to
right, right to down, ...): two successors per state-action, as Dollar-Euro at SBF 2. A move
off the grid stays put (the two slots may then name one successor). Reward cells
sit on a lattice every ``spacing`` cells (rows and columns ``spacing // 2, spacing // 2 +
spacing, ...``) and are terminal; their kinds cycle along the lattice: a dollar cell pays
``R1 = 1``, a euro cell ``R2 = 1``, a shared cell ``R1 = R2 = 0.6``, on entering. Every other
transition pays the living reward -0.0001 in each source. Target ``R1 + R2``; gamma 0.95;
episode cap ``4 * spacing``; the start is the non-terminal cell nearest the centre.

Built with whole-array operations (memory ``O(n^2)``, int32 indices): ``n = 1000`` is a
million states in about a second. Deterministic given its options: no seed is drawn.
"""

from __future__ import annotations

import numpy as np

from qmanip._defaults import GRID_SIDE, GRID_SPACING
from qmanip.model.combine import Linear
from qmanip.model.problem import Problem

__all__ = ["build"]

MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])
LIVING = -0.0001
#: (R1, R2) paid on entering a reward cell of each kind: dollar, euro, shared.
PAYS = np.array([(1.0, 0.0), (0.0, 1.0), (0.6, 0.6)])


#: The grid's side when none is given (10^4 cells), and the reward cells' spacing.
DEFAULT_SIDE, DEFAULT_SPACING = GRID_SIDE, GRID_SPACING


def build(n: int = DEFAULT_SIDE, spacing: int | None = None, intended: float = 0.8, gamma: float = 0.95,
          max_steps: int | None = None) -> Problem:
    """The ``n x n`` gridworld (module docstring); ``spacing`` defaults to :data:`DEFAULT_SPACING`, or
    ``n`` when smaller."""
    if not (isinstance(n, (int, np.integer)) and n >= 2):
        raise ValueError(f"n: expected an integer >= 2, got {n!r}")
    if spacing is None:  # DEFAULT_SPACING, or the whole side of a smaller grid
        spacing = min(DEFAULT_SPACING, n) if isinstance(n, (int, np.integer)) else DEFAULT_SPACING
    if not (isinstance(spacing, (int, np.integer)) and 2 <= spacing <= n):
        raise ValueError(f"spacing: expected an integer in 2..n={n}, got {spacing!r}")
    if not 0.0 <= intended <= 1.0:
        raise ValueError(f"intended: expected a probability, got {intended!r}")
    S = n * n
    from qmanip._memory import problem_bytes, require

    require(2 * problem_bytes(S, 4, 2, 2), f"grid: side {n:,} ({S:,} cells)", error=ValueError)
    r, c = np.divmod(np.arange(S, dtype=np.int64), n)
    dest = (np.clip(r[:, None] + MOVES[:, 0], 0, n - 1) * n + np.clip(c[:, None] + MOVES[:, 1], 0, n - 1))
    veer = np.array([3, 2, 0, 1])                                             # clockwise of up, down, left, right
    nxt = np.stack([dest, dest[:, veer]], axis=2).astype(np.int32)            # (S, 4, 2): intended, veered
    prob = np.broadcast_to(np.array([intended, 1.0 - intended]), (S, 4, 2)).copy()
    lattice = ((r % spacing) == spacing // 2) & ((c % spacing) == spacing // 2)
    kind = np.where(lattice, ((r // spacing) + (c // spacing)) % 3, -1)      # -1: an ordinary cell
    pay = np.where(kind[:, None] >= 0, PAYS[np.maximum(kind, 0)], LIVING)     # (S, 2): paid on entering
    rewards = np.ascontiguousarray(np.moveaxis(pay[nxt], -1, 0))              # (2, S, 4, 2)
    terminal = lattice
    prob[terminal] = 0.0
    prob[terminal, :, 0] = 1.0
    nxt[terminal] = np.flatnonzero(terminal).astype(np.int32)[:, None, None]
    rewards[:, terminal] = 0.0
    centre = (n // 2) * n + n // 2
    start = centre if not terminal[centre] else centre + 1
    initial = np.zeros(S)
    initial[start] = 1.0
    return Problem(next_state=nxt, prob=prob, source_rewards=rewards, terminal=terminal, initial=initial,
                   gamma=gamma, combination=Linear([1.0, 1.0]), max_steps=max_steps or 4 * spacing,
                   name="grid")
