"""Gymnasium in and out: :func:`from_gymnasium` (a toy-text environment's model as a Problem),
:func:`from_mo_gymnasium` (an MO-Gymnasium environment's, one source per objective),
:class:`ProblemEnv` (a Problem as an environment), :class:`ActionPruning` (pruned actions as an
action mask), and the paper's domains as registered ids (:mod:`.registry`:
``gymnasium.make("qmanip.gym.registry:qmanip/DollarEuro-v0")``)."""

from qmanip.gym.env import ActionPruning, ProblemEnv, PrunedActionError
from qmanip.model.gymnasium import from_gymnasium
from qmanip.model.mo_gymnasium import from_mo_gymnasium

__all__ = ["from_gymnasium", "from_mo_gymnasium", "ProblemEnv", "ActionPruning", "PrunedActionError"]
