"""A Gymnasium toy-text environment's model as a :class:`~qmanip.model.problem.Problem`:
:func:`from_gymnasium` reads any env whose unwrapped object has the toy-text model
``P[s][a] = [(prob, next_state, reward, terminated), ...]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import gymnasium
import numpy as np
from gymnasium import spaces

from qmanip.errors import ProblemError
from qmanip.model.combine import Combination, Linear
from qmanip.model.problem import Problem

__all__ = ["from_gymnasium"]


def _max_episode_steps(env) -> int | None:
    spec = getattr(env, "spec", None)
    if spec is not None and getattr(spec, "max_episode_steps", None):
        return int(spec.max_episode_steps)
    e = env
    while isinstance(e, gymnasium.Wrapper):
        if getattr(e, "_max_episode_steps", None):
            return int(e._max_episode_steps)
        e = e.env
    return None


def _index(x) -> int:
    """A state index: an integer (Python or NumPy), not a float or bool."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"state index {x!r}")
    return int(x)


def _merged_model(P, S: int, A: int):
    """Per ``(s, a)`` the merged successors ``{s': [prob, prob * reward]}`` of ``env.P`` (entry
    order kept, so sums round as a dense accumulation would), the states entered by a
    terminated transition, and each state's successors entered without ``terminated``."""
    rows = []
    into_done = np.zeros(S, bool)
    live_next = [set() for _ in range(S)]
    for s in range(S):
        row = P.get(s)
        if not isinstance(row, Mapping):
            raise ProblemError(f"env.P[{s}]: expected a dict of actions, got {type(row).__name__}")
        for a in range(A):
            entries = row.get(a)
            if not isinstance(entries, (Sequence, np.ndarray)) or isinstance(entries, (str, bytes)):
                raise ProblemError(f"env.P[{s}][{a}]: expected a list of (prob, next_state, reward, terminated), "
                                   f"got {type(entries).__name__}")
            merged: dict[int, list[float]] = {}
            for i, entry in enumerate(entries):
                try:
                    p, s2, r, done = entry[:4]
                    p, s2, r, done = float(p), _index(s2), float(r), bool(done)
                except (TypeError, ValueError, OverflowError) as exc:
                    raise ProblemError(f"env.P[{s}][{a}][{i}]: expected (prob, next_state, reward, terminated), "
                                       f"got {entry!r:.80}") from exc
                if not 0 <= s2 < S:
                    raise ProblemError(f"env.P[{s}][{a}][{i}]: next state {s2} out of range 0..{S - 1}")
                if not 0.0 <= p <= 1.0:
                    raise ProblemError(f"env.P[{s}][{a}][{i}]: probability {p!r} outside [0, 1]")
                if p > 0:
                    acc = merged.setdefault(s2, [0.0, 0.0])
                    acc[0] += p
                    acc[1] += p * r
                    if done:
                        into_done[s2] = True
                    else:
                        live_next[s].add(s2)
            rows.append(merged)
    return rows, into_done, live_next


def from_gymnasium(env, source_rewards=None, terminal=None, *, gamma: float = 0.99,
                   initial: np.ndarray | None = None, combination: Combination | dict | str | None = None,
                   max_steps: int | None = None, name: str | None = None) -> Problem:
    """Convert a toy-text environment (``env.unwrapped.P``) into a Problem.

    - Repeated ``(next_state)`` entries of one ``(s, a)`` are merged (probabilities summed,
      rewards probability-weighted), so rewards may depend on the next state. Successors are
      stored most probable first (ties: lower state first), as :meth:`Problem.from_dense`
      would; memory is proportional to the model's entries, never ``S x S``.
    - States entered by a ``terminated`` transition become terminal (value 0), whether or
      not ``P`` makes them absorbing (CliffWalking's goal is not); a terminal state also
      entered without ``terminated`` from a state reachable from the start is an error
      unless ``terminal`` is given.
    - ``source_rewards``: ``None`` (the env's own reward is the single source); an array
      ``(n, S, A, S)`` of ``R_i(s, a, s')``; a callable ``f(s, a, s_next)`` taking equal-shaped
      int arrays and returning ``(n, *shape)`` rewards (vectorised; one call for every slot); or
      an array ``(n, S, A, K)`` already in this conversion's slot order (what a previous
      conversion's ``source_rewards`` look like).
    - ``initial`` defaults to ``env.unwrapped.initial_state_distrib``; ``max_steps`` to the
      ``TimeLimit`` of a wrapped env (else 100); wrappers are looked through.
    """
    base = env.unwrapped
    P, S, A = _toy_text_model(base)
    rows, into_done, live_next = _merged_model(P, S, A)
    initial = _initial(base, initial, S)
    terminal = _terminal(terminal, into_done, live_next, initial, S)
    nxt, prob, env_r = _padded_slots(rows, terminal, S, A)
    if source_rewards is None:
        rewards = env_r[None]
        combination = Linear([1.0]) if combination is None else combination
    else:
        rewards = _given_rewards(source_rewards, nxt, prob)
    if max_steps is None:
        max_steps = _max_episode_steps(env) or 100
    if name is None:
        spec = getattr(env, "spec", None)
        name = spec.id if spec is not None else type(base).__name__
    return Problem(next_state=nxt, prob=prob, source_rewards=rewards, terminal=terminal, initial=initial,
                   gamma=gamma, combination=combination, max_steps=max_steps, name=name)


