"""``learn``: run a registered method (:mod:`qmanip.learning.methods`) over many seeds at once.

One call builds every seed's MDP and set-up, stacks them into the loop's records
(:mod:`qmanip.learning.loop`), runs the compiled batch, and scores the curves against the
optimal and the uniform-random return (:mod:`qmanip.learning.metrics`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from qmanip._deprecate import keyword_only, renamed
from qmanip.bounds.intervals import DEFAULT_FAILURE_PROB, DEFAULT_WIDTH
from qmanip.fidelity.protocol import protocol as as_protocol
from qmanip.kernels.records import read_only
from qmanip.kernels.sampling import cumulative, rng_states
from qmanip.learning import evaluation, loop, methods
from qmanip.learning.hyper import PAPER_SEEDS, Hyper, hyperparameters
from qmanip.learning.metrics import THRESHOLD, normalised_score, steps_to_threshold, uniform_return
from qmanip.model.combine import Noisy
from qmanip.model.problem import Problem
from qmanip.solve.solvers import greedy_policy, value_iteration

__all__ = ["LearnResult", "learn", "true_reward"]


def true_reward(problem: Problem, seed: int) -> np.ndarray:
    """The reward the learner experiences: the target, plus for a noisy combination a noise
    ``N(s, a, s')`` drawn once per seed uniformly from ``[low, high]`` (the learner meets it; the bounds know only the range)."""
    r = problem.target_reward
    c = problem.combination
    if isinstance(c, Noisy):
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 2]))
        r = r + rng.uniform(c.low, c.high, size=r.shape)
    return r


@dataclass(frozen=True, eq=False)
class LearnResult:
    """Learning curves and metrics of one method over seeds.

    ``returns`` ``(B, E)`` at ``eval_steps`` ``(E,)``; ``score`` normalised by ``v_opt`` and
    ``v_rand`` ``(B,)``; ``steps_to_threshold`` and ``censored`` ``(B,)`` (a censored seed holds the
    budget there: summarise with :meth:`steps_summary`, which counts it as not reached, not with a
    plain mean or median); ``q`` final tables; ``fidelity`` and ``protocol`` name the text the
    run followed (:mod:`qmanip.fidelity`).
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
    zero_shot_unproven: np.ndarray
    sound: np.ndarray
    source_steps: np.ndarray
    episodes: np.ndarray
    evaluations: np.ndarray
    q: np.ndarray
    seconds: float
    setup_seconds: float
    loop_seconds: float
    fidelity: str = "paper"
    protocol: str = "paper"
    consistent: bool = True
    note: str = ""

    @property
    def variant(self) -> str:
        """The name of 0.1 of :attr:`fidelity`, for one release."""
        from qmanip._deprecate import warn_once

        warn_once("LearnResult.variant", "LearnResult.variant is now LearnResult.fidelity")
        return self.fidelity

    def curve_arrays(self) -> dict[str, np.ndarray]:
        """The tidy columns of :meth:`curve_table` as NumPy arrays (no pandas)."""
        B, E = self.returns.shape
        return {
            "method": np.full(B * E, self.method),
            "seed": np.repeat(self.seeds, E),
            "step": np.tile(self.eval_steps, B),
            "return": self.returns.ravel(),
            "score": self.score.ravel(),
        }

    def curve_table(self):
        """The tidy table of every evaluation: a pandas DataFrame with columns ``method, seed,
        step, return, score`` (one row per seed and evaluation)."""
        import pandas as pd

        return pd.DataFrame(self.curve_arrays())

    def steps_summary(self) -> tuple[float, float, float]:
        """``(median, low, high)`` of the steps to threshold over seeds, with a bootstrap 95%
        interval: a censored seed is "not reached" (``inf``), never the budget
        (:func:`qmanip.learning.stats.median_ci`). The one definition the CLI, the report and
        :meth:`summary` all use."""
        from qmanip.learning.stats import median_ci

        return median_ci(self.steps_to_threshold, self.censored)

    def summary(self) -> dict:
        """The headline numbers (JSON-ready): ``steps_to_threshold`` is :meth:`steps_summary`'s median
        (None when the median seed never reached the threshold) with its interval; ``censored`` counts
        the seeds that never reached it; the other entries are means over seeds."""
        med, lo, hi = self.steps_summary()
        fin = lambda x: float(x) if np.isfinite(x) else None  # noqa: E731
        return {
            "method": self.method, "domain": self.domain, "sbf": self.sbf, "seeds": int(len(self.seeds)),
            "steps_to_threshold": fin(med), "steps_to_threshold_ci": [fin(lo), fin(hi)],
            "censored": int(self.censored.sum()), "pruned_fraction": float(self.pruned_fraction.mean()),
            "zero_shot": float(self.zero_shot.mean()), "final_score": float(self.score[:, -1].mean()),
            "source_steps": int(self.source_steps.sum()), "seconds": self.seconds,
        }


def _published_tasks(root, domain, seeds, sbf, overrides) -> list:
    """The authors' stored run ``s`` for every seed ``s`` (every file checked before any is read);
    Frozen Lake's one folder is read once and shared."""
    from qmanip import domains

    if not isinstance(domain, str):
        raise ValueError(f"published: the authors' stored runs are read for a domain name, got "
                         f"{type(domain).__name__}")
    if domain not in domains.authors.DOMAINS:
        raise ValueError(f"published: the authors' stored runs cover {', '.join(domains.authors.DOMAINS)}; "
                         f"got {domain!r}")
    if sbf is None:
        raise ValueError(f"sbf: the authors' runs are stored per SBF "
                         f"({', '.join(map(str, domains.authors.DOMAINS[domain][1]))}); give one")
    if (seeds >= domains.authors.RUNS).any():
        raise ValueError(f"seeds: the authors stored runs 0 to {domains.authors.RUNS - 1} (a seed is a run folder); "
                         f"got seed {int(seeds.max())}")
    domains.authors.check(root, [(domain, int(s), sbf) for s in seeds])
    if domain == "frozen-lake":
        return [domains.published(root, domain, int(seeds[0]), sbf, **overrides)] * len(seeds)
    return [domains.published(root, domain, int(s), sbf, **overrides) for s in seeds]


