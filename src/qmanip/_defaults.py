"""Defaults shared by the library and the command line (a module of its own: importing it loads nothing)."""

#: Default stopping tolerance of every sweep (sup-norm change of the values between sweeps).
DEFAULT_TOL = 1e-10

#: The bound operators: Q-M, M-Q-M and their interval versions.
BOUND_METHODS = ("qm", "mqm", "iqm", "imqm")

#: The half-width of the intervals ``imqm`` puts around the true probabilities when none is given.
DEFAULT_WIDTH = 0.05

#: The failure probability of count-based intervals when none is given (they hold jointly with
#: probability ``1 - DEFAULT_FAILURE_PROB``).
DEFAULT_FAILURE_PROB = 0.05

#: Seeds per setting in the paper's evaluation (its 30 runs): the default of ``learn`` and
#: ``qmanip reproduce``.
PAPER_SEEDS = 30

#: ``qmanip reproduce --quick``: this many seeds (at the paper's step budgets, on fewer settings).
QUICK_SEEDS = 10

#: The scalable gridworld's side when none is given, and its reward cells' spacing.
GRID_SIDE = 100
GRID_SPACING = 16

#: The environment qmanip sets where it owns the process, the command line and its own worker
#: processes (a value the user set is kept; the library sets nothing when imported): numba's
#: OpenMP threads wait passively, so that processes sharing a few cores do not spend their time
#: spinning (one test took over 10 minutes instead of 4 s beside another on a 2-core machine).
#: libgomp reads it when numba first starts its threads.
PROCESS_ENV = {"OMP_WAIT_POLICY": "PASSIVE"}


def own_process() -> None:
    """Set :data:`PROCESS_ENV` in this process's environment (values already set are kept): for
    the processes qmanip owns, the command line, its benchmarks and its workers; call it before
    numba starts its threads. Importing qmanip never calls it."""
    import os

    for key, value in PROCESS_ENV.items():
        os.environ.setdefault(key, value)
