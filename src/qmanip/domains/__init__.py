"""Built-in reward-adaptation domains: the paper's four (five targets), two scalable families (``random``,
``grid``), and the authors' stored MDPs read from a clone of their repository (:func:`published`).

``make(name, sbf=None, seed=0, fidelity="paper", **overrides) -> Problem``. ``sbf=None`` keeps
the base dynamics; an integer applies the SBF procedure (:func:`apply_sbf`). The same name,
sbf, seed and fidelity give the identical Problem. ``fidelity`` is ``"paper"`` (the paper's
text), ``"reference"`` (the authors' code), ``"paper+SWITCH..."``, or a
:class:`~qmanip.fidelity.DomainFidelity` or :class:`~qmanip.fidelity.Fidelity`
(:mod:`qmanip.fidelity`; the domain half is read).
``overrides`` may set any Problem field (``gamma``, ``max_steps``, ``combination``, ``name``)
or a builder option (``intended``, ``success_rate``, ``S``, ``A``, ``K``, ...; see each module).

:func:`task` returns both Problems of a fidelity whose bounds and learner read different
rewards or discounts (the authors' Dollar-Euro); :func:`make` returns the one the bounds read.
:func:`published` reads the authors' own stored MDPs from a clone of their repository
(:mod:`.authors`).
"""

from __future__ import annotations

import inspect
from dataclasses import fields

import numpy as np

from qmanip._deprecate import keyword_only, old_names, renamed
from qmanip.domains import authors, autogen, dollar_euro, frozen_lake, grid_world, race_track
from qmanip.domains.grid import GridLayout
from qmanip.domains.random_mdp import random_problem
from qmanip.domains.sbf import apply_sbf
from qmanip.fidelity.variants import (
    PAPER, PUBLISHED, REFERENCE, REFERENCE_GAMMA, SINGLE_MDP, DomainFidelity, Task, domain_fidelity
)
from qmanip.model.combine import Linear, Power
from qmanip.model.problem import Problem

__all__ = ["make", "task", "published", "max_sbf", "names", "describe", "layout", "apply_sbf", "random_problem",
           "demo_problem", "GridLayout", "PAPER_SBF", "Task", "DomainFidelity", "PAPER", "REFERENCE", "PUBLISHED",
           "domain_fidelity"]


def _autogen_linear(rng, dynamics="paper", rewards="paper"):
    return autogen.build(rng, combination=Linear([1.0, 1.0]), name="autogen-linear", dynamics=dynamics,
                         rewards=rewards)


def _autogen_cubic(rng, dynamics="paper", rewards="paper"):
    return autogen.build(rng, combination=Power([1.0, 1.0], 3), name="autogen-cubic", dynamics=dynamics,
                         rewards=rewards)


def _random(rng, S=60, A=9, K=9, terminals=1, sources=2, deterministic=False, signed=False):
    return random_problem(S, A, K, sources=sources, terminals=terminals, deterministic=deterministic,
                          signed=signed, seed=rng, name="random")


# name -> (builder, takes the domain's random generator, one-line description, layout or None)
_DOMAINS = {
    "dollar-euro": (dollar_euro.build, False, "5x9 grid, collect dollars (R1) and euros (R2); target R1+R2",
                    dollar_euro.LAYOUT),
    "frozen-lake": (frozen_lake.build, False, "6x6 slippery Frozen Lake (Gymnasium), signed holes; target R1+R2",
                    frozen_lake.LAYOUT),
    "race-track": (race_track.build, False, "7x7 race track, 7 velocity actions, 3 sources; target R1+R2+R3",
                   race_track.LAYOUT),
    "autogen-linear": (_autogen_linear, True, "random 60-state, 9-action MDP, 3 terminals; target R1+R2", None),
    "autogen-cubic": (_autogen_cubic, True, "random 60-state, 9-action MDP, 3 terminals; target (R1+R2)^3", None),
    "random": (_random, True, "random MDP of any size (S, A, K, terminals, sources); target sum of sources", None),
    "grid": (grid_world.build, False, "n x n gridworld, Dollar-Euro's rules, reward cells every `spacing` cells; "
             "target R1+R2 (scalable: n = 1000 is 10^6 states)", None),
}

#: The SBF values of the paper's evaluation, per domain.
PAPER_SBF = {"dollar-euro": (1, 2, 3, 4), "race-track": (1, 3, 5, 7), "frozen-lake": (1, 2, 4),
             "autogen-linear": (1, 3, 5), "autogen-cubic": (1, 3, 5)}

_PROBLEM_FIELDS = {f.name for f in fields(Problem)}


def names() -> list[str]:
    """The built-in domain names."""
    return list(_DOMAINS)


def describe(name: str) -> str:
    """One-line description of a domain."""
    return _entry(name)[2]


def layout(name: str) -> GridLayout:
    """The grid layout of a gridworld domain (rows, columns, cell kinds, start, terminals)."""
    lay = _entry(name)[3]
    if lay is None:
        raise ValueError(f"name: {name!r} is not a gridworld domain")
    return lay


