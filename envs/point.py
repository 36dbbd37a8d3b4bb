"""PointReach: a tiny pure-JAX goal env with the Fetch API, for fast CPU learning tests.

A point in the square ``[-arena, arena]^2`` moves by ``action * max_step`` per
step (clipped to the square). Start and goal are drawn uniformly in the square,
so without hindsight relabelling the sparse reward is almost never seen.
Observation: ``[pos (2), last displacement (2)]``; achieved goal: ``pos``.
With ``goal_box`` set, goals come from that box (``reset(rng)``) or from the
rest of the square (``reset(rng, heldout=True)``); see ``envs.base``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs.base import GoalEnv, State, Token, check_tokens, register, replace_config, require
from envs.base import check_goal_box, check_heldout, region_xy


@dataclasses.dataclass(frozen=True)
class PointConfig:
    """Constants of PointReach.

    Attributes:
      arena: half-width of the square the point and the goals live in.
      max_step: largest move per step.
      distance_threshold: success radius.
      episode_length: steps per episode.
      goal_box: ``(x_min, x_max, y_min, y_max)`` training region of the goals
        (arena coordinates), the rest of the arena held out; ``None``: the whole arena.
    """

    arena: float = 1.0
    max_step: float = 0.1
    distance_threshold: float = 0.1
    episode_length: int = 30
    goal_box: tuple[float, float, float, float] | None = None

    def validate(self) -> None:
        require(self.arena > 0, "arena", f"must be > 0, got {self.arena}")
        require(self.max_step > 0, "max_step", f"must be > 0, got {self.max_step}")
        require(self.distance_threshold > 0, "distance_threshold", f"must be > 0, got {self.distance_threshold}")
        require(
            isinstance(self.episode_length, int) and self.episode_length > 0,
            "episode_length",
            f"must be a positive int, got {self.episode_length!r}",
        )
        check_goal_box(self.goal_box, self.arena)


class PointReach(GoalEnv):
    """Point-mass reaching in 2D; see the module docstring."""

    goal_size = 2
    obs_tokens = (Token("pos", 0, 2), Token("vel", 2, 4))

    def __init__(self, config: PointConfig):
        config.validate()
        check_tokens(self.obs_tokens, 4)
        self.config = config

    @staticmethod
    def default_config() -> PointConfig:
        """Every constant of the task."""
        return PointConfig()

    @property
    def action_size(self) -> int:
        return 2

    def _obs(self, pos, vel, goal):
        return {"observation": jnp.concatenate([pos, vel]), "achieved_goal": pos, "desired_goal": goal}

    def reset(self, rng: jax.Array, heldout=False) -> State:
        """Draws a start uniformly in the arena and a goal in the arena, or in its training / held-out region.

        Args:
          rng: key.
          heldout: with ``goal_box``: draw the goal outside the box (bool, or a traced bool).

        Raises:
          ValueError: ``heldout`` is asked for without a ``goal_box``.
        """
        k1, k2 = jax.random.split(rng)
        c = self.config
        a = c.arena
        pos = jax.random.uniform(k1, (2,), minval=-a, maxval=a)
        check_heldout(c.goal_box, heldout)
        if c.goal_box is None:
            goal = jax.random.uniform(k2, (2,), minval=-a, maxval=a)
        else:
            goal = region_xy(k2, c.goal_box, a, heldout)
        vel = jnp.zeros(2)
        obs = self._obs(pos, vel, goal)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=None,
            obs=obs,
            reward=self.compute_reward(pos, goal),
            done=zero,
            metrics={"is_success": self.is_success(pos, goal), "diverged": zero},
            info={"steps": jnp.zeros((), jnp.int32), "goal": goal},
        )

    def step(self, state: State, action: jax.Array) -> State:
        """Moves the point; ``done`` is 1 once ``episode_length`` steps have run."""
        a = self.config.arena
        pos0 = state.obs["achieved_goal"]
        pos = jnp.clip(pos0 + jnp.clip(action, -1.0, 1.0) * self.config.max_step, -a, a)
        goal = state.info["goal"]
        steps = state.info["steps"] + 1
        return state.replace(
            obs=self._obs(pos, pos - pos0, goal),
            reward=self.compute_reward(pos, goal),
            done=(steps >= self.config.episode_length).astype(jnp.float32),
            metrics={**state.metrics, "is_success": self.is_success(pos, goal)},
            info={**state.info, "steps": steps},
        )


def make_point_reach(**overrides) -> PointReach:
    """``PointReach`` with validated config overrides."""
    return PointReach(replace_config(PointReach.default_config(), overrides))


register("PointReach", make_point_reach)
