"""MJX Fetch environments (and the tiny PointReach) behind one registry.

``envs.make(name, **overrides)`` builds ``FetchReach``, ``FetchPush``,
``FetchSlide``, ``FetchPickAndPlace`` or ``PointReach``.
"""

from envs import fetch, point  # noqa: F401  (register the tasks)
from envs.base import OBS_KEYS, ConfigError, GoalEnv, State, Token, make, register, resolve

__all__ = ["OBS_KEYS", "ConfigError", "GoalEnv", "State", "Token", "make", "register", "resolve"]
