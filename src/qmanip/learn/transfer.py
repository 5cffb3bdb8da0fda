"""The learners: one set-up per method, all run by the one batched loop.

==============  ==========================================================================
``ql``          Q-learning, no transfer, all actions
``qm``          Q-M pruning, then Q-learning on the kept actions
``mqm``         M-Q-M pruning, then Q-learning on the kept actions
``gpi``         the paper's SFQL baseline: Q starts at ``max_i Q^{pi_i}`` (source optimal
                policies evaluated exactly on the target reward), then Q-learning
``sfql``        tabular SFQL (Barreto et al. 2017): the sources' successor features
                ``psi^{pi_i}`` (exact), GPI action selection ``argmax_a max(Q, max_i psi_i.w)``,
                the new task's ``psi.w`` learned by TD (linear combinations only)
``sqb``         Q starts at a random source's Q*; updates clipped into SQB's bounds from the
                Bellman residual on the empirical model, refreshed every ``refresh`` steps
``mqm-clip``    M-Q-M pruning and every update clipped into the M-Q-M bounds (ours)
``mqm-practice`` practice mode: sources learned by interaction, M-Q-M on the estimates
``imqm``        interval M-Q-M on the true probabilities rounded outward by ``width``
                (``[p - width, p + width]``, default 0.05), then Q-learning (ours)
``imqm-practice`` practice mode with count-based probability intervals (ours)
==============  ==========================================================================

With a fixed weight vector ``w``, the TD update of the new task's successor features dotted
with ``w`` is exactly the Q-learning update of ``Q = psi.w`` on the reward ``phi.w``, so
``sfql`` keeps that product in the Q table.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from ..bounds import compute_bounds
from ..combine import Linear, Noisy
from ..errors import ApproximateBoundsWarning
from ..practice import estimate, practice_bounds
from ..problem import Problem
from ..prune import prune
from ..solve import evaluate_policy, greedy_policy, source_variants, value_iteration
from . import loop
from .hyper import Hyper, hyperparameters
from .metrics import THRESHOLD, normalised_score, steps_to_threshold, uniform_return

__all__ = ["METHODS", "Setup", "LearnResult", "setup", "learn", "true_reward", "successor_features"]

METHODS = ("ql", "qm", "mqm", "gpi", "sfql", "sqb", "mqm-clip", "mqm-practice", "imqm", "imqm-practice")


@dataclass(frozen=True, eq=False)
class Setup:
    """What a method hands the loop for one seed."""

    keep: np.ndarray              # bool (S, A)
    q0: np.ndarray                # (S, A)
    gpi: np.ndarray | None        # (S, A) GPI values for action selection (sfql)
    clip: tuple[np.ndarray, np.ndarray] | None
    clip_mode: int
    pruned_fraction: float = 0.0
    zero_shot: bool = False
    sound: bool = True
    bounds_seconds: float = 0.0
    source_steps: int = 0


def true_reward(problem: Problem, seed: int) -> np.ndarray:
    """The reward the learner experiences: the target, plus for a noisy combination a noise
    ``N(s, a, s')`` drawn once per seed uniformly from ``[low, high]`` (DESIGN section 5)."""
    r = problem.target_reward
    c = problem.combination
    if isinstance(c, Noisy):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 2]))
        r = r + rng.uniform(c.low, c.high, size=r.shape)
    return r


def successor_features(problem: Problem, policy: np.ndarray) -> np.ndarray:
    """Exact successor features ``psi^pi`` ``(n, S, A)`` with ``phi = (R_1..R_n)(s, a, s')``."""
    return np.stack([evaluate_policy(problem, policy, R).q for R in problem.source_rewards])


