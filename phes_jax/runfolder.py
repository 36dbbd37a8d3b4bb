"""Reading a finished ``phes_jax.run`` run folder: its config, its checkpoints, its trained agents.

The commands that use a trained run (``phes_jax.render``, ``phes_jax.evaluate``,
``phes_jax.policy``) check their inputs with these before anything is compiled;
every bad input is a ``ConfigError`` that names it. A folder that holds a
policy file instead of checkpoints is read through ``phes_jax.policy.choose``.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax

from envs.fetch import TASKS
from phes_jax import config as cfg
from phes_jax import ddpg, run, train
from phes_jax.checkpoint import Checkpoints, saved_epochs

CHECKPOINTS = "checkpoints"


def read_config(folder: Path, purpose: str | None = None) -> cfg.Config:
    """The saved config of the run in ``folder``, which must be a Fetch run when ``purpose`` is given.

    Args:
      folder: a run folder (``phes_jax.run --out``).
      purpose: what the caller does with Fetch runs only, for the error on other envs ("rendering draws");
        None: a run of any env.

    Raises:
      ConfigError: no such folder, no or invalid ``config.json``, or (``purpose``) a run of an env that is no
        Fetch task.
    """
    if not folder.is_dir():
        raise cfg.ConfigError(f"no run folder {folder}")
    saved = folder / run.CONFIG_FILE
    if not saved.is_file():
        raise cfg.ConfigError(f"{folder} holds no {run.CONFIG_FILE}: it is no phes_jax.run run folder")
    try:
        config = cfg.from_dict(json.loads(saved.read_text()))
    except json.JSONDecodeError as e:
        raise cfg.ConfigError(f"{saved} is not valid JSON: {e}") from e
    if purpose is not None and config.env not in TASKS:
        raise cfg.ConfigError(
            f"{folder} is a {config.env} run: {config.env} has no MuJoCo model; {purpose} the Fetch tasks "
            f"({', '.join(TASKS)})"
        )
    return config


def choose_epoch(folder: Path, epoch: int | None) -> int:
    """``epoch`` (epochs done) if the run folder holds its checkpoint; None: the latest one.

    Raises:
      ConfigError: no checkpoint at all, or none of ``epoch``.
    """
    epochs = saved_epochs(folder / CHECKPOINTS)
    if not epochs:
        raise cfg.ConfigError(
            f"{folder} holds no checkpoint yet (phes_jax.run saves one every checkpoint_every epochs and at the end)"
        )
    chosen = epochs[-1] if epoch is None else epoch
    if chosen not in epochs:
        raise cfg.ConfigError(f"--epoch {chosen}: {folder} holds checkpoints of epochs {epochs} only")
    return chosen


def restore_agents(trainer: train.Trainer, folder: Path, epoch: int) -> ddpg.AgentState:
    """Every run's agent at ``epoch`` (leading axis: the runs); of the train state only the agent is read."""
    abstract = train.abstract_state(trainer)
    checkpoints = Checkpoints(folder / CHECKPOINTS)
    try:
        return checkpoints.restore_fields(epoch, {"agent": abstract.agent}, jax.devices()[0])["agent"]
    finally:
        checkpoints.close()


__all__ = ["CHECKPOINTS", "choose_epoch", "read_config", "restore_agents"]
