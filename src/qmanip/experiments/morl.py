"""morl-baselines beside qmanip: its OLS with qmanip's exact solver, and its MO Q-learning with GPI.

Both need the ``morl`` extra (``morl-baselines``, which compiles ``pycddlib``); nothing in the
library imports this module.

- :func:`morl_ols` drives morl-baselines' :class:`LinearSupport` (the weight selection of its
  tabular ``MPMOQLearning(weight_selection_algo="ols")``) with the same exact solve as
  :func:`qmanip.ccs`'s plain OLS: value iteration of the scalarised target at each weight it
  asks for, then the greedy policy's value vector at the start by policy evaluation. Its work
  counts therefore compare corner selection alone: the learner inside ``MPMOQLearning`` is
  replaced by the exact solve.
- :func:`moql_gpi_learn` runs morl-baselines' ``MOQLearning`` (one Q-table per objective, a
  scalarised greedy choice) with ``use_gpi_policy=True`` for a new preference, its GPI set being
  the solved preferences' policies (their exact ``psi`` as Q-tables) and itself, on the
  MO-Gymnasium environment the problem was built from, and scores its greedy policy on the exact
  model at the same steps as :func:`qmanip.learn`.
"""

from __future__ import annotations

import contextlib
import io
import random
import time

import numpy as np

from qmanip.bounds.preferences import policy_features, start_vector
from qmanip.model.problem import Problem
from qmanip.solve.solvers import DEFAULT_TOL, greedy_policy, value_iteration

__all__ = ["available", "morl_ols", "moql_gpi_learn"]


def available() -> bool:
    """Whether morl-baselines and its ``pycddlib`` are installed (found, not imported: importing
    morl-baselines loads torch and cvxpy)."""
    import importlib.util

    return all(importlib.util.find_spec(m) is not None for m in ("morl_baselines", "cdd", "cvxpy"))


@contextlib.contextmanager
def _quiet_and_seeded(seed: int):
    """morl-baselines prints unconditionally and shuffles ties with the global ``random``: its
    output is swallowed and that generator seeded for the call, then given back its state."""
    state = random.getstate()
    random.seed(seed)
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        random.setstate(state)


def morl_ols(problem: Problem, *, eps: float = 1e-6, tol: float = DEFAULT_TOL, max_corners: int = 10_000,
             seed: int = 0) -> dict:
    """morl-baselines' OLS (``LinearSupport(epsilon=eps)``, ``next_weight(algo="ols")``) over
    ``problem``'s objectives, each weight solved exactly. Returns ``{"vectors" (k, d), "weights"
    (k, d), "complete", "work": {"solves", "evaluations", "sweeps", "corners", "seconds"}}``:
    ``solves`` counts every weight it asked for (the simplex's corners included), as
    :func:`qmanip.ccs` counts them."""
    from morl_baselines.multi_policy.linear_support.linear_support import LinearSupport

    d = problem.n_sources
    work = {"solves": 0, "evaluations": 0, "sweeps": 0, "corners": 0, "skipped_by_bound": 0, "zero_shot": 0}
    t0 = time.perf_counter()
    with _quiet_and_seeded(seed):
        ls = LinearSupport(num_objectives=d, epsilon=eps, verbose=False)
        w = ls.next_weight(algo="ols")
        while not ls.ended() and work["corners"] < max_corners:
            work["corners"] += 1
            target = problem.with_weights(np.asarray(w, dtype=np.float64))
            sol = value_iteration(target, tol=tol)
            pi = greedy_policy(sol.q)
            psi, _, sweeps = policy_features(problem, pi, tol=tol)
            v = start_vector(problem, psi, pi)
            work["solves"] += 1
            work["evaluations"] += 1
            work["sweeps"] += int(sol.sweeps) + sweeps
            ls.add_solution(v, w)
            w = ls.next_weight(algo="ols")
    work["seconds"] = time.perf_counter() - t0
    return {"vectors": np.array(ls.ccs).reshape(-1, d), "weights": np.array(ls.weight_support).reshape(-1, d),
            "complete": bool(ls.ended()), "work": work}


def _observed_as_array(env):
    """morl-baselines keys its Q-tables by ``tuple(obs)``: the state index as a one-entry array."""
    import gymnasium
    from gymnasium import spaces

    class _AsArray(gymnasium.ObservationWrapper):
        def __init__(self, inner):
            super().__init__(inner)
            self.observation_space = spaces.MultiDiscrete([inner.observation_space.n])

        def observation(self, obs):
            return np.array([obs], dtype=np.int64)

    return _AsArray(env)


