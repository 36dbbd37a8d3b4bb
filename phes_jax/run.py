"""``python -m phes_jax.run``: train one experiment on one task; every output in one folder.

    python -m phes_jax.run --exp E0|E1|E2|E3|baselines --env FetchPush --num-envs 256 \\
        --seeds 5 --epochs 50 --out runs/NAME [--resume] [--stop-after N] [--time-limit SECONDS] \\
        [--until-success X [--sustain K]] \\
        [--sweep replay.alpha=0.4,0.6 ...] \\
        [--devices all|N] [--coordinator HOST:PORT --num-processes N --process-id I]

The config is the experiment's preset (``experiments/presets/<exp>.json``),
then on a machine without a GPU the small CPU preset (``cpu.json``; ``--size``
decides), then the explicit flags and ``--set KEY=VALUE`` in order. Every input
is checked before anything is compiled; a bad one prints one line on stderr
and exits with status 2.

The runs are split over ``--devices`` (all by default) and, when they are
fewer than the devices, each run's env batches over the devices left over
(``train.make_mesh``; docs/SCALING.md). Several hosts run one process each,
joined by ``jax.distributed.initialize``; process 0 alone writes the outputs
other than the checkpoints, which every process writes its part of.

The run folder (``--out``) holds ``config.json``, ``checkpoints/`` and, per
sweep point (the folder itself without a sweep, ``points/<label>/`` with one),
``metrics.jsonl``, ``metrics.csv``, ``tb/``, ``success_vs_epochs.png``,
``success_vs_env_steps.png`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import fcntl
import json
import math
import os
import platform
import re
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path
from typing import IO, Any, Callable, Sequence

import jax
import numpy as np
from jax.experimental import multihost_utils
from tqdm import tqdm

import envs
from phes_jax import config as cfg
from phes_jax import report, runlog, train
from phes_jax.checkpoint import Checkpoints, latest_epoch

PROG = "phes_jax.run"
CONFIG_FILE = "config.json"
SUMMARY_FILE = "summary.json"
# held (flock) by the process that trains into the run folder (hold_run_folder)
LOCK_FILE = ".lock"
# the quantities a divergence is reported by, when several are non-finite at once
CHECK_FIRST = (train.NONFINITE, "train/critic_loss", "train/actor_loss")
# OpenAI baselines HER: 40 updates x 19 workers x 256 sampled per cycle of 19 x 2 x 50 new transitions
# --until-success's default window: the mean of the last 3 evaluations, so that a run ends with a policy that plays
# at the target rather than after one lucky evaluation
SUSTAIN = 3
BASELINES_REPLAY_RATIO = 40 * 19 * 256 / (19 * 2 * 50)
DEFAULT_CACHE = Path.home() / ".cache" / "phes_jax" / "xla"
# flag -> config key; each flag is the same as --set KEY=VALUE
FLAGS = {
    "env": "env",
    "num_envs": "num_envs",
    "seeds": "seeds",
    "seed": "seed",
    "epochs": "epochs",
    "cycles": "cycles_per_epoch",
    "updates": "updates_per_cycle",
    "batch_size": "batch_size",
    "eval_episodes": "eval_episodes",
    "checkpoint_every": "checkpoint_every",
}
# environment variables the multi-process flags default to
PROCESS_ENV = {
    "coordinator": "JAX_COORDINATOR_ADDRESS",
    "num_processes": "JAX_NUM_PROCESSES",
    "process_id": "JAX_PROCESS_ID",
}


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are ``ConfigError`` (one line, exit 2 in ``main``)."""

    def error(self, message: str):
        raise cfg.ConfigError(message)


def number(kind: type, minimum: float | None = None, even: bool = False) -> Callable[[str], float]:
    """An argparse ``type`` reading a finite ``kind`` (int or float) of at least ``minimum`` (and even, if asked)."""
    need = {(int, False): "an integer", (int, True): "an even integer", (float, False): "a number"}[kind, even]
    need += f" >= {minimum:g}" if minimum is not None else ""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {need}, got {text!r}") from None
        if not math.isfinite(value) or (minimum is not None and value < minimum) or (even and value % 2):
            raise argparse.ArgumentTypeError(f"expected {need}, got {text!r}")
        return value

    return parse


def add_compile_cache(parser: argparse.ArgumentParser, default: str = str(DEFAULT_CACHE)) -> None:
    """Adds ``--compile-cache DIR`` (read back by ``use_compile_cache``), on in ``default`` ('off': off)."""
    parser.add_argument(
        "--compile-cache",
        default=default,
        metavar="DIR",
        help="persistent XLA compilation cache, so that a rerun of the same config skips compiling; "
        f"'off' disables it (default: {default})",
    )


