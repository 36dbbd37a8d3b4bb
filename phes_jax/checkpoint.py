"""Orbax checkpoints of the whole (vmapped) train state, one per saved epoch.

A checkpoint holds the train state pytree (networks, optimizers, normalizers,
buffers, PRNG keys, counters of every run) and a small JSON record of the host
side (epochs done, wall time so far). Saves are synchronous: the state is
donated to the next epoch right after, so its buffers must be on disk (or at
least on the host) before ``save`` returns. Orbax writes each step to a
temporary folder and renames it when complete, so a process killed mid-save
leaves the previous checkpoint intact.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import orbax.checkpoint as ocp

KEEP = 2


class Checkpoints:
    """Saves and restores ``(state, meta)`` keyed by the number of epochs done.

    Args:
      folder: the run's ``checkpoints/`` folder (created if missing).
    """

    def __init__(self, folder: Path):
        self._manager = ocp.CheckpointManager(
            Path(folder).absolute(),
            options=ocp.CheckpointManagerOptions(max_to_keep=KEEP, enable_async_checkpointing=False, create=True),
        )

    def latest_epoch(self) -> int | None:
        """Epochs done at the newest complete checkpoint, or None."""
        return self._manager.latest_step()

    def save(self, epoch: int, state: Any, meta: dict[str, Any]) -> None:
        """Writes ``state`` and ``meta`` as the checkpoint of ``epoch`` epochs done."""
        self._manager.save(
            epoch,
            args=ocp.args.Composite(state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)),
        )
        self._manager.wait_until_finished()

    def restore(self, epoch: int, abstract_state: Any) -> tuple[Any, dict[str, Any]]:
        """Reads the checkpoint of ``epoch``.

        Args:
          epoch: a step listed by ``latest_epoch``.
          abstract_state: a pytree of ``jax.ShapeDtypeStruct`` with shardings (``train.abstract_state``):
            the state is restored onto those devices, whatever devices it was saved from.

        Returns:
          ``(state, meta)``.
        """
        out = self._manager.restore(
            epoch,
            args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract_state), meta=ocp.args.JsonRestore()),
        )
        return out["state"], out["meta"]

    def close(self) -> None:
        """Releases the manager."""
        self._manager.close()


def latest_epoch(folder: Path) -> int | None:
    """Epochs done at the newest complete checkpoint in ``folder``, or None (also when it is missing)."""
    if not Path(folder).is_dir():
        return None
    checkpoints = Checkpoints(folder)
    try:
        return checkpoints.latest_epoch()
    finally:
        checkpoints.close()


__all__ = ["KEEP", "Checkpoints", "latest_epoch"]
