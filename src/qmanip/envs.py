"""Deprecated: the registered Gymnasium ids moved to :mod:`qmanip.gym.registry`
(``gymnasium.make("qmanip.gym.registry:qmanip/DollarEuro-v0")``). This module registers them
as before, with a warning, for one release."""

from qmanip._deprecate import warn_once
from qmanip.gym.registry import ENV_IDS, make_env, register_envs

__all__ = ["ENV_IDS", "make_env", "register_envs"]

warn_once("qmanip.envs", "qmanip.envs moved to qmanip.gym.registry (gymnasium.make('qmanip.gym.registry:...'))",
          stacklevel=2)