def _tasks(problem_or_domain, seeds, sbf, sbf_mode, fidelity, overrides, published=None) -> list:
    """One :class:`~qmanip.domains.Task` per seed: the given Problem (the same object, or per-seed
    SBF draws), the domain's, built per seed (a new MDP every run, as in the paper), or with
    ``published`` (a clone of the authors' repository) their stored run folder ``seed``."""
    from qmanip import domains

    if published is not None:
        return _published_tasks(published, problem_or_domain, seeds, sbf, overrides)
    if isinstance(problem_or_domain, Problem):
        if sbf is not None:
            probs = [domains.apply_sbf(problem_or_domain, sbf, s, mode=sbf_mode or "paper") for s in seeds]
        else:
            probs = [problem_or_domain] * len(seeds)
        return [domains.Task(p, p, domains.PAPER) for p in probs]
    if not isinstance(problem_or_domain, str):
        raise TypeError(f"problem_or_domain: expected a Problem or a domain name, got {type(problem_or_domain).__name__}")
    tasks = []
    for s in seeds:
        t = domains.task(problem_or_domain, sbf=sbf, seed=int(s), fidelity=fidelity, sbf_mode=sbf_mode, **overrides)
        if tasks and t.fidelity.single_mdp and problem_or_domain in domains.SINGLE_MDP:
            t = tasks[0]  # one MDP for every seed: the same objects
        tasks.append(t)
    return tasks


def shifted_target(problem: Problem, shift: float, seed: int) -> Problem:
    """The target of a dynamics-shift run on seed ``seed``: ``problem``'s dynamics moved by at most
    ``shift`` (L1) within each pair's own successors (:func:`qmanip.bounds.shift.perturbed`, drawn from the
    seed's stream 24, so the learn and shift units of one seed meet the same target)."""
    from qmanip.bounds.shift import perturbed

    return perturbed(problem, shift, np.random.default_rng([int(seed), 24]))


