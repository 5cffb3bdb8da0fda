"""The learners as data: one :class:`Method` record per method, kept in :data:`REGISTRY`.

A method is what it hands the one batched loop (:mod:`qmanip.learning.loop`) for a seed: a
:class:`Setup` of kept actions, initial Q, GPI values and clipping bounds. Each record says
where the method comes from (the paper's section, or "ours"), which problems it accepts,
whether its set-up depends on the seed, and how its set-up is built. The command line, the
experiment harness, the report's legends and ``qmanip methods`` all read this registry, so
adding a method is one :func:`register` call in this file.

With a fixed weight vector ``w``, the TD update of a new task's successor features dotted
with ``w`` is exactly the Q-learning update of ``Q = psi.w`` on the reward ``phi.w``; so
``sfql`` keeps that product in the Q table instead of the ``(n, S, A)`` features.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from qmanip.bounds.front import compute_bounds
from qmanip.bounds.intervals import DEFAULT_FAILURE_PROB, DEFAULT_WIDTH
from qmanip.bounds.practice import estimate, practice_bounds
from qmanip.bounds.pruning import prune
from qmanip.errors import ApproximateBoundsWarning
from qmanip.fidelity.protocol import PAPER, SQB_SCHEDULE, Protocol
from qmanip.learning import loop
from qmanip.learning.hyper import Hyper
from qmanip.model.combine import Linear, Noisy
from qmanip.model.problem import Problem
from qmanip.solve.solvers import evaluate_policy, greedy_policy, source_variants

__all__ = ["Setup", "Options", "Context", "Method", "REGISTRY", "register", "get", "names", "setup",
           "successor_features"]


@dataclass(frozen=True, eq=False)
class Setup:
    """What a method hands the loop for one seed.

    ``keep`` bool ``(S, A)``; ``q0`` ``(S, A)``; ``gpi`` ``(S, A)`` values acted on greedily
    beside Q (``sfql``) or None; ``clip`` ``(lo, hi)`` ``(S, A)`` or None, used as ``clip_mode``
    says; ``source_steps``: environment steps spent learning the sources (practice mode).
    """

    keep: np.ndarray
    q0: np.ndarray
    gpi: np.ndarray | None = None
    clip: tuple[np.ndarray, np.ndarray] | None = None
    clip_mode: int = loop.CLIP_NONE
    pruned_fraction: float = 0.0
    zero_shot: bool = False
    sound: bool = True
    source_steps: int = 0
    zero_shot_unproven: bool = False


@dataclass(frozen=True)
class Options:
    """Method options: ``delta`` (pruning threshold), ``source_steps`` (practice mode's budget
    per source; default the target's), ``practice_delta``, ``width`` (``imqm``'s interval
    half-width), ``failure_prob`` (``imqm-practice``'s failure probability), ``shift`` (``mqm``: an
    L1 distance, a number or ``(S, A)``, that the target's dynamics may lie from the model the
    sources were solved in), ``support`` (with ``shift`` alone, where the target may move
    probability) and ``sweep`` (``"support"`` or ``"ball"``: how M-Q-M sweeps the shifted target;
    :func:`qmanip.mqm_bounds`); ``solved`` (``mqm``: preferences solved on the same dynamics, a
    :class:`~qmanip.bounds.preferences.Solved` or their weights ``(m, d)``, solved per seed's
    problem: :func:`~qmanip.bounds.preferences.solve_preferences`)."""

    delta: float = 0.0
    source_steps: int | None = None
    practice_delta: float = 0.01
    width: float = DEFAULT_WIDTH
    failure_prob: float = DEFAULT_FAILURE_PROB
    shift: object = None
    support: str | None = None
    sweep: str = "support"
    solved: object = None


@dataclass(frozen=True, eq=False)
class Context:
    """What a set-up is built from: the problem the bounds read, the hyperparameters, the seed,
    the options, the protocol, and the problem the learner meets (``learner``, default the
    same problem; they differ in the authors' Dollar-Euro), and the model the sources were solved
    in when the target's dynamics differ from it (``source_model``; :mod:`qmanip.bounds.shift`)."""

    problem: Problem
    hyper: Hyper
    seed: int
    options: Options = field(default_factory=Options)
    protocol: Protocol = PAPER
    learner: Problem | None = None
    source_model: Problem | None = None

    @property
    def experienced(self) -> Problem:
        """The problem the learner meets."""
        return self.problem if self.learner is None else self.learner

    def constant_q(self) -> np.ndarray:
        return np.full((self.problem.S, self.problem.A), float(self.hyper.q_init))

    def all_actions(self) -> np.ndarray:
        return np.ones((self.problem.S, self.problem.A), bool)


@dataclass(frozen=True)
class Method:
    """One learner. ``build(context) -> Setup``; ``linear_only``: the method needs a linear
    combination; ``per_seed``: the set-up depends on the seed (else one set-up serves every seed
    of a shared MDP); ``masked``: it learns on the actions some bounds keep (the authors' code
    runs these with their ``QM.py`` learner, whose greedy ties differ from the baselines');
    ``color`` and ``label``: its line and its name in figures and tables' legends (default: the
    registry name)."""

    name: str
    title: str
    section: str
    build: Callable[[Context], Setup]
    linear_only: bool = False
    per_seed: bool = False
    masked: bool = False
    color: str = "#000000"
    label: str = ""

    @property
    def legend(self) -> str:
        """The method's name in figures: :attr:`label`, or the registry name."""
        return self.label or self.name

    def check(self, problem: Problem) -> None:
        """Raise ``ValueError`` when this method cannot run on ``problem``."""
        if self.linear_only and not isinstance(_base(problem), Linear):
            raise ValueError(f"method: {self.name!r} needs a linear combination, got {problem.combination!r}")


REGISTRY: dict[str, Method] = {}


def register(method: Method) -> Method:
    if method.name in REGISTRY:
        raise ValueError(f"method: {method.name!r} is registered already")
    REGISTRY[method.name] = method
    return method


def get(name: str) -> Method:
    try:
        return REGISTRY[name]
    except KeyError:
        raise ValueError(f"method: unknown method {name!r}; expected one of {', '.join(REGISTRY)}") from None


def names() -> tuple[str, ...]:
    return tuple(REGISTRY)


def setup(problem: Problem, method: str, hyper: Hyper, seed: int = 0, *, protocol: Protocol = PAPER,
          learner: Problem | None = None, **options) -> Setup:
    """The set-up of ``method`` for one seed (``options``: see :class:`Options`)."""
    m = get(method)
    m.check(problem)
    return m.build(Context(problem, hyper, int(seed), Options(**options), protocol, learner))


def _base(problem: Problem):
    c = problem.combination
    return c.base if isinstance(c, Noisy) else c


def successor_features(problem: Problem, policy: np.ndarray) -> np.ndarray:
    """Exact successor features ``psi^pi`` ``(n, S, A)`` with ``phi = (R_1..R_n)(s, a, s')``
    (:func:`qmanip.bounds.preferences.policy_features` without the errors)."""
    from qmanip.bounds.preferences import policy_features

    return policy_features(problem, policy)[0]


# ---- builders --------------------------------------------------------------------------
def _no_transfer(ctx: Context) -> Setup:
    return Setup(ctx.all_actions(), ctx.constant_q())


def _pruned(method: str, clip: bool = False, intervals: bool = False):
    """Q-learning on the actions kept by ``method``'s bounds (and, with ``clip``, every update
    clipped into them)."""
    def build(ctx: Context) -> Setup:
        p = ctx.problem
        kw = {}
        if intervals:
            from qmanip.bounds.intervals import IntervalModel

            kw["intervals"] = IntervalModel.widened(p, ctx.options.width)
        if method == "mqm" and (ctx.source_model is not None or ctx.options.shift is not None):
            kw.update(source_problem=ctx.source_model, shift=ctx.options.shift)
            if ctx.options.support is not None:
                kw["support"] = ctx.options.support
            kw["sweep"] = ctx.options.sweep
        if method == "mqm" and ctx.options.solved is not None:
            from qmanip.bounds.preferences import Solved, solve_preferences

            given = ctx.options.solved
            kw["solved"] = given if isinstance(given, Solved) else solve_preferences(p, given)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ApproximateBoundsWarning)
            # clipping uses the bounds' values, not only the decisions: full precision there
            b = compute_bounds(p, method, delta=ctx.options.delta, stop="tolerance" if clip else "auto", **kw)
        pr = prune(p, b, ctx.options.delta)
        q0 = ctx.constant_q()
        proven = pr.zero_shot and ctx.experienced is p
        common = dict(pruned_fraction=pr.pruned_fraction, zero_shot=proven, sound=b.sound,
                      zero_shot_unproven=pr.bounds_meet and not proven)
        if clip:
            return Setup(pr.keep, np.clip(q0, b.lb, b.ub), None, (b.lb, b.ub), loop.CLIP_STATIC, **common)
        return Setup(pr.keep, q0, **common)
    return build


