"""The learning and evaluation protocol as data: the paper's text, or the authors' code.

A :class:`Protocol` says how the learners are trained and scored, independently of the
domain (:class:`qmanip.fidelity.DomainFidelity`) and of the method. :data:`PAPER` (the default) is
the paper's text (the evaluation protocol of docs/guide/learning.md); :data:`REFERENCE` is what the authors' code does
(``kevin-jatin-vora/Reward-Adaptation-Via-QM``, read for facts; ``docs/theory/fidelity.md``):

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
``ties``        ``"first"``: greedy ties to the lowest  ``"reference"``: per learner and phase, as the
                action index, in training and           authors' code: the learners on pruned actions
                evaluation                              (their ``QM.py``) at random among the kept
                                                        actions, in training and evaluation, on every
                                                        domain; the baselines (QL, SFQL, SQB) by lowest
                                                        index in evaluation, and in training too except
                                                        on Dollar-Euro, where they draw at random
``terminal``    ``"zero"``: a terminal state's Q row    ``"initial"``: the row is never updated, so it
                is 0, a TD target into it is the        keeps the start value (-0.5 on Race Track), and
                reward alone                            a TD target into it bootstraps on that value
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

from qmanip._named import from_spec

__all__ = ["Protocol", "PAPER", "REFERENCE", "SWITCHES", "protocol", "SQB_SCHEDULE", "BASELINE_RANDOM_TIES"]


@dataclass(frozen=True)
class Protocol:
    """How learners are trained and evaluated (module docstring)."""

    name: str = "paper"
    evaluation: str = "exact"
    eval_episodes: int = 30
    train_cap: bool = True
    td_max: str = "kept"
    ties: str = "first"
    terminal: str = "zero"
    gpi: str = "paper"
    sqb: str = "paper"

    def __post_init__(self):
        checks = {"evaluation": ("exact", "sampled"), "td_max": ("kept", "all"),
                  "ties": ("first", "random", "reference"), "terminal": ("zero", "initial"),
                  "gpi": ("paper", "reference"), "sqb": ("paper", "reference")}
        for f, allowed in checks.items():
            if getattr(self, f) not in allowed:
                raise ValueError(f"protocol.{f}: expected one of {allowed}, got {getattr(self, f)!r}")
        if int(self.eval_episodes) < 1:
            raise ValueError(f"protocol.eval_episodes: expected an integer >= 1, got {self.eval_episodes!r}")

    def random_ties(self, domain: str, masked: bool) -> tuple[bool, bool]:
        """``(in training, in evaluation)``: whether greedy ties are broken at random on ``domain``
        by a learner on pruned actions (``masked``, the authors' ``QM.py``) or by a baseline."""
        if self.ties == "first":
            return False, False
        if self.ties == "random" or masked:
            return True, True
        return domain in BASELINE_RANDOM_TIES, False

    def with_switch(self, switch: str) -> "Protocol":
        """This protocol with one more of the authors' departures switched on (:data:`SWITCHES`)."""
        changes = {"evaluation": {"evaluation": "sampled"}, "epsilon": {"train_cap": False},
                   "td-max": {"td_max": "all"}, "ties": {"ties": "reference"}, "terminal": {"terminal": "initial"},
                   "gpi": {"gpi": "reference"}, "sqb": {"sqb": "reference"}}
        if switch not in changes:
            raise ValueError(f"departure: {switch!r} is not a protocol switch; expected one of {', '.join(SWITCHES)}")
        return replace(self, **changes[switch], name=f"{self.name}+{switch}")


#: The protocol switches, by their departure names.
SWITCHES = ("evaluation", "epsilon", "td-max", "ties", "terminal", "gpi", "sqb")

#: Domains on which the authors' baselines (QL, SFQL, SQB) break greedy ties at random in training.
BASELINE_RANDOM_TIES = ("dollar-euro",)

#: The authors' SQB schedule per domain: (refresh every, only after step, clip only when the TD
#: error exceeds); other domains refresh every 5,000 steps from the start, without a TD gate.
SQB_SCHEDULE = {"dollar-euro": (5000, 5500, 0.1), "frozen-lake": (100, 0, None), "race-track": (100, 5000, None),
                "autogen-linear": (5000, 0, None), "autogen-cubic": (5000, 0, None)}

PAPER = Protocol()
REFERENCE = Protocol("reference", evaluation="sampled", train_cap=False, td_max="all", ties="reference",
                     terminal="initial", gpi="reference", sqb="reference")


def protocol(spec) -> Protocol:
    """A :class:`Protocol` from itself, ``"paper"``, ``"reference"`` or ``"paper+evaluation+..."``."""
    return from_spec(spec, Protocol, PAPER, REFERENCE, "protocol")