def _setups(method: methods.Method, tasks, seeds, hyper, options: methods.Options, proto,
            sources=None) -> list[methods.Setup]:
    """One set-up per seed, or one for all when every seed shares the MDP and the method's
    set-up does not depend on the seed. ``sources``: per seed, the model the sources were solved in
    (None: the task's own)."""
    shared = all(t is tasks[0] for t in tasks) or all(t.problem is tasks[0].problem for t in tasks)
    method.check(tasks[0].problem)
    sources = sources or [None] * len(tasks)
    shared = shared and all(m is sources[0] for m in sources)

    def build(t, s, src=None):
        return method.build(methods.Context(t.problem, hyper, int(s), options, proto, t.learner, src))
    if shared and not method.per_seed:
        return [build(tasks[0], seeds[0], sources[0])] * len(seeds)
    return [build(t, s, m) for t, s, m in zip(tasks, seeds, sources)]


def _padded(a: np.ndarray, K: int, fill) -> np.ndarray:
    """``a`` ``(S, A, k)`` padded to ``K`` slots along its last axis with ``fill`` (``"first"``: slot 0)."""
    if a.shape[2] == K:
        return a
    pad = np.broadcast_to(a[:, :, :1] if fill == "first" else np.asarray(fill, dtype=a.dtype),
                          a.shape[:2] + (K - a.shape[2],))
    return np.concatenate([a, pad], axis=2)


def _batch(mdps, rewards) -> loop.Mdp:
    """The loop's stacked MDPs; MDPs with fewer slots than the widest are padded with
    probability-0 slots (never drawn: their cumulative probability is 1)."""
    K = max(p.K for p in mdps)
    return loop.batch([_padded(p.next_state, K, "first") for p in mdps], [_padded(p.prob, K, 0.0) for p in mdps],
                      [_padded(cumulative(p.prob), K, 1.0) for p in mdps], [_padded(r, K, 0.0) for r in rewards],
                      [p.terminal for p in mdps], [p.initial for p in mdps], [cumulative(p.initial) for p in mdps])


def _starts(setups) -> loop.Starts:
    """The loop's set-up record; a set-up shared by every seed is passed once."""
    ups = setups[:1] if all(st is setups[0] for st in setups) else setups
    S, A = ups[0].keep.shape
    inf = np.full((S, A), np.inf)
    return loop.starts([st.keep for st in ups], [st.q0 for st in ups],
                       [st.gpi if st.gpi is not None else np.full((S, A), -np.inf) for st in ups],
                       [st.clip[0] if st.clip is not None else -inf for st in ups],
                       [st.clip[1] if st.clip is not None else inf for st in ups])


def _reference_returns(probs, rewards, H):
    """``V_opt`` (return of the Q*-greedy policy of the experienced reward) and ``V_rand``."""
    v_opt, v_rand = [], []
    for p, r in zip(probs, rewards):
        pol = greedy_policy(value_iteration(p, r).q)
        mdp = loop.Mdp(*read_only(p.next_state, p.prob, cumulative(p.prob), r, p.terminal, p.initial,
                                   cumulative(p.initial)))  # read-only: one signature with the batches
        v_opt.append(evaluation.exact_return(mdp, pol, H, np.empty(p.S), np.empty(p.S)))
        v_rand.append(uniform_return(p.next_state, p.prob, r, p.terminal, p.initial, H))
    return np.array(v_opt), np.array(v_rand)


def _seeds(seeds) -> np.ndarray:
    """Seeds as an int64 array; an integer ``n`` means ``range(n)``."""
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ValueError(f"seeds: expected a count >= 1 or an iterable of integers >= 0, got {seeds!r}")
        seeds = range(int(seeds))
    try:
        out = np.asarray(list(seeds), dtype=np.int64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"seeds: expected a count or an iterable of integers >= 0, got {seeds!r}") from exc
    if out.size == 0 or (out < 0).any():
        raise ValueError(f"seeds: expected one or more integers >= 0, got {out.tolist()}")
    return out


