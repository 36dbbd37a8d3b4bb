"""MJX reimplementations of the gymnasium-robotics Fetch tasks (registered on import)."""

from envs.fetch.env import PHYSICS_FIELDS, TASKS, FetchConfig, FetchEnv

__all__ = ["PHYSICS_FIELDS", "TASKS", "FetchConfig", "FetchEnv"]
