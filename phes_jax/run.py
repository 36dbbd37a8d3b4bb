"""``python -m phes_jax.run``: train one experiment on one task; every output in one folder.

    python -m phes_jax.run --exp E0|E1|E2|E3|baselines --env FetchPush --num-envs 256 \\
        --seeds 5 --epochs 50 --out runs/NAME [--resume] [--sweep replay.alpha=0.4,0.6 ...]

The config is the experiment's preset (``experiments/presets/<exp>.json``),
then on a machine without a GPU the small CPU preset (``cpu.json``; ``--size``
decides), then the explicit flags and ``--set KEY=VALUE`` in order. Every input
is checked before anything is compiled; a bad one prints one line on stderr
and exits with status 2.

The run folder (``--out``) holds ``config.json``, ``checkpoints/`` and, per
sweep point (the folder itself without a sweep, ``points/<label>/`` with one),
``metrics.jsonl``, ``metrics.csv``, ``tb/``, ``success_vs_epochs.png``,
``success_vs_env_steps.png`` and ``summary.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import numpy as np
from tqdm import tqdm

from phes_jax import config as cfg
from phes_jax import report, runlog, train
from phes_jax.checkpoint import Checkpoints, latest_epoch

PROG = "phes_jax.run"
CONFIG_FILE = "config.json"
SUMMARY_FILE = "summary.json"
# the quantities a divergence is reported by, when several are non-finite at once
CHECK_FIRST = (train.NONFINITE, "train/critic_loss", "train/actor_loss")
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


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are ``ConfigError`` (one line, exit 2 in ``main``)."""

    def error(self, message: str):
        raise cfg.ConfigError(message)


def add_compile_cache(parser: argparse.ArgumentParser) -> None:
    """Adds ``--compile-cache DIR`` (read back by ``use_compile_cache``)."""
    parser.add_argument(
        "--compile-cache",
        default=str(DEFAULT_CACHE),
        metavar="DIR",
        help="persistent XLA compilation cache, so that a rerun of the same config skips compiling; "
        f"'off' disables it (default: {DEFAULT_CACHE})",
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
        "--dry-run",
        action="store_true",
        help="check everything, print the resolved config and the memory it needs, then exit without training",
    )
    return p


@dataclasses.dataclass(frozen=True)
class Plan:
    """A checked run, ready to execute (nothing compiled yet).

    Attributes:
      config: the resolved, validated config.
      trainer: ``train.make_train(config)``.
      out: the run folder.
      resume_from: epochs done at the checkpoint to resume from, or None for a fresh start.
      memory: ``train.state_bytes`` of the run.
    """

    config: cfg.Config
    trainer: train.Trainer
    out: Path
    resume_from: int | None
    memory: dict[str, int]


def _on_cpu() -> bool:
    return jax.default_backend() == "cpu"


def resolve_config(args: argparse.Namespace, saved: dict[str, Any] | None) -> cfg.Config:
    """The config the command line asks for.

    Args:
      args: parsed arguments.
      saved: the run folder's saved config when resuming, else None.

    Raises:
      ConfigError: unknown experiment, key or value; a bad sweep.
    """
    given = [f for f in FLAGS if getattr(args, f) is not None]
    if saved is not None and not (given or args.sets or args.sweep or args.exp or args.size != "auto"):
        return cfg.from_dict(saved)
    data = cfg.load_preset(args.exp or "E0")
    if args.size == "cpu" or (args.size == "auto" and _on_cpu()):
        data = cfg.merge(data, cfg.load_preset(cfg.CPU_PRESET))
    for flag in given:
        data = cfg.set_key(data, FLAGS[flag], getattr(args, flag))
    for item in args.sets:
        data = cfg.set_key(data, *cfg.parse_assignment(item))
    for item in args.sweep:
        key, values = cfg.parse_assignment(item)
        data = cfg.set_sweep(data, key, [v for v in values.split(",") if v.strip()])
    return cfg.from_dict(data)