@keyword_only(2, ("seeds",))
@renamed(variant="fidelity", confidence="failure_prob", shifted="target_shift")
def learn(problem_or_domain: Problem | str, method: str = "mqm", *, seeds: Iterable[int] | int = range(PAPER_SEEDS),
          sbf: int | None = None, sbf_mode: str | None = None, fidelity="paper", protocol=None, delta: float = 0.0,
          source_steps: int | None = None, practice_delta: float = 0.01, width: float = DEFAULT_WIDTH,
          failure_prob: float = DEFAULT_FAILURE_PROB, domain_options: dict | None = None, published=None,
          source_problem: Problem | None = None, shift=None, support: str | None = None, sweep: str = "support",
          target_shift: float | None = None, solved=None,
          **hyper_overrides) -> LearnResult:
    """Run ``method`` on every seed and return curves and metrics.

    ``problem_or_domain``: a Problem (same dynamics for every seed; with ``sbf`` the SBF
    procedure is drawn per seed) or a domain name (``domains.task(name, sbf=, seed=, fidelity=)``
    per seed, a new MDP every run as in the paper). ``seeds``: an iterable of integers, or a
    count ``n`` for ``range(n)``. ``fidelity``: which text the run follows, a label
    (``"paper"``, ``"reference"``, ``"paper+td-max"``, ...) or a :class:`~qmanip.fidelity.Fidelity`
    (how the domain is built and the protocol), or a :class:`~qmanip.fidelity.DomainFidelity`
    (the domain only; the protocol then defaults to the reference's for ``"reference"`` and the
    paper's otherwise); ``protocol``: the learning and evaluation protocol, overriding the
    fidelity's (:mod:`qmanip.fidelity.protocol`). ``failure_prob``: the probability that
    ``imqm-practice``'s count intervals fail. Hyperparameters default to the domain's
    (:func:`hyperparameters`); keywords override them (``steps``, ``eval_every``, ...).

    ``published``: the root of a clone of the authors' repository. Seed ``s`` then runs on their
    stored MDP of run folder ``s`` (0..29) at ``sbf`` (:func:`qmanip.domains.published`; Frozen Lake
    reads folder 10 for every seed, as their code does), ``fidelity`` is ignored, the protocol
    defaults to the authors' and the hyperparameters to those of their stored runs.

    A change of dynamics (:mod:`qmanip.bounds.shift`; ``mqm`` uses it, the other methods learn as usual):
    ``source_problem`` is the model the sources were solved in (the target is ``problem_or_domain``),
    ``shift`` a stated L1 distance instead of, or beside, it, and ``support`` (with ``shift`` alone) where
    the target may move probability, ``"listed"`` or ``"any"``, and ``sweep`` how M-Q-M sweeps the shifted
    target, ``"support"`` or ``"ball"`` (:func:`qmanip.mqm_bounds`). With
    ``target_shift`` each seed's target is its task moved by at most that L1 distance within each pair's
    successors (:func:`shifted_target`) and the sources are solved in the unmoved task.

    ``solved`` (``mqm``; a multi-objective problem, :mod:`qmanip.bounds.preferences`): preferences
    already solved on the same dynamics, their weights ``(m, d)`` (solved on each seed's problem) or
    a :class:`~qmanip.bounds.preferences.Solved` of ``problem_or_domain`` itself; the bounds then
    also start from them.
    """
    from qmanip.fidelity import Fidelity, domain_fidelity, fidelity as parse_fidelity

    t0 = time.perf_counter()
    seeds = _seeds(seeds)
    m = methods.get(method)
    from qmanip.domains import PUBLISHED, authors

    full = parse_fidelity(fidelity) if isinstance(fidelity, (str, Fidelity)) and published is None else None
    v = PUBLISHED if published is not None else full.domain if full is not None else domain_fidelity(fidelity)
    proto = as_protocol(protocol if protocol is not None else full.protocol if full is not None else
                        "reference" if v.name in ("reference", "published") else "paper")
    options = methods.Options(delta=delta, source_steps=source_steps, practice_delta=practice_delta, width=width,
                              failure_prob=failure_prob, shift=shift, support=support, sweep=sweep, solved=solved)
    tasks = _tasks(problem_or_domain, seeds, sbf, sbf_mode, v, domain_options or {}, published)
    sources = None
    # the domain's name before any shift: its hyperparameters, ties and SQB schedule are the
    # unshifted domain's (a shifted target is named "DOMAIN (shift EPS)")
    domain = tasks[0].learner.name
    if source_problem is not None:
        sources = [source_problem] * len(tasks)
    if target_shift is not None:
        if source_problem is not None:
            raise ValueError("target_shift: draws the targets from the tasks themselves; give it or source_problem, "
                             "not both")
        if any(t.learner is not t.problem for t in tasks):
            raise ValueError("target_shift: needs tasks whose learner meets the problem the bounds read (the paper's "
                             "fidelity)")
        from qmanip import domains

        sources = [t.problem for t in tasks]
        targets = [shifted_target(t.problem, target_shift, s) for t, s in zip(tasks, seeds)]
        tasks = [domains.Task(p, p, t.fidelity) for p, t in zip(targets, tasks)]
    learners = [t.learner for t in tasks]
    stored = authors.hyper_overrides(domain) if published is not None else {}
    hyper = hyperparameters(domain, **{**stored, **hyper_overrides})
    H = int(hyper.horizon or learners[0].max_steps)
    setups = _setups(m, tasks, seeds, hyper, options, proto, sources)
    rewards = [true_reward(p, int(s)) for p, s in zip(learners, seeds)]
    shared = all(p is learners[0] for p in learners) and not isinstance(learners[0].combination, Noisy)
    mdps = learners[:1] if shared else learners   # one MDP for every seed: no per-seed copies
    su = _starts(setups)
    ties_train, ties_eval = proto.random_ties(domain, m.masked)
    sc = loop.schedule(gamma=learners[0].gamma, alpha=hyper.alpha, eps_decay=hyper.eps_decay, eps_min=hyper.eps_min,
                       steps=hyper.steps, eval_every=hyper.eval_every, horizon=H,
                       mc_rollouts=proto.eval_episodes if proto.evaluation == "sampled" else hyper.mc_rollouts,
                       use_gpi=setups[0].gpi is not None, clip_mode=setups[0].clip_mode, train_cap=proto.train_cap,
                       td_all=proto.td_max == "all", terminal_init=proto.terminal == "initial",
                       ties_train=ties_train, ties_eval=ties_eval,
                       **methods.sqb_schedule(domain, proto, hyper.refresh))
    t_setup = time.perf_counter() - t0
    t1 = time.perf_counter()
    curves, q, episodes, evaluations = loop.run_batch(_batch(mdps, rewards[:len(mdps)]), su, sc,
                                                      rng_states(seeds, stream=0), rng_states(seeds, stream=1))
    t_loop = time.perf_counter() - t1
    v_opt, v_rand = _reference_returns(mdps, rewards[:len(mdps)], H)
    if len(mdps) == 1 and len(seeds) > 1:
        v_opt, v_rand = np.repeat(v_opt, len(seeds)), np.repeat(v_rand, len(seeds))
    eval_steps = np.arange(curves.shape[1], dtype=np.int64) * hyper.eval_every
    score = normalised_score(curves, v_opt, v_rand)
    stt, cens = steps_to_threshold(score, eval_steps, hyper.steps, THRESHOLD)
    return LearnResult(
        method=method, domain=domain, sbf=sbf, seeds=seeds, hyper=hyper, eval_steps=eval_steps, returns=curves,
        v_opt=v_opt, v_rand=v_rand, score=score, steps_to_threshold=stt, censored=cens,
        pruned_fraction=np.array([st.pruned_fraction for st in setups]),
        zero_shot=np.array([st.zero_shot for st in setups]),
        zero_shot_unproven=np.array([st.zero_shot_unproven for st in setups]),
        sound=np.array([st.sound for st in setups]),
        source_steps=np.array([st.source_steps for st in setups], dtype=np.int64), episodes=episodes,
        evaluations=evaluations, q=q, seconds=time.perf_counter() - t0, setup_seconds=t_setup, loop_seconds=t_loop,
        fidelity=v.name, protocol=proto.name, consistent=bool(all(t.consistent for t in tasks)),
        note=_note(tasks, seeds, published))


def _note(tasks, seeds, published) -> str:
    """Where the MDPs came from, when it is not qmanip's own generator."""
    if published is None:
        return ""
    from qmanip.domains import authors

    domain = tasks[0].learner.name
    folder = authors.DOMAINS[domain][0]
    if domain == "frozen-lake":
        return (f"the authors' stored Frozen Lake MDP of folder {authors.FROZEN_LAKE_RUN} ({folder}/"
                f"{authors.FROZEN_LAKE_RUN}) for every seed, as their code reads that one folder for all 30 runs")
    return f"the authors' stored MDPs, {folder}/<run> for runs {int(seeds.min())} to {int(seeds.max())} (run = seed)"
