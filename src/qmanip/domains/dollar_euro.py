"""Dollar-Euro (paper, appendix "Domain Information"; layout of the reference code).

A 5x9 grid, 45 states, 4 actions (0 up, 1 down, 2 left, 3 right; a move off the grid
stays put). Start (0, 4). Terminal cells: (0, 0) dollar, ``R1 = 1, R2 = 0``; (0, 8) euro,
``R1 = 0, R2 = 1``; (4, 4) both, ``R1 = R2 = 0.6``, paid on entering. Every other
transition pays the living reward -0.0001 in each source. Base dynamics: the intended
move with probability 0.7, each other direction 0.1 (successors that coincide are merged).
Target ``R1 + R2``; gamma 0.939; episode cap 30.
"""

from __future__ import annotations

import numpy as np

from ..combine import Linear
from ..problem import Problem
from .grid import GridLayout, grid_cells

ROWS = ["$...S...E", ".........", ".........", ".........", "....B...."]
MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])
LAYOUT = GridLayout("dollar-euro", grid_cells(ROWS), (0, 4), ((0, 0), (0, 8), (4, 4)),
                    ("up", "down", "left", "right"))
PAYOFF = {"$": (1.0, 0.0), "E": (0.0, 1.0), "B": (0.6, 0.6)}
LIVING = -0.0001


def build(intended: float = 0.7, gamma: float = 0.939, max_steps: int = 30) -> Problem:
    """The base Dollar-Euro problem (before SBF)."""
    if not 0.0 <= intended <= 1.0:
        raise ValueError(f"intended: expected a probability, got {intended!r}")
    L = LAYOUT
    S, A = L.rows * L.cols, 4
    r, c = np.divmod(np.arange(S), L.cols)
    nr = np.clip(r[:, None] + MOVES[None, :, 0], 0, L.rows - 1)
    nc = np.clip(c[:, None] + MOVES[None, :, 1], 0, L.cols - 1)
    dest = nr * L.cols + nc                                         # (S, 4): outcome of each direction
    other = (1.0 - intended) / 3.0
    T = np.zeros((S, A, S))
    for a in range(A):                                              # 4 actions x 4 outcomes
        for b in range(A):
            T[np.arange(S), a, dest[:, b]] += intended if a == b else other
    kinds = L.cells.ravel()
    terminal = np.isin(kinds, list(PAYOFF))
    T[terminal] = 0.0
    ends = np.flatnonzero(terminal)
    T[ends, :, ends] = 1.0                                          # self-loops, never read
    R = np.full((2, S, A, S), LIVING)
    for kind, pay in PAYOFF.items():
        cell = np.flatnonzero(kinds == kind)[0]
        R[:, :, :, cell] = np.array(pay)[:, None, None]
    init = np.zeros(S)
    init[L.state(*L.start)] = 1.0
    return Problem.from_dense(T, R, gamma=gamma, terminal=terminal, initial=init,
                              combination=Linear([1.0, 1.0]), max_steps=max_steps, name="dollar-euro")
