"""``experiments.scripted_transfer``: Newcombe's interval matches the published example, and the controllers solve
the original tasks (gymnasium-robotics 1.4.2, the side environment) that the MJX envs are compared on."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import scripted_transfer as st
from phes_jax import evaluate
from tests.test_evaluate import ORIGINAL_PYTHON


def outcomes(successes: int, n: int) -> np.ndarray:
    return np.r_[np.ones(successes), np.zeros(n - successes)]


def test_newcombe_interval_of_the_published_example():
    # Newcombe (1998), Statistics in Medicine 17, 873-890, table II example (b): 56/70 vs 48/80 -> 0.0524 to 0.3339
    low, high = st.difference_interval(outcomes(56, 70), outcomes(48, 80))
    assert (low, high) == pytest.approx((0.0524, 0.3339), abs=5e-4)
    # at the edge of the range it keeps a width, where the normal interval collapses to a point
    low, high = st.difference_interval(outcomes(200, 200), outcomes(200, 200))
    assert low < -0.01 and high > 0.01


@pytest.mark.parametrize("task", ["FetchPush", "FetchPickAndPlace"])
def test_the_controllers_solve_the_original_tasks(task):
    assert ORIGINAL_PYTHON.is_file(), f"{ORIGINAL_PYTHON} is missing: make reference-venv builds it"
    act = jax.jit(jax.vmap(st.CONTROLLERS[task]))

    def policy(obs, goal):
        return np.asarray(act(jnp.asarray(obs, jnp.float32), jnp.asarray(goal, jnp.float32)))

    played = evaluate.play_original(Path(ORIGINAL_PYTHON), f"{task}-v4", np.arange(30), policy, 2, 50, progress=False)
    assert played.success.mean() >= 0.85, played.success
    still = evaluate.play_original(
        Path(ORIGINAL_PYTHON), f"{task}-v4", np.arange(30), lambda o, g: np.zeros((len(o), 4)), 2, 50, progress=False
    )
    assert still.success.mean() <= 0.2  # the goals are not where the block starts
