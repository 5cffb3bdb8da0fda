"""Target learners: a registry of methods (:mod:`.methods`) run by one batched Q-learning loop
(:mod:`.loop`) through :func:`learn` (:mod:`.train`), which ``qmanip.learn`` is.
"""

from qmanip.learning.hyper import Hyper, hyperparameters
from qmanip.learning.methods import REGISTRY, Context, Method, Setup, register, setup, successor_features
from qmanip.learning.metrics import THRESHOLD, normalised_score, steps_to_threshold
from qmanip.learning.train import LearnResult, learn, true_reward

#: The built-in method names, in registry order (methods a plugin registers later are in
#: :data:`REGISTRY` and :func:`qmanip.learning.methods.names`, not here).
LEARN_METHODS = tuple(REGISTRY)

__all__ = ["Hyper", "hyperparameters", "THRESHOLD", "normalised_score", "steps_to_threshold", "LEARN_METHODS", "REGISTRY",
           "Context", "Method", "register", "LearnResult", "Setup", "learn", "setup", "successor_features", "true_reward"]