def use_compile_cache(folder: str) -> None:
    """Turns on the persistent compilation cache in ``folder`` (``--compile-cache``), unless it is 'off'."""
    if folder != "off":
        jax.config.update("jax_compilation_cache_dir", folder)


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser; its help lists every flag and every ``--set`` key with its default."""
    e0 = cfg.load_preset("E0")
    cpu = cfg.load_preset(cfg.CPU_PRESET)
    rows = cfg.key_help(e0)
    width = max(len(k) for k, *_ in rows)
    keys = "\n".join(
        f"  {k:<{width}}  {json.dumps(v)}{' (traced, sweepable)' if t else ''}{': ' + d if d else ''}"
        for k, v, t, d in rows
    )
    epilog = (
        "config keys for --set KEY=VALUE (defaults of the E0 preset; env.KEY=VALUE overrides a task constant):\n"
        f"{keys}\n\n"
        f"CPU default: without a GPU (--size auto) the preset is scaled down by {cfg.PRESET_DIR / 'cpu.json'}:\n"
        f"  {json.dumps(cpu)}\n"
        + "".join(
            f"and for {env}{f' with --exp {exp}' if exp else ''} then by {path}:\n"
            f"  {json.dumps(cfg.load_preset(str(path)))}\n"
            for path in sorted(cfg.PRESET_DIR.glob(f"{cfg.CPU_PRESET}_*.json"))
            for env, exp in [cfg.cpu_preset_scope(path)]
        )
    )
    p = Parser(
        prog=f"python -m {PROG}",
        description="Train DDPG + HER / PHES (E0-E3) on an MJX Fetch task; every output goes to one run folder.",
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    p.add_argument(
        "--exp",
        default=None,
        help=f"experiment preset, one of {', '.join(cfg.EXPERIMENTS)} or a preset .json path (default: E0)",
    )
    meanings = cfg.attribute_docs(cfg.Config)
    for flag, key in FLAGS.items():
        p.add_argument(
            "--" + flag.replace("_", "-"),
            dest=flag,
            default=None,
            metavar="N" if key != "env" else "NAME",
            help=f"{meanings[key]} (sets {key}; default: the preset's, E0: {e0[key]}"
            + (f", CPU default: {cpu[key]})" if key in cpu else ")"),
        )
    p.add_argument(
        "--set",
        dest="sets",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override any config key (listed below), e.g. --set replay.capacity=2000000; repeatable",
    )
    p.add_argument(
        "--sweep",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="run the grid of these values of a traced key under vmap, times the seeds, in one process; "
        "repeatable (the grid is the product); each point gets its own outputs under OUT/points/",
    )
    p.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="run folder (default: runs/<exp>-<env>-<date-time>); must not hold another run unless --resume",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its last checkpoint (with no other option: its saved config)",
    )
    p.add_argument(
        "--size",
        choices=("auto", "full", "cpu"),
        default="auto",
        help="auto: the CPU default on a machine without a GPU, the preset as it is otherwise; "
        "full: the preset as it is; cpu: the CPU default anywhere (default: auto)",
    )
    add_compile_cache(p)
    p.add_argument(
        "--progress",
        choices=("auto", "cycle", "epoch"),
        default="auto",
        help="what the progress bar counts: cycles (reported from inside the compiled epoch; such a program is "
        "not kept in the compile cache) or epochs; auto: cycles on the CPU, epochs on a GPU (default: auto)",
    )
    p.add_argument(
        "--stop-after",
        type=number(int, 1),
        default=None,
        metavar="N",
        help="train at most N epochs in this invocation, checkpoint, and exit (status 0); --resume continues the "
        "run (default: every epoch)",
    )
    p.add_argument(
        "--until-success",
        type=number(float, 0),
        default=None,
        metavar="X",
        help="end the run (checkpoint, reports) after the first epoch at which the mean eval success of the "
        "last --sustain evaluations (each the mean over the runs) is at least X, so that one lucky evaluation does "
        "not end it; config.epochs stays the most it trains (default: train every epoch)",
    )
    p.add_argument(
        "--sustain",
        type=number(int, 1),
        default=None,
        metavar="K",
        help=f"with --until-success: how many of the latest evaluations the mean is taken over, counting those "
        f"before a --resume; 1: the first evaluation at X ends the run (default: {SUSTAIN})",
    )
    p.add_argument(
        "--time-limit",
        type=number(float, 1),
        default=None,
        metavar="SECONDS",
        help="stop after the last epoch that ends within SECONDS of the command's start by the slowest epoch so "
        "far (the first epoch always runs), checkpoint, and exit (status 0); --resume continues the run "
        "(default: no limit)",
    )
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="check everything, print the resolved config and the memory it needs, then exit without training",
    )
    p.add_argument(
        "--devices",
        default="all",
        metavar="all|N",
        help="devices to train on (of every process): the runs (sweep points x seeds) are split over them, and "
        "when they are fewer, each run's envs over the devices left over; the runs must be a multiple or a "
        "divisor of N, and then num_envs and eval_episodes a multiple of N / runs (default: all)",
    )
    p.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="multi-process run: address of process 0, which every process connects to "
        f"(default: ${PROCESS_ENV['coordinator']})",
    )
    p.add_argument(
        "--num-processes",
        default=None,
        metavar="N",
        help=f"multi-process run: number of processes, one per host (default: ${PROCESS_ENV['num_processes']})",
    )
    p.add_argument(
        "--process-id",
        default=None,
        metavar="I",
        help=f"multi-process run: this process's index, 0 to N-1 (default: ${PROCESS_ENV['process_id']})",
    )
    p.add_argument(
        "--distributed",
        action="store_true",
        help="join a multi-process run even when none of the three options above is given: jax.distributed "
        "detects them from the cluster (SLURM, Open MPI, Kubernetes)",
    )
    return p


def _process_option(args: argparse.Namespace, name: str) -> str | None:
    value = getattr(args, name)
    return value if value is not None else os.environ.get(PROCESS_ENV[name]) or None


def start_processes(args: argparse.Namespace) -> None:
    """Joins a multi-process run (``jax.distributed.initialize``) when the options or the environment ask for one.

    Must run before anything touches a JAX device.

    Raises:
      ConfigError: a process count or index that is no integer or out of range, or an
        initialization that cannot tell the coordinator, the count or the index.
    """
    given = {name: _process_option(args, name) for name in PROCESS_ENV}
    if not args.distributed and all(v is None for v in given.values()):
        return
    numbers = {}
    for name in ("num_processes", "process_id"):
        if given[name] is not None:
            flag = "--" + name.replace("_", "-")
            if not re.fullmatch(r"\d+", given[name].strip()):
                raise cfg.ConfigError(f"{flag} must be a non-negative integer, got {given[name]!r}")
            numbers[name] = int(given[name])
    count, index = numbers.get("num_processes"), numbers.get("process_id")
    if count is not None and count < 1:
        raise cfg.ConfigError(f"--num-processes must be >= 1, got {count}")
    if count is not None and index is not None and index >= count:
        raise cfg.ConfigError(f"--process-id {index} is out of range for --num-processes {count}: use 0 to {count - 1}")
    try:
        jax.distributed.initialize(coordinator_address=given["coordinator"], num_processes=count, process_id=index)
    except ValueError as e:
        raise cfg.ConfigError(
            f"cannot join the processes of the run: {e}; give --coordinator, --num-processes and --process-id "
            f"(or ${', $'.join(PROCESS_ENV.values())})"
        ) from e


def select_devices(requested: str) -> list[jax.Device]:
    """The devices ``--devices`` names: all, or the first ``N / processes`` of each process.

    Raises:
      ConfigError: not ``all`` or a positive integer, more devices than there are, or
        a count that does not divide over the processes.
    """
    available = jax.devices()
    if requested == "all":
        return available
    if not re.fullmatch(r"\d+", requested) or int(requested) < 1:
        raise cfg.ConfigError(f"--devices must be 'all' or a positive integer, got {requested!r}")
    n, processes = int(requested), jax.process_count()
    if n > len(available):
        raise cfg.ConfigError(
            f"--devices {n}: only {len(available)} {available[0].platform} device(s) are available; use at most "
            f"{len(available)}, or all"
        )
    if n % processes:
        raise cfg.ConfigError(
            f"--devices {n} does not divide over the {processes} processes; use a multiple of {processes}"
        )
    per_process = n // processes
    return [d for p in range(processes) for d in [d for d in available if d.process_index == p][:per_process]]


class CycleProgress:
    """The progress bar's count of cycles, advanced from inside the compiled epoch (``train.make_train``'s ``on_cycle``).

    Args:
      updates_per_cycle: gradient steps per cycle (a run's step count tells its cycles done).
    """

    def __init__(self, updates_per_cycle: int):
        self.updates_per_cycle, self.bar = updates_per_cycle, None

    def __call__(self, updates: jax.Array) -> None:
        if self.bar is not None:
            self.advance(int(np.max(updates)) // self.updates_per_cycle)

    def advance(self, cycles: int) -> None:
        """Moves the bar to ``cycles`` done (never back)."""
        if cycles > self.bar.n:
            self.bar.update(cycles - self.bar.n)


@dataclasses.dataclass(frozen=True)
class Plan:
    """A checked run, ready to execute (nothing compiled yet).

    Attributes:
      config: the resolved, validated config.
      trainer: ``train.make_train(config, mesh)``, on the devices of ``--devices``.
      out: the run folder.
      resume_from: epochs done at the checkpoint to resume from, or None for a fresh start.
      memory: ``train.state_bytes`` of the run.
      progress: counts cycles for the progress bar (``--progress cycle``), or None: the bar counts epochs.
      last_epoch: the epoch this invocation stops after (``--stop-after``; ``config.epochs`` without it).
      deadline: ``time.monotonic()`` by which the last epoch of this invocation is to end (``--time-limit``), or
        None: no limit.
      until_success: the eval success after which the run ends (``--until-success``), or None.
      sustain: how many of the latest evaluations' mean must reach ``until_success`` (``--sustain``).
      lock: the run folder's lock (``hold_run_folder``), held while the plan lives; None for ``--dry-run`` and on
        processes other than 0.
    """

    config: cfg.Config
    trainer: train.Trainer
    out: Path
    resume_from: int | None
    memory: dict[str, int]
    progress: CycleProgress | None
    last_epoch: int
    deadline: float | None = None
    until_success: float | None = None
    sustain: int = 1
    lock: IO[str] | None = None


def _on_cpu() -> bool:
    return jax.default_backend() == "cpu"


def schedule_text(data: dict[str, Any]) -> str:
    """The schedule of a config dict (``config.to_dict``'s form) in words: ``"16 envs, 40 updates of batch 256 per
    cycle, 10 cycles per epoch, 150 epochs, 50 evaluation episodes per epoch, replay capacity 100,000, 1 seed"``."""
    flat = dict(cfg.flatten(data))
    seeds = flat["seeds"]
    return (
        f"{flat['num_envs']} envs, {flat['updates_per_cycle']} updates of batch {flat['batch_size']} per cycle, "
        f"{flat['cycles_per_epoch']} cycles per epoch, {flat['epochs']} epochs, {flat['eval_episodes']} evaluation "
        f"episodes per epoch, replay capacity {flat['replay.capacity']:,}, {seeds} seed{'s' if seeds != 1 else ''}"
    )


def run_description(data: dict[str, Any], exp: str) -> str:
    """The ``description`` of a run of preset ``exp`` with the config dict ``data`` (``config.to_dict``'s form): the
    preset's own text, then the run's schedule (``schedule_text``) and every key set apart from the preset, with
    the preset's value beside it.

        E0: uniform HER ... (baselines 3 x 256). This run: 16 envs, 40 updates of batch 256 per cycle, ...
        Apart from preset E0: num_envs=16 (E0: 256), updates_per_cycle=40 (E0: 270), ..., env.impl="c"

    A preset's text may state its own schedule; where the run's differs, the list beside it says so.

    Raises:
      ConfigError: an unknown preset.
    """
    preset = cfg.load_preset(exp)
    name = Path(exp).stem
    text = str(preset.get("description", "")).strip().rstrip(".") or f"Preset {name}"
    ours = dict(cfg.flatten(data))
    theirs = {**cfg.field_defaults(), **dict(cfg.flatten(preset))}
    apart = []
    for key, value in ours.items():
        if key == "description" or (key == "sweep" and not value) or theirs.get(key, cfg.ConfigError) == value:
            continue
        was = f" ({name}: {json.dumps(theirs[key])})" if key in theirs else ""
        apart.append(f"{key}={json.dumps(value, separators=(',', ':'))}{was}")
    extra = f" Apart from preset {name}: {', '.join(apart)}." if apart else f" As preset {name}."
    return f"{text}. This run: {schedule_text(data)}.{extra}"


def resolve_config(args: argparse.Namespace, saved: dict[str, Any] | None) -> cfg.Config:
    """The config the command line asks for; its ``description`` is ``run_description`` of the preset.

    Args:
      args: parsed arguments.
      saved: the run folder's saved config when resuming, else None (a resume without other options takes it
        whole, its description too).

    Raises:
      ConfigError: unknown experiment, key or value; a bad sweep.
    """
    given = [f for f in FLAGS if getattr(args, f) is not None]
    if saved is not None and not (given or args.sets or args.sweep or args.exp or args.size != "auto"):
        return cfg.from_dict(saved)
    data = cfg.load_preset(args.exp or "E0")
    if args.size == "cpu" or (args.size == "auto" and _on_cpu()):
        env = args.env or data["env"]
        for item in args.sets:
            key, value = cfg.parse_assignment(item)
            env = value if key == "env" else env
        data = cfg.merge(data, cfg.cpu_preset(env, args.exp or "E0"))
    for flag in given:
        data = cfg.set_key(data, FLAGS[flag], getattr(args, flag))
    for item in args.sets:
        data = cfg.set_key(data, *cfg.parse_assignment(item))
    for item in args.sweep:
        key, values = cfg.parse_assignment(item)
        data = cfg.set_sweep(data, key, [v for v in values.split(",") if v.strip()])
    # the env's own machine-dependent choices (the Fetch physics implementation) go into the saved config
    data = {**data, "env_overrides": envs.resolve(data["env"], data.get("env_overrides", {}))}
    config = cfg.from_dict(data)
    return dataclasses.replace(config, description=run_description(cfg.to_dict(config), args.exp or "E0"))


def differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """``"key: saved A, now B"`` for every dotted key whose value differs between config dicts ``a`` and ``b``.

    ``description`` is free text that nothing trains by, so it is not compared: a run whose preset's description
    was reworded is still the same run (resumable, and done for ``experiments.ablation``). A section field that
    one side lacks counts as its default (``config.field_defaults``): a config saved before the field existed
    ran with it.
    """
    defaults = cfg.field_defaults()
    fa, fb = ({**defaults, **dict(cfg.flatten(d))} for d in (a, b))
    keys = (set(fa) | set(fb)) - {"description"}
    return [f"{k}: saved {fa.get(k)!r}, now {fb.get(k)!r}" for k in sorted(keys) if fa.get(k) != fb.get(k)]


def _device_memory() -> tuple[int, str]:
    device = jax.local_devices()[0]
    stats = device.memory_stats()
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]), f"{device.device_kind} memory (of one device)"
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "host memory (CPU backend)"


