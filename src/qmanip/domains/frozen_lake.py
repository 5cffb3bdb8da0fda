"""Frozen Lake (paper, appendix "Domain Information"), built from Gymnasium's ``FrozenLakeEnv``.

A 6x6 lake, 36 states, 4 actions (Gymnasium's: 0 left, 1 down, 2 right, 3 up). Start
(0, 0), goal (5, 1), holes (0, 5), (3, 5), (4, 4), (4, 5); holes and goal are terminal.
``R1``: +1 on falling into a hole of ``H = {(0, 5), (4, 4)}``, -1 into the other two,
+0.5 on reaching the goal, -0.01 otherwise; ``R2`` swaps the hole signs. Target
``R1 + R2``. Slippery, with Gymnasium's ``success_rate`` 0.79 (the two perpendicular
moves share the rest). gamma 0.9; episode cap 20.

``rewards="reference"`` (the authors' code): each source pays 0.6 at the goal, so the target
pays 1.2 there (the text: 0.5 + 0.5 = 1.0). Their code also draws the lake and its slips from
data files of theirs (not shipped): qmanip keeps the layout and Gymnasium's slip in both variants.
"""

from __future__ import annotations

import numpy as np

from qmanip.domains.grid import GridLayout, grid_cells
from qmanip.model.combine import Linear
from qmanip.model.problem import Problem

DESC = ["SFFFFH", "FFFFFF", "FFFFFF", "FFFFFH", "FFFFHH", "FGFFFF"]
H = ((0, 5), (4, 4))
H_OTHER = ((3, 5), (4, 5))
LAYOUT = GridLayout("frozen-lake", grid_cells(DESC), (0, 0), ((5, 1),) + H + H_OTHER,
                    ("left", "down", "right", "up"))


#: Each source's reward at the goal, by variant.
GOAL = {"paper": 0.5, "reference": 0.6}


def build(success_rate: float = 0.79, slippery: bool = True, gamma: float = 0.9, max_steps: int = 20,
          rewards: str = "paper") -> Problem:
    """The base Frozen Lake problem (before SBF), converted from Gymnasium's environment."""
    from gymnasium.envs.toy_text.frozen_lake import FrozenLakeEnv

    from qmanip.model.gymnasium import from_gymnasium

    env = FrozenLakeEnv(desc=DESC, is_slippery=slippery, success_rate=success_rate)
    L = LAYOUT
    S = L.rows * L.cols
    R = np.full((2, S), -0.01)
    for (r, c) in H:
        R[:, L.state(r, c)] = (1.0, -1.0)
    for (r, c) in H_OTHER:
        R[:, L.state(r, c)] = (-1.0, 1.0)
    R[:, L.state(5, 1)] = GOAL[rewards]
    entering = np.broadcast_to(R[:, None, None, :], (2, S, 4, S))   # paid on entering s'
    return from_gymnasium(env, source_rewards=entering, gamma=gamma, max_steps=max_steps,
                          combination=Linear([1.0, 1.0]), name="frozen-lake")
