"""The data: a reward-adaptation :class:`~qmanip.model.problem.Problem` (arrays, validation,
``.npz`` I/O, converters) and the combination of the source rewards into the target
(:mod:`qmanip.model.combine`). Everything else in qmanip reads these; they read nothing of it."""

from qmanip.model.combine import Combination, Linear, Monotone, Noisy, Power, combination_from_spec
from qmanip.model.problem import ROW_SUM_TOL, Problem

__all__ = ["Problem", "ROW_SUM_TOL", "Combination", "Linear", "Monotone", "Noisy", "Power", "combination_from_spec"]
