"""Exact solvers on the padded arrays, each with a proven error: value iteration, the sources'
Q-variants (Q* and Q^mu), policy evaluation (:mod:`.solvers`)."""

from qmanip.solve.solvers import *  # noqa: F401,F403
from qmanip.solve.solvers import __all__  # noqa: F401