def _source_q(p: Problem) -> np.ndarray:
    """The sources' Q* ``(n, S, A)`` the baselines start from and act greedily on, by plain value
    iteration: its float order decides their ties between equally good actions, so the baselines'
    results do not move with the bounds' source solver."""
    return source_variants(p, evals=0).q_star


def _source_policies(p: Problem):
    return [greedy_policy(q) for q in _source_q(p)]


def _gpi_start(ctx: Context) -> Setup:
    if ctx.protocol.gpi == "reference":
        q0 = _authors_gpi_start(_authors_sources(ctx))
    else:
        p = ctx.problem
        q0 = np.max([evaluate_policy(p, pi).q for pi in _source_policies(p)], axis=0)
    return Setup(ctx.all_actions(), q0)


def _authors_sources(ctx: Context) -> Problem:
    """What the authors' baselines start from: the sources the bounds read, at the learner's gamma."""
    return ctx.problem.replace(gamma=ctx.experienced.gamma)


def _authors_gpi_start(p: Problem, tol: float = 1e-12) -> np.ndarray:
    """The authors' "SFQL" start: each source's Q* re-evaluated on the target reward by updating
    only each state's source-greedy entry, bootstrapping on the max over all entries; the
    element-wise max of these tables."""
    r = (p.prob * p.target_reward).sum(axis=2)
    live = ~p.terminal
    S = p.S
    out = []
    for q_src in _source_q(p):
        g = greedy_policy(q_src)
        q = q_src.copy()
        pr, ns = p.prob[np.arange(S), g], p.next_state[np.arange(S), g]   # (S, K) of the greedy action
        for _ in range(1_000_000):
            v = np.where(live, q.max(axis=1), 0.0)
            new = np.where(live, r[np.arange(S), g] + p.gamma * (pr * v[ns]).sum(axis=1), 0.0)
            change = np.abs(new - q[np.arange(S), g]).max()
            q[np.arange(S), g] = new
            if change <= tol:
                break
        out.append(q)
    return np.max(out, axis=0)


