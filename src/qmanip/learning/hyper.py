"""Learning hyperparameters per domain (the paper's appendix and its authors' code; the table in docs/guide/learning.md)."""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

from qmanip._defaults import PAPER_SEEDS

__all__ = ["Hyper", "hyperparameters", "PAPER_SEEDS"]



@dataclass(frozen=True)
class Hyper:
    """Q-learning settings shared by every method in a domain.

    ``horizon``: episode cap and evaluation horizon (default: the problem's ``max_steps``).
    ``q_init``: the initial Q value of every learner that starts from a constant.
    ``refresh``: steps between SQB bound refreshes.
    """

    steps: int = 20000
    eval_every: int = 4
    eps_decay: float = 0.997
    eps_min: float = 0.01
    alpha: float = 0.1
    q_init: float = 0.0
    horizon: int | None = None
    refresh: int = 100
    mc_rollouts: int = 0

    def validate(self) -> "Hyper":
        checks = {
            "steps": self.steps >= 1, "eval_every": self.eval_every >= 1, "refresh": self.refresh >= 1,
            "eps_decay": 0 < self.eps_decay <= 1, "eps_min": 0 <= self.eps_min <= 1, "alpha": 0 < self.alpha <= 1,
            "mc_rollouts": self.mc_rollouts >= 0, "horizon": self.horizon is None or self.horizon >= 1,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"{name}: invalid value {getattr(self, name)!r}")
        if self.eval_every > self.steps:
            raise ValueError(f"eval_every: {self.eval_every} is more than steps={self.steps}; no evaluation would "
                             f"run after the start")
        return self


_TABLE = {
    "dollar-euro": Hyper(steps=18000, eval_every=12, eps_decay=0.999, horizon=30),
    "frozen-lake": Hyper(steps=24000, eval_every=8, eps_decay=0.9998, horizon=20),
    "race-track": Hyper(steps=28000, eval_every=4, eps_decay=0.998, horizon=30, q_init=-0.5),
    "autogen-linear": Hyper(steps=20000, eval_every=4, eps_decay=0.997, horizon=50),
    "autogen-cubic": Hyper(steps=20000, eval_every=4, eps_decay=0.997, horizon=50),
}


def hyperparameters(domain: str | None = None, **overrides) -> Hyper:
    """The defaults for ``domain`` (DESIGN table; generic defaults otherwise) with overrides."""
    base = _TABLE.get(domain or "", Hyper())
    names = {f.name for f in fields(Hyper)}
    bad = set(overrides) - names
    if bad:
        raise ValueError(f"hyperparameters: unknown option {sorted(bad)[0]!r}; expected one of {sorted(names)}")
    return replace(base, **overrides).validate()