def moql_gpi_learn(problem: Problem, solved, *, seed: int, steps: int, eval_every: int, alpha: float = 0.1,
                   eps_min: float = 0.01, decay_fraction: float = 0.5, horizon: int | None = None) -> dict:
    """One seed of morl-baselines' ``MOQLearning(use_gpi_policy=True)`` for the preference of
    ``problem`` (``problem.combination``'s weights), its GPI set the policies of ``solved``
    (a :class:`~qmanip.bounds.preferences.Solved` of ``problem``: their exact ``psi`` as fixed
    Q-tables, as ``MPMOQLearning`` keeps earlier policies) and itself.

    It acts epsilon-greedily, epsilon falling linearly from 1 to ``eps_min`` over
    ``decay_fraction * steps`` steps (its own schedule), with learning rate ``alpha``, on
    ``ProblemEnv(problem, reward="vector")``; every ``eval_every`` steps its GPI policy (the action
    its ``eval`` returns in each state) is scored by its exact undiscounted return over ``horizon``
    (default ``problem.max_steps``), as :func:`qmanip.learn` scores its learners. Returns
    ``{"returns" (E,), "v_opt", "v_rand", "seconds"}``."""
    from morl_baselines.multi_policy.multi_policy_moqlearning.mp_mo_q_learning import MPMOQLearning
    from morl_baselines.single_policy.ser.mo_q_learning import MOQLearning

    from qmanip.gym.env import ProblemEnv
    from qmanip.kernels.records import read_only
    from qmanip.kernels.sampling import cumulative
    from qmanip.learning import evaluation, loop
    from qmanip.learning.train import _reference_returns

    w = np.asarray(problem.combination.weights, dtype=np.float64)
    S, A = problem.S, problem.A
    H = int(horizon or problem.max_steps)
    t0 = time.perf_counter()
    env = _observed_as_array(ProblemEnv(problem, reward="vector"))
    env.reset(seed=int(seed))
    env.action_space.seed(int(seed))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 3]))
    common = dict(learning_rate=alpha, gamma=problem.gamma, log=False)
    with _quiet_and_seeded(seed):
        parent = MPMOQLearning(env, use_gpi_policy=True, seed=int(seed), **common)
        fixed = []
        for j in range(solved.m):
            agent = MOQLearning(env, id=j, weights=solved.weights[j], parent_rng=rng, **common)
            agent.q_table = {(s,): np.ascontiguousarray(solved.psi[j][:, s, :].T) for s in range(S)}   # (A, d)
            fixed.append(agent)
        new = MOQLearning(env, id=solved.m, weights=w, use_gpi_policy=True, parent=parent, parent_rng=rng,
                          initial_epsilon=1.0, final_epsilon=eps_min,
                          epsilon_decay_steps=max(1, int(decay_fraction * steps)), **common)
        parent.policies = fixed + [new]
        fixed_q = np.stack([solved.psi[j].transpose(1, 2, 0) @ w for j in range(solved.m)], axis=1)   # (S, m, A)

        mdp = loop.Mdp(*read_only(problem.next_state, problem.prob, cumulative(problem.prob), problem.target_reward,
                                  problem.terminal, problem.initial, cumulative(problem.initial)))
        v0, v1 = np.empty(S), np.empty(S)

        def score() -> float:
            own = np.zeros((S, 1, A))
            for key, table in new.q_table.items():
                own[key[0], 0] = table @ w
            allq = np.concatenate([fixed_q, own], axis=1).reshape(S, -1)   # GPI: first best (policy, action)
            return float(evaluation.exact_return(mdp, (allq.argmax(axis=1) % A).astype(np.int64), H, v0, v1))

        returns = [score()]
        new.global_step = 0
        new.obs, _ = env.reset()
        act = getattr(new, "_MOQLearning__act")   # the epsilon-greedy choice MOQLearning.train makes
        for t in range(1, steps + 1):
            new.global_step += 1
            new.action = act(new.obs)
            new.next_obs, new.reward, new.terminated, new.truncated, _ = env.step(new.action)
            new.update()
            if new.terminated or new.truncated:
                new.obs, _ = env.reset()
            else:
                new.obs = new.next_obs
            if t % eval_every == 0:
                returns.append(score())
    v_opt, v_rand = _reference_returns([problem], [problem.target_reward], H)
    return {"returns": np.array(returns), "v_opt": float(v_opt[0]), "v_rand": float(v_rand[0]),
            "seconds": time.perf_counter() - t0}
