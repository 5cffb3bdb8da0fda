"""Race Track (paper, appendix "Domain Information"; layout of the reference code).

A 7x7 grid, 49 states, rows top to bottom::

    G____XX
    G______
    XX_____
    XXXXX__
    XX_____
    _______
    S___XXX

7 actions: 0 stay, 1 up 1, 2 up 2, 3 right 1, 4 right 2, 5 left 1, 6 left 2. A move is
clipped at the grid's edge; entering or passing through a wall ``X`` ends the episode in
that wall cell (a crash: walls are terminal), and reaching the goal ``G`` ends it there.
Sources: ``R1`` avoid obstacles (-0.5 on a crash, +0.2 otherwise); ``R2`` terminate (+2 on
reaching the goal, -4 for staying at the start, -0.3 otherwise); ``R3`` stay put (+3 for
staying at the start). Base dynamics: the intended outcome with probability 0.88, the rest
spread evenly over the other actions' distinct outcomes. Target ``R1 + R2 + R3``; gamma 0.88;
episode cap 30. (The reference code wraps column 7 into the next row; this does not.)

The authors' code (``dynamics="reference"``, ``rewards="reference"``):

- a move's landing cell is index arithmetic ``row * 7 + col``: a two-cell move checks only
  where it lands (it can jump over a wall), a move off the right edge lands in the next row
  (off the left edge, in the previous row), and a landing index outside the grid stays put;
  landing on a wall is a crash (walls and goals are terminal). The intended landing has
  probability 0.88; the other distinct landings of the seven actions share 0.12 equally.
- the sources pay on entering a cell: ``R1`` +3 into the start cell; ``R2`` +0.2 into an
  ordinary cell or the start, -0.5 into a wall; ``R3`` +2 into a goal, -0.3 into an ordinary
  cell, +0.3 into a wall, -4 into the start. Net target: -0.1 ordinary, -0.2 wall, 2.0 goal,
  -0.8 start.
"""

from __future__ import annotations

import numpy as np

from qmanip.domains.grid import GridLayout, grid_cells
from qmanip.model.combine import Linear
from qmanip.model.problem import Problem

ROWS = ["G____XX", "G______", "XX_____", "XXXXX__", "XX_____", "_______", "S___XXX"]
ACTIONS = ("stay", "up 1", "up 2", "right 1", "right 2", "left 1", "left 2")
STEPS = [(0, 0, 0), (-1, 0, 1), (-1, 0, 2), (0, 1, 1), (0, 1, 2), (0, -1, 1), (0, -1, 2)]
_cells = grid_cells(ROWS)
LAYOUT = GridLayout(
    "race-track", _cells, (6, 0),
    tuple((int(r), int(c)) for r, c in zip(*np.nonzero(np.isin(_cells, ["G", "X"])))), ACTIONS)


def outcome(row: int, col: int, action: int) -> tuple[int, int]:
    """Cell reached by ``action`` from ``(row, col)``: clipped, stopping at the first wall or goal."""
    dr, dc, n = STEPS[action]
    for _ in range(n):
        nr, nc = row + dr, col + dc
        if not (0 <= nr < LAYOUT.rows and 0 <= nc < LAYOUT.cols):
            break
        row, col = nr, nc
        if LAYOUT.cells[row, col] in "GX":
            break
    return row, col


def reference_outcome(state: int, action: int) -> int:
    """The authors' landing cell: index arithmetic, no clipping, no check of passed cells."""
    dr, dc, n = STEPS[action]
    row, col = LAYOUT.cell(state)
    j = (row + dr * n) * LAYOUT.cols + (col + dc * n)
    return j if 0 <= j < LAYOUT.rows * LAYOUT.cols else state


def _reference_transitions(dest, intended):
    """The authors' ``T``: the intended landing ``intended``, the other distinct landings share the rest."""
    S, A = dest.shape
    T = np.zeros((S, A, S))
    for s in range(S):
        outs = np.unique(dest[s])
        for a in range(A):
            others = outs[outs != dest[s, a]]
            T[s, a, others] = (1.0 - intended) / max(len(others), 1)
            T[s, a, dest[s, a]] = 1.0 - T[s, a, others].sum()
    return T


def _reference_rewards(kinds, start):
    S = kinds.size
    wall, goal = kinds == "X", kinds == "G"
    ordinary = ~wall & ~goal
    into = np.zeros((3, S))
    into[0, start] = 3.0
    into[1] = np.where(wall, -0.5, np.where(goal, 0.0, 0.2))
    into[2] = np.where(goal, 2.0, np.where(wall, 0.3, np.where(ordinary, -0.3, 0.0)))
    into[2, start] = -4.0
    return np.broadcast_to(into[:, None, None, :], (3, S, len(ACTIONS), S))


def build(intended: float = 0.88, gamma: float = 0.88, max_steps: int = 30, dynamics: str = "paper",
          rewards: str = "paper") -> Problem:
    """The base Race Track problem (before SBF); ``dynamics`` and ``rewards`` pick the paper's
    or the authors' version (module docstring)."""
    if not 0.0 <= intended <= 1.0:
        raise ValueError(f"intended: expected a probability, got {intended!r}")
    L = LAYOUT
    S, A = L.rows * L.cols, len(ACTIONS)
    land = reference_outcome if dynamics == "reference" else (lambda s, a: L.state(*outcome(*L.cell(s), a)))
    dest = np.array([[land(s, a) for a in range(A)] for s in range(S)])  # 49 x 7 table
    if dynamics == "reference":
        T = _reference_transitions(dest, intended)
    else:
        T = np.zeros((S, A, S))
        for s in range(S):
            outs = np.unique(dest[s])
            for a in range(A):
                others = outs[outs != dest[s, a]]
                T[s, a, dest[s, a]] = intended if others.size else 1.0
                if others.size:
                    T[s, a, others] += (1.0 - intended) / others.size
    kinds = L.cells.ravel()
    terminal = np.isin(kinds, ["G", "X"])
    ends = np.flatnonzero(terminal)
    T[terminal] = 0.0
    T[ends, :, ends] = 1.0
    start = L.state(*L.start)
    crash = kinds == "X"
    goal = kinds == "G"
    stay_start = np.zeros((S, A, S), bool)
    stay_start[start, :, start] = True
    if rewards == "reference":
        R = _reference_rewards(kinds, start)
    else:
        R1 = np.where(crash[None, None, :], -0.5, 0.2) * np.ones((S, A, S))
        R2 = np.where(goal[None, None, :], 2.0, -0.3) * np.ones((S, A, S))
        R2[stay_start] = -4.0
        R3 = np.where(stay_start, 3.0, 0.0)
        R = np.stack([R1, R2, R3])
    init = np.zeros(S)
    init[start] = 1.0
    return Problem.from_dense(T, R, gamma=gamma, terminal=terminal, initial=init,
                              combination=Linear([1.0, 1.0, 1.0]), max_steps=max_steps, name="race-track")
