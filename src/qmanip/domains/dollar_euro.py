"""Dollar-Euro (paper, appendix "Domain Information"; layout of the reference code).

A 5x9 grid, 45 states, 4 actions (0 up, 1 down, 2 left, 3 right; a move off the grid
stays put). Start (0, 4). Terminal cells: (0, 0) dollar, ``R1 = 1, R2 = 0``; (0, 8) euro,
``R1 = 0, R2 = 1``; (4, 4) both, ``R1 = R2 = 0.6``, paid on entering. Every other
transition pays the living reward -0.0001 in each source. Base dynamics: the intended
move with probability 0.7, each other direction 0.1 (successors that coincide are merged).
Target ``R1 + R2``; gamma 0.939; episode cap 30.

``dynamics="reference"``: the base of the authors' stored runs (their per-run arrays are
restrictions of it; the text file in their repository holds the 0.7 / 0.1 base instead). Each
direction's outcome has weight 107 if intended, else 6.5, normalised (0.84585 and 0.051383),
an off-grid direction's outcome being "stay". A corner cell differs: moving into the grid, the
intended cell 107, "stay" 25 and the other in-grid neighbour 6.5; moving off the grid, "stay"
100 and each in-grid neighbour 6.5.

``rewards="reference"`` follows the authors' code, where the bounds and the learner read
different rewards: the learner is paid on entering a cell (-0.0001 an ordinary cell, 1.0 at
(0, 0), 1.0 at (0, 8), 1.2 at (4, 4)), while the sources the bounds read (a data file of
theirs, not shipped, with three entries overwritten by their code) pay -0.0001 on every
transition except these (``R1``, ``R2``): (1, 0) on the intended moves into (0, 0) (left from
(0, 1), up from (1, 0)); (0, 1) on those into (0, 8) (right from (0, 7), up from (1, 8));
(0.6, 0.6) on those into (4, 4) (down from (3, 4), right from (4, 3), left from (4, 5)); and
(0.65, 0.65) on the slip from (3, 4) into (4, 4) while moving left. The build then returns two
Problems: the one the bounds read and the one the learner meets.
"""

from __future__ import annotations

import numpy as np

from qmanip.domains.grid import GridLayout, grid_cells
from qmanip.model.combine import Linear
from qmanip.model.problem import Problem

ROWS = ["$...S...E", ".........", ".........", ".........", "....B...."]
MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])
LAYOUT = GridLayout("dollar-euro", grid_cells(ROWS), (0, 4), ((0, 0), (0, 8), (4, 4)),
                    ("up", "down", "left", "right"))
PAYOFF = {"$": (1.0, 0.0), "E": (0.0, 1.0), "B": (0.6, 0.6)}
LIVING = -0.0001
#: The reference learner's reward on entering each kind of cell (the authors' code).
REFERENCE_ENTER = {"$": 1.0, "E": 1.0, "B": 1.2}
#: The reference sources' paying transitions: ((row, col), action, (row', col')) and (R1, R2).
REFERENCE_PAYS = [(((0, 1), 2, (0, 0)), (1.0, 0.0)), (((1, 0), 0, (0, 0)), (1.0, 0.0)),
                  (((0, 7), 3, (0, 8)), (0.0, 1.0)), (((1, 8), 0, (0, 8)), (0.0, 1.0)),
                  (((3, 4), 1, (4, 4)), (0.6, 0.6)), (((4, 3), 3, (4, 4)), (0.6, 0.6)),
                  (((4, 5), 2, (4, 4)), (0.6, 0.6)), (((3, 4), 2, (4, 4)), (0.65, 0.65))]
#: The stored runs' base: an outcome's weight when intended, and when not (``dynamics="reference"``).
REFERENCE_WEIGHTS = (107.0, 6.5)
#: A corner cell's weights moving into the grid: (intended, stay, the other in-grid neighbour).
REFERENCE_CORNER_INTO = (107.0, 25.0, 6.5)
#: A corner cell's weights moving off the grid: (stay, each in-grid neighbour).
REFERENCE_CORNER_OFF = (100.0, 6.5)


def _destinations() -> np.ndarray:
    """``(S, 4)``: the cell each direction leads to (off-grid moves stay)."""
    L = LAYOUT
    r, c = np.divmod(np.arange(L.rows * L.cols), L.cols)
    nr = np.clip(r[:, None] + MOVES[None, :, 0], 0, L.rows - 1)
    nc = np.clip(c[:, None] + MOVES[None, :, 1], 0, L.cols - 1)
    return nr * L.cols + nc


def _transitions(dest: np.ndarray, intended: float) -> np.ndarray:
    """``T`` ``(S, 4, S)``: the intended direction's outcome ``intended``, each other ``(1 - intended) / 3``."""
    S = dest.shape[0]
    other = (1.0 - intended) / 3.0
    T = np.zeros((S, 4, S))
    for a in range(4):                                              # 4 actions x 4 outcomes
        for b in range(4):
            T[np.arange(S), a, dest[:, b]] += intended if a == b else other
    return T


def _reference_transitions(dest: np.ndarray) -> np.ndarray:
    """The stored runs' base (module docstring)."""
    S = dest.shape[0]
    hit, miss = REFERENCE_WEIGHTS
    W = np.zeros((S, 4, S))
    for a in range(4):
        for b in range(4):
            W[np.arange(S), a, dest[:, b]] += hit if a == b else miss
    r, c = np.divmod(np.arange(S), LAYOUT.cols)
    corners = np.flatnonzero(np.isin(r, (0, LAYOUT.rows - 1)) & np.isin(c, (0, LAYOUT.cols - 1)))
    for s in corners:
        inside = [b for b in range(4) if dest[s, b] != s]
        for a in range(4):
            W[s, a] = 0.0
            if dest[s, a] != s:
                into, stay, side = REFERENCE_CORNER_INTO
                W[s, a, dest[s, a]], W[s, a, s] = into, stay
                W[s, a, [dest[s, b] for b in inside if b != a]] = side
            else:
                stay, side = REFERENCE_CORNER_OFF
                W[s, a, s] = stay
                W[s, a, dest[s, inside]] = side
    return W / W.sum(axis=2, keepdims=True)


def _reference_rewards(kinds, dest):
    """``(sources (2, S, A, S), learner (1, S, A, S))`` of the authors' code (module docstring)."""
    S, A = dest.shape
    R = np.full((2, S, A, S), LIVING)
    for ((r, c), a, (r2, c2)), pay in REFERENCE_PAYS:
        R[:, LAYOUT.state(r, c), a, LAYOUT.state(r2, c2)] = pay
    enter = np.array([REFERENCE_ENTER.get(k, LIVING) for k in kinds])
    return R, np.broadcast_to(enter, (1, S, A, S))


def build(intended: float = 0.7, gamma: float = 0.939, max_steps: int = 30, dynamics: str = "paper",
          rewards: str = "paper") -> Problem | tuple[Problem, Problem]:
    """The base Dollar-Euro problem (before SBF); ``dynamics="reference"`` is the stored runs'
    base (``intended`` is then unused); with ``rewards="reference"`` the pair ``(problem the
    bounds read, problem the learner meets)`` (module docstring)."""
    if not 0.0 <= intended <= 1.0:
        raise ValueError(f"intended: expected a probability, got {intended!r}")
    L = LAYOUT
    S, A = L.rows * L.cols, 4
    dest = _destinations()                                          # (S, 4): outcome of each direction
    T = _reference_transitions(dest) if dynamics == "reference" else _transitions(dest, intended)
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