def _differences(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    fa, fb = dict(cfg.flatten(a)), dict(cfg.flatten(b))
    return [f"{k}: saved {fa.get(k)!r}, now {fb.get(k)!r}" for k in sorted(set(fa) | set(fb)) if fa.get(k) != fb.get(k)]


def _device_memory() -> tuple[int, str]:
    stats = jax.devices()[0].memory_stats()
    if stats and "bytes_limit" in stats:
        return int(stats["bytes_limit"]), f"{jax.devices()[0].device_kind} memory"
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "host memory (CPU backend)"


def _gib(n: float) -> str:
    return f"{n / 2**30:.2f} GiB"


def prepare(args: argparse.Namespace) -> Plan:
    """Checks every input of the command line; compiles nothing.

    Raises:
      ValueError: (``ConfigError`` and the stages' own config errors) the first bad input.
    """
    out = Path(args.out) if args.out else None
    saved_path = out / CONFIG_FILE if out else None
    saved = json.loads(saved_path.read_text()) if saved_path and saved_path.is_file() else None
    if args.resume and out is None:
        raise cfg.ConfigError("--resume needs --out DIR, the folder of the run to continue")
    config = resolve_config(args, saved if args.resume else None)
    if out is None:
        out = Path("runs") / f"{Path(args.exp or 'E0').stem}-{config.env}-{datetime.now():%Y%m%d-%H%M%S}"
    if saved is not None:
        diff = _differences(saved, cfg.to_dict(config))
        if not args.resume:
            what = "a different run (" + "; ".join(diff) + ")" if diff else "this run already"
            raise cfg.ConfigError(f"--out {out} holds {what}; pass --resume to continue it or choose another --out")
        if diff:
            raise cfg.ConfigError(
                f"--out {out} holds a different run: {'; '.join(diff)}; resume with the original options "
                "(or only --out DIR --resume, which takes the saved config)"
            )
    elif out.exists() and any(out.iterdir()):
        raise cfg.ConfigError(f"--out {out} is not empty and holds no run; choose another --out")
    trainer = train.make_train(config)
    config.validate_devices(jax.device_count())
    memory = train.state_bytes(trainer)
    limit, where = _device_memory()
    if memory["total"] > limit:
        raise cfg.ConfigError(
            f"the train state needs {_gib(memory['total'])} (replay buffers {_gib(memory['buffer'])} for "
            f"replay.capacity={config.replay.capacity} x {config.num_runs} runs) but the {where} is "
            f"{_gib(limit)}; lower replay.capacity, --seeds or the sweep"
        )
    resume_from = latest_epoch(out / "checkpoints") if args.resume else None
    return Plan(config, trainer, out, resume_from, memory)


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


def _first_nonfinite(metrics: dict[str, np.ndarray], plan: Plan, epoch: int) -> str | None:
    points = _point_dirs(plan)
    for key in sorted(metrics, key=lambda k: (CHECK_FIRST.index(k) if k in CHECK_FIRST else len(CHECK_FIRST), k)):
        values = metrics[key]
        bad = np.nonzero(~np.isfinite(values) | ((key == train.NONFINITE) & (values > 0)))[0]
        if len(bad):
            r = int(bad[0])
            label, _ = points[r // plan.config.seeds]
            where = f"seed {r % plan.config.seeds}" + (f", sweep point {label}" if label else "")
            what = (
                f"the parameters, optimizer states or normalizers hold {int(values[r])} non-finite values"
                if key == train.NONFINITE
                else f"{key} = {values[r]}"
            )
            return f"epoch {epoch}: {what} ({where})"
    return None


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

    Returns:
      0 when every epoch ran; 1 when a non-finite loss or parameter stopped the run.
    """
    config, trainer = plan.config, plan.trainer
    plan.out.mkdir(parents=True, exist_ok=True)
    (plan.out / CONFIG_FILE).write_text(cfg.dumps(config) + "\n")
    started = time.perf_counter()
    points = _point_dirs(plan)
    logs = {label: runlog.MetricsLog(folder) for label, folder in points}
    checkpoints = Checkpoints(plan.out / "checkpoints")
    init, epoch_fn = train.batched(trainer)
    keys, hparams = train.run_keys(config), cfg.batched_hparams(config)
    start, wall_before, compile_before = 0, 0.0, 0.0
    if plan.resume_from is not None:
        state, meta = checkpoints.restore(plan.resume_from, jax.eval_shape(init, keys, hparams))
        start, wall_before, compile_before = plan.resume_from, float(meta["wall_s"]), float(meta["compile_s"])
        print(f"{PROG}: resuming {plan.out} after epoch {start}", file=sys.stderr)
    else:
        state = init(keys, hparams)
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
    extra = {"params": counts, "compile_s": compile_s, "device": jax.devices()[0].device_kind}
    last_saved = plan.resume_from or 0
    bar = tqdm(total=config.epochs, initial=start, desc=f"{config.env} epochs", unit="epoch", dynamic_ncols=True)
    status = 0
    for epoch in range(start + 1, config.epochs + 1):
        t = time.perf_counter()
        state, metrics = compiled(state)
        metrics = jax.device_get(metrics)
        epoch_s = time.perf_counter() - t
        problem = _first_nonfinite(metrics, plan, epoch)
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
        for p, (label, _) in enumerate(points):
            logs[label].append(_rows(metrics, epoch, p, config.seeds, timing))
        if epoch % config.checkpoint_every == 0 or epoch == config.epochs:
            checkpoints.save(epoch, state, {"wall_s": wall, "epoch": epoch, "compile_s": compile_s})
            last_saved = epoch
            _write_reports(plan, extra)
        bar.set_postfix(success=f"{float(np.mean(metrics[report.SUCCESS])):.3f}", sps=f"{timing['time/sps']:.0f}")
        bar.update(1)
    bar.close()
    for log in logs.values():
        log.close()
    checkpoints.close()
    if status == 0:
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
    checked = check_inputs(PROG, build_parser(), prepare, argv)
    if checked is None:
        return 2
    args, plan = checked
    config = plan.config
    device = jax.devices()[0]
    if _on_cpu():
        size = "the small CPU default (experiments/presets/cpu.json)" if args.size != "full" else "full size"
        print(f"{PROG}: no GPU found: running on the CPU with {size}", file=sys.stderr)
    else:
        print(f"{PROG}: running on {device.device_kind}", file=sys.stderr)
    print(f"{PROG}: config ({config.num_runs} runs: {config.num_points} points x {config.seeds} seeds):")
    print(cfg.describe(config))
    print(
        f"{PROG}: train state {_gib(plan.memory['total'])} (replay buffers {_gib(plan.memory['buffer'])}); "
        f"{plan.trainer.steps_per_epoch} env steps per epoch per run; output folder {plan.out}"
    )
    if args.dry_run:
        return 0
    use_compile_cache(args.compile_cache)
    return execute(plan)


if __name__ == "__main__":
    sys.exit(main())
