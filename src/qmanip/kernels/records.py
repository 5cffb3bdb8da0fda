"""The typed records every sweep reads, checked once at the Python boundary (module docstring of
:mod:`qmanip.kernels`): :class:`SlotModel`, :class:`LiteModel`, :class:`IntervalArrays`,
:class:`BoundParams`, :class:`Stop`, and the iterates :class:`ValueTables`, :class:`BoundTables`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["BallArrays", "ball_arrays", "BoundParams", "BoundTables", "ExpectParams", "IntervalArrays", "LiteModel", "SlotModel", "Stop", "ValueTables", "interval_arrays", "lite_model", "read_only", "slot_model", "stop"]


class SlotModel(NamedTuple):
    """What an expectation backup reads: ``next_state`` int32/int64 ``(S, A, K)``, ``prob`` and
    ``reward`` float64 ``(S, A, K)``, ``terminal`` bool ``(S,)``."""

    next_state: np.ndarray
    prob: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray


class LiteModel(NamedTuple):
    """What a Q-M / M-Q-M backup reads: ``reach`` bool ``(S, A, K)`` in place of ``prob``, and
    the slot reward ``w_1 R_1 + w_2 R_2`` (as :class:`qmanip.model.combine.Linear` sums it) of
    ``rewards`` ``(n, S, A, K)`` and ``weights`` ``(n,)``, ``n`` 1 or 2; one reward of weight 1
    is that reward, bit for bit (up to the sign of a zero)."""

    next_state: np.ndarray
    reach: np.ndarray
    rewards: np.ndarray
    weights: np.ndarray
    terminal: np.ndarray


class IntervalArrays(NamedTuple):
    """What an interval backup reads: per-slot probability bounds ``lo``, ``hi`` ``(S, A, K)``
    and the unseen mass ``miss`` ``(S, A)``."""

    next_state: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    miss: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray


class BallArrays(NamedTuple):
    """What an L1-ball backup reads: the centre rows ``prob`` ``(S, A, K)`` over the slots ``reach``
    (bool, the support a target may use), the ball's L1 ``radius`` ``(S, A)``, and ``unseen``
    ``(S, A)`` bool: whether a target may also move mass to states the slots do not list."""

    next_state: np.ndarray
    prob: np.ndarray
    reach: np.ndarray
    radius: np.ndarray
    unseen: np.ndarray
    reward: np.ndarray
    terminal: np.ndarray


class BoundParams(NamedTuple):
    """Scalars of a bound sweep: UB backs up ``R + ub_shift``, LB ``R + lb_shift``; ``monotone``
    clamps by the previous iterate (M-Q-M); ``[r_lo, r_hi]`` bounds unseen transitions' rewards."""

    gamma: float
    ub_shift: float
    lb_shift: float
    monotone: bool
    r_lo: float = 0.0
    r_hi: float = 0.0


class ExpectParams(NamedTuple):
    """Scalars of an expectation sweep: the discount, and ``policy`` ``(S, A)`` weights (policy
    evaluation) or ``(0, 0)`` (the greedy backup: value iteration)."""

    gamma: float
    policy: np.ndarray


def _check(name: str, a, dtypes, shape) -> None:
    if not isinstance(a, np.ndarray) or a.dtype not in dtypes or a.shape != shape:
        got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
        raise ValueError(f"{name}: expected {'/'.join(np.dtype(d).name for d in dtypes)} {shape}, got {got}")


_INDEX = (np.dtype(np.int32), np.dtype(np.int64))
_F64 = (np.dtype(np.float64),)
_BOOL = (np.dtype(np.bool_),)


def _check_slots(next_state, terminal, **slot_arrays) -> None:
    if not isinstance(next_state, np.ndarray) or next_state.ndim != 3:
        raise ValueError("next_state: expected an (S, A, K) index array")
    shape = next_state.shape
    _check("next_state", next_state, _INDEX, shape)
    _check("terminal", terminal, _BOOL, shape[:1])
    for name, (a, dtypes) in slot_arrays.items():
        _check(name, a, dtypes, shape)


