"""Defaults shared by the library and the command line (a module of its own: importing it loads nothing)."""

#: Default stopping tolerance of every sweep (sup-norm change of the values between sweeps).
DEFAULT_TOL = 1e-10

#: The bound operators: Q-M, M-Q-M and their interval versions.
BOUND_METHODS = ("qm", "mqm", "iqm", "imqm")
