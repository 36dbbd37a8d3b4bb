"""Per-seed, per-epoch metrics of a run: ``metrics.jsonl``, ``metrics.csv`` and TensorBoard.

One ``MetricsLog`` per sweep point. Every row is one epoch of one seed:
``{"epoch": e, "seed": s, "<prefix>/<name>": value, ...}``. Rows are appended
(and flushed) as each epoch ends; ``truncate`` drops the rows after a given
epoch, so a resumed run neither loses nor repeats an epoch. TensorBoard event
files cannot be cut, so ``truncate`` rewrites them from the kept rows
(``tb/seed_<s>/``, step = ``train/env_steps``).
"""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path
from typing import Any, Iterable

from tensorboardX import SummaryWriter

JSONL = "metrics.jsonl"
CSV = "metrics.csv"
TB = "tb"
STEP_KEY = "train/env_steps"


def read_rows(folder: Path) -> list[dict[str, Any]]:
    """Rows of ``folder/metrics.jsonl``; a torn last line (a killed write) is skipped."""
    path = Path(folder) / JSONL
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


class MetricsLog:
    """Appends metric rows of one sweep point to JSONL, CSV and TensorBoard.

    Args:
      folder: the point's output folder (created if missing).
    """

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self._columns: list[str] | None = None
        self._writers: dict[int, SummaryWriter] = {}

    def truncate(self, epochs: int) -> list[dict[str, Any]]:
        """Keeps only rows with ``epoch <= epochs`` in every file; returns them.

        Args:
          epochs: the last epoch to keep (0 keeps nothing).
        """
        self.close()
        kept = [r for r in read_rows(self.folder) if r["epoch"] <= epochs]
        for name in (JSONL, CSV):
            (self.folder / name).unlink(missing_ok=True)
        shutil.rmtree(self.folder / TB, ignore_errors=True)
        self._columns = None
        if kept:
            self.append(kept)
        return kept

    def append(self, rows: Iterable[dict[str, Any]]) -> None:
        """Writes ``rows`` (each with ``epoch``, ``seed`` and metrics) and flushes."""
        rows = list(rows)
        if not rows:
            return
        if self._columns is None:
            self._columns = ["epoch", "seed", *sorted(k for k in rows[0] if k not in ("epoch", "seed"))]
            new_csv = not (self.folder / CSV).is_file()
            if new_csv:
                with open(self.folder / CSV, "w", newline="") as f:
                    csv.writer(f).writerow(self._columns)
        with open(self.folder / JSONL, "a") as fj, open(self.folder / CSV, "a", newline="") as fc:
            writer = csv.writer(fc)
            for row in rows:
                if sorted(row) != sorted(self._columns):
                    raise ValueError(f"metric row keys changed: {sorted(row)} vs columns {self._columns}")
                fj.write(json.dumps({k: row[k] for k in self._columns}) + "\n")
                writer.writerow([row[k] for k in self._columns])
        for row in rows:
            tb = self._writer(row["seed"])
            step = int(row[STEP_KEY])
            for key in self._columns[2:]:
                tb.add_scalar(key, row[key], global_step=step)
        for tb in self._writers.values():
            tb.flush()

    def _writer(self, seed: int) -> SummaryWriter:
        if seed not in self._writers:
            self._writers[seed] = SummaryWriter(logdir=str(self.folder / TB / f"seed_{seed}"))
        return self._writers[seed]

    def close(self) -> None:
        """Closes the TensorBoard writers."""
        for tb in self._writers.values():
            tb.close()
        self._writers = {}


__all__ = ["CSV", "JSONL", "STEP_KEY", "TB", "MetricsLog", "read_rows"]