def _entry(name: str):
    try:
        return _DOMAINS[name]
    except KeyError:
        raise ValueError(f"name: unknown domain {name!r}; expected one of {', '.join(_DOMAINS)}") from None


def _split(overrides: dict, accepted: set, name: str):
    build_kw = {k: v for k, v in overrides.items() if k in accepted}
    field_kw = {k: v for k, v in overrides.items() if k not in accepted}
    unknown = set(field_kw) - _PROBLEM_FIELDS
    if unknown:
        raise ValueError(f"overrides: unknown option {sorted(unknown)[0]!r} for domain {name!r}; "
                         f"expected one of {sorted(accepted | _PROBLEM_FIELDS)}")
    return build_kw, field_kw


def _same_draws(rng: np.random.Generator) -> np.random.Generator:
    """A generator that will draw what ``rng`` draws next."""
    twin = np.random.Generator(type(rng.bit_generator)())
    twin.bit_generator.state = rng.bit_generator.state
    return twin


@keyword_only(1, ("sbf", "seed", "variant", "sbf_mode"))
@renamed(variant="fidelity")
def task(name: str, *, sbf: int | None = None, seed: int = 0, fidelity: DomainFidelity | str = "paper",
         sbf_mode: str | None = None, **overrides) -> Task:
    """Build domain ``name`` at ``fidelity``: the Problem the bounds read and the one the learner
    meets (:class:`Task`). ``sbf_mode`` overrides the fidelity's SBF rule ("paper", "top" or
    "reference"); other keywords as :func:`make`. Every argument after ``name`` is keyword-only
    (the old positional order still works for one release, with a deprecation warning)."""
    builder, seeded, _, _ = _entry(name)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    v = domain_fidelity(fidelity)
    params = set(inspect.signature(builder).parameters) - {"rng"}
    build_kw, field_kw = _split(overrides, params - {"dynamics", "rewards"}, name)
    build_kw.update({k: getattr(v, k) for k in ("dynamics", "rewards") if k in params})
    rng = np.random.default_rng(0 if v.single_mdp and name in SINGLE_MDP else seed)
    built = builder(rng, **build_kw) if seeded else builder(**build_kw)
    problem, learner = built if isinstance(built, tuple) else (built, None)
    if v.gamma == "reference" and name in REFERENCE_GAMMA:
        g_bounds, g_learner = REFERENCE_GAMMA[name]
        if g_learner is not None and learner is None:
            learner = problem.replace(gamma=g_learner)
        problem = problem.replace(gamma=g_bounds)
    if sbf is not None:
        limit = max_sbf(name, problem)
        if isinstance(sbf, (int, np.integer)) and not isinstance(sbf, bool) and sbf > limit:
            raise ValueError(f"sbf: {sbf} is above {name}'s largest stochastic branching factor, {limit}")
        mode = sbf_mode or ("reference" if v.sbf == "reference" else "paper")
        twin = _same_draws(rng) if learner is not None else None
        problem = apply_sbf(problem, sbf, rng, mode=mode)
        if learner is not None:
            learner = apply_sbf(learner, sbf, twin, mode=mode)
    return Task(problem, problem if learner is None else learner, v).with_fields(**field_kw)


def published(root, name: str, run: int, sbf: int, **overrides) -> Task:
    """The authors' stored MDP of domain ``name``, run folder ``run`` (0..29), at ``sbf``, read
    from a clone of their repository at ``root`` (:func:`qmanip.domains.authors.published`);
    ``overrides`` may set Problem fields as in :func:`make`."""
    _, field_kw = _split(overrides, set(), name)
    return authors.published(root, name, run, sbf).with_fields(**field_kw)


def max_sbf(name: str, problem: Problem | None = None) -> int:
    """The largest SBF of a domain: its base problem's successors per state-action, or the
    paper's largest SBF for it if that is larger (Frozen Lake's 4 on 3 successors)."""
    base = problem if problem is not None else make(name)
    return max(int(base.K), max(PAPER_SBF.get(name, (1,))))


@keyword_only(1, ("sbf", "seed", "sbf_mode", "variant"))
@renamed(variant="fidelity")
def make(name: str, *, sbf: int | None = None, seed: int = 0, sbf_mode: str | None = None,
         fidelity: DomainFidelity | str = "paper", **overrides) -> Problem:
    """Build domain ``name`` (see :func:`names`), optionally with the SBF procedure applied:
    the Problem the bounds read (:func:`task` gives the learner's too). Every argument after
    ``name`` is keyword-only, as in :func:`task`."""
    return task(name, sbf=sbf, seed=seed, fidelity=fidelity, sbf_mode=sbf_mode, **overrides).problem


def demo_problem(seed: int = 0) -> Problem:
    """The built-in problem of ``qmanip demo``: Dollar-Euro with SBF 2."""
    return make("dollar-euro", sbf=2, seed=seed)



#: ``Variant`` and ``variant``: the names of 0.1, for one release
__getattr__ = old_names(__name__, {"Variant": DomainFidelity, "variant": domain_fidelity})
