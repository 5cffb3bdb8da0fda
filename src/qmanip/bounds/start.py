"""What the bounds start from, read from a :class:`~qmanip.Problem` at the public front.

The target reward as the bounds read it (its range over a lite model's slots, in blocks, and the
:class:`~qmanip.kernels.LiteModel` the sweeps take), the noise shifts, a user's lite model and
start, Q-M's reward-range start and M-Q-M's start from the sources' Q-variants (paper,
"Initializing the Bounds"). Everything here takes the Problem; :mod:`qmanip.bounds.iteration`
turns it into the records the sweeps take (:class:`~qmanip.bounds.iteration.SweepModel`), once.
"""

from __future__ import annotations

import warnings

import numpy as np

from qmanip import kernels
from qmanip.bounds.operators import mqm_start, nonlinear_start, qm_start
from qmanip.errors import ApproximateBoundsWarning
from qmanip.model.combine import Linear, Noisy
from qmanip.model.problem import VALUE_LIMIT, Problem
from qmanip.solve.solvers import DEFAULT_TOL, QVariants, rounding_allowance, source_variants

__all__ = ["lite_of", "covers", "user_start", "reward_range", "reward_range_start", "noise_free", "noise_shifts",
           "initial_bounds", "lite_reward_model", "target_range", "target_abs_max", "target_range_start",
           "qm_start_tables", "warn_unsound"]


def lite_of(problem: Problem, lite_model, allow_unknown: bool = False) -> np.ndarray:
    if lite_model is None:
        return problem.lite_model
    m = np.ascontiguousarray(lite_model)
    if m.shape != problem.next_state.shape or m.dtype != np.bool_:
        raise ValueError(f"lite_model: expected bool array of shape {problem.next_state.shape}, got {m.dtype} {m.shape}")
    empty = ~m.any(axis=2) & ~problem.terminal[:, None]
    if empty.any() and not allow_unknown:
        s, a = np.argwhere(empty)[0]
        raise ValueError(f"lite_model[{s}, {a}]: no reachable successor for a non-terminal state-action")
    return m


def covers(problem: Problem, lite: np.ndarray | None, intervals=None) -> bool:
    """Whether the bounds over ``lite`` (or ``intervals``) can be proven for ``problem``'s own rows:
    a lite model must hold every slot of positive probability of each non-terminal pair it knows
    anything of (a lite backup's max over fewer successors bounds nothing; a pair it knows nothing
    of keeps its start, under ``allow_unknown``), and an interval model must contain every
    live row (each slot inside its interval, or outside every interval's support, ``hi == 0``,
    with that mass within the unseen mass ``miss_hi``). A user's model that fails makes the
    result ``sound=False``."""
    if intervals is not None:
        live = ~problem.terminal
        p = problem.prob
        outside = (intervals.hi == 0.0) & (p > 0)
        inside = ((p >= intervals.lo) & (p <= intervals.hi)) | outside
        unseen = np.where(outside, p, 0.0).sum(axis=2)
        ok = inside.all(axis=2) & (unseen <= intervals.miss_hi)
        return bool(ok[live].all())
    if lite is None or lite is problem.lite_model:
        return True
    # a pair with no known successor (allow_unknown) keeps its start, which qm_start_tables sizes
    # over the problem's own slots too
    missing = problem.read_slots() & ~lite & lite.any(axis=2)[:, :, None]
    return not bool(missing.any())


