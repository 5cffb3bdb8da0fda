"""Built-in reward-adaptation domains."""

from ..problem import Problem
from .random_mdp import random_problem

__all__ = ["random_problem", "demo_problem"]


def demo_problem(seed: int = 0) -> Problem:
    """The small built-in problem of ``qmanip demo``."""
    return random_problem(30, 4, 2, sources=2, terminals=2, gamma=0.9, signed=False, seed=seed, name="random-30x4")
