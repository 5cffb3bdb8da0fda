"""Sound bounds of the target Q*: the paper's operators (:mod:`.operators`), their start read from
the Problem (:mod:`.start`), iterated on the sweeps' records to a tolerance with proven margins
(:mod:`.iteration`) or until no pruning decision can change (:mod:`.settle`), action pruning and
zero-shot claims (:mod:`.pruning`), interval lite models (:mod:`.intervals`), transfer across a
change of dynamics (:mod:`.shift`), learned sources (:mod:`.practice`), solved preferences of a
multi-objective problem (:mod:`.preferences`) and its convex coverage set (:mod:`.ccs`), and the
public front, :func:`qm_bounds` and :func:`mqm_bounds` (:mod:`.front`)."""

from qmanip.bounds.front import *  # noqa: F401,F403
from qmanip.bounds.front import __all__  # noqa: F401
