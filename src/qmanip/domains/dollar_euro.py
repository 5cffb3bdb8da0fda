"""Dollar-Euro (paper, appendix "Domain Information"; layout of the reference code).

A 5x9 grid, 45 states, 4 actions (0 up, 1 down, 2 left, 3 right; a move off the grid
stays put). Start (0, 4). Terminal cells: (0, 0) dollar, ``R1 = 1, R2 = 0``; (0, 8) euro,
``R1 = 0, R2 = 1``; (4, 4) both, ``R1 = R2 = 0.6``, paid on entering. Every other
transition pays the living reward -0.0001 in each source. Base dynamics: the intended
move with probability 0.7, each other direction 0.1 (successors that coincide are merged).
Target ``R1 + R2``; gamma 0.939; episode cap 30.

``rewards="reference"`` follows the authors' code, where the bounds and the learner read
different rewards: the learner is paid on entering a cell (-0.0001 an ordinary cell, 1.0 at
(0, 0), 1.0 at (0, 8), 1.2 at (4, 4)), while the sources the bounds read (a data file of
theirs, not shipped) pay only on a few entering transitions and nothing elsewhere. qmanip
rebuilds that file's pattern: ``R1 = 1`` on the intended moves into (0, 0) (left from (0, 1),
up from (1, 0)), ``R2 = 1`` on those into (0, 8) (right from (0, 7), up from (1, 8)),
``R1 = R2 = 0.6`` on those into (4, 4) (down from (3, 4), right from (4, 3), left from (4, 5)).
The build then returns two Problems: the one the bounds read and the one the learner meets.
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
#: The reference learner's reward on entering each kind of cell (the authors' code).
REFERENCE_ENTER = {"$": 1.0, "E": 1.0, "B": 1.2}
#: The reference sources' paying transitions: (row, col, action) into each terminal, and (R1, R2).
REFERENCE_PAYS = [((0, 1, 2), (1.0, 0.0)), ((1, 0, 0), (1.0, 0.0)), ((0, 7, 3), (0.0, 1.0)), ((1, 8, 0), (0.0, 1.0)),
                  ((3, 4, 1), (0.6, 0.6)), ((4, 3, 3), (0.6, 0.6)), ((4, 5, 2), (0.6, 0.6))]


def _destinations() -> np.ndarray:
    """``(S, 4)``: the cell each direction leads to (off-grid moves stay)."""
    L = LAYOUT
    r, c = np.divmod(np.arange(L.rows * L.cols), L.cols)
    nr = np.clip(r[:, None] + MOVES[None, :, 0], 0, L.rows - 1)
    nc = np.clip(c[:, None] + MOVES[None, :, 1], 0, L.cols - 1)
    return nr * L.cols + nc


def _reference_rewards(kinds, dest):
    """``(sources (2, S, A, S), learner (1, S, A, S))`` of the authors' code (module docstring)."""
    S, A = dest.shape
    R = np.zeros((2, S, A, S))
    for (r, c, a), pay in REFERENCE_PAYS:
        s = LAYOUT.state(r, c)
        R[:, s, a, dest[s, a]] = pay
    enter = np.array([REFERENCE_ENTER.get(k, LIVING) for k in kinds])
    return R, np.broadcast_to(enter, (1, S, A, S))


def build(intended: float = 0.7, gamma: float = 0.939, max_steps: int = 30,
          rewards: str = "paper") -> Problem | tuple[Problem, Problem]:
    """The base Dollar-Euro problem (before SBF); with ``rewards="reference"`` the pair
    ``(problem the bounds read, problem the learner meets)`` (module docstring)."""
    if not 0.0 <= intended <= 1.0:
        raise ValueError(f"intended: expected a probability, got {intended!r}")
    L = LAYOUT
    S, A = L.rows * L.cols, 4
    dest = _destinations()                                          # (S, 4): outcome of each direction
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
    kw = dict(gamma=gamma, terminal=terminal, initial=init, max_steps=max_steps, name="dollar-euro")
    if rewards == "paper":
        return Problem.from_dense(T, R, combination=Linear([1.0, 1.0]), **kw)
    sources, learner = _reference_rewards(kinds, dest)
    return (Problem.from_dense(T, sources, combination=Linear([1.0, 1.0]), **kw),
            Problem.from_dense(T, learner, combination=Linear([1.0]), **kw))
