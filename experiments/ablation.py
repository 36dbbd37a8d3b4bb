"""The E0-E3 ablation grid: one ``phes_jax.run`` process per (task, experiment), results copied for the report.

    python -m experiments.ablation [--grid experiments/ablation.json] [--tasks FetchPush,FetchSlide]
        [--exps E0,E2] [--controls E1-alpha0,baselines] [--only main|controls] [--budget MINUTES] [--dry-run]

The grid file (``experiments/ablation.json``) names the seeds, the main
experiments (presets ``E0`` ... ``E3``), the settings of each task (config keys,
identical for every main experiment of a task) and the controls. A control is
a preset with extra config keys (``set``, for all its tasks, and per task),
applied after the task's settings unless ``"task_settings": false``; a
``workers`` entry (``baselines`` only) sets the OpenAI baselines schedule of
that many MPI workers (``baselines_schedule``). The report compares a control
with its preset's run and with the main experiments it names in ``versus``.

Every selected pair runs as ``python -m phes_jax.run --exp EXP --env TASK
--seeds N --size full --set KEY=VALUE ... --out RUNS/TASK/NAME`` (the seeds
vmapped in one process), one after the other. A pair whose results folder
``RESULTS/TASK/NAME`` already holds a ``summary.json`` made with the same config
is skipped; one made with another config is reported as stale and not rerun
(delete the folder to rerun it); a run folder left by an interrupted run is
resumed. After a run its ``metrics.jsonl``, ``metrics.csv``, ``config.json``
and ``summary.json`` are copied to the results folder (checkpoints, buffers and
TensorBoard files stay in the run folder), and its policy file
``policy.msgpack`` is written there from its last checkpoint (``phes_jax.policy``:
every seed's actor parameters and normalisers as trained, about 560 KB a seed
on FetchPush), which ``phes_jax.render`` and ``phes_jax.evaluate`` play without the
checkpoints; for a network with attention the attention weights of its last
checkpoint too (``experiments.attention_plot``: the actor's, or where only the
critic has attention the critic's). A done pair whose results lack
the policy file gets it from its run folder's last checkpoint where that is
still there (with or without ``--budget``); where it is not, the driver says
so and the pair stays done.
A main experiment on a Fetch task is then played on the original
gymnasium-robotics envs (``phes_jax.evaluate``, ``--transfer-episodes`` per seed,
with ``--original-python``, the side environment of ``make reference-venv``) and
its ``transfer.json`` lands beside the rest; so is a generalization control (one
whose settings include ``env.goal_box``), in both goal regions, the box and the
rest of the range, each with ``--transfer-episodes`` per seed (``transfers``);
in a grid with ``"play_controls": true`` every control is played too. A done
pair that lacks a ``transfer.json`` gets it from its run folder's checkpoint, or
where that is gone from the policy file in its results.
``--no-transfer`` leaves the transfer out (the report then lists it as not
run).

``--budget MINUTES`` runs only what fits that much GPU time by the cost model
(``experiments.cost`` and the committed profile record): the owed pairs (not
done, not stale) in the grid's ``order`` (the main experiments of its listed
tasks first, then the controls, then the rest); a pair longer than what is left
trains the whole epochs that fit (``phes_jax.run --stop-after``) and resumes
from its checkpoint in the next ``--budget`` run on the same run folders. It
prints the plan, each run's measured minutes against its estimate (flagged when
they differ by more than a fifth, as are done pairs trained on the profile's
card), and what is still owed, with the minutes of each; with ``--dry-run`` the
plan only. Before each pair starts, its share is planned again from the
minutes actually left, so a run that took less than its estimate leaves its
time to the pairs after it. Every run also gets the minutes left as ``phes_jax.run
--time-limit`` (less a minute kept for playing it on the original envs), so a
wrong estimate pauses a pair instead of overrunning the budget. With
``--cost-profile none`` there is no cost model: the plan's estimates come
from the committed runs of the same experiment's other seeds (none for the
first seed) and only inform; the owed pairs run in the same order while the
minutes last (each with no ``--stop-after``, only the minutes left), the
first that runs out of time pauses after its last whole epoch, and the rest
wait for the next budget.

Stopping the driver (Ctrl-C, or SIGTERM from ``kill``) stops the pair in
progress with it; the next call resumes that pair from its last checkpoint.

Selection: ``--tasks`` picks tasks (default: all); ``--exps`` picks main
experiments and ``--controls`` controls (comma-separated names, or ``all``);
without either, everything runs; naming one group leaves the other out unless
it is named too. ``--only main`` / ``--only controls`` is all of one group.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

import envs
from envs.fetch import TASKS as FETCH_TASKS
from phes_jax import config as cfg
from experiments import cost
from phes_jax import evaluate, policy, run, runfolder, runlog
from phes_jax.checkpoint import latest_epoch

PROG = "experiments.ablation"
ROOT = Path(__file__).resolve().parents[1]
GRID = ROOT / "experiments" / "ablation.json"
CPU_GRID = ROOT / "experiments" / "ablation_cpu.json"  # the study at the CPU schedule (docs/ABLATION.md)
RUNS = Path("runs") / "ablation"
RESULTS = ROOT / "experiments" / "results" / "ablation"
MAIN = "main"
CONTROL = "control"
RESULT_FILES = (runlog.JSONL, runlog.CSV, run.CONFIG_FILE, run.SUMMARY_FILE)  # summary last: it marks a pair done
ATTENTION_FILE = "attention.json"
TRANSFER_FILE = evaluate.RESULT_FILE
POLICY_FILE = policy.FILE
# OpenAI baselines HER, per MPI worker (docs/DESIGN.md, section 6; experiments/presets/baselines.json is 19 workers)
ENVS_PER_WORKER = 2
BATCH_PER_WORKER = 256
TEST_EPISODES_PER_WORKER = 20
CAPACITY_PER_WORKER = 1_000_000
GRID_KEYS = {"description", "seeds", "seed_runs", "experiments", "tasks", "controls", "order", "play_controls"}
ORDER_KEYS = {"tasks", "experiments"}
# where an estimate and the measured minutes disagree by more than this share, the driver says so
ESTIMATE_TOLERANCE = 0.2
CONTROL_KEYS = {"exp", "about", "set", "tasks", "task_settings", "versus"}
TODO, RESUME, DONE, STALE = "todo", "resume", "done", "stale"
SEED_FOLDER = "seed"
# --cost-profile none: --budget without a cost model
NO_PROFILE = "none"
# what --budget keeps back, after a pair's training, for playing it on the original envs (100 episodes of 5 seeds
# took under a minute on the CPU of a GPU host; a generalization control plays twice as many, one set per goal
# region), and the least time left in which it starts another pair
TRANSFER_RESERVE_S = 60.0
MIN_EPOCH_S = 60.0


def baselines_schedule(workers: int) -> dict[str, int]:
    """The config keys of OpenAI baselines HER with ``workers`` MPI workers.

    Each worker runs 2 envs, samples a batch of 256 (the gradients are averaged,
    i.e. one batch of ``256 * workers``), plays 10 test rollouts of 2 envs and
    keeps a buffer of 1e6 transitions; cycles (50), updates per cycle (40) and
    everything else are the ``baselines`` preset's.

    Raises:
      ConfigError: ``workers`` is not a positive int.
    """
    if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise cfg.ConfigError(f"invalid value for 'workers': must be a positive int, got {workers!r}")
    return {
        "num_envs": ENVS_PER_WORKER * workers,
        "batch_size": BATCH_PER_WORKER * workers,
        "eval_episodes": TEST_EPISODES_PER_WORKER * workers,
        "replay.capacity": CAPACITY_PER_WORKER * workers,
    }


@dataclasses.dataclass(frozen=True)
class Control:
    """A control run of the grid.

    Attributes:
      name: its name (the results folder under each task).
      exp: the preset it starts from.
      about: what it isolates (shown in the report).
      settings: ``task -> ((config key, value), ...)`` for each of its tasks, its
        ``set`` keys first, then the task's own (a ``workers`` entry expanded).
      task_settings: whether the grid's task settings apply first.
      versus: main experiments, besides ``exp``, the report compares it with.
    """

    name: str
    exp: str
    about: str
    settings: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]
    task_settings: bool
    versus: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class Grid:
    """A checked grid file.

    Attributes:
      seeds: seeds of every run.
      experiments: the main experiments (presets).
      tasks: ``(task, ((config key, value), ...))`` in the file's order.
      controls: the controls in the file's order.
      description: the file's description.
      order: ``(tasks, experiments)``: the order ``--budget`` runs the pairs in (``ordered``): the main
        experiments of these tasks first, task by task, the experiments in this order; then the controls; then
        the main experiments of the other tasks. Default: the file's order of tasks and experiments.
      seed_runs: one ``phes_jax.run`` per seed (seed ``s`` in ``NAME/seed<s>``, run in the order seed 0 of every
        experiment, then seed 1, ...) instead of the seeds vmapped in one (on a CPU, vmapped seeds cost as much
        as separate runs, and separate ones keep a partial grid balanced).
      play_controls: every control is played on the original envs too, not only the main experiments and the
        generalization controls (``transfers``).
    """

    seeds: int
    experiments: tuple[str, ...]
    tasks: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...]
    controls: tuple[Control, ...]
    description: str = ""
    order: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())
    seed_runs: bool = False
    play_controls: bool = False

    @property
    def task_names(self) -> list[str]:
        """The tasks, in the file's order."""
        return [t for t, _ in self.tasks]