def check_writable(folder: Path, flag: str = "--out") -> None:
    """Raises ``ConfigError`` unless files can be written in ``folder`` (created for the check, then removed).

    Folders the check creates are removed again, so checking writes nothing.
    """
    made = []
    path = folder
    while not path.exists() and path != path.parent:
        made.append(path)
        path = path.parent
    try:
        if not path.is_dir():
            raise NotADirectoryError(f"{path} is not a folder")
        for p in reversed(made):
            p.mkdir()
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as e:
        raise cfg.ConfigError(f"{flag} {folder} cannot be written: {e.strerror or e}") from None
    finally:
        for p in made:
            if p.is_dir() and not any(p.iterdir()):
                p.rmdir()


def hold_run_folder(folder: Path, check_only: bool = False) -> IO[str] | None:
    """Takes ``folder`` for this process: an exclusive ``flock`` on ``folder/.lock``, which the system releases when
    the process ends, however it ends (so no stale lock survives a crash or a SIGKILL).

    Two processes training into one folder would append the same epochs to its metrics and save over each
    other's checkpoints; the second one is refused instead.

    Args:
      folder: the run folder (created if missing, unless ``check_only``).
      check_only: only check that no other process holds it (``--dry-run``); creates nothing, holds nothing.

    Returns:
      The open lock file, to keep open while the run writes (None with ``check_only``).

    Raises:
      ConfigError: another process holds the folder.
    """
    path = folder / LOCK_FILE
    if check_only and not path.is_file():
        return None
    if not check_only:
        folder.mkdir(parents=True, exist_ok=True)
    handle = open(path, "r" if check_only else "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise cfg.ConfigError(
            f"--out {folder} is in use by another run ({holder}); wait for it to end or stop it, then --resume"
        ) from None
    if check_only:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(f"process {os.getpid()} on {platform.node()}\n")
    handle.flush()
    return handle