def user_start(problem: Problem, start, field: str = "start", *, bound: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A user's start ``(ub0, lb0)``, each broadcast to ``(S, A)`` float64 and checked before any
    work: finite and small enough for float64's room; with ``bound`` (a start taken as a proven
    bound of Q*, M-Q-M's) also ``lb0 <= ub0`` at every non-terminal pair. Terminal rows are read
    as 0 whatever the start holds there."""
    try:
        ub0, lb0 = start
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{field}: expected a pair (ub0, lb0)") from exc
    shape = (problem.S, problem.A)
    out = []
    for name, x in (("ub0", ub0), ("lb0", lb0)):
        x = np.asarray(x, dtype=np.float64)
        if x.shape != shape:
            try:
                x = np.broadcast_to(x, shape)
            except ValueError:
                raise ValueError(f"{field}.{name}: shape {x.shape} does not broadcast to (S, A) = {shape}") from None
        x = np.ascontiguousarray(x)  # the kernels copy their start; no copy needed here
        with np.errstate(invalid="ignore"):
            hi, lo = float(x.max()), float(x.min())
        if not (np.isfinite(hi) and np.isfinite(lo)):
            bad = np.argwhere(~np.isfinite(x))[0]
            raise ValueError(f"{field}.{name}[{bad[0]}, {bad[1]}]: {float(x[tuple(bad)])!r} is not finite")
        if max(hi, -lo) > VALUE_LIMIT * (1 - problem.gamma):
            raise ValueError(f"{field}.{name}: values up to {max(hi, -lo):.3g} leave no room in float64 for the "
                             f"backups and margins (at most {VALUE_LIMIT * (1 - problem.gamma):.3g} at gamma "
                             f"{problem.gamma!r})")
        out.append(x)
    ub0, lb0 = out
    if not bound:
        return ub0, lb0
    crossed = (lb0 > ub0) & ~problem.terminal[:, None]
    if crossed.any():
        s, a = map(int, np.argwhere(crossed)[0])
        raise ValueError(f"{field}: lb0[{s}, {a}] = {float(lb0[s, a])!r} is above ub0[{s}, {a}] = {float(ub0[s, a])!r}; a start "
                         f"must hold lb0 <= Q* <= ub0")
    return ub0, lb0


def reward_range(rewards: np.ndarray, where: np.ndarray | None = None) -> tuple[float, float]:
    """``(min, max)`` of ``rewards`` (of the entries where ``where`` is True, read in place:
    ``rewards[where]`` would copy a 10^6-state problem's 648 MB target reward); ``(inf, -inf)``
    when there are none."""
    r = np.asarray(rewards, dtype=np.float64)
    if r.size == 0 or (where is not None and not where.any()):
        return np.inf, -np.inf
    w = True if where is None else where
    return float(r.min(where=w, initial=np.inf)), float(r.max(where=w, initial=-np.inf))


def reward_range_start(rewards: np.ndarray, gamma: float, high: float = 0.0, low: float = 0.0,
                       where: np.ndarray | None = None) -> tuple[float, float]:
    """:func:`~qmanip.bounds.operators.qm_start` over the range of ``rewards`` (:func:`reward_range`, ``where`` as
    there); no rewards count as ``[0, 0]``."""
    return _start_over(*reward_range(rewards, where), gamma, high, low)


def _start_over(lo: float, hi: float, gamma: float, high: float, low: float) -> tuple[float, float]:
    """:func:`~qmanip.bounds.operators.qm_start` of the reward range ``[lo, hi]``; an empty one (``lo > hi``) counts as ``[0, 0]``."""
    if lo > hi:
        lo = hi = 0.0
    return qm_start(lo, hi, gamma, high, low)


def noise_free(problem: Problem):
    """``problem``'s combination without its noise: a :class:`Noisy` one's ``base``, any other as it is."""
    c = problem.combination
    return c.base if isinstance(c, Noisy) else c


def noise_shifts(problem: Problem) -> tuple[float, float]:
    """``(high, low)`` added to the reward in the UB and LB backups (0, 0 without noise)."""
    c = problem.combination
    return (c.high, c.low) if isinstance(c, Noisy) else (0.0, 0.0)


def _noise_horizons(problem: Problem, noise_horizon: str) -> tuple[float, float, bool]:
    """Multipliers ``(h_high, h_low)`` of ``high`` and ``low`` in the start, and soundness."""
    g = problem.gamma
    if noise_horizon == "episode":  # the paper's (1 - gamma^T) / (1 - gamma)
        h = (1 - g ** problem.max_steps) / (1 - g)
        return h, h, False
    if noise_horizon == "infinite":
        # Q* includes the first reward and then up to c/(1-c) more discounted steps (c the stored
        # rows' contraction, gamma when they sum to 1): the extreme noise contribution is h * N
        # with h in [1, 1/(1-c)].
        high, low = noise_shifts(problem)
        c = problem.contraction
        return (1 / (1 - c) if high > 0 else 1.0), (1 / (1 - c) if low < 0 else 1.0), True
    raise ValueError(f"noise_horizon: expected 'infinite' or 'episode', got {noise_horizon!r}")


def initial_bounds(problem: Problem, variants: QVariants | None = None, *, tol: float = DEFAULT_TOL,
                   noise_horizon: str = "infinite", progress=None,
                   widening: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """M-Q-M start from the sources' Q-variants (paper, "Initializing the Bounds").

    Linear ``sum_i c_i R_i``: ``UB0 = sum_i c_i X_i`` and
    ``LB0 = max_i [c_i X_i + sum_{j != i} c_j Y_j]`` with ``X = Q*, Y = Q^mu`` where
    ``c >= 0`` and ``X = Q^mu, Y = Q*`` where ``c < 0`` (``c Q*_R = |c| Q^mu_{-R}``, Lemma 1).
    Monotone nonlinear ``f``: ``UB0 = f(Q*_{|R_1|}, ...)``, ``LB0 = -UB0``. That start is
    approximate (``sound=False``), and its margin is the float-rounding allowance only: it
    carries no error from the source value iterations, since it is not a proven bound anyway.
    Noisy: shifted by ``high * h`` and ``low * h``.

    ``widening`` ``(D_star, D_mu)`` ``(n, S, A)`` (linear only): each source's ``Q*`` lies within
    ``D_star`` of ``variants.q_star`` and its ``Q^mu`` within ``D_mu`` of ``variants.q_mu`` (a change of
    dynamics, :func:`qmanip.bounds.shift.variant_widening`); UB0 is built from the upper ends and each
    LB0 term from the lower ends.

    Returns ``(ub0, lb0, margin, sound)``; ``margin`` (already applied) bounds the error
    of the start that comes from the source value iterations (``progress`` as
    :func:`qmanip.solve.source_variants`).
    """
    comb = problem.combination
    base = comb.base if isinstance(comb, Noisy) else comb
    linear = isinstance(base, Linear)
    if variants is None:
        variants = source_variants(problem, tol=tol, absolute=not linear, progress=progress)
    n = problem.n_sources
    if variants.q_star.shape != (n, problem.S, problem.A):
        raise ValueError(f"variants: expected Q arrays of shape {(n, problem.S, problem.A)}, got {variants.q_star.shape}")
    if linear:
        c = np.asarray(base.weights, dtype=np.float64)
        if widening is None:
            ub0, lb0 = mqm_start(c, variants.q_star, variants.q_mu)
        else:  # q + sign(c) D gives each term's upper end, q - sign(c) D its lower end
            sign = np.where(c < 0, -1.0, 1.0)[:, None, None]
            d_star, d_mu = widening
            ub0 = mqm_start(c, variants.q_star + sign * d_star, variants.q_mu + sign * d_mu)[0]
            lb0 = mqm_start(c, variants.q_star - sign * d_star, variants.q_mu - sign * d_mu)[1]
        err = np.maximum(variants.error_star, variants.error_mu)
        margin = float((np.abs(c) * err).sum())
        sound = True
    else:
        if widening is not None:
            raise ValueError("shift: a change of dynamics needs a linear combination (the nonlinear start is not "
                             "a proven bound to widen)")
        if variants.q_abs is None:
            raise ValueError("variants: a nonlinear combination needs Q*_|R_i| (source_variants(..., absolute=True))")
        ub0, lb0 = nonlinear_start(base, variants.q_abs)
        margin = 0.0
        sound = False
    high, low = noise_shifts(problem)
    h_hi, h_lo, noise_sound = _noise_horizons(problem, noise_horizon)
    ub0 = ub0 + high * h_hi
    lb0 = lb0 + low * h_lo
    sound = sound and (noise_sound or not isinstance(comb, Noisy))
    margin += rounding_allowance(max(np.abs(ub0).max(), np.abs(lb0).max()), n, problem.gamma)
    ub0 = ub0 + margin
    lb0 = lb0 - margin
    ub0[problem.terminal] = 0.0
    lb0[problem.terminal] = 0.0
    return ub0, lb0, margin, sound


def lite_reward_model(problem: Problem, lite: np.ndarray) -> kernels.LiteModel:
    """The :class:`~qmanip.kernels.LiteModel` of ``problem``'s target over ``lite``. A linear
    target (noisy or not) of one or two sources is read from the source rewards and the weights,
    never materialised as an ``(S, A, K)`` array (at 10^6 states that array is 0.28x the
    problem's; the sweep streams one more array and took 6% longer at 10^6 random states, the
    same on the 10^6-cell grid); its value per slot is :attr:`Problem.target_reward`'s, bit for
    bit. Any other target, or one already materialised, reads that array."""
    base = noise_free(problem)
    if isinstance(base, Linear) and len(base.weights) <= 2 and "target_reward" not in problem.__dict__:
        return kernels.lite_model(problem.next_state, lite, problem.source_rewards, problem.terminal,
                                   weights=np.asarray(base.weights, dtype=np.float64))
    return kernels.lite_model(problem.next_state, lite, problem.target_reward, problem.terminal)


def target_range(problem: Problem, where: np.ndarray) -> tuple[float, float]:
    """``(min, max)`` of the target reward over the slots ``where`` (bool ``(S, A, K)``), as
    :func:`reward_range` of :attr:`Problem.target_reward` but, for a linear target not yet
    materialised, in blocks of states: no ``(S, A, K)`` array (a block's values are the whole
    array's, bit for bit)."""
    base = noise_free(problem)
    if not isinstance(base, Linear) or "target_reward" in problem.__dict__:
        return reward_range(problem.target_reward, where)
    lo, hi = np.inf, -np.inf
    step = max(1, TARGET_BLOCK_SLOTS // max(1, problem.A * problem.K))
    for first in range(0, problem.S, step):
        block = slice(first, first + step)
        b_lo, b_hi = reward_range(base(problem.source_rewards[:, block]), where[block])
        lo, hi = min(lo, b_lo), max(hi, b_hi)
    return lo, hi


def target_abs_max(problem: Problem, where: np.ndarray) -> float:
    """``max |target reward|`` over the slots ``where`` (0 if none), from :func:`target_range`."""
    lo, hi = target_range(problem, where)
    return 0.0 if lo > hi else max(hi, -lo, 0.0)


def target_range_start(problem: Problem, where: np.ndarray) -> tuple[float, float]:
    """Q-M's reward-range start :func:`reward_range_start` of the target reward over ``where``,
    noise included, read through :func:`target_range`."""
    high, low = noise_shifts(problem)
    return _start_over(*target_range(problem, where), problem.contraction, high, low)


#: Slots per block of :func:`target_range`.
TARGET_BLOCK_SLOTS = 1 << 20


def qm_start_tables(problem: Problem, start, lite: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(ub0, lb0, sound)``: Q-M's start, the user's ``start`` or the reward-range start of the
    target reward over ``lite``'s slots (noise included). A user start is unchecked where a pair
    has no known successor (it keeps its start there), so the result is then not proven sound."""
    if start is None:  # over the lite model's slots and the problem's own (a pair lite knows nothing of)
        where = problem.read_slots(lite) if lite is problem.lite_model else problem.read_slots(lite) | problem.read_slots()
        u, l = target_range_start(problem, where)
        return np.full((problem.S, problem.A), u), np.full((problem.S, problem.A), l), True
    unknown = bool((~lite.any(axis=2) & ~problem.terminal[:, None]).any())
    ub0, lb0 = user_start(problem, start, bound=False)
    return ub0, lb0, not unknown


def warn_unsound(problem: Problem, stacklevel: int = 4) -> None:
    """Warn that M-Q-M's start is not proven (``stacklevel`` 4: the caller of ``mqm_bounds``)."""
    why = ("the nonlinear initialisation f(Q*_|R|) is approximate"
           if not isinstance(noise_free(problem), Linear)
           else "the episode noise horizon does not bound the infinite-horizon Q*")
    warnings.warn(f"M-Q-M bounds are not proven sound: {why}; optimal actions may be pruned",
                  ApproximateBoundsWarning, stacklevel=stacklevel)