def read_only(*arrays) -> list:
    """Read-only views of ``arrays`` (the arrays themselves where already read-only). The kernels
    only read a model, and numba compiles a kernel once per mix of writable and read-only
    fields: the bound kernels ran 5 signatures in the tests before, 2 since (int32 and int64) (the
    same for the learners' :class:`qmanip.learning.loop.Mdp`)."""
    out = []
    for a in arrays:
        if a.flags.writeable:
            a = a.view()
            a.flags.writeable = False
        out.append(a)
    return out


def slot_model(next_state, prob, reward, terminal) -> SlotModel:
    """A :class:`SlotModel` of read-only views, shapes and dtypes checked."""
    _check_slots(next_state, terminal, prob=(prob, _F64), reward=(reward, _F64))
    return SlotModel(*read_only(next_state, prob, reward, terminal))


def lite_model(next_state, reach, reward, terminal, weights=None) -> LiteModel:
    """A :class:`LiteModel` of read-only views, shapes and dtypes checked: ``reward`` ``(S, A, K)``,
    or with ``weights`` ``(n,)`` the sources' ``(n, S, A, K)`` rewards of a linear target of one
    or two sources (the sweep sums ``w_1 R_1 + w_2 R_2`` inline: a loop over more sources cost the
    10^6-state sweep 40%). Rewards must be finite, as a Problem's are (one reward is read as
    ``w R + 0 R``)."""
    if weights is None:
        _check_slots(next_state, terminal, reach=(reach, _BOOL), reward=(reward, _F64))
        rewards, w = reward[None], np.ones(1)
    else:
        w = np.ascontiguousarray(weights, dtype=np.float64)
        _check("weights", w, _F64, (w.shape[0],) if w.ndim == 1 and 1 <= w.size <= 2 else (-1,))
        _check("rewards", reward, _F64, (w.shape[0],) + next_state.shape)
        _check_slots(next_state, terminal, reach=(reach, _BOOL))
        rewards = reward
    return LiteModel(*read_only(next_state, reach, rewards, w, terminal))


def interval_arrays(next_state, lo, hi, miss, reward, terminal) -> IntervalArrays:
    """An :class:`IntervalArrays` of read-only views, shapes and dtypes checked."""
    _check_slots(next_state, terminal, lo=(lo, _F64), hi=(hi, _F64), reward=(reward, _F64))
    _check("miss", miss, _F64, next_state.shape[:2])
    return IntervalArrays(*read_only(next_state, lo, hi, miss, reward, terminal))


def ball_arrays(next_state, prob, reach, radius, unseen, reward, terminal) -> BallArrays:
    """A :class:`BallArrays` of read-only views, shapes and dtypes checked."""
    _check_slots(next_state, terminal, prob=(prob, _F64), reach=(reach, _BOOL), reward=(reward, _F64))
    _check("radius", radius, _F64, next_state.shape[:2])
    _check("unseen", unseen, _BOOL, next_state.shape[:2])
    return BallArrays(*read_only(next_state, prob, reach, radius, unseen, reward, terminal))


class Stop(NamedTuple):
    """When a compiled loop stops: after ``max_sweeps`` sweeps or once a sweep changes the values
    by at most ``tol``; ``nchunks``: state chunks per sweep (1: serial)."""

    tol: float
    max_sweeps: int
    nchunks: int


class ValueTables(NamedTuple):
    """An expectation iterate: ``q`` ``(S, A)`` (or ``(2, S, A)``: Q of ``R`` and of ``-R``) and ``v``,
    gamma times its state values, ``(S,)`` (or ``(S, 2)``, both interleaved)."""

    q: np.ndarray
    v: np.ndarray


class BoundTables(NamedTuple):
    """A bound iterate: ``ub``, ``lb`` ``(S, A)`` and ``v`` ``(S, 2)``: gamma times ``max_a ub`` and
    ``max_a lb``, interleaved so that one successor's two values share a cache line."""

    ub: np.ndarray
    lb: np.ndarray
    v: np.ndarray


def stop(tol: float, max_sweeps: int, nchunks: int) -> Stop:
    """A :class:`Stop` with the types the loops read."""
    return Stop(float(tol), int(max_sweeps), int(nchunks))