def _sfql(ctx: Context) -> Setup:
    p = ctx.problem
    w = np.asarray(_base(p).weights)
    g = np.max([np.tensordot(w, successor_features(p, pi), axes=(0, 0)) for pi in _source_policies(p)], axis=0)
    return Setup(ctx.all_actions(), ctx.constant_q(), g)


def _sqb(ctx: Context) -> Setup:
    inf = np.full((ctx.problem.S, ctx.problem.A), np.inf)
    if ctx.protocol.sqb == "reference":  # source 1's Q*, the authors' bounds
        q0 = _source_q(_authors_sources(ctx))[0].copy()
        return Setup(ctx.all_actions(), q0, None, (-inf, inf), loop.CLIP_SQB_REFERENCE)
    p = ctx.problem
    i = int(np.random.default_rng(np.random.SeedSequence([ctx.seed, 3])).integers(p.n_sources))
    return Setup(ctx.all_actions(), _source_q(p)[i].copy(), None, (-inf, inf), loop.CLIP_SQB)


def sqb_schedule(domain: str, protocol: Protocol, refresh: int) -> dict:
    """The loop's SQB refresh settings: every ``refresh`` steps (paper), or the authors' schedule."""
    if protocol.sqb != "reference":
        return {"refresh": refresh}
    every, after, gate = SQB_SCHEDULE.get(domain, (5000, 0, None))
    return {"refresh": every, "refresh_after": after, "clip_gate": gate}


