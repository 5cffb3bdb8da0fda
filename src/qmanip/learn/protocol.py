"""The learning and evaluation protocol as data: the paper's text, or the authors' code.

A :class:`Protocol` says how the learners are trained and scored, independently of the
domain (:class:`qmanip.domains.Variant`) and of the method. :data:`PAPER` (the default) is
the text as DESIGN section 5 reads it; :data:`REFERENCE` is what the authors' code does
(``../shared/reference-code.md``):

==============  ======================================  ==============================================
field           ``paper``                               ``reference``
==============  ======================================  ==============================================
``evaluation``  ``"exact"``: the greedy policy's        ``"sampled"``: the mean undiscounted return of
                undiscounted return over ``max_steps``  ``eval_episodes`` (30) greedy episodes from the
                by finite-horizon dynamic programming   start, each capped at ``max_steps``
``train_cap``   True: a training episode ends at        False: one long stream, an episode ends only
                ``max_steps``; epsilon decays once      at a terminal state, and epsilon decays only
                per episode                             there
``td_max``      ``"kept"``: the TD target's max over    ``"all"``: over every action, pruned ones (at
                the kept actions                        their initial value) included
``ties``        ``"first"``: greedy ties to the lowest  ``"domain"``: at random where the authors'
                action index                            code does (Dollar-Euro), else the lowest
``gpi``         the source policies evaluated exactly   the authors' re-evaluation (only each state's
                on the target (``gpi``'s start)         source-greedy entry updated, bootstrapping on
                                                        the max over all entries)
``sqb``         bounds from the current estimate,       the authors' SQB: a soft (beta 5) backup on
                valid for the empirical model,          the estimated model plus a reward-range clip,
                recomputed at each refresh              replaced at refreshes on their schedule
==============  ======================================  ==============================================
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from .._named import from_spec

__all__ = ["Protocol", "PAPER", "REFERENCE", "SWITCHES", "protocol", "SQB_SCHEDULE", "RANDOM_TIES"]


@dataclass(frozen=True)
class Protocol:
    """How learners are trained and evaluated (module docstring)."""

    name: str = "paper"
    evaluation: str = "exact"
    eval_episodes: int = 30
    train_cap: bool = True
    td_max: str = "kept"
    ties: str = "first"
    gpi: str = "paper"
    sqb: str = "paper"

    def __post_init__(self):
        checks = {"evaluation": ("exact", "sampled"), "td_max": ("kept", "all"), "ties": ("first", "random", "domain"),
                  "gpi": ("paper", "reference"), "sqb": ("paper", "reference")}
        for f, allowed in checks.items():
            if getattr(self, f) not in allowed:
                raise ValueError(f"protocol.{f}: expected one of {allowed}, got {getattr(self, f)!r}")
        if int(self.eval_episodes) < 1:
            raise ValueError(f"protocol.eval_episodes: expected an integer >= 1, got {self.eval_episodes!r}")

    def random_ties(self, domain: str) -> bool:
        """Whether greedy ties are broken at random on ``domain``."""
        return self.ties == "random" or (self.ties == "domain" and domain in RANDOM_TIES)

    def with_switch(self, switch: str) -> "Protocol":
        """This protocol with one more of the authors' departures switched on (:data:`SWITCHES`)."""
        changes = {"evaluation": {"evaluation": "sampled"}, "epsilon": {"train_cap": False},
                   "td-max": {"td_max": "all"}, "ties": {"ties": "domain"}, "gpi": {"gpi": "reference"},
                   "sqb": {"sqb": "reference"}}
        if switch not in changes:
            raise ValueError(f"departure: {switch!r} is not a protocol switch; expected one of {', '.join(SWITCHES)}")
        return replace(self, **changes[switch], name=f"{self.name}+{switch}")


#: The protocol switches, by their departure names.
SWITCHES = ("evaluation", "epsilon", "td-max", "ties", "gpi", "sqb")

#: Domains on which the authors' code breaks greedy ties at random.
RANDOM_TIES = ("dollar-euro",)

#: The authors' SQB schedule per domain: (refresh every, only after step, clip only when the TD
#: error exceeds); other domains refresh every 5,000 steps from the start, without a TD gate.
SQB_SCHEDULE = {"dollar-euro": (5000, 5500, 0.1), "frozen-lake": (100, 0, None), "race-track": (100, 5000, None),
                "autogen-linear": (5000, 0, None), "autogen-cubic": (5000, 0, None)}

PAPER = Protocol()
REFERENCE = Protocol("reference", evaluation="sampled", train_cap=False, td_max="all", ties="domain", gpi="reference",
                     sqb="reference")


def protocol(spec) -> Protocol:
    """A :class:`Protocol` from itself, ``"paper"``, ``"reference"`` or ``"paper+evaluation+..."``."""
    return from_spec(spec, Protocol, PAPER, REFERENCE, "protocol")