@dataclasses.dataclass(frozen=True)
class Job:
    """One (task, name) pair of the grid: a ``phes_jax.run`` command and its folders.

    Attributes:
      task: the env.
      name: the main experiment (``E0`` ...) or the control's name.
      exp: the preset.
      group: ``"main"`` or ``"control"``.
      seeds: seeds vmapped in the run.
      settings: ``(config key, value)`` pairs, applied in order with ``--set``.
      seed: the one seed of a grid with ``seed_runs`` (``seeds`` is then 1), or None: seeds 0 to ``seeds - 1``.
      played: the grid plays this control on the original envs (``Grid.play_controls``).
    """

    task: str
    name: str
    exp: str
    group: str
    seeds: int
    settings: tuple[tuple[str, Any], ...]
    seed: int | None = None
    played: bool = False

    @property
    def argv(self) -> list[str]:
        """The ``phes_jax.run`` arguments, without ``--out``."""
        argv = ["--exp", self.exp, "--env", self.task, "--seeds", str(self.seeds), "--size", "full"]
        argv += ["--seed", str(self.seed)] if self.seed is not None else []
        for key, value in self.settings:
            text = value if isinstance(value, str) else json.dumps(value, separators=(",", ":"))
            argv += ["--set", f"{key}={text}"]
        return argv

    @property
    def label(self) -> str:
        """``name``, or ``name/seed<s>`` for one seed's run: the job's folder below its task."""
        return self.name if self.seed is None else f"{self.name}/{SEED_FOLDER}{self.seed}"

    def folder(self, base: Path) -> Path:
        """``base/task/name`` (``base/task/name/seed<s>`` for one seed's run): the job's folder under a runs or
        results directory."""
        return Path(base) / self.task / self.label


def _settings(data: Any, where: str) -> tuple[tuple[str, Any], ...]:
    if not isinstance(data, Mapping):
        raise cfg.ConfigError(f"{where}: expected a mapping of config keys to values, got {data!r}")
    return tuple(data.items())


