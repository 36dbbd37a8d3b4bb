"""MJX reimplementations of the gymnasium-robotics Fetch tasks (registered on import)."""

from envs.fetch.env import TASKS, FetchConfig, FetchEnv

__all__ = ["TASKS", "FetchConfig", "FetchEnv"]
