"""Random streams and sampling from the padded slots, shared by every simulator in qmanip.

- :func:`rng_states`: one xoshiro256** stream per integer seed, from
  ``numpy.random.SeedSequence([seed, stream])`` (``stream`` separates the uses of one seed:
  learning, evaluation, practice-mode sources, ...).
- :func:`cumulative`: the cumulative slot probabilities every sampler reads. A draw
  ``u in [0, 1)`` takes the first slot ``k`` with ``u < cum[k]``; ``cum`` is exactly 1 from the
  last slot of positive probability on, so a trailing zero-probability slot is never drawn.
- Compiled helpers for the learning loops (:func:`uniform`, :func:`sample_slot`,
  :func:`after_step`) and their NumPy twin :func:`draw_slot` for the Gymnasium environment.
"""

from __future__ import annotations

import numpy as np

from qmanip.kernels.jitcache import njit

__all__ = ["rng_states", "cumulative", "uniform", "sample_slot", "draw_slot", "after_step"]


# ---- xoshiro256** ----------------------------------------------------------------------
@njit(inline="always")
def _rotl(x, k):
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit(inline="always")
def _next(rng_state):
    s0, s1, s2, s3 = rng_state[0], rng_state[1], rng_state[2], rng_state[3]
    out = _rotl(s1 * np.uint64(5), 7) * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    rng_state[0], rng_state[1], rng_state[2], rng_state[3] = s0, s1, s2, s3
    return out


@njit(inline="always")
def uniform(rng_state):
    """A float64 uniform on ``[0, 1)`` from the xoshiro256** state ``rng_state`` (uint64 ``(4,)``,
    advanced in place)."""
    return float(_next(rng_state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


def rng_states(seeds, stream: int = 0) -> np.ndarray:
    """Initial xoshiro256** states ``(B, 4)`` uint64 for integer seeds (``stream`` separates uses)."""
    out = np.empty((len(seeds), 4), dtype=np.uint64)
    for i, s in enumerate(seeds):
        out[i] = np.random.SeedSequence([int(s), int(stream)]).generate_state(4, dtype=np.uint64)
    return out


# ---- slots -----------------------------------------------------------------------------
def cumulative(prob: np.ndarray) -> np.ndarray:
    """Cumulative slot probabilities along the last axis, exactly 1 from the last non-zero
    slot on (see the module docstring)."""
    prob = np.asarray(prob, dtype=np.float64)
    cum = np.cumsum(prob, axis=-1)
    K = prob.shape[-1]
    last = K - 1 - np.argmax((prob > 0)[..., ::-1], axis=-1)
    return np.where(np.arange(K) >= last[..., None], 1.0, cum)


@njit(inline="always")
def sample_slot(cum_row, u):
    """The first slot ``k`` with ``u < cum_row[k]`` (compiled)."""
    K = cum_row.shape[0]
    for k in range(K):
        if u < cum_row[k]:
            return k
    return K - 1


def draw_slot(cum_row: np.ndarray, u: float) -> int:
    """:func:`sample_slot` for NumPy callers: the same slot for the same ``u``."""
    return min(int(np.searchsorted(cum_row, u, side="right")), cum_row.shape[0] - 1)


# ---- episodes --------------------------------------------------------------------------
@njit(inline="always")
def after_step(s2, done, t_ep, episodes, eps, init_cum, rng_state):
    """After a step into ``s2``: ``(state, episode step, epsilon, 1 if an episode ended)``. With
    ``episodes = (horizon, eps_min, eps_decay)``, an episode ends on ``done`` or at ``horizon``
    steps (``horizon <= 0``: no cap); the next starts from ``init_cum`` and epsilon decays once."""
    horizon, eps_min, eps_decay = episodes
    t_ep += 1
    if done or (horizon > 0 and t_ep >= horizon):
        return sample_slot(init_cum, uniform(rng_state)), 0, max(eps_min, eps * eps_decay), 1
    return s2, t_ep, eps, 0
