"""qmanip: reward adaptation by Q-Manipulation in tabular MDPs.

Sound upper and lower bounds of a target Q* from source Q-variants and a lite model,
action pruning, and learning on what is left.

The packages are the layers, each importing only those above it in this list:

- :mod:`qmanip.model`: the data (Problem, validation, ``.npz`` I/O, combinations, converters);
- :mod:`qmanip.kernels`: the compiled sweeps and samplers (numba);
- :mod:`qmanip.solve`: exact solvers with proven errors;
- :mod:`qmanip.bounds`: Q-M and M-Q-M bounds, pruning, intervals, shift, learned sources;
- :mod:`qmanip.fidelity`, :mod:`qmanip.domains`, :mod:`qmanip.gym`: the paper's text against the
  authors' code, the paper's domains, Gymnasium in and out;
- :mod:`qmanip.learning`: target learners (``qmanip.learn`` is its :func:`learn`);
- :mod:`qmanip.experiments`: the paper's evaluation as data, runner, store, report;
- :mod:`qmanip.cli`: the command line.

The public names below load on first use (PEP 562), so ``import qmanip`` and ``qmanip
--help`` stay fast: numba, pandas and matplotlib load only when something needs them.
Importing qmanip changes nothing outside qmanip: no environment variable, no other package's
registry or classes.
"""

import importlib as _importlib

from qmanip._version import __version__

#: public name -> the module that defines it
_WHERE = {
    "Bounds": "bounds.iteration", "compute_bounds": "bounds.front", "initial_bounds": "bounds.start",
    "mqm_bounds": "bounds.front", "qm_bounds": "bounds.front", "solve_preferences": "bounds.preferences",
    "Solved": "bounds.preferences", "ccs": "bounds.ccs", "CCS": "bounds.ccs",
    "Combination": "model.combine", "Linear": "model.combine", "Monotone": "model.combine", "Noisy": "model.combine",
    "Power": "model.combine", "combination_from_spec": "model.combine",
    "ApproximateBoundsWarning": "errors", "ProblemError": "errors", "TerminalValuesWarning": "errors",
    "Problem": "model.problem", "from_mo_gymnasium": "model.mo_gymnasium",
    "learn": "learning.train", "LearnResult": "learning.train", "LEARN_METHODS": "learning",
    "Pruning": "bounds.pruning", "action_mask": "bounds.pruning", "prune": "bounds.pruning",
    "zero_shot": "bounds.pruning",
    "Solution": "solve.solvers", "QVariants": "solve.solvers", "evaluate_policy": "solve.solvers",
    "greedy_policy": "solve.solvers", "q_mu": "solve.solvers", "q_star": "solve.solvers",
    "source_variants": "solve.solvers", "value_iteration": "solve.solvers",
}
#: the subpackages, reachable as attributes
_MODULES = ("model", "kernels", "solve", "bounds", "fidelity", "domains", "gym", "learning", "experiments", "errors")
#: modules of earlier releases, now inside the packages: ``qm.iteration`` still works, with a
#: deprecation warning, for one release
_MOVED = {
    "combine": "model.combine", "problem": "model.problem", "sampling": "kernels.sampling",
    "operators": "bounds.operators", "iteration": "bounds.iteration", "settle": "bounds.settle",
    "pruning": "bounds.pruning", "intervals": "bounds.intervals", "shift": "bounds.shift",
    "practice": "bounds.practice", "stats": "learning.stats", "envs": "gym.registry",
}

#: public names of earlier releases, renamed: ``qm.Variants`` still works, with a deprecation
#: warning, for one release
_RENAMED = {"Variants": "QVariants"}

__all__ = sorted(set(_WHERE) | {"domains", "__version__"})


def __getattr__(name: str):
    if name in _WHERE:
        module = _importlib.import_module(f".{_WHERE[name]}", __name__)
        value = getattr(module, name)
    elif name in _MODULES:
        value = _importlib.import_module(f".{name}", __name__)
    elif name in _RENAMED:
        from qmanip._deprecate import warn_once

        warn_once(f"qmanip.{name}", f"qmanip.{name} is now qmanip.{_RENAMED[name]}")
        return __getattr__(_RENAMED[name])
    elif name in _MOVED:
        from qmanip._deprecate import warn_once

        warn_once(f"qmanip.{name}", f"qmanip.{name} moved to qmanip.{_MOVED[name]}")
        return _importlib.import_module(f".{_MOVED[name]}", __name__)
    else:
        raise AttributeError(f"module 'qmanip' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    """The public names and the subpackages: nothing of the package's own workings."""
    return sorted(set(__all__) | set(_MODULES))
