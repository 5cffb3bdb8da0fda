"""Target learners: a registry of methods (:mod:`.methods`) run by one batched Q-learning loop
(:mod:`.loop`) through :func:`learn` (:mod:`.train`)."""

from .hyper import Hyper, hyperparameters
from .methods import REGISTRY, Method, Setup, setup, successor_features
from .metrics import THRESHOLD, normalised_score, steps_to_threshold
from .train import LearnResult, learn, true_reward

#: The registered method names, in registry order.
METHODS = tuple(REGISTRY)

__all__ = ["Hyper", "hyperparameters", "THRESHOLD", "normalised_score", "steps_to_threshold", "METHODS", "REGISTRY",
           "Method", "LearnResult", "Setup", "learn", "setup", "successor_features", "true_reward"]
