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

import jax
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

    def epochs(self) -> list[int]:
        """Epochs done at every complete checkpoint, ascending."""
        return sorted(self._manager.all_steps())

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
          epoch: a step listed by ``epochs``.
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

    def restore_fields(self, epoch: int, abstract_fields: dict[str, Any], device: jax.Device) -> dict[str, Any]:
        """Reads only some top-level fields of the checkpointed state, onto one device.

        The other fields (the replay buffers, say) are not read. The arrays land on
        ``device`` whatever devices the run was saved from, so a GPU run restores on a CPU.

        Args:
          epoch: a step listed by ``epochs``.
          abstract_fields: field name of the train state -> its pytree of ``jax.ShapeDtypeStruct``.
          device: where the restored arrays live.

        Returns:
          field name -> the restored pytree.
        """
        sharding = jax.sharding.SingleDeviceSharding(device)
        item = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), abstract_fields)
        out = self._manager.restore(
            epoch,
            args=ocp.args.Composite(
                state=ocp.args.PyTreeRestore(
                    item=item, restore_args=ocp.checkpoint_utils.construct_restore_args(item), partial_restore=True
                )
            ),
        )
        return out["state"]

    def close(self) -> None:
        """Releases the manager."""
        self._manager.close()


def saved_epochs(folder: Path) -> list[int]:
    """Epochs done at every complete checkpoint in ``folder``, ascending; empty when it is missing (not created)."""
    if not Path(folder).is_dir():
        return []
    checkpoints = Checkpoints(folder)
    try:
        return checkpoints.epochs()
    finally:
        checkpoints.close()


def latest_epoch(folder: Path) -> int | None:
    """Epochs done at the newest complete checkpoint in ``folder``, or None (also when it is missing)."""
    epochs = saved_epochs(folder)
    return epochs[-1] if epochs else None


__all__ = ["KEEP", "Checkpoints", "latest_epoch", "saved_epochs"]
