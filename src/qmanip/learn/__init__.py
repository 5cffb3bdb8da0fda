"""Target learners: a registry of methods (:mod:`.methods`) run by one batched Q-learning loop
(:mod:`.loop`) through :func:`learn` (:mod:`.train`).

This package is callable: ``qmanip.learn(problem, "mqm", seeds=30)`` is :func:`learn`, and its
submodules and names stay reachable as ``qmanip.learn.hyperparameters`` and so on.
"""

import sys as _sys
import types as _types

from .hyper import Hyper, hyperparameters
from .methods import REGISTRY, Method, Setup, setup, successor_features
from .metrics import THRESHOLD, normalised_score, steps_to_threshold
from .train import LearnResult, learn, true_reward

#: The registered method names, in registry order.
METHODS = tuple(REGISTRY)

__all__ = ["Hyper", "hyperparameters", "THRESHOLD", "normalised_score", "steps_to_threshold", "METHODS", "REGISTRY",
           "Method", "LearnResult", "Setup", "learn", "setup", "successor_features", "true_reward"]


class _Callable(_types.ModuleType):
    """The package module, callable as :func:`learn`."""

    def __call__(self, *args, **kwargs):
        return learn(*args, **kwargs)


_sys.modules[__name__].__class__ = _Callable
#: ``inspect.signature(qmanip.learn)`` follows this to :func:`learn`'s own signature
__wrapped__ = learn
# help(qmanip.learn) opens with the function it calls, then says what else the package holds
__doc__ = (f"qmanip.learn{__import__('inspect').signature(learn)}\n\n{learn.__doc__}\n\n"
           f"The package (callable as the function above):\n\n{__doc__}")