def setup(problem: Problem, method: str, hyper: Hyper, seed: int = 0, *, delta: float = 0.0,
          source_steps: int | None = None, practice_delta: float = 0.01, width: float = 0.05,
          confidence: float = 0.05) -> Setup:
    """The set-up of ``method`` for one seed (see the module table)."""
    S, A = problem.S, problem.A
    allk = np.ones((S, A), bool)
    q_const = np.full((S, A), float(hyper.q_init))
    if method == "ql":
        return Setup(allk, q_const, None, None, loop.CLIP_NONE)
    if method in ("qm", "mqm", "mqm-clip"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ApproximateBoundsWarning)
            b = compute_bounds(problem, "qm" if method == "qm" else "mqm")
        pr = prune(problem, b, delta)
        if method == "mqm-clip":
            q0 = np.clip(q_const, b.lb, b.ub)
            return Setup(pr.keep, q0, None, (b.lb, b.ub), loop.CLIP_STATIC, pr.pruned_fraction, pr.zero_shot,
                         b.sound, b.seconds)
        return Setup(pr.keep, q_const, None, None, loop.CLIP_NONE, pr.pruned_fraction, pr.zero_shot, b.sound,
                     b.seconds)
    if method in ("gpi", "sfql"):
        comb = problem.combination.base if isinstance(problem.combination, Noisy) else problem.combination
        if method == "sfql" and not isinstance(comb, Linear):
            raise ValueError(f"method: 'sfql' needs a linear combination, got {problem.combination!r}")
        t0 = time.perf_counter()
        var = source_variants(problem)
        pols = [greedy_policy(q) for q in var.q_star]
        if method == "gpi":
            gq = np.max([evaluate_policy(problem, pi).q for pi in pols], axis=0)
            return Setup(allk, gq, None, None, loop.CLIP_NONE, bounds_seconds=time.perf_counter() - t0)
        w = np.asarray(comb.weights)
        gq = np.max([np.tensordot(w, successor_features(problem, pi), axes=(0, 0)) for pi in pols], axis=0)
        return Setup(allk, q_const, gq, None, loop.CLIP_NONE, bounds_seconds=time.perf_counter() - t0)
    if method == "sqb":
        var = source_variants(problem)
        i = int(np.random.default_rng(np.random.SeedSequence([int(seed), 3])).integers(problem.n_sources))
        inf = np.full((S, A), np.inf)
        return Setup(allk, var.q_star[i].copy(), None, (-inf, inf), loop.CLIP_SQB)
    if method == "imqm":
        from ..intervals import IntervalModel

        b = compute_bounds(problem, "imqm", intervals=IntervalModel.widened(problem, width))
        pr = prune(problem, b, delta)
        return Setup(pr.keep, q_const, None, None, loop.CLIP_NONE, pr.pruned_fraction, pr.zero_shot, b.sound,
                     b.seconds)
    if method in ("mqm-practice", "imqm-practice"):
        steps = hyper.steps if source_steps is None else int(source_steps)
        est = estimate(problem, steps, seed=seed, horizon=hyper.horizon or problem.max_steps)
        b, pr = practice_bounds(problem, est, practice_delta, intervals=method == "imqm-practice",
                                confidence=confidence)
        return Setup(pr.keep, q_const, None, None, loop.CLIP_NONE, pr.pruned_fraction, pr.zero_shot, False,
                     b.seconds, est.steps)
    raise ValueError(f"method: unknown method {method!r}; expected one of {', '.join(METHODS)}")


@dataclass(frozen=True, eq=False)
class LearnResult:
    """Learning curves and metrics of one method over seeds.

    ``returns`` ``(B, E)`` at ``eval_steps`` ``(E,)``; ``score`` normalised by ``v_opt`` and
    ``v_rand`` ``(B,)``; ``steps_to_threshold`` and ``censored`` ``(B,)``; ``q`` final tables.
    """

    method: str
    domain: str
    sbf: int | None
    seeds: np.ndarray
    hyper: Hyper
    eval_steps: np.ndarray
    returns: np.ndarray
    v_opt: np.ndarray
    v_rand: np.ndarray
    score: np.ndarray
    steps_to_threshold: np.ndarray
    censored: np.ndarray
    pruned_fraction: np.ndarray
    zero_shot: np.ndarray
    sound: np.ndarray
    source_steps: np.ndarray
    episodes: np.ndarray
    evaluations: np.ndarray
    q: np.ndarray
    seconds: float
    setup_seconds: float
    loop_seconds: float

    def curve_table(self) -> dict[str, np.ndarray]:
        """Tidy columns ``method, seed, step, return, score`` (one row per seed and evaluation)."""
        B, E = self.returns.shape
        return {
            "method": np.full(B * E, self.method),
            "seed": np.repeat(self.seeds, E),
            "step": np.tile(self.eval_steps, B),
            "return": self.returns.ravel(),
            "score": self.score.ravel(),
        }

    def summary(self) -> dict:
        return {
            "method": self.method, "domain": self.domain, "sbf": self.sbf, "seeds": int(len(self.seeds)),
            "steps_to_threshold": float(self.steps_to_threshold.mean()),
            "censored": int(self.censored.sum()), "pruned_fraction": float(self.pruned_fraction.mean()),
            "zero_shot": float(self.zero_shot.mean()), "final_score": float(self.score[:, -1].mean()),
            "source_steps": int(self.source_steps.sum()), "seconds": self.seconds,
        }


def _problems(problem_or_domain, seeds, sbf, sbf_mode, overrides):
    if isinstance(problem_or_domain, Problem):
        if sbf is not None:
            from ..domains import apply_sbf

            return [apply_sbf(problem_or_domain, sbf, s, mode=sbf_mode) for s in seeds]
        return [problem_or_domain] * len(seeds)
    from .. import domains

    return [domains.make(problem_or_domain, sbf=sbf, seed=int(s), sbf_mode=sbf_mode, **overrides) for s in seeds]