def _gib(n: float) -> str:
    return f"{n / 2**30:.2f} GiB"


def prepare(args: argparse.Namespace) -> Plan:
    """Checks every input of the command line; compiles nothing.

    Raises:
      ValueError: (``ConfigError`` and the stages' own config errors) the first bad input.
    """
    deadline = None if args.time_limit is None else time.monotonic() + args.time_limit
    if args.sustain is not None and args.until_success is None:
        raise cfg.ConfigError("--sustain goes with --until-success X: the evaluations whose mean must reach X")
    sustain = SUSTAIN if args.sustain is None else args.sustain
    out = Path(args.out) if args.out else None
    saved_path = out / CONFIG_FILE if out else None
    saved = json.loads(saved_path.read_text()) if saved_path and saved_path.is_file() else None
    if args.resume and out is None:
        raise cfg.ConfigError("--resume needs --out DIR, the folder of the run to continue")
    if out is None and jax.process_count() > 1:
        raise cfg.ConfigError("a multi-process run needs --out DIR, the same folder for every process")
    devices = select_devices(args.devices)
    config = resolve_config(args, saved if args.resume else None)
    if out is None:
        out = Path("runs") / f"{Path(args.exp or 'E0').stem}-{config.env}-{datetime.now():%Y%m%d-%H%M%S}"
    if saved is not None:
        diff = differences(saved, cfg.to_dict(config))
        if not args.resume:
            what = "a different run (" + "; ".join(diff) + ")" if diff else "this run already"
            raise cfg.ConfigError(f"--out {out} holds {what}; pass --resume to continue it or choose another --out")
        if diff:
            raise cfg.ConfigError(
                f"--out {out} holds a different run: {'; '.join(diff)}; resume with the original options "
                "(or only --out DIR --resume, which takes the saved config)"
            )
    elif out.exists() and (not out.is_dir() or any(p.name != LOCK_FILE for p in out.iterdir())):
        raise cfg.ConfigError(f"--out {out} is not an empty folder and holds no run; choose another --out")
    check_writable(out)
    per_cycle = args.progress == "cycle" or (args.progress == "auto" and _on_cpu())
    progress = CycleProgress(config.updates_per_cycle) if per_cycle else None
    trainer = train.make_train(config, train.make_mesh(config, devices), on_cycle=progress)
    memory = train.state_bytes(trainer)
    limit, where = _device_memory()
    if memory["per_device"] > limit:
        share = f", {_gib(memory['per_device'])} on each device" if memory["per_device"] < memory["total"] else ""
        raise cfg.ConfigError(
            f"the train state needs {_gib(memory['total'])}{share} (replay buffers {_gib(memory['buffer'])} for "
            f"replay.capacity={config.replay.capacity} x {config.num_runs} runs) but the {where} is "
            f"{_gib(limit)}; lower replay.capacity, --seeds or the sweep"
        )
    resume_from = latest_epoch(out / "checkpoints") if args.resume else None
    last_epoch = config.epochs if args.stop_after is None else min(config.epochs, (resume_from or 0) + args.stop_after)
    lock = hold_run_folder(out, check_only=args.dry_run) if jax.process_index() == 0 else None
    return Plan(
        config, trainer, out, resume_from, memory, progress, last_epoch, deadline, args.until_success, sustain, lock
    )


