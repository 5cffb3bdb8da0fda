"""Gymnasium adapters: Problems as environments out, pruning as masks (a toy-text environment's
model in is :func:`qmanip.model.gymnasium.from_gymnasium`, re-exported by :mod:`qmanip.gym`).

- :class:`ProblemEnv`: a ``gymnasium.Env`` that simulates a Problem.
- :class:`ActionPruning`: a wrapper exposing a ``keep`` mask as ``action_masks()``
  (sb3-contrib's MaskablePPO) and ``info["action_mask"]`` (Gymnasium's Taxi convention).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from qmanip.kernels.sampling import cumulative, draw_slot
from qmanip.model.problem import Problem

__all__ = ["ProblemEnv", "ActionPruning", "PrunedActionError"]


class ProblemEnv(gymnasium.Env):
    """A Gymnasium environment simulating a :class:`Problem`.

    Observations and actions are ``Discrete(S)`` and ``Discrete(A)``. ``reset`` draws the
    start from ``problem.initial``; ``step`` draws a successor slot by ``prob`` and pays
    ``reward``: ``"target"`` (the target reward; for a noisy combination the noise-free
    part), an integer ``i`` (source ``i``), an ``(S, A, K)`` array, or ``"vector"``: every
    source's reward as a float array ``(d,)``, MO-Gymnasium's convention (with its
    ``reward_space``, a ``Box`` of the sources' reward ranges, and ``reward_dim``). An episode
    terminates on entering a terminal state and is truncated after ``problem.max_steps``.
    ``info`` carries ``"prob"`` of the sampled transition.
    """

    metadata = {"render_modes": []}

    def __init__(self, problem: Problem, reward: str | int | np.ndarray = "target", seed: int | None = None):
        if not isinstance(problem, Problem):
            raise TypeError(f"problem: expected a qmanip.Problem, got {type(problem).__name__}")
        self.problem = problem
        self.reward_dim = None
        if isinstance(reward, str):
            if reward not in ("target", "vector"):
                raise ValueError(f"reward: expected 'target', 'vector', a source index or an array, got {reward!r}")
            if reward == "vector":
                table = np.moveaxis(problem.source_rewards, 0, -1)   # (S, A, K, d)
                self.reward_dim = problem.n_sources
                self.reward_space = spaces.Box(low=table.min(axis=(0, 1, 2)), high=table.max(axis=(0, 1, 2)),
                                               dtype=np.float64)
            else:
                table = problem.target_reward
        elif isinstance(reward, (int, np.integer)):
            if not 0 <= reward < problem.n_sources:
                raise ValueError(f"reward: source index {reward} out of range 0..{problem.n_sources - 1}")
            table = problem.source_rewards[reward]
        else:
            table = np.asarray(reward, dtype=np.float64)
            if table.shape != problem.next_state.shape:
                raise ValueError(f"reward: expected shape {problem.next_state.shape}, got {table.shape}")
        self._reward = table
        self._cum = cumulative(problem.prob)
        self._init_cum = cumulative(problem.initial)
        self.observation_space = spaces.Discrete(problem.S)
        self.action_space = spaces.Discrete(problem.A)
        self._state = None
        self._t = 0
        if seed is not None:
            self.reset(seed=seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._state = draw_slot(self._init_cum, self.np_random.random())
        self._t = 0
        return self._state, {}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("step() called before reset()")
        a = int(action)
        if not 0 <= a < self.problem.A:
            raise ValueError(f"action: {action!r} is not in 0..{self.problem.A - 1}")
        s = self._state
        k = draw_slot(self._cum[s, a], self.np_random.random())
        s2 = int(self.problem.next_state[s, a, k])
        reward = self._reward[s, a, k].copy() if self.reward_dim else float(self._reward[s, a, k])
        self._state = s2
        self._t += 1
        terminated = bool(self.problem.terminal[s2])
        truncated = (not terminated) and self._t >= self.problem.max_steps
        return s2, reward, terminated, truncated, {"prob": float(self.problem.prob[s, a, k])}


class PrunedActionError(RuntimeError):
    """A pruned action was taken in a strict :class:`ActionPruning` environment."""


class ActionPruning(gymnasium.Wrapper):
    """Expose a pruning mask ``keep`` ``(S, A)`` to any agent.

    ``action_masks()`` returns the bool mask of the current state (what sb3-contrib's
    MaskablePPO reads); ``info["action_mask"]`` carries it as int8 on reset and step, so
    ``env.action_space.sample(mask=info["action_mask"])`` samples kept actions only.

    Strict by default: a pruned action raises :class:`PrunedActionError`, so an agent that ignores
    the mask fails loudly instead of learning on actions the bounds ruled out. ``strict=False``
    runs a pruned action like any other (for an agent that explores outside the mask on purpose).
    """

    def __init__(self, env: gymnasium.Env, keep: np.ndarray, strict: bool = True):
        super().__init__(env)
        keep = np.asarray(keep, dtype=bool)
        obs, act = env.observation_space, env.action_space
        if not (isinstance(obs, spaces.Discrete) and isinstance(act, spaces.Discrete)):
            raise ValueError("env: ActionPruning needs Discrete observation and action spaces")
        if keep.shape != (obs.n, act.n):
            raise ValueError(f"keep: expected shape ({obs.n}, {act.n}), got {keep.shape}")
        if not keep.any(axis=1).all():
            raise ValueError(f"keep[{int(np.flatnonzero(~keep.any(axis=1))[0])}]: no action kept")
        self.keep = keep
        self.strict = strict
        self._state = None

    def action_masks(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("action_masks() called before reset()")
        return self.keep[self._state].copy()

    def _mask(self, info):
        info = dict(info)
        info["action_mask"] = self.keep[self._state].astype(np.int8)
        return info

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._state = int(obs)
        return obs, self._mask(info)

    def step(self, action):
        if self.strict and self._state is not None and not self.keep[self._state, int(action)]:
            raise PrunedActionError(f"action {int(action)} is pruned at state {self._state}")
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._state = int(obs)
        return obs, reward, terminated, truncated, self._mask(info)
