"""Built-in reward-adaptation domains: the paper's four (five targets) and a scalable random one.

``make(name, sbf=None, seed=0, **overrides) -> Problem``. ``sbf=None`` keeps the base
dynamics; an integer applies the SBF procedure (:func:`apply_sbf`, ``sbf_mode`` "paper" or
"top"). The same name, sbf and seed give the identical Problem. ``overrides`` may set any
Problem field (``gamma``, ``max_steps``, ``combination``, ``name``) or a builder option
(``intended``, ``success_rate``, ``S``, ``A``, ``K``, ...; see each module).
"""

from __future__ import annotations

import inspect
from dataclasses import fields

import numpy as np

from ..combine import Linear, Power
from ..problem import Problem
from . import autogen, dollar_euro, frozen_lake, race_track
from .grid import GridLayout
from .random_mdp import random_problem
from .sbf import apply_sbf

__all__ = ["make", "names", "describe", "layout", "apply_sbf", "random_problem", "demo_problem", "GridLayout",
           "PAPER_SBF"]


def _autogen_linear(rng, **kw):
    return autogen.build(rng, combination=Linear([1.0, 1.0]), name="autogen-linear", **kw)


def _autogen_cubic(rng, **kw):
    return autogen.build(rng, combination=Power([1.0, 1.0], 3), name="autogen-cubic", **kw)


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


def make(name: str, sbf: int | None = None, seed: int = 0, sbf_mode: str = "paper", **overrides) -> Problem:
    """Build domain ``name`` (see :func:`names`), optionally with the SBF procedure applied."""
    builder, seeded, _, _ = _entry(name)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    accepted = set(inspect.signature(builder).parameters) - {"rng"}
    build_kw = {k: v for k, v in overrides.items() if k in accepted}
    field_kw = {k: v for k, v in overrides.items() if k not in accepted}
    unknown = set(field_kw) - _PROBLEM_FIELDS
    if unknown:
        raise ValueError(f"overrides: unknown option {sorted(unknown)[0]!r} for domain {name!r}; "
                         f"expected one of {sorted(accepted | _PROBLEM_FIELDS)}")
    rng = np.random.default_rng(seed)
    base = builder(rng, **build_kw) if seeded else builder(**build_kw)
    problem = base if sbf is None else apply_sbf(base, sbf, rng, mode=sbf_mode)
    if field_kw:
        problem = problem.replace(**field_kw)
    return problem


def demo_problem(seed: int = 0) -> Problem:
    """The built-in problem of ``qmanip demo``: Dollar-Euro with SBF 2."""
    return make("dollar-euro", sbf=2, seed=seed)

