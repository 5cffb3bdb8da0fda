"""A qmanip plugin: one learner of your own and a spec that compares it with QL and M-Q-M.

``ql-ub`` is Q-learning on every action, started at M-Q-M's upper bound of the target's Q*
instead of a constant: optimism in the face of uncertainty, with the optimism measured rather
than guessed. Run it with (docs/PLUGINS.md)::

    qmanip reproduce optimistic --plugins docs/examples/optimistic_plugin.py --quick --out runs-mine
    qmanip report runs-mine --plugins docs/examples/optimistic_plugin.py
"""

import warnings

from qmanip.bounds import compute_bounds
from qmanip.errors import ApproximateBoundsWarning
from qmanip.experiments import Row, Spec, register_spec
from qmanip.learning import Method, Setup, register


def optimistic_start(ctx) -> Setup:
    """Every action kept; Q starts at M-Q-M's upper bound (``ctx.problem`` is what the bounds read)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ApproximateBoundsWarning)
        b = compute_bounds(ctx.problem, "mqm")
    return Setup(keep=ctx.all_actions(), q0=b.ub.copy())


register(Method("ql-ub", "Q-learning on every action from M-Q-M's upper bound", "example plugin",
                optimistic_start, color="#000080", label="QL from M-Q-M's UB"))

register_spec(Spec("optimistic", "QL from M-Q-M's upper bound against QL and M-Q-M", grid=(
    Row("learn", "dollar-euro", (2,), ("ql", "mqm", "ql-ub")),
    Row("learn", "frozen-lake", (2,), ("ql", "mqm", "ql-ub")),
), report=("curves", "table")))