def _point_dirs(plan: Plan) -> list[tuple[str, Path]]:
    labels = [label for label, _ in cfg.point_hparams(plan.config)]
    if labels == [""]:
        return [("", plan.out)]
    return [(label, plan.out / "points" / re.sub(r"[^\w.=+-]+", "_", label)) for label in labels]


def _rows(metrics: dict[str, np.ndarray], epoch: int, point: int, seeds: int, timing: dict) -> list[dict]:
    rows = []
    for s in range(seeds):
        r = point * seeds + s
        row = {"epoch": epoch, "seed": s}
        row.update({k: v[r].item() for k, v in metrics.items()})
        row.update(timing)
        rows.append(row)
    return rows


def _first_problem(metrics: dict[str, np.ndarray], plan: Plan, epoch: int) -> str | None:
    """What stops the run after ``epoch``: a non-finite metric or parameter, or physics that dropped contacts."""
    points = _point_dirs(plan)
    for key in sorted(metrics, key=lambda k: (CHECK_FIRST.index(k) if k in CHECK_FIRST else len(CHECK_FIRST), k)):
        values = metrics[key]
        bad = np.nonzero(~np.isfinite(values) | ((key in (train.NONFINITE, train.OVERFLOW)) & (values > 0)))[0]
        if len(bad):
            r = int(bad[0])
            label, _ = points[r // plan.config.seeds]
            where = f"seed {r % plan.config.seeds}" + (f", sweep point {label}" if label else "")
            what = {
                train.NONFINITE: f"the parameters, optimizer states or normalizers hold {int(values[r])} non-finite values",
                train.OVERFLOW: f"the physics dropped contacts or constraint rows in {values[r]:.2%} of the training "
                "env steps (MJX-Warp's buffers, sized by envs.fetch.model.bounds, overflowed: raise its bound)",
            }.get(key, f"{key} = {values[r]}")
            return f"epoch {epoch}: {what} ({where})"
    return None


def _out_of_time(deadline: float | None, epoch_s: float) -> bool:
    """Whether another epoch of ``epoch_s`` seconds would end after ``deadline`` (``time.monotonic()``; None: never).

    In a multi-process run process 0 decides for all, so that every process stops after the same epoch.
    """
    if deadline is None:
        return False
    late = np.asarray(time.monotonic() + epoch_s > deadline)
    return bool(multihost_utils.broadcast_one_to_all(late)) if jax.process_count() > 1 else bool(late)


def _write_reports(plan: Plan, extra: dict[str, Any]) -> dict[str, Any]:
    summaries = {}
    for label, folder in _point_dirs(plan):
        rows = runlog.read_rows(folder)
        title = f"{plan.out.name}: {plan.config.env}" + (f" [{label}]" if label else "")
        report.plot_curves(rows, folder, title)
        summary = report.summarize(rows, {**extra, "sweep_point": label})
        report.write_summary(folder / SUMMARY_FILE, summary)
        summaries[label] = summary
    if len(summaries) > 1:
        report.write_summary(plan.out / SUMMARY_FILE, {"points": summaries})
    return summaries


def execute(plan: Plan) -> int:
    """Trains the planned run, writing every output; returns the exit status.

    In a multi-process run every process trains its part of the runs and
    writes its part of the checkpoints; process 0 alone writes the config,
    metrics, plots and summaries.

    Returns:
      0 when every epoch ran; 1 when a non-finite loss or parameter stopped the run.
    """
    config, trainer = plan.config, plan.trainer
    # every process has checked the run folder before process 0 writes to it
    multihost_utils.sync_global_devices(f"{PROG}: checked {plan.out}")
    primary = jax.process_index() == 0
    if primary:
        plan.out.mkdir(parents=True, exist_ok=True)
        (plan.out / CONFIG_FILE).write_text(cfg.dumps(config) + "\n")
    started = time.perf_counter()
    points = _point_dirs(plan)
    logs = {label: runlog.MetricsLog(folder) for label, folder in points} if primary else {}
    checkpoints = Checkpoints(plan.out / "checkpoints")
    init, epoch_fn = train.batched(trainer)
    start, wall_before, compile_before, successes = 0, 0.0, 0.0, []
    if plan.resume_from is not None:
        state, meta = checkpoints.restore(plan.resume_from, train.abstract_state(trainer))
        start, wall_before, compile_before = plan.resume_from, float(meta["wall_s"]), float(meta["compile_s"])
        # every epoch's mean eval success so far, for --sustain (a checkpoint written before it was kept: none)
        successes = list(meta.get("successes", []))
        print(f"{PROG}: resuming {plan.out} after epoch {start}", file=sys.stderr)
    else:
        state = init(*train.run_inputs(trainer))
    for log in logs.values():
        log.truncate(start)
    compile_s = compile_before
    if start < config.epochs:
        t = time.perf_counter()
        compiled = epoch_fn.lower(state).compile()
        took = time.perf_counter() - t
        compile_s += took
        print(f"{PROG}: compiled one epoch in {took:.1f} s (or loaded it from the cache)", file=sys.stderr)
    counts = train.param_counts(trainer)
    steps_per_epoch = config.num_runs * trainer.steps_per_epoch
    mesh = trainer.mesh
    extra = {
        "params": counts,
        "compile_s": compile_s,
        "device": jax.devices()[0].device_kind,
        "host": report.host(),
        "physics": trainer.env.physics,
        "devices": mesh.size,
        "processes": jax.process_count(),
        "mesh": dict(mesh.shape),
    }
    last_saved = plan.resume_from or 0
    cycles = config.cycles_per_epoch if plan.progress else 1
    bar = tqdm(
        total=config.epochs * cycles,
        initial=start * cycles,
        desc=f"{config.env} {'cycles' if plan.progress else 'epochs'}",
        unit="cycle" if plan.progress else "epoch",
        dynamic_ncols=True,
        disable=not primary,
    )
    if plan.progress is not None:
        plan.progress.bar = bar
    status, trained, slowest, reached = 0, start, 0.0, False
    for epoch in range(start + 1, plan.last_epoch + 1):
        t = time.perf_counter()
        state, metrics = compiled(state)
        metrics = jax.device_get(metrics)
        epoch_s = time.perf_counter() - t
        slowest = max(slowest, epoch_s)
        problem = _first_problem(metrics, plan, epoch)
        if problem:
            bar.close()
            kept = (
                f"the last good checkpoint (epoch {last_saved}) is kept in {plan.out / 'checkpoints'}"
                if last_saved
                else "no checkpoint had been saved yet"
            )
            print(f"{PROG}: stopped: {problem}; {kept}", file=sys.stderr)
            status = 1
            break
        wall = wall_before + time.perf_counter() - started
        timing = {
            "time/epoch_s": epoch_s,
            "time/sps": steps_per_epoch / epoch_s,
            "time/run_sps": steps_per_epoch / config.num_runs / epoch_s,
            "time/wall_s": wall,
        }
        for p, log in enumerate(logs.values()):
            log.append(_rows(metrics, epoch, p, config.seeds, timing))
        trained = epoch
        success = float(np.mean(metrics[report.SUCCESS]))
        successes.append(success)
        reached = plan.until_success is not None and report.sustained(successes, plan.until_success, plan.sustain)
        out_of_time = epoch < plan.last_epoch and not reached and _out_of_time(plan.deadline, slowest)
        if epoch % config.checkpoint_every == 0 or epoch == plan.last_epoch or out_of_time or reached:
            checkpoints.save(
                epoch, state, {"wall_s": wall, "epoch": epoch, "compile_s": compile_s, "successes": successes}
            )
            last_saved = epoch
            if primary:
                _write_reports(plan, extra)
        bar.set_postfix(success=f"{success:.3f}", sps=f"{timing['time/sps']:.0f}")
        if plan.progress is None:
            bar.update(1)
        else:
            plan.progress.advance(epoch * cycles)
        if out_of_time or reached:
            if reached and primary:
                mean = np.mean(successes[-plan.sustain :])
                print(
                    f"{PROG}: mean eval success {mean:.3f} over the {plan.sustain} evaluation(s) up to epoch {epoch} "
                    "(--until-success)",
                    file=sys.stderr,
                )
            break
    bar.close()
    for log in logs.values():
        log.close()
    checkpoints.close()
    if status == 0 and trained < config.epochs and not reached:
        if primary:
            why = "--stop-after" if trained == plan.last_epoch else "--time-limit"
            print(
                f"{PROG}: stopped after epoch {trained} of {config.epochs} ({why}); continue with "
                f"--out {plan.out} --resume",
                file=sys.stderr,
            )
    elif status == 0 and primary:
        for label, summary in _write_reports(plan, extra).items():
            final = summary["final"][report.SUCCESS]
            reach = summary["first_reaching_0.9"][report.SUCCESS]["epoch"]
            print(
                f"{PROG}: {label + ': ' if label else ''}final eval success {final['mean']:.3f} "
                f"(95% CI {final['ci95'][0]:.3f}-{final['ci95'][1]:.3f}, {summary['seeds']} seeds); "
                f"90% reached at epoch {reach}; {summary['sps_median']:.0f} env steps/s",
                file=sys.stderr,
            )
        print(f"{PROG}: outputs in {plan.out}", file=sys.stderr)
    return status


def check_inputs(
    prog: str, parser: argparse.ArgumentParser, check: Callable[[argparse.Namespace], Any], argv: Sequence[str] | None
) -> tuple[argparse.Namespace, Any] | None:
    """``(args, check(args))`` of a command line; None after printing the first bad input on stderr.

    Args:
      prog: the command's name, which starts the error line (``PROG: error: ...``).
      parser: the command's parser (a ``Parser``, whose errors are ``ConfigError``).
      check: checks the parsed arguments and plans the command, raising ``ValueError`` on bad input.
      argv: the arguments (None: ``sys.argv[1:]``).
    """
    try:
        args = parser.parse_args(argv)
        return args, check(args)
    except ValueError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return None


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command; returns the exit status (2 for bad input, before any compilation)."""
    def plan_run(args: argparse.Namespace) -> Plan:
        start_processes(args)
        return prepare(args)

    checked = check_inputs(PROG, build_parser(), plan_run, argv)
    if checked is None:
        return 2
    args, plan = checked
    config, mesh = plan.config, plan.trainer.mesh
    device = jax.devices()[0]
    if _on_cpu():
        files = ", then ".join(
            str(p.relative_to(cfg.PRESET_DIR.parents[1])) for p in cfg.cpu_preset_files(config.env, args.exp or "E0")
        )
        size = f"the small CPU default ({files})" if args.size != "full" else "full size"
        print(f"{PROG}: no GPU found: running on the CPU with {size}", file=sys.stderr)
    else:
        print(f"{PROG}: running on {device.device_kind}", file=sys.stderr)
    print(f"{PROG}: {config.env} physics: {plan.trainer.env.physics}", file=sys.stderr)
    processes = f" of {jax.process_count()} processes" if jax.process_count() > 1 else ""
    print(
        f"{PROG}: {mesh.size} device(s){processes}: the runs split over {mesh.shape[train.RUNS]}, "
        f"each run's envs over {mesh.shape[train.ENVS]}",
        file=sys.stderr,
    )
    print(f"{PROG}: config ({config.num_runs} runs: {config.num_points} points x {config.seeds} seeds):")
    print(cfg.describe(config))
    new = config.num_envs * plan.trainer.env.episode_length
    print(
        f"{PROG}: {config.updates_per_cycle} updates x batch {config.batch_size} per cycle of {new} new transitions: "
        f"{config.updates_per_cycle * config.batch_size / new:.1f} sampled per new one "
        f"(baselines HER: {BASELINES_REPLAY_RATIO}; --updates scales it with --num-envs)"
    )
    print(
        f"{PROG}: train state {_gib(plan.memory['total'])} (replay buffers {_gib(plan.memory['buffer'])}; "
        f"{_gib(plan.memory['per_device'])} on each device); "
        f"{plan.trainer.steps_per_epoch} env steps per epoch per run; output folder {plan.out}"
    )
    if args.dry_run:
        return 0
    use_compile_cache(args.compile_cache)
    try:
        return execute(plan)
    finally:
        if plan.lock is not None:
            plan.lock.close()


if __name__ == "__main__":
    sys.exit(main())
