"""Grid layouts shared by the gridworld domains (for building and for plotting)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GridLayout"]


@dataclass(frozen=True)
class GridLayout:
    """A rectangular grid: state ``s = row * cols + col``.

    ``cells``: ``(rows, cols)`` array of one-character kinds (domain-specific, e.g. ``"S"``
    start, ``"G"`` goal, ``"X"`` wall, ``"H"`` hole, ``"$"``, ``"E"``, ``"B"`` rewards,
    ``"."`` free); ``start``: ``(row, col)``; ``terminals``: tuple of ``(row, col)``;
    ``actions``: action names in index order.
    """

    name: str
    cells: np.ndarray
    start: tuple[int, int]
    terminals: tuple[tuple[int, int], ...]
    actions: tuple[str, ...]

    rows = property(lambda self: self.cells.shape[0], doc="The grid's number of rows.")
    cols = property(lambda self: self.cells.shape[1], doc="The grid's number of columns.")

    def state(self, row: int, col: int) -> int:
        return row * self.cols + col

    def cell(self, state: int) -> tuple[int, int]:
        return divmod(int(state), self.cols)

    def __str__(self) -> str:
        return "\n".join("".join(r) for r in self.cells)


def grid_cells(rows: list[str]) -> np.ndarray:
    return np.array([list(r) for r in rows])
