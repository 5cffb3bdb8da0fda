"""qmanip: reward adaptation by Q-Manipulation in tabular MDPs.

Sound upper and lower bounds of a target Q* from source Q-variants and a lite model,
action pruning, and learning on what is left.
"""

from .bounds import Bounds, compute_bounds, initial_bounds, mqm_bounds, qm_bounds
from .combine import Combination, Linear, Monotone, Noisy, Power, combination_from_spec
from .errors import ApproximateBoundsWarning, ProblemError
from .problem import Problem
from .learn import METHODS as LEARN_METHODS, LearnResult, learn
from .prune import Pruning, action_mask, prune, zero_shot
from .solve import (Solution, Variants, evaluate_policy, greedy_policy, q_mu, q_star, source_variants,
                    value_iteration)

from ._version import __version__  # noqa: E402

from . import domains  # noqa: E402
from .envs import register_envs as _register_envs  # noqa: E402

_register_envs()

__all__ = [
    "ApproximateBoundsWarning",
    "Bounds",
    "Combination",
    "LEARN_METHODS",
    "LearnResult",
    "Linear",
    "Monotone",
    "Noisy",
    "Power",
    "Problem",
    "ProblemError",
    "Pruning",
    "Solution",
    "Variants",
    "action_mask",
    "combination_from_spec",
    "compute_bounds",
    "evaluate_policy",
    "greedy_policy",
    "initial_bounds",
    "learn",
    "mqm_bounds",
    "prune",
    "q_mu",
    "q_star",
    "qm_bounds",
    "source_variants",
    "value_iteration",
    "zero_shot",
]
