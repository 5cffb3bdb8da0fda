"""The reward-adaptation Problem: padded sparse transitions, source rewards, combination.

A Problem is the data model and the on-disk interchange format (``.npz``). With ``S``
states, ``A`` actions, at most ``K`` successors per state-action and ``n`` sources:

==================  ====================  ==================================================
field               dtype, shape          meaning
==================  ====================  ==================================================
``next_state``      int64 ``(S, A, K)``   successor indices (int32 kept as given); padded slots any valid index
``prob``            float64 ``(S, A, K)`` probabilities; 0 in padded slots; rows sum to 1
``source_rewards``  float64 ``(n,S,A,K)`` ``R_i(s, a, s')`` per slot
``terminal``        bool ``(S,)``         absorbing states: value 0, never updated
``initial``         float64 ``(S,)``      start-state distribution, on non-terminal states only
``gamma``           float in (0, 1)       discount
``combination``     JSON / Combination    ``{"kind": "linear", "weights": [1, 1]}`` ...; ``"sum"`` or None: the sum
``max_steps``       int >= 1              episode cap (learning, evaluation, noise margin)
``name``            str                   for reports
==================  ====================  ==================================================

The *lite model* is ``prob > 0`` over slots: which successors are reachable, without
their probabilities. Bounds only read the lite model and the rewards.
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Sequence

import numpy as np

from qmanip._atomic import atomic_write
from qmanip.errors import ProblemError
from qmanip.model.combine import Combination, Linear, combination_from_spec
from qmanip.model.npz import not_regular, read_npz
from qmanip.model.validation import (
    MAX_STEPS, ROW_SUM_TOL, SUM_SPELLINGS, VALUE_LIMIT, _array, _check_scale, _finite, _first, _normalised_start,
    _scalar, check_elements, normalised_rows, off_rows, row_contraction, row_error, start_error
)

__all__ = ["Problem", "ROW_SUM_TOL", "VALUE_LIMIT"]


@dataclass(frozen=True, eq=False)
class Problem:
    """A validated reward-adaptation problem (see the module docstring for the fields).

    Construction validates every field and raises :class:`ProblemError` naming the field
    and the first offending index. Arrays are stored as read-only views.

    **One MDP for every part of qmanip.** Validation accepts a non-terminal row (and the start
    distribution) summing to 1 within :data:`ROW_SUM_TOL`; a row further from 1 than its
    float64 rounding explains is divided by its sum here, so ``prob`` is what the solvers,
    the bounds, evaluation and learning all read. What rounding leaves is proven and carried:
    ``row_sum_error`` bounds ``|sum_k prob[s, a, k] - 1|`` over non-terminal rows in exact
    arithmetic (0 when every row is a single slot of probability 1), and ``contraction``
    bounds ``gamma`` times a row's mass, the Lipschitz constant of the Bellman operators of
    ``prob`` (``gamma`` itself when ``row_sum_error`` is 0). Every proven error of qmanip
    uses them (docs/TOLERANCES.md).
    """

    next_state: np.ndarray
    prob: np.ndarray
    source_rewards: np.ndarray
    terminal: np.ndarray
    initial: np.ndarray
    gamma: float
    combination: Combination = field(default=None)  # type: ignore[assignment]
    max_steps: int = 100
    name: str = "problem"
    row_sum_error: float = field(init=False, repr=False, default=0.0)
    contraction: float = field(init=False, repr=False, default=0.0)

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        raw = self.next_state
        # int32 indices are kept as given (half the memory traffic of int64); others become int64
        keep32 = isinstance(raw, np.ndarray) and raw.dtype == np.int32 and raw.ndim == 3
        ns = _array(raw, "next_state", "iu", np.int32 if keep32 else np.int64, 3)
        S, A, K = ns.shape
        if min(S, A, K) < 1:
            raise ProblemError(f"next_state: every dimension must be >= 1, got shape {ns.shape}")
        prob = _array(self.prob, "prob", "fiu", np.float64, 3)
        if prob.shape != ns.shape:
            raise ProblemError(f"prob: shape {prob.shape} differs from next_state's {ns.shape}")
        rew = _array(self.source_rewards, "source_rewards", "fiu", np.float64, 4)
        if rew.shape[0] < 1 or rew.shape[1:] != ns.shape:
            raise ProblemError(f"source_rewards: expected shape (n >= 1, {S}, {A}, {K}), got {rew.shape}")
        term = _array(self.terminal, "terminal", "biu", np.int64, 1)
        if term.shape != (S,):
            raise ProblemError(f"terminal: expected shape ({S},), got {term.shape}")
        if ((term != 0) & (term != 1)).any():
            raise ProblemError(f"terminal{_first((term != 0) & (term != 1))}: expected booleans")
        term = _array(term.astype(bool), "terminal", "b", np.bool_, 1)
        init = _array(self.initial, "initial", "fiu", np.float64, 1)
        if init.shape != (S,):
            raise ProblemError(f"initial: expected shape ({S},), got {init.shape}")

        check_elements("next_state", ns, S)
        check_elements("prob", prob, S)
        sums = prob.sum(axis=2)
        off = off_rows(sums.ravel(), np.repeat(~term, A))
        if off.size:
            raise row_error(int(off[0]) // A, int(off[0]) % A, sums.ravel()[off[0]])
        prob, rows_error = normalised_rows(prob, sums, np.broadcast_to(term[:, None], sums.shape))
        del sums
        check_elements("source_rewards", rew, S)
        check_elements("initial", init, S)
        if abs(init.sum() - 1.0) > ROW_SUM_TOL:
            raise start_error(init.sum())
        init = _normalised_start(init)
        if (init[term] > 0).any():
            s0 = int(np.flatnonzero(term & (init > 0))[0])
            raise ProblemError(f"initial[{s0}]: probability {float(init[s0])!r} on a terminal state; an episode "
                               f"must start in a non-terminal state")

        gamma = _scalar(self.gamma, "gamma")
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.integer, np.floating)):
            raise ProblemError(f"gamma: expected a number in (0, 1), got {gamma!r}")
        gamma = float(gamma)
        if not (0.0 < gamma < 1.0):
            raise ProblemError(f"gamma: {gamma!r} is not in the open interval (0, 1)")
        lipschitz = row_contraction(gamma, rows_error)
        steps = _scalar(self.max_steps, "max_steps")
        if isinstance(steps, (float, np.floating)) and math.isfinite(steps) and float(steps).is_integer():
            steps = int(steps)
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or not 1 <= steps <= MAX_STEPS:
            raise ProblemError(f"max_steps: expected an integer from 1 to {MAX_STEPS}, got {steps!r}")
        name = _scalar(self.name, "name")
        if not isinstance(name, str):
            raise ProblemError(f"name: expected a string, got {type(name).__name__}")
        comb = self.combination
        if comb is None or (isinstance(comb, str) and comb.strip().lower() in SUM_SPELLINGS):
            comb = Linear([1.0] * rew.shape[0])
        else:
            comb = combination_from_spec(comb)
        comb.check_sources(rew.shape[0])
        _check_scale(rew, prob, term, gamma, comb)

        for k, v in dict(next_state=ns, prob=prob, source_rewards=rew, terminal=term, initial=init,
                         gamma=gamma, combination=comb, max_steps=int(steps), name=name).items():
            set_(k, v)
        set_("row_sum_error", rows_error)
        set_("contraction", lipschitz)

    # ---- shape -------------------------------------------------------------------------
    S = property(lambda self: self.next_state.shape[0], doc="The number of states.")
    A = property(lambda self: self.next_state.shape[1], doc="The number of actions.")
    K = property(lambda self: self.next_state.shape[2], doc="The successor slots of each pair.")
    n_sources = property(lambda self: self.source_rewards.shape[0], doc="The number of source rewards.")

    # ---- derived arrays ----------------------------------------------------------------
    @cached_property
    def lite_model(self) -> np.ndarray:
        """Reachable slots, bool ``(S, A, K)``: ``prob > 0`` (successor sets, no probabilities)."""
        out = self.prob > 0
        out.flags.writeable = False
        return out

    def read_slots(self, lite_model: np.ndarray | None = None) -> np.ndarray:
        """Bool ``(S, A, K)``: the slots a backup reads, ``lite_model``'s (default :attr:`lite_model`)
        at non-terminal states. Rewards elsewhere (padded slots, terminal rows) never enter a bound,
        a margin or a decision; the array is the lite model itself when no state is terminal."""
        lite = self.lite_model if lite_model is None else lite_model
        return lite if not self.terminal.any() else lite & ~self.terminal[:, None, None]

    @cached_property
    def target_reward(self) -> np.ndarray:
        """Noise-free target reward ``f(R_1..R_n)`` per slot, float64 ``(S, A, K)``."""
        out = np.ascontiguousarray(self.combination(self.source_rewards), dtype=np.float64)
        if out.shape != self.next_state.shape:
            raise ProblemError(f"combination: produced shape {out.shape}, expected {self.next_state.shape}")
        _finite(out, "combination(source_rewards)")
        out.flags.writeable = False
        return out

    def replace(self, **changes) -> "Problem":
        """A new, re-validated Problem with some fields changed."""
        return dataclasses.replace(self, **changes)

    def with_weights(self, weights) -> "Problem":
        """This problem with the preference ``weights`` (``n_sources`` numbers, signed allowed) as
        its combination, ``Linear(weights)``: the target reward ``sum_i w_i R_i`` (a
        multi-objective problem's scalarisation, :func:`qmanip.from_mo_gymnasium`)."""
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 1 or w.shape[0] != self.n_sources:
            raise ProblemError(f"weights: expected {self.n_sources} numbers (one per source), got shape {w.shape}")
        return self.replace(combination=Linear(w.tolist()))

    def __repr__(self):
        return (f"Problem(name={self.name!r}, S={self.S}, A={self.A}, K={self.K}, "
                f"sources={self.n_sources}, gamma={self.gamma}, combination={self.combination!r})")

    # ---- I/O ---------------------------------------------------------------------------
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The fields as the arrays written to ``.npz`` (scalars and strings as 0-d arrays)."""
        if not self.combination.serialisable:
            raise ProblemError(f"combination: {self.combination!r} holds code and cannot be saved")
        return {
            "next_state": np.asarray(self.next_state),
            "prob": np.asarray(self.prob),
            "source_rewards": np.asarray(self.source_rewards),
            "terminal": np.asarray(self.terminal),
            "initial": np.asarray(self.initial),
            "gamma": np.array(self.gamma, dtype=np.float64),
            "combination": np.array(self.combination.to_json()),
            "max_steps": np.array(self.max_steps, dtype=np.int64),
            "name": np.array(self.name),
        }

    def save(self, path: str | os.PathLike, replace: bool = True) -> Path:
        """Write to ``path`` (``.npz``, no pickles) atomically: a reader never sees half a file.
        ``replace=False`` refuses (:class:`FileExistsError`) a ``path`` that exists by then."""
        arrays = self.to_arrays()

        def write(tmp):
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)

        return atomic_write(path, write, replace=replace)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Problem":
        """Read a file written by :meth:`save` (``allow_pickle=False``) and validate it whole."""
        path = Path(path)
        not_regular(path)
        try:
            with open(path, "rb") as fh:  # members are read straight into their arrays
                return cls._from_npz(fh, str(path))
        except OSError as exc:
            raise ProblemError(f"{path}: cannot be read ({exc.strerror or exc})") from exc

    @classmethod
    def from_npz_bytes(cls, data: bytes, source: str = "<bytes>") -> "Problem":
        """Parse the bytes of a ``.npz`` Problem file (what :meth:`load` does with a file)."""
        return cls._from_npz(io.BytesIO(data), source)

    @classmethod
    def _from_npz(cls, fh, source: str) -> "Problem":
        """From an open binary ``.npz`` file positioned at its start."""
        magic = fh.read(2)
        fh.seek(0)
        if magic != b"PK":
            raise ProblemError(f"{source}: not an .npz archive")
        fields = read_npz(fh, source)
        for name in ("gamma", "max_steps", "name", "combination"):
            if fields[name].ndim != 0:
                raise ProblemError(f"{name}: expected a 0-d array, got shape {fields[name].shape}")
        for name in ("name", "combination"):
            if fields[name].dtype.kind != "U":
                raise ProblemError(f"{name}: expected a unicode string, got dtype {fields[name].dtype}")
        for name in ("gamma", "max_steps"):
            if fields[name].dtype.kind not in "fiu":
                raise ProblemError(f"{name}: expected a number, got dtype {fields[name].dtype}")
        fields["combination"] = str(fields["combination"])
        return cls(**fields)

    # ---- converters --------------------------------------------------------------------
    @classmethod
    def from_dense(
        cls,
        transitions: np.ndarray,
        source_rewards: np.ndarray | Sequence[np.ndarray],
        *,
        gamma: float,
        terminal: np.ndarray | None = None,
        initial: np.ndarray | None = None,
        combination: Combination | dict | str | None = None,
        max_steps: int = 100,
        name: str = "dense",
    ) -> "Problem":
        """From dense ``T[s, a, s']`` ``(S, A, S)`` and rewards ``(n, S, A, S)`` or ``(n, S, A)``.

        ``K`` becomes the largest support size; successors are stored most probable first.
        ``terminal`` defaults to none, ``initial`` to state 0, ``combination`` to the sum.
        """
        T = _array(transitions, "transitions", "fiu", np.float64, 3)
        S, A, S2 = T.shape
        if S2 != S:
            raise ProblemError(f"transitions: expected shape (S, A, S), got {T.shape}")
        R = np.asarray(source_rewards, dtype=np.float64) if not isinstance(source_rewards, np.ndarray) \
            else source_rewards
        if R.ndim == 3 and R.shape == (len(R), S, A):
            R = np.broadcast_to(R[..., None], (R.shape[0], S, A, S))
        if R.ndim != 4 or R.shape[1:] != (S, A, S):
            raise ProblemError(f"source_rewards: expected shape (n, {S}, {A}, {S}) or (n, {S}, {A}), got {R.shape}")
        _finite(T, "transitions")
        K = max(1, int((T > 0).sum(axis=2).max()))
        order = np.argsort(-T, axis=2, kind="stable")[:, :, :K]
        prob = np.take_along_axis(T, order, axis=2)
        nxt = np.where(prob > 0, order, order[:, :, :1])
        rew = np.take_along_axis(R, np.broadcast_to(order, (R.shape[0],) + order.shape), axis=3)
        rew = np.where(prob > 0, rew, 0.0)
        if terminal is None:
            terminal = np.zeros(S, dtype=bool)
        if initial is None:
            initial = np.eye(S)[0]
        return cls(next_state=nxt, prob=prob, source_rewards=rew, terminal=terminal, initial=initial,
                   gamma=gamma, combination=combination, max_steps=max_steps, name=name)

    @classmethod
    def from_mdptoolbox(
        cls,
        P: np.ndarray | Sequence[np.ndarray],
        R: Sequence[np.ndarray],
        *,
        gamma: float,
        **kwargs,
    ) -> "Problem":
        """From pymdptoolbox-style ``P`` ``(A, S, S)`` and one reward per source.

        Each source reward uses a pymdptoolbox shape: ``(S,)`` (per state), ``(S, A)``
        or ``(A, S, S)`` (per transition). Other keywords as :meth:`from_dense`.
        """
        mats = [np.asarray(p.toarray() if hasattr(p, "toarray") else p, dtype=np.float64) for p in P]
        Pa = np.stack(mats)
        if Pa.ndim != 3 or Pa.shape[1] != Pa.shape[2]:
            raise ProblemError(f"P: expected shape (A, S, S), got {Pa.shape}")
        A, S, _ = Pa.shape
        if isinstance(R, np.ndarray) and R.ndim in (1, 2) or (isinstance(R, np.ndarray) and R.shape == (A, S, S)):
            R = [R]
        rewards = []
        for i, r in enumerate(R):
            r = np.asarray(r.toarray() if hasattr(r, "toarray") else r, dtype=np.float64)
            if r.shape == (S,):
                r = np.broadcast_to(r[:, None, None], (S, A, S))
            elif r.shape == (S, A):
                r = np.broadcast_to(r[:, :, None], (S, A, S))
            elif r.shape == (A, S, S):
                r = r.transpose(1, 0, 2)
            else:
                raise ProblemError(f"R[{i}]: expected shape ({S},), ({S}, {A}) or ({A}, {S}, {S}), got {r.shape}")
            rewards.append(r)
        return cls.from_dense(Pa.transpose(1, 0, 2), np.stack(rewards), gamma=gamma, **kwargs)
