"""Target learners sharing one batched Q-learning loop (see :mod:`qmanip.learn.transfer`)."""

from .hyper import Hyper, hyperparameters
from .metrics import THRESHOLD, normalised_score, steps_to_threshold
from .transfer import METHODS, LearnResult, Setup, learn, setup, successor_features, true_reward

__all__ = ["Hyper", "hyperparameters", "THRESHOLD", "normalised_score", "steps_to_threshold", "METHODS",
           "LearnResult", "Setup", "learn", "setup", "successor_features", "true_reward"]
