"""The paper's domains as registered Gymnasium environments.

``gymnasium.make("qmanip.gym.registry:qmanip/DollarEuro-v0", sbf=2, seed=0)`` builds the domain with
:func:`qmanip.domains.make` and simulates it with :class:`qmanip.gym.ProblemEnv`. This module
sits above both (the adapter in :mod:`qmanip.gym` never imports the domains), and importing it
registers the ids, so the ``qmanip.gym.registry:`` prefix works whatever was imported before.
"""

from __future__ import annotations

import gymnasium

from qmanip import domains
from qmanip.gym.env import ProblemEnv

__all__ = ["ENV_IDS", "make_env", "register_envs"]

#: Gymnasium ids of the paper's domains (``gymnasium.make("qmanip.gym.registry:qmanip/DollarEuro-v0", sbf=2)``).
ENV_IDS = {
    "qmanip/DollarEuro-v0": "dollar-euro",
    "qmanip/FrozenLake6x6-v0": "frozen-lake",
    "qmanip/RaceTrack-v0": "race-track",
    "qmanip/AutogenLinear-v0": "autogen-linear",
    "qmanip/AutogenCubic-v0": "autogen-cubic",
}


def make_env(domain: str, sbf: int | None = None, seed: int = 0, reward="target", **overrides) -> ProblemEnv:
    """Entry point of the registered ids: ``ProblemEnv(domains.make(domain, sbf, seed, ...))``."""
    return ProblemEnv(domains.make(domain, sbf=sbf, seed=seed, **overrides), reward=reward)


def register_envs() -> None:
    """Register :data:`ENV_IDS` with Gymnasium (idempotent; done on ``import qmanip``)."""
    for env_id, domain in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="qmanip.gym.registry:make_env", kwargs={"domain": domain})


register_envs()