def _names(data: Any, where: str) -> list[str]:
    if not (isinstance(data, list) and all(isinstance(x, str) for x in data)):
        raise cfg.ConfigError(f"{where}: expected a list of names, got {data!r}")
    return data


def parse_grid(data: Mapping[str, Any]) -> Grid:
    """Checks a grid file's content (see the module docstring).

    Raises:
      ConfigError: an unknown field, task, experiment or preset, a control task
        that is not a grid task, a name used twice, ``workers`` outside ``baselines``, or a
        ``versus`` name that is not a main experiment.
    """
    unknown = sorted(set(data) - GRID_KEYS)
    if unknown:
        raise cfg.ConfigError(f"grid: unknown field(s) {unknown}; valid: {sorted(GRID_KEYS)}")
    seeds = data.get("seeds")
    if not (isinstance(seeds, int) and not isinstance(seeds, bool) and seeds >= 1):
        raise cfg.ConfigError(f"grid: 'seeds' must be a positive int, got {seeds!r}")
    seed_runs = data.get("seed_runs", False)
    if not isinstance(seed_runs, bool):
        raise cfg.ConfigError(f"grid: 'seed_runs' must be true or false, got {seed_runs!r}")
    play_controls = data.get("play_controls", False)
    if not isinstance(play_controls, bool):
        raise cfg.ConfigError(f"grid: 'play_controls' must be true or false, got {play_controls!r}")
    experiments = _names(data.get("experiments"), "grid: 'experiments'")
    for exp in experiments:
        cfg.load_preset(exp)
    tasks = data.get("tasks")
    if not (isinstance(tasks, Mapping) and tasks):
        raise cfg.ConfigError(f"grid: 'tasks' must map task names to their settings, got {tasks!r}")
    for task in tasks:
        if task not in envs.base.REGISTRY:
            raise cfg.ConfigError(f"grid: unknown task {task!r}; available: {sorted(envs.base.REGISTRY)}")
    controls = []
    for name, spec in (data.get("controls") or {}).items():
        where = f"grid: control {name!r}"
        if name in experiments:
            raise cfg.ConfigError(f"{where}: the name is a main experiment's; rename the control")
        if not isinstance(spec, Mapping):
            raise cfg.ConfigError(f"{where}: expected a mapping, got {spec!r}")
        bad = sorted(set(spec) - CONTROL_KEYS)
        if bad:
            raise cfg.ConfigError(f"{where}: unknown field(s) {bad}; valid: {sorted(CONTROL_KEYS)}")
        exp = spec.get("exp")
        if not isinstance(exp, str):
            raise cfg.ConfigError(f"{where}: 'exp' must name a preset, got {exp!r}")
        cfg.load_preset(exp)
        common = _settings(spec.get("set", {}), f"{where} 'set'")
        per_task = spec.get("tasks")
        if not (isinstance(per_task, Mapping) and per_task):
            raise cfg.ConfigError(f"{where}: 'tasks' must map its tasks to their extra settings, got {per_task!r}")
        settings = []
        for task, extra in per_task.items():
            if task not in tasks:
                raise cfg.ConfigError(f"{where}: task {task!r} is not a grid task ({list(tasks)})")
            extra = dict(_settings(extra, f"{where} task {task!r}"))
            if "workers" in extra:
                if exp != "baselines":
                    raise cfg.ConfigError(
                        f"{where}: 'workers' sets the baselines schedule; use it with exp 'baselines'"
                    )
                extra = {**baselines_schedule(extra.pop("workers")), **extra}
            settings.append((task, common + tuple(extra.items())))
        task_settings = spec.get("task_settings", True)
        if not isinstance(task_settings, bool):
            raise cfg.ConfigError(f"{where}: 'task_settings' must be true or false, got {task_settings!r}")
        versus = _names(spec.get("versus", []), f"{where} 'versus'")
        for other in versus:
            if other not in experiments:
                raise cfg.ConfigError(f"{where} 'versus': {other!r} is not a main experiment ({experiments})")
        controls.append(Control(name, exp, str(spec.get("about", "")), tuple(settings), task_settings, tuple(versus)))
    return Grid(
        seeds=seeds,
        experiments=tuple(experiments),
        tasks=tuple((task, _settings(s, f"grid: task {task!r}")) for task, s in tasks.items()),
        controls=tuple(controls),
        description=str(data.get("description", "")),
        order=_order(data.get("order", {}), list(tasks), experiments),
        seed_runs=seed_runs,
        play_controls=play_controls,
    )