def _toy_text_model(base):
    """``(P, S, A)`` of an unwrapped toy-text environment, or a ProblemError saying what is missing."""
    P = getattr(base, "P", None)
    if not isinstance(P, dict):
        raise ProblemError(f"env: {type(base).__name__} has no toy-text model P[s][a] = [(p, s', r, done), ...]")
    obs, act = base.observation_space, base.action_space
    if not (isinstance(obs, spaces.Discrete) and isinstance(act, spaces.Discrete)):
        raise ProblemError(f"env: needs Discrete observation and action spaces, got {obs} and {act}")
    return P, int(obs.n), int(act.n)


def _initial(base, initial, S: int) -> np.ndarray:
    if initial is None:
        initial = getattr(base, "initial_state_distrib", None)
        if initial is None:
            raise ProblemError(f"initial: {type(base).__name__} has no initial_state_distrib; pass initial=")
    initial = np.asarray(initial, dtype=np.float64)
    if initial.shape != (S,):
        raise ProblemError(f"initial: expected shape ({S},), got {initial.shape}")
    return initial


def _terminal(terminal, into_done, live_next, initial, S: int) -> np.ndarray:
    """The given ``terminal``, or the states entered by a terminated transition. A conflict only
    matters where a state reachable from the start enters one without terminated (Taxi's
    after-drop-off states enter each other, but no episode ever reaches them)."""
    if terminal is None:
        seen = (initial > 0) & ~into_done
        stack = list(np.flatnonzero(seen))
        while stack:
            s = stack.pop()
            for s2 in sorted(live_next[s]):
                if into_done[s2]:
                    raise ProblemError(f"env: state {int(s2)} is entered with terminated=True and also from "
                                       f"reachable state {int(s)} without it; pass terminal= explicitly")
                if not seen[s2]:
                    seen[s2] = True
                    stack.append(s2)
        terminal = into_done
    terminal = np.asarray(terminal, dtype=bool)
    if terminal.shape != (S,):
        raise ProblemError(f"terminal: expected shape ({S},), got {terminal.shape}")
    return terminal


def _padded_slots(rows, terminal, S: int, A: int):
    """``(next_state, prob, env reward)`` ``(S, A, K)`` from the merged rows: most probable
    successor first (ties: lower state first); a terminal row is a self-loop (never read)."""
    slots = []
    for i, merged in enumerate(rows):
        s = i // A
        if terminal[s]:
            merged = {s: [1.0, merged[s][1] / merged[s][0] if s in merged else 0.0]}
        else:
            merged = {s2: [pr, prr / pr] for s2, (pr, prr) in merged.items()}
        slots.append(sorted(merged.items(), key=lambda item: (-item[1][0], item[0])))
    K = max(1, max(len(x) for x in slots))
    nxt = np.zeros((S * A, K), dtype=np.int64)
    prob = np.zeros((S * A, K))
    env_r = np.zeros((S * A, K))
    for i, items in enumerate(slots):
        if not items:  # no successor with positive probability: Problem's validation names it
            continue
        n = len(items)
        nxt[i, :n] = [s2 for s2, _ in items]
        nxt[i, n:] = items[0][0]
        prob[i, :n] = [v[0] for _, v in items]
        env_r[i, :n] = [v[1] for _, v in items]
    return nxt.reshape(S, A, K), prob.reshape(S, A, K), env_r.reshape(S, A, K)


def _given_rewards(source_rewards, nxt: np.ndarray, prob: np.ndarray) -> np.ndarray:
    """Per-slot source rewards ``(n, S, A, K)`` from a callable, dense ``(n, S, A, S)`` ones, or
    slot-ordered ``(n, S, A, K)`` ones."""
    S, A, K = nxt.shape
    s_idx = np.broadcast_to(np.arange(S)[:, None, None], nxt.shape)
    a_idx = np.broadcast_to(np.arange(A)[None, :, None], nxt.shape)
    if callable(source_rewards):
        try:
            got = np.asarray(source_rewards(s_idx, a_idx, nxt), dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ProblemError(f"source_rewards: the callable failed on the slot arrays ({exc})") from exc
        if got.ndim == 3:
            got = got[None]
        if got.shape[1:] != nxt.shape:
            raise ProblemError(f"source_rewards: the callable returned shape {got.shape}, expected (n, {S}, {A}, {K})")
        return np.where(prob > 0, got, 0.0)
    given = np.asarray(source_rewards, dtype=np.float64)
    if given.ndim == 4 and given.shape[1:] == (S, A, S):
        return np.where(prob > 0, given[:, s_idx, a_idx, nxt], 0.0)
    if given.ndim == 4 and given.shape[1:] == (S, A, K):
        return np.where(prob > 0, given, 0.0)
    raise ProblemError(f"source_rewards: expected shape (n, {S}, {A}, {S}) or (n, {S}, {A}, {K}) (this conversion's "
                       f"slots) or a callable, got {given.shape}")
