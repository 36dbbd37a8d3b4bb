"""Learning curves and ``summary.json`` of one sweep point, from its metric rows.

Both read the rows ``runlog`` writes (one per seed and epoch), so they can be
redrawn from a run folder at any time.
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

SUCCESS = "eval/success"
# eval success on held-out goals (runs whose env has a goal_box; phes_jax.train.HELDOUT)
HELDOUT_SUCCESS = "eval/heldout_success"
TARGET = 0.9
# An eval success is a float32 fraction of the episodes, so 45 of 50 is stored as 0.89999998: a comparison with a
# target allows for that rounding, far below one episode in any evaluation.
ROUNDING = 1e-6
CURVES = ("success_vs_epochs.png", "success_vs_env_steps.png")


def success_keys(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The eval success metrics present: ``eval/success`` first, then each tolerance, then the held-out ones."""
    tolerances = sorted(k for k in rows[0] if k.startswith(SUCCESS + "@"))
    heldout = sorted(k for k in rows[0] if k == HELDOUT_SUCCESS or k.startswith(HELDOUT_SUCCESS + "@"))
    return [SUCCESS, *tolerances, *heldout]


def success_label(key: str) -> str:
    """A legend label of a success metric, e.g. ``success at 0.07 m, held-out goals``."""
    name, _, tolerance = key.partition("@")
    label = f"success at {tolerance} m" if tolerance else "success (task threshold)"
    return label + (", held-out goals" if name == HELDOUT_SUCCESS else "")


def by_epoch(rows: Sequence[dict[str, Any]], key: str) -> tuple[np.ndarray, np.ndarray]:
    """``(epochs [E], values [E, seeds])`` of ``key``, epochs ascending, seeds by index."""
    epochs = sorted({r["epoch"] for r in rows})
    seeds = sorted({r["seed"] for r in rows})
    table = {(r["epoch"], r["seed"]): r[key] for r in rows}
    values = np.array([[table[(e, s)] for s in seeds] for e in epochs], dtype=np.float64)
    return np.array(epochs), values


def bootstrap_ci(values: Sequence[float], level: float = 0.95, resamples: int = 10_000, seed: int = 0):
    """Percentile bootstrap interval of the mean over ``values`` (seeds).

    Returns:
      ``(low, high)``; both equal the value itself for a single seed.
    """
    x = np.asarray(values, dtype=np.float64)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), size=(resamples, len(x)))].mean(axis=1)
    tail = (1.0 - level) / 2.0
    return float(np.quantile(means, tail)), float(np.quantile(means, 1.0 - tail))


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A Markdown table of ``rows`` under ``header``, each cell as ``str`` gives it."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def reaches(success: Any, target: float = TARGET) -> Any:
    """Whether an eval success (a float32 fraction of episodes, scalar or array) reaches ``target``."""
    return np.asarray(success) >= target - ROUNDING


def sustained(successes: Sequence[float], target: float = TARGET, window: int = 1) -> bool:
    """Whether the mean of the last ``window`` eval successes reaches ``target`` (False while fewer are there)."""
    return len(successes) >= window and bool(reaches(np.mean(np.asarray(successes[-window:])), target))


def first_sustained(successes: Sequence[float], target: float = TARGET, window: int = 1) -> int | None:
    """Index of the first eval success at which ``sustained`` holds (``window`` 1: the first at ``target``), or
    None."""
    return next((i for i in range(len(successes)) if sustained(successes[: i + 1], target, window)), None)


def first_reaching(rows: Sequence[dict[str, Any]], key: str = SUCCESS, target: float = TARGET):
    """First epoch (and its env steps) at which the seed-mean of ``key`` is >= ``target``.

    Returns:
      ``(epoch, env_steps)``, or ``(None, None)`` if never reached.
    """
    epochs, values = by_epoch(rows, key)
    _, steps = by_epoch(rows, "train/env_steps")
    hit = np.nonzero(reaches(values.mean(axis=1), target))[0]
    if len(hit) == 0:
        return None, None
    return int(epochs[hit[0]]), int(steps[hit[0]].mean())