def _practice(intervals: bool):
    def build(ctx: Context) -> Setup:
        p, h, o = ctx.problem, ctx.hyper, ctx.options
        steps = h.steps if o.source_steps is None else int(o.source_steps)
        shift = o.shift
        if ctx.source_model is not None:   # the sources act in their own model; the target in p
            from qmanip.bounds.shift import dynamics_shift

            shift = dynamics_shift(ctx.source_model, p) if shift is None else shift
            p = ctx.source_model
        est = estimate(p, steps, seed=ctx.seed, horizon=h.horizon or p.max_steps)
        b, pr = practice_bounds(p, est, o.practice_delta, intervals=intervals, failure_prob=o.failure_prob,
                                shift=shift)
        return Setup(pr.keep, ctx.constant_q(), pruned_fraction=pr.pruned_fraction, sound=False,
                     source_steps=est.steps, zero_shot_unproven=pr.bounds_meet)
    return build


# ---- the registry ----------------------------------------------------------------------
for _m in (
    Method("ql", "Q-learning, no transfer, all actions", "Evaluation", _no_transfer, color="#7f7f7f", label="QL"),
    Method("qm", "Q-M pruning, then Q-learning on the kept actions", "Q-M Bellman operators",
           _pruned("qm"), masked=True, color="#1f77b4", label="Q-M"),
    Method("mqm", "M-Q-M pruning, then Q-learning on the kept actions", "Monotonic Q-M",
           _pruned("mqm"), masked=True, color="#d62728", label="M-Q-M"),
    Method("gpi", "the paper's SFQL baseline: Q starts at max_i Q^{pi_i}, the source optimal policies "
           "evaluated exactly on the target reward (reference protocol: the authors' re-evaluation), then "
           "Q-learning", "Evaluation (SFQL)", _gpi_start, color="#9467bd", label="SFQL"),
    Method("sfql", "tabular SFQL (Barreto et al. 2017): the sources' successor features psi^{pi_i} (exact), "
           "GPI action selection argmax_a max(Q, max_i psi_i.w), the new task's psi.w learned by TD",
           "ours (beyond the paper)", _sfql, linear_only=True, color="#8c564b", label="SFQL (tabular)"),
    Method("sqb", "Q starts at a random source's Q*; updates clipped into SQB's bounds from the Bellman "
           "residual of the current Q on the empirical model, recomputed every `refresh` steps (reference "
           "protocol: the authors' soft-backup bounds on their schedule)", "Evaluation (SQB)", _sqb,
           per_seed=True, color="#e377c2", label="SQB"),
    Method("mqm-clip", "M-Q-M pruning and every update clipped into the M-Q-M bounds", "ours (beyond the paper)",
           _pruned("mqm", clip=True), masked=True, color="#ff7f0e", label="M-Q-M + clip"),
    Method("mqm-practice", "practice mode: sources learned by interaction, M-Q-M on the estimates",
           "Learning with Q-variant in practice", _practice(False), per_seed=True, masked=True, color="#2ca02c", label="M-Q-M, practice"),
    Method("imqm", "interval M-Q-M on the true probabilities rounded outward by `width` ([p - width, p + width], "
           "default 0.05), then Q-learning", "ours (beyond the paper)", _pruned("imqm", intervals=True),
           masked=True, color="#17becf", label="interval M-Q-M"),
    Method("imqm-practice", "practice mode with count-based probability intervals", "ours (beyond the paper)",
           _practice(True), per_seed=True, masked=True, color="#bcbd22", label="interval M-Q-M, practice"),
):
    register(_m)
del _m