def _order(data: Any, tasks: list[str], experiments: list[str]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The grid's ``order`` field: ``(tasks first, experiment order)``; see ``Grid``."""
    if not isinstance(data, Mapping) or set(data) - ORDER_KEYS:
        raise cfg.ConfigError(f"grid: 'order' must be a mapping with keys {sorted(ORDER_KEYS)}, got {data!r}")
    first = _names(data.get("tasks", []), "grid: 'order' 'tasks'")
    exps = _names(data.get("experiments", experiments), "grid: 'order' 'experiments'")
    for names, valid, what in ((first, tasks, "tasks"), (exps, experiments, "experiments")):
        unknown = [n for n in names if n not in valid]
        if unknown or len(set(names)) < len(names):
            raise cfg.ConfigError(
                f"grid: 'order' '{what}' must name grid {what} at most once each ({valid}), got {names}"
            )
    if sorted(exps) != sorted(experiments):
        raise cfg.ConfigError(f"grid: 'order' 'experiments' must list every main experiment {experiments}, got {exps}")
    return tuple(first), tuple(exps)


def ordered(grid: Grid, selected: Sequence[Job]) -> list[Job]:
    """``selected`` in the grid's run order (``Grid.order``)."""
    first, exps = grid.order
    exps = exps or grid.experiments
    tasks = grid.task_names
    controls = [c.name for c in grid.controls]

    def rank(job: Job) -> tuple:
        seed = job.seed or 0
        if job.group == CONTROL:
            return (1, controls.index(job.name), tasks.index(job.task), seed)
        if job.task in first:
            return (0, first.index(job.task), seed, exps.index(job.name))
        return (2, tasks.index(job.task), seed, exps.index(job.name))

    return sorted(selected, key=rank)


def load_grid(path: Path = GRID) -> Grid:
    """Reads and checks a grid file.

    Raises:
      ConfigError: unreadable or invalid.
    """
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise cfg.ConfigError(f"grid file {path}: {e}") from e
    return parse_grid(data)


def jobs(grid: Grid) -> list[Job]:
    """Every pair of the grid: per task its main experiments, then its controls (with ``seed_runs``, one job per
    seed of each)."""
    seeds = [(1, s) for s in range(grid.seeds)] if grid.seed_runs else [(grid.seeds, None)]
    out = []
    for task, settings in grid.tasks:
        for exp in grid.experiments:
            out += [Job(task, exp, exp, MAIN, n, settings, seed) for n, seed in seeds]
        for control in grid.controls:
            extra = dict(control.settings).get(task)
            if extra is not None:
                base = settings if control.task_settings else ()
                out += [Job(task, control.name, control.exp, CONTROL, n, base + extra, seed, grid.play_controls)
                        for n, seed in seeds]
    return out


def _pick(given: str | None, valid: Sequence[str], what: str) -> list[str] | None:
    """The names of a comma-separated option (``all``: every valid one); None if not given."""
    if given is None:
        return None
    names = [n.strip() for n in given.split(",") if n.strip()]
    if names == ["all"]:
        return list(valid)
    unknown = [n for n in names if n not in valid]
    if unknown or not names:
        raise cfg.ConfigError(f"unknown {what} {unknown or given!r}; the grid has {list(valid)} (or 'all')")
    return names


def select(
    grid: Grid,
    tasks: str | None = None,
    exps: str | None = None,
    controls: str | None = None,
    only: str | None = None,
) -> list[Job]:
    """The jobs the command-line selection names (see the module docstring).

    Raises:
      ConfigError: an unknown name, or ``only`` contradicting ``exps`` / ``controls``.
    """
    picked_tasks = _pick(tasks, grid.task_names, "task(s)") or grid.task_names
    picked_exps = _pick(exps, grid.experiments, "experiment(s)")
    picked_controls = _pick(controls, [c.name for c in grid.controls], "control(s)")
    if only == MAIN:
        if picked_controls is not None:
            raise cfg.ConfigError("--only main leaves the controls out; drop --controls or --only")
        picked_exps, picked_controls = picked_exps or list(grid.experiments), []
    elif only == "controls":
        if picked_exps is not None:
            raise cfg.ConfigError("--only controls leaves the main experiments out; drop --exps or --only")
        picked_exps, picked_controls = [], picked_controls or [c.name for c in grid.controls]
    elif picked_exps is None and picked_controls is None:
        picked_exps, picked_controls = list(grid.experiments), [c.name for c in grid.controls]
    names = set(picked_exps or []) | set(picked_controls or [])
    return [j for j in jobs(grid) if j.task in picked_tasks and j.name in names]


def resolve(job: Job) -> cfg.Config:
    """The config ``phes_jax.run`` builds from the job's arguments (nothing is compiled).

    Raises:
      ValueError: the job's settings are not a valid config.
    """
    return run.resolve_config(run.build_parser().parse_args(job.argv), None)


def check(job: Job) -> cfg.Config:
    """``resolve``, and the env built with the job's overrides (which checks them; nothing is compiled).

    Raises:
      ValueError: the job's settings or env overrides are invalid.
    """
    config = resolve(job)
    envs.make(config.env, **config.env_kwargs)
    return config


def state(job: Job, runs_dir: Path, results_dir: Path) -> tuple[str, list[str]]:
    """Where a job stands: ``(state, differences)``.

    ``done``: its results hold a ``summary.json`` made with the job's config;
    ``stale``: they were made with another config (``differences`` lists the keys);
    ``resume``: a run folder holds an unfinished run; ``todo``: nothing yet.
    """
    results = job.folder(results_dir)
    if (results / run.SUMMARY_FILE).is_file():
        planned = cfg.to_dict(resolve(job))
        saved = json.loads((results / run.CONFIG_FILE).read_text())
        diff = run.differences(saved, planned)
        return (STALE, diff) if diff else (DONE, [])
    if (job.folder(runs_dir) / run.CONFIG_FILE).is_file():
        return RESUME, []
    return TODO, []


def copy_results(job: Job, runs_dir: Path, results_dir: Path) -> Path:
    """Copies the run's metrics, config and summary into its results folder; returns the folder."""
    source, target = job.folder(runs_dir), job.folder(results_dir)
    target.mkdir(parents=True, exist_ok=True)
    for name in RESULT_FILES:
        shutil.copyfile(source / name, target / name)
    return target


@dataclasses.dataclass(frozen=True)
class Transfer:
    """How main experiments and generalization controls on Fetch tasks are played on the original envs after
    training.

    Attributes:
      python: the side environment's python (gymnasium-robotics 1.4.2).
      episodes: episodes per seed.
    """

    python: str
    episodes: int


def generalizes(job: Job) -> bool:
    """Whether the job trains on part of the goal range: its settings set ``env.goal_box`` (not to null)."""
    return any(key == "env.goal_box" and value is not None for key, value in job.settings)


def transfers(job: Job) -> bool:
    """Whether the job's policies are played on the original envs: main experiments, generalization controls
    (``generalizes``; played in both goal regions) and the controls of a grid that plays them (``Job.played``), on
    Fetch tasks."""
    return job.task in FETCH_TASKS and (job.group == MAIN or generalizes(job) or job.played)


def transfer_reserve(job: Job) -> float:
    """Seconds ``--budget`` keeps back after the job's training for playing it on the original envs."""
    return TRANSFER_RESERVE_S * (2 if generalizes(job) else 1) if transfers(job) else 0.0


def play_transfer(job: Job, source: Path, results_dir: Path, transfer: Transfer, python: str) -> int:
    """``phes_jax.evaluate`` of the job's folder under ``source`` (the runs directory, or the results directory
    whose policy file it then plays), written to its results folder; returns its exit status."""
    command = [
        python, "-m", "phes_jax.evaluate", str(job.folder(source)), "--out", str(job.folder(results_dir) / TRANSFER_FILE),
        "--original-python", transfer.python, "--episodes", str(transfer.episodes),
    ]  # fmt: skip
    print(f"{PROG}: {job.task} {job.label}: {shlex.join(command)}", flush=True)
    return subprocess.run(command).returncode


def write_policy(job: Job, runs_dir: Path, results_dir: Path, python: str) -> int:
    """``phes_jax.policy`` of the job's run folder's last checkpoint, written to its results folder; returns its exit
    status."""
    command = [python, "-m", "phes_jax.policy", str(job.folder(runs_dir)),
               "--out", str(job.folder(results_dir) / POLICY_FILE)]  # fmt: skip
    print(f"{PROG}: {job.task} {job.label}: {shlex.join(command)}", flush=True)
    return subprocess.run(command).returncode


def fill_policy(job: Job, runs_dir: Path, results_dir: Path, python: str) -> int:
    """A done job whose results lack the policy file gets it from its run folder's last checkpoint, where that is
    still there; without one it says so (the pair stays done). Returns the exit status (0 when nothing ran)."""
    if (job.folder(results_dir) / POLICY_FILE).is_file():
        return 0
    if latest_epoch(job.folder(runs_dir) / runfolder.CHECKPOINTS) is None:
        print(f"{PROG}: {job.task} {job.label}: no {POLICY_FILE} in its results and no checkpoint in "
              f"{job.folder(runs_dir)} to write it from")  # fmt: skip
        return 0
    return write_policy(job, runs_dir, results_dir, python)


def epochs_logged(folder: Path) -> int:
    """The last epoch in a run folder's metrics (0: none yet)."""
    return max((int(r["epoch"]) for r in runlog.read_rows(folder)), default=0)


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What ``execute`` did.

    Attributes:
      status: the exit status of ``phes_jax.run`` (or of the first later step that failed).
      train_s: wall seconds of the ``phes_jax.run`` process.
      finished: whether the run trained its last epoch (False: ``stop_after`` paused it; resume it later).
    """

    status: int
    train_s: float
    finished: bool


def execute(
    job: Job,
    runs_dir: Path,
    results_dir: Path,
    resume: bool,
    transfer: Transfer | None,
    python: str = sys.executable,
    stop_after: int | None = None,
    time_limit: float | None = None,
) -> Outcome:
    """Runs one job (``stop_after``: at most that many epochs of it; ``time_limit``: the epochs that end within
    that many seconds; then a checkpoint), and once it has trained its last epoch copies its results, writes its
    policy file and, for a network with attention (either half), its attention weights, then plays its policies
    on the original envs (``transfer``, for the jobs that ``transfers``; None: not)."""
    out = job.folder(runs_dir)
    command = [python, "-m", "phes_jax.run", *job.argv, "--out", str(out), *(["--resume"] if resume else [])]
    command += ["--stop-after", str(stop_after)] if stop_after is not None else []
    command += ["--time-limit", f"{time_limit:.0f}"] if time_limit is not None else []
    print(f"{PROG}: {job.task} {job.label}: {shlex.join(command)}", flush=True)
    started = time.perf_counter()
    status = subprocess.run(command).returncode
    train_s = time.perf_counter() - started
    finished = status == 0 and epochs_logged(out) >= resolve(job).epochs
    if not finished:
        return Outcome(status, train_s, False)
    target = copy_results(job, runs_dir, results_dir)
    status = write_policy(job, runs_dir, results_dir, python)
    if status == 0 and resolve(job).network.attention_halves():
        attention = [
            python, "-m", "experiments.attention_plot", str(out),
            "--out", str(target / ATTENTION_FILE), "--png", str(out / "attention.png"),
        ]  # fmt: skip
        print(f"{PROG}: {job.task} {job.label}: {shlex.join(attention)}", flush=True)
        status = subprocess.run(attention).returncode
    if status == 0 and transfer is not None and transfers(job):
        status = play_transfer(job, runs_dir, results_dir, transfer, python)
    return Outcome(status, train_s, True)


def estimates(selected: Sequence[Job], profile_file: Path) -> dict[tuple[str, str], float | str]:
    """Each job's estimated GPU minutes (``experiments.cost``) by ``(task, name)``, or why it has none."""
    try:
        profile = cost.load_profile(profile_file)
    except cost.CostError as e:
        return {(job.task, job.label): str(e) for job in selected}
    out: dict[tuple[str, str], float | str] = {}
    for job in selected:
        try:
            out[job.task, job.label] = cost.run_minutes(profile, job.exp, resolve(job))
        except cost.CostError as e:
            out[job.task, job.label] = str(e)
    return out


def cost_summary(selected: Sequence[Job], minutes: dict[tuple[str, str], float | str], profile_file: Path) -> str:
    """The dry run's last lines: GPU minutes of the selected main pairs and controls, and what has no estimate."""
    lines = []
    for group, label in ((MAIN, "main pairs"), (CONTROL, "controls")):
        jobs_ = [j for j in selected if j.group == group]
        known = [minutes[j.task, j.label] for j in jobs_ if isinstance(minutes[j.task, j.label], float)]
        if jobs_:
            lines.append(
                f"{PROG}: {label}: {sum(known):.1f} GPU min estimated for {len(known)} of {len(jobs_)} "
                f"({profile_file.name})"
            )
    reasons = sorted({m for m in minutes.values() if isinstance(m, str)})
    lines += [f"{PROG}: no estimate: {reason}" for reason in reasons]
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class Share:
    """One owed pair's part of a ``--budget`` (``budget_shares``).

    Attributes:
      job: the pair.
      done: epochs done at its checkpoint.
      total: its epochs.
      epochs: epochs to train now (0: none fits, or none is left).
      minutes: estimated GPU minutes of this process (its compile and ``epochs`` epochs; 0 if it trains none).
      owed: estimated GPU minutes still owed after it (a paused pair compiles again when it resumes).
    """

    job: Job
    done: int
    total: int
    epochs: int
    minutes: float
    owed: float

    @property
    def runs(self) -> bool:
        """Whether this process runs the pair: it trains epochs, or has none left but its results to collect."""
        return self.epochs > 0 or self.done >= self.total


def budget_shares(owed: Sequence[tuple[Job, int, int, float, float]], minutes: float) -> list[Share]:
    """Splits ``minutes`` of GPU time over owed pairs, in their order.

    A pair whose rest fits runs whole; one that does not runs the whole epochs that fit (at least one, or it
    waits), and the time left passes to the next pairs.

    Args:
      owed: ``(job, epochs done, epochs in all, compile seconds, seconds per epoch)`` per pair, in run order.
      minutes: the budget.

    Returns:
      One ``Share`` per pair.
    """
    left, shares = minutes * 60.0, []
    for job, done, total, compile_s, epoch_s in owed:
        rest = total - done
        if rest <= 0 or compile_s + rest * epoch_s <= left:
            epochs = max(rest, 0)
        else:
            epochs = max(0, int((left - compile_s) // epoch_s))
        spent = compile_s + epochs * epoch_s if epochs else 0.0
        left -= spent
        after = rest - epochs
        shares.append(Share(job, done, total, epochs, spent / 60.0, (compile_s + after * epoch_s) / 60.0 if after > 0 else 0.0))
    return shares


def off_estimate(measured_min: float, estimated_min: float) -> str:
    """``""`` when the measured minutes are within ``ESTIMATE_TOLERANCE`` of the estimate, else a note saying by how much."""
    ratio = measured_min / estimated_min if estimated_min > 0 else float("inf")
    if abs(ratio - 1.0) <= ESTIMATE_TOLERANCE:
        return ""
    return f"measured {measured_min:.1f} min against {estimated_min:.1f} estimated ({ratio - 1:+.0%}): the cost model is off"


def check_estimates(done: Sequence[Job], results_dir: Path, profile: cost.Profile) -> list[str]:
    """The done pairs, trained on the profile's card, whose measured wall time is off their estimate by more than
    ``ESTIMATE_TOLERANCE`` (one line each), after a line saying how many were checked."""
    lines, checked = [], 0
    for job in done:
        summary = json.loads((job.folder(results_dir) / run.SUMMARY_FILE).read_text())
        if summary.get("device") != profile.device:
            continue
        try:
            estimate = cost.run_minutes(profile, job.exp, resolve(job))
        except cost.CostError:
            continue
        checked += 1
        note = off_estimate(summary["wall_time_s"] / 60.0, estimate)
        if note:
            lines.append(f"{PROG}: {job.task} {job.label}: {note}")
    return [f"{PROG}: {checked} done pair(s) on {profile.device} checked against the cost model", *lines]


def measured_timing(job: Job, results_dir: Path) -> tuple[float, float] | None:
    """``(compile seconds, seconds per epoch)`` of a one-seed run, the median over the committed runs of its other
    seeds with the same config; None when there is none (or ``job`` is no one-seed run)."""
    if job.seed is None:
        return None
    planned = {k: v for k, v in cfg.to_dict(resolve(job)).items() if k != "seed"}
    timings = []
    for summary_file in sorted(job.folder(results_dir).parent.glob(f"{SEED_FOLDER}*/{run.SUMMARY_FILE}")):
        saved = json.loads((summary_file.parent / run.CONFIG_FILE).read_text())
        if not run.differences({k: v for k, v in saved.items() if k != "seed"}, planned):
            summary = json.loads(summary_file.read_text())
            timings.append((summary["compile_s"], (summary["wall_time_s"] - summary["compile_s"]) / summary["epochs"]))
    if not timings:
        return None
    return float(np.median([t[0] for t in timings])), float(np.median([t[1] for t in timings]))


def run_budget(
    grid: Grid,
    selected: Sequence[Job],
    states: Sequence[tuple[str, list[str]]],
    args: argparse.Namespace,
    transfer: Transfer | None,
) -> int:
    """``--budget``: the owed pairs, in the grid's order, that fit the minutes by the cost model, or without one
    (``--cost-profile none``) as many as the minutes last, the plan estimated where the same experiment's runs of
    other seeds have results (``measured_timing``) (see ``main``)."""
    runs_dir, results_dir = Path(args.runs_dir), Path(args.results_dir)
    started = time.monotonic()
    profile = None
    if args.cost_profile != NO_PROFILE:
        try:
            profile = cost.load_profile(Path(args.cost_profile))
        except cost.CostError as e:
            print(f"{PROG}: error: --budget needs the cost model's profile: {e} (or --cost-profile {NO_PROFILE}: "
                  "the owed pairs in order while the minutes last)", file=sys.stderr)  # fmt: skip
            return 2
    where = {(j.task, j.label): w for j, (w, _) in zip(selected, states)}
    owed, unestimated = [], []
    for job in ordered(grid, selected):
        if where[job.task, job.label] not in (TODO, RESUME):
            continue
        config = resolve(job)
        timing = (0.0, 0.0)
        if profile is None:
            timing = measured_timing(job, results_dir) or timing
        else:
            try:
                timing = cost.compile_seconds(profile, job.exp), cost.epoch_seconds(profile, job.exp, config)
            except cost.CostError as e:
                unestimated.append(f"{job.task} {job.label} (no estimate: {e})")
                continue
        done = (latest_epoch(job.folder(runs_dir) / runfolder.CHECKPOINTS) or 0) if where[job.task, job.label] == RESUME else 0
        owed.append((job, done, config.epochs, *timing))
    shares = budget_shares(owed, args.budget)
    source = "no cost model: the owed pairs in order while the minutes last" if profile is None else (
        f"{profile.path.name}, {profile.device}")
    print(f"{PROG}: budget {args.budget:g} {'GPU min' if profile is not None else 'min of wall clock'} ({source}):")
    for share in shares:
        plan = (
            f"epochs {share.done + 1}-{share.done + share.epochs} of {share.total}"
            + (f", {share.minutes:.1f} min" if share.minutes else " (no estimate)")
            if share.epochs else "results to collect" if share.runs else "waits (no epoch fits)"
        )
        print(f"  {share.job.task:<18} {share.job.label:<15} {plan}"
              + (f"; then owed {share.owed:.1f} min" if profile is not None else ""))  # fmt: skip
    if profile is not None:
        print("\n".join(check_estimates([j for j in selected if where[j.task, j.label] == DONE], results_dir, profile)))
    if args.dry_run:
        return 0
    failed, ran, paused, applied = [], [], [], []
    for job in selected:
        if where[job.task, job.label] == DONE and fill_policy(job, runs_dir, results_dir, sys.executable) != 0:
            failed.append(f"{job.task} {job.label} (writing its {POLICY_FILE} failed)")
    for entry in owed:
        job = entry[0]
        reserve = transfer_reserve(job) if transfer is not None else 0.0
        left = args.budget * 60.0 - (time.monotonic() - started) - reserve
        # the plan again with the minutes actually left: a run that took less than its estimate leaves them to the next
        share = budget_shares([entry], max(left, 0.0) / 60.0)[0]
        applied.append(share)
        if share.done < share.total and (paused or left < MIN_EPOCH_S or (profile is not None and not share.runs)):
            paused.append(share)
            continue
        # without a cost model the estimate (other seeds' runs, on a machine whose load varies) bounds nothing:
        # only --time-limit, the minutes left, does
        stop = share.epochs if profile is not None and share.done + share.epochs < share.total else None
        outcome = execute(job, runs_dir, results_dir, resume=share.done > 0 or where[job.task, job.label] == RESUME,
                          transfer=transfer, stop_after=stop, time_limit=left if share.done < share.total else None)  # fmt: skip
        measured = outcome.train_s / 60.0
        note = off_estimate(measured, share.minutes) if share.epochs and profile is not None else ""
        estimate = f", {share.minutes:.1f} estimated" if profile is not None else ""
        trained = epochs_logged(job.folder(runs_dir))
        ran.append(f"  {job.task:<18} {job.label:<15} {trained - share.done} epoch(s): {measured:.1f} min measured"
                   + estimate + (f"; {note}" if note else "")
                   + ("" if outcome.finished else f"; paused after epoch {trained}"))  # fmt: skip
        if outcome.status != 0:
            failed.append(f"{job.task} {job.label} (exit status {outcome.status})")
        elif not outcome.finished and profile is None:
            paused.append(share)
    print(f"{PROG}: ran:" + ("\n" + "\n".join(ran) if ran else " nothing"))
    if profile is None:
        print(f"{PROG}: still owed (no estimate):" + "".join(
            f"\n  {s.job.task:<18} {s.job.label:<15} after epoch {epochs_logged(s.job.folder(runs_dir))} of {s.total}"
            for s in paused))  # fmt: skip
    else:
        still = [s for s in applied if s.owed > 0]
        print(f"{PROG}: still owed: {sum(s.owed for s in still):.1f} GPU min" + "".join(
            f"\n  {s.job.task:<18} {s.job.label:<15} {s.owed:.1f} min" for s in still))
    for line in unestimated + [f"{j.task} {j.label} (stale)" for j in selected if where[j.task, j.label] == STALE]:
        print(f"{PROG}: not run: {line}")
    if failed:
        print(f"{PROG}: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    p = run.Parser(
        prog=f"python -m {PROG}",
        description="Run the E0-E3 ablation grid (or part of it), one phes_jax.run per (task, experiment).",
        allow_abbrev=False,
    )
    p.add_argument("--grid", default=str(GRID), help=f"grid file (default: {GRID.relative_to(ROOT)})")
    p.add_argument("--tasks", help="comma-separated tasks (default: every task of the grid)")
    p.add_argument("--exps", help="comma-separated main experiments, or 'all'")
    p.add_argument("--controls", help="comma-separated controls, or 'all'")
    p.add_argument("--only", choices=(MAIN, "controls"), help="every main experiment, or every control, only")
    p.add_argument("--runs-dir", default=None,
                   help=f"run folders (default: runs/<the grid file's name>, for the default grid {RUNS})")
    p.add_argument("--results-dir", default=None,
                   help="copied results (default: experiments/results/<the grid file's name>, for the default grid "
                   f"{RESULTS.relative_to(ROOT)})")
    p.add_argument(
        "--original-python",
        default=evaluate.DEFAULT_ORIGINAL_PYTHON,
        help="python of the side environment with gymnasium-robotics 1.4.2 (make reference-venv), which plays the "
        "policies of the main experiments and the generalization controls on the original envs (default: "
        f"{evaluate.DEFAULT_ORIGINAL_PYTHON})",
    )
    p.add_argument(
        "--transfer-episodes",
        type=run.number(int, 1),
        default=100,
        metavar="N",
        help="episodes per seed on the original envs (a generalization control: per seed and goal region) "
        "(default: 100)",
    )
    p.add_argument("--no-transfer", action="store_true", help="do not play the policies on the original envs")
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="list the selected pairs, their state, command and estimated GPU minutes (experiments.cost); run nothing",
    )
    p.add_argument(
        "--budget",
        type=run.number(float, 0.1),
        default=None,
        metavar="MINUTES",
        help="run, in the grid's order, the owed pairs that fit MINUTES of GPU time by the cost model "
        "(experiments.cost); a pair longer than what is left trains the whole epochs that fit and resumes "
        "from its checkpoint in the next --budget run; with --dry-run: print that plan only",
    )
    p.add_argument(
        "--cost-profile",
        default=str(cost.profile_path(cost.DEFAULT_CARD)),
        help="the bench_train profile record the GPU minutes are estimated from (default: the committed "
        f"{cost.DEFAULT_CARD} one, {cost.profile_path(cost.DEFAULT_CARD).relative_to(ROOT)}); '{NO_PROFILE}': "
        "--budget runs the owed pairs in order while the minutes last, with no estimate",
    )
    return p


def _stop(signum: int, frame: Any) -> None:
    """SIGTERM ends the driver as Ctrl-C does, and with it the pair in progress (``subprocess.run`` kills the
    child it waits for when interrupted), which would otherwise train on unwatched."""
    print(
        f"{PROG}: stopped by signal {signum}: the pair in progress stopped with it; the next call resumes it from "
        "its last checkpoint",
        file=sys.stderr,
    )
    raise SystemExit(128 + signum)


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command; returns 0 when every selected pair is done, 1 otherwise, 2 for bad input, 143 when
    stopped by SIGTERM (the pair in progress stops too)."""
    previous = signal.signal(signal.SIGTERM, _stop)
    try:
        return _run(argv)
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(argv: Sequence[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
        args.runs_dir = args.runs_dir or str(RUNS.parent / Path(args.grid).stem)
        args.results_dir = args.results_dir or str(RESULTS.parent / Path(args.grid).stem)
        grid = load_grid(Path(args.grid))
        selected = select(grid, args.tasks, args.exps, args.controls, args.only)
        runs_dir, results_dir = Path(args.runs_dir), Path(args.results_dir)
        for job in selected:
            check(job)
        states = [state(job, runs_dir, results_dir) for job in selected]
        transfer = None if args.no_transfer else Transfer(args.original_python, args.transfer_episodes)
        if transfer and not args.dry_run and any(map(transfers, selected)) and not Path(transfer.python).is_file():
            raise cfg.ConfigError(
                f"--original-python {transfer.python} does not exist: make reference-venv builds the side "
                "environment that plays the main experiments and the generalization controls on the original envs "
                "(or pass --no-transfer)"
            )
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    if args.budget is not None:
        return run_budget(grid, selected, states, args, transfer)
    minutes = estimates(selected, Path(args.cost_profile)) if args.dry_run else {}
    for job, (where, diff) in zip(selected, states):
        note = (
            f" (made with another config: {'; '.join(diff)}; delete {job.folder(results_dir)} to rerun)" if diff else ""
        )
        minute = minutes.get((job.task, job.label))
        estimate = f"{minute:7.1f} GPU min  " if isinstance(minute, float) else ""
        print(f"{job.task:<18} {job.label:<15} {where:<7} {estimate}phes_jax.run {shlex.join(job.argv)}{note}")
    counts = {s: sum(w == s for w, _ in states) for s in (TODO, RESUME, DONE, STALE)}
    print(f"{PROG}: {len(selected)} pairs: " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    if args.dry_run:
        print(cost_summary(selected, minutes, Path(args.cost_profile)))
        return 0
    failed = [f"{job.task} {job.label} (stale)" for job, (where, _) in zip(selected, states) if where == STALE]
    for job, (where, _) in zip(selected, states):
        status = 0
        if where in (TODO, RESUME):
            status = execute(job, runs_dir, results_dir, resume=where == RESUME, transfer=transfer).status
        elif where == DONE:
            status = fill_policy(job, runs_dir, results_dir, sys.executable)
        if where == DONE and status == 0 and transfer is not None and transfers(job):
            if not (job.folder(results_dir) / TRANSFER_FILE).is_file():
                if (job.folder(runs_dir) / runfolder.CHECKPOINTS).is_dir():
                    status = play_transfer(job, runs_dir, results_dir, transfer, sys.executable)
                elif (job.folder(results_dir) / POLICY_FILE).is_file():
                    status = play_transfer(job, results_dir, results_dir, transfer, sys.executable)
                else:
                    failed.append(f"{job.task} {job.label} (no {TRANSFER_FILE}, and neither a run folder nor a "
                                  f"{POLICY_FILE} to play it from: delete its results to rerun the pair)")
        if status != 0:
            failed.append(f"{job.task} {job.label} (exit status {status})")
    if failed:
        print(f"{PROG}: not done: {', '.join(failed)}", file=sys.stderr)
        return 1
    print(f"{PROG}: every selected pair is done; results in {results_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
