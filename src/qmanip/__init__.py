"""qmanip: reward adaptation by Q-Manipulation in tabular MDPs.

Sound upper and lower bounds of a target Q* from source Q-variants and a lite model,
action pruning, and learning on what is left.

The public names below load on first use (PEP 562), so ``import qmanip`` and ``qmanip
--help`` stay fast: numba, pandas and matplotlib load only when something needs them.
``qmanip.learn`` is both the learners' package and the :func:`~qmanip.learn.train.learn`
function: ``qm.learn(problem, "mqm")`` and ``qm.learn.hyperparameters("dollar-euro")`` both work.

The paper's domains are Gymnasium environments: ``gymnasium.make("qmanip.envs:qmanip/DollarEuro-v0")``
imports :mod:`qmanip.envs`, which registers them. Importing qmanip changes nothing outside qmanip:
no environment variable, no other package's registry or classes.
"""

import importlib as _importlib

from ._version import __version__

#: public name -> the module that defines it
_WHERE = {
    "Bounds": "bounds", "compute_bounds": "bounds", "initial_bounds": "bounds", "mqm_bounds": "bounds",
    "qm_bounds": "bounds",
    "Combination": "combine", "Linear": "combine", "Monotone": "combine", "Noisy": "combine", "Power": "combine",
    "combination_from_spec": "combine",
    "ApproximateBoundsWarning": "errors", "ProblemError": "errors", "TerminalValuesWarning": "errors",
    "Problem": "problem",
    "LearnResult": "learn", "LEARN_METHODS": "learn",
    "Pruning": "pruning", "action_mask": "pruning", "prune": "pruning", "zero_shot": "pruning",
    "Solution": "solve", "Variants": "solve", "evaluate_policy": "solve", "greedy_policy": "solve", "q_mu": "solve",
    "q_star": "solve", "source_variants": "solve", "value_iteration": "solve",
}
_MODULES = ("domains", "learn", "gym", "envs", "intervals", "practice", "experiments", "bounds", "solve", "pruning",
            "combine", "problem", "errors", "sampling", "stats", "operators", "iteration", "settle", "shift")

__all__ = sorted(set(_WHERE) | {"learn", "domains", "__version__"})


def __getattr__(name: str):
    if name in _WHERE:
        module = _importlib.import_module(f".{_WHERE[name]}", __name__)
        value = module.METHODS if name == "LEARN_METHODS" else getattr(module, name)
    elif name in _MODULES:
        value = _importlib.import_module(f".{name}", __name__)
    else:
        raise AttributeError(f"module 'qmanip' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    """The public names and the subpackages: nothing of the package's own workings."""
    return sorted(set(__all__) | set(_MODULES))