def learn(problem_or_domain: Problem | str, method: str = "mqm", seeds: Iterable[int] = range(30), *,
          sbf: int | None = None, sbf_mode: str = "paper", delta: float = 0.0, source_steps: int | None = None,
          practice_delta: float = 0.01, width: float = 0.05, confidence: float = 0.05,
          domain_options: dict | None = None, **hyper_overrides) -> LearnResult:
    """Run ``method`` on every seed and return curves and metrics.

    ``problem_or_domain``: a Problem (same dynamics for every seed; with ``sbf`` the SBF
    procedure is drawn per seed) or a domain name (``domains.make(name, sbf, seed)`` per
    seed, a new MDP every run as in the paper). Hyperparameters default to the domain's
    (:func:`hyperparameters`); keywords override them (``steps``, ``eval_every``, ...).
    """
    t0 = time.perf_counter()
    seeds = np.asarray(list(seeds), dtype=np.int64)
    if seeds.size == 0 or (seeds < 0).any():
        raise ValueError(f"seeds: expected one or more integers >= 0, got {seeds.tolist()}")
    if method not in METHODS:
        raise ValueError(f"method: unknown method {method!r}; expected one of {', '.join(METHODS)}")
    probs = _problems(problem_or_domain, seeds, sbf, sbf_mode, domain_options or {})
    domain = probs[0].name
    hyper = hyperparameters(domain, **hyper_overrides)
    H = int(hyper.horizon or probs[0].max_steps)
    shared = all(p is probs[0] for p in probs)          # one MDP for every seed: no per-seed copies
    noisy = isinstance(probs[0].combination, Noisy)
    per_seed_setup = not shared or method in ("sqb", "mqm-practice", "imqm-practice")
    kw = dict(delta=delta, source_steps=source_steps, practice_delta=practice_delta, width=width,
              confidence=confidence)
    setups = [setup(p, method, hyper, int(s), **kw) for p, s in zip(probs, seeds)] if per_seed_setup \
        else [setup(probs[0], method, hyper, int(seeds[0]), **kw)]
    rewards = [true_reward(p, int(s)) for p, s in zip(probs, seeds)]
    mdps = probs if not shared or noisy else probs[:1]
    S, A, K = probs[0].next_state.shape
    stack = lambda xs: np.ascontiguousarray(np.stack(xs)) if len(xs) > 1 else np.ascontiguousarray(xs[0][None])  # noqa: E731
    keep = stack([st.keep for st in setups])
    order = np.argsort(~keep, axis=2, kind="stable").astype(np.int64)   # kept actions first, in index order
    n_kept = keep.sum(axis=2).astype(np.int64)
    inf = np.full((S, A), np.inf)
    t_setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    curves, q, episodes, evaluations = loop.run_batch(
        stack([p.next_state for p in mdps]), stack([p.prob for p in mdps]),
        stack([loop.cumulative(p.prob) for p in mdps]), stack(rewards[:len(mdps)]), stack([p.terminal for p in mdps]),
        stack([p.initial for p in mdps]), stack([loop.cumulative(p.initial) for p in mdps]),
        order, n_kept, stack([st.q0 for st in setups]),
        stack([st.gpi if st.gpi is not None else np.full((S, A), -np.inf) for st in setups]),
        setups[0].gpi is not None,
        stack([st.clip[0] if st.clip is not None else -inf for st in setups]),
        stack([st.clip[1] if st.clip is not None else inf for st in setups]),
        setups[0].clip_mode, int(hyper.refresh), float(probs[0].gamma), float(hyper.alpha), float(hyper.eps_decay),
        float(hyper.eps_min), int(hyper.steps), int(hyper.eval_every), H, int(hyper.mc_rollouts),
        loop.rng_states(seeds, stream=0), loop.rng_states(seeds, stream=1))
    t_loop = time.perf_counter() - t1
    v_opt, v_rand = _reference_returns(mdps, rewards[:len(mdps)], H)
    if len(mdps) == 1 and len(seeds) > 1:
        v_opt, v_rand = np.repeat(v_opt, len(seeds)), np.repeat(v_rand, len(seeds))
    if len(setups) == 1 and len(seeds) > 1:
        setups = setups * len(seeds)
    eval_steps = np.arange(curves.shape[1], dtype=np.int64) * hyper.eval_every
    score = normalised_score(curves, v_opt, v_rand)
    stt, cens = steps_to_threshold(score, eval_steps, hyper.steps, THRESHOLD)
    return LearnResult(
        method=method, domain=domain, sbf=sbf, seeds=seeds, hyper=hyper, eval_steps=eval_steps, returns=curves,
        v_opt=v_opt, v_rand=v_rand, score=score, steps_to_threshold=stt, censored=cens,
        pruned_fraction=np.array([st.pruned_fraction for st in setups]),
        zero_shot=np.array([st.zero_shot for st in setups]), sound=np.array([st.sound for st in setups]),
        source_steps=np.array([st.source_steps for st in setups], dtype=np.int64), episodes=episodes,
        evaluations=evaluations, q=q, seconds=time.perf_counter() - t0, setup_seconds=t_setup, loop_seconds=t_loop)



def _reference_returns(probs, rewards, H):
    """``V_opt`` (return of the Q*-greedy policy of the experienced reward) and ``V_rand``."""
    v_opt, v_rand = [], []
    for p, r in zip(probs, rewards):
        qstar = value_iteration(p, r).q
        pol = greedy_policy(qstar)
        v0, v1 = np.empty(p.S), np.empty(p.S)
        v_opt.append(loop.exact_return(p.next_state, p.prob, r, p.terminal, p.initial, pol, H, v0, v1))
        v_rand.append(uniform_return(p.next_state, p.prob, r, p.terminal, p.initial, H))
    return np.array(v_opt), np.array(v_rand)
