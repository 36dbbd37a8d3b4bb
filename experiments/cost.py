"""GPU minutes of a training run, estimated from a committed ``bench_train --parts profile`` record.

``python -m experiments.ablation --dry-run`` prints these estimates for every pair of the grid.

The record times, on one card, each stage of an epoch of every experiment
(E0-E3) on one task (``profile`` rows: rollout, buffer insert, the cycle's
gradient steps, evaluation, and the epoch as a whole, with its compile time),
and E0's rollout and evaluation on the other tasks (``profile_tasks`` rows). A
run of experiment ``x`` on task ``t`` with ``C`` cycles of ``U`` updates per
epoch and ``E`` epochs is estimated as

    compile(x) + E * (C * (rollout(x, t) + insert(x) + U * step(x)) + evaluate(x, t) + rest(x))

where ``step(x)`` is one gradient step (the profiled cycle's updates over its
``U``), ``rest(x)`` what the profiled epoch took beyond its stages (host work,
metrics, dispatch), and the task enters through the physics alone:
``rollout(x, t) = rollout(x, t0) + rollout(E0, t) - rollout(E0, t0)`` with
``t0`` the profiled task (likewise ``evaluate``). The model is exact in ``C``,
``U`` and ``E`` as far as the stages add up; it does not extrapolate over env
counts, seeds, batch sizes or evaluation episodes: a run that differs from the
record in one of these is an error that names the measurement to make.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from phes_jax import config as cfg

RESULTS = Path(__file__).resolve().parent / "results"
DEFAULT_CARD = "h100"
# what a profiled config must share with the run estimated from it
MATCHED = ("num_envs", "seeds", "batch_size", "eval_episodes")


class CostError(ValueError):
    """The record cannot estimate the run (a missing or mismatched measurement); the message says which."""


def profile_path(card: str) -> Path:
    """The committed profile record of ``card`` (``bench_train_profile_<card>.json`` under the results)."""
    return RESULTS / f"bench_train_profile_{card}.json"


@dataclasses.dataclass(frozen=True)
class Profile:
    """A ``bench_train`` profile record.

    Attributes:
      path: the file.
      device: the card it was measured on (``device_kind``).
      runs: ``profile`` rows by experiment.
      tasks: ``profile_tasks`` rows (E0's rollout and evaluation) by task.
    """

    path: Path
    device: str
    runs: dict[str, dict[str, Any]]
    tasks: dict[str, dict[str, Any]]

    @property
    def task(self) -> str:
        """The task every experiment was profiled on."""
        return next(iter(self.runs.values()))["env"]


def load_profile(path: Path) -> Profile:
    """Reads a ``bench_train`` record with ``profile`` rows.

    Raises:
      CostError: no such file, or it holds no profile rows, or its experiments were profiled on different tasks.
    """
    if not Path(path).is_file():
        raise CostError(
            f"no profile record {path}: measure one on the GPU with python -m experiments.bench_train "
            "--parts profile --envs N --profile-seeds S --profile-tasks TASKS"
        )
    data = json.loads(Path(path).read_text())
    rows = data.get("profile") or []
    if not rows:
        raise CostError(f"{path} holds no profile rows (bench_train --parts profile)")
    if len({r["env"] for r in rows}) > 1:
        raise CostError(f"{path} profiles its experiments on several tasks: {sorted({r['env'] for r in rows})}")
    runs = {r["exp"]: r for r in rows}
    tasks = {r["env"]: r for r in data.get("profile_tasks") or []}
    return Profile(path=Path(path), device=data["device_kind"], runs=runs, tasks=tasks)


def _run_row(profile: Profile, exp: str) -> dict[str, Any]:
    if exp not in profile.runs:
        raise CostError(f"{profile.path} does not profile {exp} (it has {', '.join(profile.runs)})")
    return profile.runs[exp]


def _matched(row: dict[str, Any], config: cfg.Config, what: str, path: Path) -> None:
    for key in MATCHED:
        if row[key] != getattr(config, key):
            raise CostError(
                f"{path} profiles {what} at {key}={row[key]}; the run has {key}={getattr(config, key)}: profile "
                "that configuration (bench_train --parts profile)"
            )


def _physics(profile: Profile, env: str, stage: str) -> float:
    """E0's ``stage`` milliseconds on ``env``: the profiled run's own task, or a ``profile_tasks`` row."""
    if env == profile.task:
        return profile.runs["E0"]["stage_ms_per_call"][stage]
    if env not in profile.tasks:
        raise CostError(
            f"{profile.path} has no rollout of {env} (bench_train --profile-tasks {env}); it profiles "
            f"{', '.join([profile.task, *profile.tasks])}"
        )
    return profile.tasks[env]["stage_ms_per_call"][stage]


def epoch_seconds(profile: Profile, exp: str, config: cfg.Config) -> float:
    """Estimated seconds of one epoch of ``config`` (experiment ``exp``); see the module docstring.

    Raises:
      CostError: the record lacks the experiment, the task or the config's sizes.
    """
    row = _run_row(profile, exp)
    _matched(row, config, exp, profile.path)
    if config.env != profile.task:
        if "E0" not in profile.runs:
            raise CostError(f"{profile.path} has no E0 row to carry {exp} from {profile.task} to {config.env}")
        _matched(profile.tasks.get(config.env, row), config, f"{config.env}'s rollout", profile.path)
    ms = row["stage_ms_per_call"]
    rollout = ms["rollout"] + _physics(profile, config.env, "rollout") - _physics(profile, profile.task, "rollout")
    evaluate = ms["evaluate"] + _physics(profile, config.env, "evaluate") - _physics(profile, profile.task, "evaluate")
    step = ms["updates"] / row["updates_per_cycle"]
    staged = row["cycles_per_epoch"] * (ms["rollout"] + ms["insert"] + ms["updates"]) + ms["evaluate"]
    rest = row["epoch_s_median"] * 1e3 - staged
    cycle = rollout + ms["insert"] + config.updates_per_cycle * step
    return (config.cycles_per_epoch * cycle + evaluate + rest) / 1e3


def compile_seconds(profile: Profile, exp: str) -> float:
    """The profiled compile seconds of ``exp``'s epoch (paid again by every process that runs or resumes it).

    Raises:
      CostError: the record lacks the experiment.
    """
    return float(_run_row(profile, exp)["compile_s"])


def run_minutes(profile: Profile, exp: str, config: cfg.Config, epochs: int | None = None) -> float:
    """Estimated GPU minutes of a run's process: the epoch's compile plus ``epochs`` epochs (``epoch_seconds``).

    Args:
      profile: the record.
      exp: the run's experiment.
      config: the run's config.
      epochs: epochs the process trains (default: ``config.epochs``, the whole run).

    Raises:
      CostError: as ``epoch_seconds``.
    """
    epoch = epoch_seconds(profile, exp, config)
    return (compile_seconds(profile, exp) + (config.epochs if epochs is None else epochs) * epoch) / 60.0


__all__ = ["CostError", "Profile", "compile_seconds", "epoch_seconds", "load_profile", "profile_path", "run_minutes"]