def plot_curves(rows: Sequence[dict[str, Any]], folder: Path, title: str) -> list[Path]:
    """Draws eval success vs epochs and vs env steps: seed mean, min-max band, per-seed lines.

    Returns:
      The written PNG paths.
    """
    epochs, _ = by_epoch(rows, SUCCESS)
    _, steps = by_epoch(rows, "train/env_steps")
    xs = {CURVES[0]: (epochs, "epoch"), CURVES[1]: (steps.mean(axis=1), "env steps (per seed)")}
    paths = []
    for name, (x, xlabel) in xs.items():
        fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
        for i, key in enumerate(success_keys(rows)):
            _, v = by_epoch(rows, key)
            color = f"C{i}"
            ax.plot(x, v.mean(axis=1), color=color, label=f"{success_label(key)}, mean of {v.shape[1]} seeds")
            ax.fill_between(x, v.min(axis=1), v.max(axis=1), color=color, alpha=0.2, linewidth=0)
            if v.shape[1] > 1:
                ax.plot(x, v, color=color, alpha=0.35, linewidth=0.7)
        ax.axhline(TARGET, color="gray", linestyle=":", linewidth=0.8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("eval success rate")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(title, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
        fig.tight_layout()
        path = Path(folder) / name
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def summarize(rows: Sequence[dict[str, Any]], extra: dict[str, Any]) -> dict[str, Any]:
    """The summary of one sweep point.

    Args:
      rows: its metric rows.
      extra: fields added as they are (parameter counts, label, ...).

    Returns:
      Final eval success per success metric (seed mean, per-seed values, 95% bootstrap
      interval over seeds), the first epoch and env step at which the seed-mean
      eval success reaches 90%, throughput and wall time.
    """
    epochs, _ = by_epoch(rows, SUCCESS)
    last = [r for r in rows if r["epoch"] == epochs[-1]]
    last.sort(key=lambda r: r["seed"])
    final = {}
    for key in success_keys(rows):
        values = [r[key] for r in last]
        low, high = bootstrap_ci(values)
        final[key] = {"mean": float(np.mean(values)), "ci95": [low, high], "per_seed": values}
    reach = {}
    for key in success_keys(rows):
        epoch, steps = first_reaching(rows, key)
        reach[key] = {"epoch": epoch, "env_steps": steps}
    _, sps = by_epoch(rows, "time/sps")
    return {
        "epochs": int(epochs[-1]),
        "seeds": len(last),
        "final": final,
        "first_reaching_0.9": reach,
        "env_steps_per_seed": int(last[0]["train/env_steps"]),
        "sps_median": float(np.median(sps[:, 0])),
        "wall_time_s": float(last[0]["time/wall_s"]),
        **extra,
    }


def host(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict[str, Any]:
    """The machine a run or benchmark ran on, for reading its wall clock and env steps/s.

    Returns:
      ``cpu``: the CPU model (``cpuinfo``'s first ``model name``; where that file has none, ``platform.processor()``,
      else the architecture); ``cpus``: the CPUs this process may run on (where the OS does not say, all of them).
    """
    model = ""
    if cpuinfo.is_file():
        lines = cpuinfo.read_text(errors="replace").splitlines()
        model = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "")
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": model or platform.processor() or platform.machine(), "cpus": cpus}


def host_label(summary: dict[str, Any]) -> str:
    """``"<cpu model>, <n> CPUs"`` from a summary's ``host`` (``host()``), or ``"not recorded"``."""
    machine = summary.get("host")
    return f"{machine['cpu']}, {machine['cpus']} CPUs" if machine else "not recorded"


def write_summary(path: Path, summary: dict[str, Any]) -> None:
    """Writes ``summary`` as indented JSON."""
    Path(path).write_text(json.dumps(summary, indent=2) + "\n")


__all__ = [
    "CURVES",
    "HELDOUT_SUCCESS",
    "ROUNDING",
    "SUCCESS",
    "TARGET",
    "bootstrap_ci",
    "by_epoch",
    "first_reaching",
    "first_sustained",
    "host",
    "host_label",
    "plot_curves",
    "reaches",
    "success_keys",
    "success_label",
    "summarize",
    "sustained",
    "write_summary",
]
