"""Whole-loop training speed: SPS of E0-E3, the cost of vmapped seeds, wall clock to 90% success.

One process runs every variant on the same device, each through the trainer
exactly as ``phes_jax.run`` drives it (``train.batched``: one jitted,
vmapped epoch per host call with the state donated), with the compile
done ahead of time and reported apart:

* ``sps``: for E0-E3 at each env count, env steps per second of the whole
  loop (rollouts, replay, updates, evaluation) over the median of
  ``--repeats`` epochs after one warm-up epoch. The updates per cycle scale
  with the env count, so every variant keeps its preset's data-to-update
  ratio (for the GPU presets: that of OpenAI baselines HER).
* ``seeds``: E0 at the first env count with ``--seeds`` vmapped runs against
  one: median epoch time of each and their ratio (target: <= 2x for 5 seeds).
* ``profile``: each of ``--exps`` at the first env count with ``--profile-seeds``
  vmapped seeds: each stage of the epoch jitted alone (``profile_stages``) and
  its share of the epoch's time, with the epoch's compile time; then, for each
  of ``--profile-tasks``, E0's rollout and evaluation stages on that task. These
  rows are what ``experiments.cost`` estimates the grid's GPU minutes from.
* ``to90``: E0 (one seed, at the first env count) trained epoch after epoch
  until the eval success reaches 90% (at most the preset's epochs), on each
  ``--to90-envs`` task: wall clock with and without the compile, epochs and
  env steps.

Variants that share a config (E0 at the first env count with one seed: in
``sps``, ``seeds`` and ``to90`` on the ``sps`` task) are compiled once and
restarted from a fresh state; the compile time reported is that one compile.

Targets on one GPU (``TARGETS``): FetchPush E0 to 90% in <= 2 minutes; 5 seeds
in <= 2x the time of one; E3 SPS >= 0.5x E0 SPS.

The JSON (``OUT/bench_train.json``; ``--tag`` adds a suffix) is rewritten
after every measurement, so a run cut short keeps what it measured;
``--parts`` splits a run over several processes. ``--compile-cache DIR`` turns on
the persistent compilation cache that ``phes_jax.run`` uses (off by default:
the compile times are then those of a first run); a second process with the
same config and cache measures the compile of a rerun or a resume.

    python -m experiments.bench_train --out experiments/results                  # GPU
    python -m experiments.bench_train --small --out /tmp                         # CPU check
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from phes_jax import config as cfg
from phes_jax import report as run_report
from phes_jax import run, train

EXPERIMENTS = ("E0", "E1", "E2", "E3")
TARGETS = {"to90_fetchpush_s": 120.0, "seeds5_over_seeds1": 2.0, "e3_over_e0_sps": 0.5}
# --small: a CPU-sized check that the script runs end to end (PointReach with
# small networks and epochs; the action penalty off, as in tests/test_train.py,
# so that it learns). XLA:CPU code generation is cut down (faster compile,
# slower code), so its figures say nothing about speed.
SMALL = {
    "env": "PointReach",
    "env.max_step": 0.2,
    "num_envs": 4,
    "epochs": 200,
    "cycles_per_epoch": 2,
    "updates_per_cycle": 10,
    "batch_size": 128,
    "eval_episodes": 50,
    "network.hidden": 64,
    "network.layers": 2,
    "network.embed_dim": 16,
    "network.heads": 2,
    "network.ff_dim": 32,
    "ddpg.action_l2": 0.0,
}
SMALL_COMPILE = {"xla_backend_optimization_level": 0, "xla_llvm_disable_expensive_passes": True}


def make_config(exp: str, overrides: dict[str, Any]) -> cfg.Config:
    """The preset ``exp`` with ``overrides`` (dotted keys) applied."""
    data = cfg.load_preset(exp)
    for key, value in overrides.items():
        data = cfg.set_key(data, key, value)
    return cfg.from_dict(data)


class Measured:
    """A trainer compiled ahead of time, with its compile time.

    Args:
      config: the run's config.
      compiler_options: XLA options for both compiles (``--small`` only).
      devices: the devices to split the run over (``train.make_mesh``); default: the first device.
    """

    def __init__(
        self, config: cfg.Config, compiler_options: dict[str, Any], devices: Sequence[jax.Device] | None = None
    ):
        self.config = config
        self.trainer = train.make_train(config, None if devices is None else train.make_mesh(config, devices))
        init, epoch = train.batched(self.trainer)
        self.inputs = train.run_inputs(self.trainer)
        t = time.perf_counter()
        self.init = init.lower(*self.inputs).compile(compiler_options=compiler_options)
        self.restart()
        self.epoch = epoch.lower(self.state).compile(compiler_options=compiler_options)
        self.compile_s = time.perf_counter() - t

    def restart(self) -> None:
        """A fresh train state (epoch 0), without compiling again."""
        self.state = jax.block_until_ready(self.init(*self.inputs))

    def step(self) -> tuple[float, dict[str, np.ndarray]]:
        """Runs one epoch; returns its wall time (metrics fetched) and the metrics."""
        t = time.perf_counter()
        self.state, metrics = self.epoch(self.state)
        metrics = jax.device_get(metrics)
        return time.perf_counter() - t, metrics

    def median_epoch(self, repeats: int) -> tuple[float, list[float]]:
        """One warm-up epoch, then the median of ``repeats`` timed epochs."""
        self.step()
        times = [self.step()[0] for _ in range(repeats)]
        return float(np.median(times)), times


class Compiled:
    """``Measured`` trainers by config, so that parts sharing a config compile it once."""

    def __init__(self, compiler_options: dict[str, Any]):
        self.options, self.cache = compiler_options, {}

    def get(self, config: cfg.Config) -> Measured:
        key = cfg.dumps(config)
        if key not in self.cache:
            self.cache[key] = Measured(config, self.options)
        return self.cache[key]


def scaled(base: cfg.Config, num_envs: int, preset_envs: int) -> dict[str, Any]:
    """Overrides running ``base`` at ``num_envs`` envs with its data-to-update ratio kept."""
    updates = max(1, round(base.updates_per_cycle * num_envs / preset_envs))
    return {"num_envs": num_envs, "updates_per_cycle": updates}


class Results:
    """The JSON record, rewritten after every measurement.

    Args:
      path: the JSON file.
      header: what the record says about the machine and the arguments.
      parts: names of the lists of measured rows.
    """

    def __init__(self, path: Path, header: dict[str, Any], parts: Sequence[str] = ("sps", "seeds", "to90")):
        self.path, self.data = path, {**header, **{part: [] for part in parts}}
        self.write()

    def add(self, part: str, row: dict[str, Any]) -> None:
        self.data[part].append(row)
        print(json.dumps(row), flush=True)
        self.write()

    def write(self) -> None:
        self.path.write_text(json.dumps(self.data, indent=2) + "\n")


def sps_config(
    exp: str, num_envs: int, base: dict[str, Any], cycles: int | None = None, seeds: int = 1
) -> cfg.Config:
    """``exp`` with ``seeds`` seeds at ``num_envs`` envs, its data-to-update ratio kept (``cycles``: per epoch;
    keys of ``base``, ``--set`` among them, come after the scaling)."""
    preset = make_config(exp, base)
    extra = {"cycles_per_epoch": cycles} if cycles else {}
    return make_config(exp, {**scaled(preset, num_envs, preset.num_envs), **base, "seeds": seeds, **extra})


def bench_sps(args, results: Results, base: dict[str, Any], compiled: Compiled) -> None:
    for num_envs in args.envs:
        for exp in args.exps:
            config = sps_config(exp, num_envs, base, args.sps_cycles)
            m = compiled.get(config)
            m.restart()
            median, times = m.median_epoch(args.repeats)
            results.add(
                "sps",
                {
                    "exp": exp,
                    "env": config.env,
                    "physics": m.trainer.env.physics,
                    "num_envs": num_envs,
                    "updates_per_cycle": config.updates_per_cycle,
                    "batch_size": config.batch_size,
                    "cycles_per_epoch": config.cycles_per_epoch,
                    "steps_per_epoch": m.trainer.steps_per_epoch,
                    "compile_s": m.compile_s,
                    "epoch_s_median": median,
                    "epoch_s": times,
                    "sps": m.trainer.steps_per_epoch / median,
                    "params": train.param_counts(m.trainer),
                },
            )


def bench_seeds(args, results: Results, base: dict[str, Any], compiled: Compiled) -> None:
    preset = make_config("E0", base)
    num_envs = args.envs[0]
    medians = {}
    extra = {"cycles_per_epoch": args.sps_cycles} if args.sps_cycles else {}
    configs = {
        seeds: make_config("E0", {**scaled(preset, num_envs, preset.num_envs), **base, "seeds": seeds, **extra})
        for seeds in (1, args.seeds)
    }
    for seeds, config in configs.items():
        m = compiled.get(config)
        m.restart()
        medians[seeds], times = m.median_epoch(args.repeats)
        results.add(
            "seeds",
            {
                "exp": "E0",
                "env": config.env,
                "physics": m.trainer.env.physics,
                "num_envs": num_envs,
                "seeds": seeds,
                "compile_s": m.compile_s,
                "epoch_s_median": medians[seeds],
                "epoch_s": times,
                "sps_all_seeds": seeds * m.trainer.steps_per_epoch / medians[seeds],
                "time_ratio_vs_1_seed": medians[seeds] / medians[1],
            },
        )


def bench_to90(args, results: Results, base: dict[str, Any], compiled: Compiled) -> None:
    for env in args.to90_envs:
        preset = make_config("E0", {**base, "env": env})
        overrides = {**scaled(preset, args.envs[0], preset.num_envs), **base, "env": env, "seeds": 1}
        if args.to90_epochs:
            overrides["epochs"] = args.to90_epochs
        if args.to90_cycles:
            overrides["cycles_per_epoch"] = args.to90_cycles
        config = make_config("E0", overrides)
        m = compiled.get(config)
        m.restart()
        row = {
            "exp": "E0",
            "env": env,
            "physics": m.trainer.env.physics,
            "num_envs": config.num_envs,
            "updates_per_cycle": config.updates_per_cycle,
            "steps_per_epoch": m.trainer.steps_per_epoch,
            "compile_s": m.compile_s,
            "reached_epoch": None,
            "env_steps": None,
            "wall_s_without_compile": None,
            "wall_s_with_compile": None,
            "eval_success_by_epoch": [],
            "wall_s_by_epoch": [],
            "metrics_by_epoch": [],
        }
        results.add("to90", row)
        elapsed = 0.0
        for epoch in range(1, config.epochs + 1):
            dt, metrics = m.step()
            elapsed += dt
            row["eval_success_by_epoch"].append(float(np.mean(metrics["eval/success"])))
            row["wall_s_by_epoch"].append(elapsed)
            row["metrics_by_epoch"].append({k: float(np.mean(v)) for k, v in metrics.items()})
            results.write()  # a run cut short keeps its curve so far
            print(f"to90 {env} epoch {epoch}: eval success {row['eval_success_by_epoch'][-1]:.3f}, {elapsed:.1f} s", flush=True)
            if run_report.reaches(row["eval_success_by_epoch"][-1]):
                row.update(
                    reached_epoch=epoch,
                    env_steps=epoch * m.trainer.steps_per_epoch,
                    wall_s_without_compile=elapsed,
                    wall_s_with_compile=elapsed + m.compile_s,
                )
                break
        results.write()


def profile_stages(trainer: train.Trainer) -> dict[str, Any]:
    """The stages of one epoch as functions of a train state, vmapped over the runs as ``train.batched`` does
    (``compile_stages`` jits them).

    Each returns what the next would consume, so that nothing is optimized away:
    ``rollout`` (one cycle's training episodes: policy and env steps), ``insert``
    (the buffer add with its insertion priorities, the normalizer update on the
    relabelled episodes), ``updates`` (the cycle's gradient steps: sample, DDPG
    update, priority update, target updates), ``sampling`` (the same steps' sample
    and priority update alone, with zero |TD|) and ``evaluate`` (the epoch's test
    episodes).
    """
    config, agent, buffer = trainer.config, trainer.agent, trainer.buffer
    n = config.updates_per_cycle

    def rollout(state):
        return trainer.rollout(state.agent, state.rng, config.num_envs, explore=True)[0]

    def insert(state, episodes):
        b = buffer.add(state.buffer, episodes, priority_fn=functools.partial(agent.td_error, state.agent), rng=state.rng)
        return b, agent.update_normalizer(state.agent, buffer.relabel(episodes, state.rng))

    def updates(state):
        def step(carry, key):
            a, b, u = carry
            batch, idx = buffer.sample(b, key, config.batch_size, 0.5)
            a, _, td_abs = agent.update(a, batch)
            b = buffer.update_priorities(b, idx, td_abs)
            if config.target_every:
                a = jax.lax.cond((u + 1) % config.target_every == 0, agent.update_target, lambda x: x, a)
            return (a, b, u + 1), None

        return jax.lax.scan(step, (state.agent, state.buffer, state.updates), jax.random.split(state.rng, n))[0]

    def sampling(state):
        def step(b, key):
            _, idx = buffer.sample(b, key, config.batch_size, 0.5)
            return buffer.update_priorities(b, idx, jnp.zeros(config.batch_size)), None

        return jax.lax.scan(step, state.buffer, jax.random.split(state.rng, n))[0]

    def evaluate(state):
        return trainer.evaluate(state.agent, state.rng)[0]

    vm = jax.vmap
    return {"rollout": vm(rollout), "insert": vm(insert), "updates": vm(updates), "sampling": vm(sampling),
            "evaluate": vm(evaluate)}


# stages that return a new buffer: their state argument is donated, as the epoch donates its state, so that
# they write the buffer in place instead of copying every leaf of it into a new output
WRITES_BUFFER = ("insert", "updates", "sampling")


def compile_stages(stages: dict[str, Callable], state: Any, options: dict[str, Any]) -> dict[str, Callable]:
    """``profile_stages`` jitted and compiled for ``state`` with the XLA ``options`` of the epoch they are compared
    with (``insert`` takes the rollout's episodes too; ``WRITES_BUFFER`` stages donate the state)."""
    episodes = jax.eval_shape(stages["rollout"], state) if "insert" in stages else None
    return {
        name: jax.jit(f, donate_argnums=0 if name in WRITES_BUFFER else ())
        .lower(*((state, episodes) if name == "insert" else (state,)))
        .compile(compiler_options=options)
        for name, f in stages.items()
    }


def median_ms(stage: Callable, state: Any, repeats: int, *rest: Any) -> float:
    """Median wall milliseconds of ``stage(copy of state, *rest)`` (its result waited for) over ``repeats`` calls
    after a first one; each call gets a fresh copy of ``state``, made before its clock starts."""
    fresh = lambda: jax.block_until_ready(jax.tree.map(jnp.copy, state))  # noqa: E731
    jax.block_until_ready(stage(fresh(), *rest))
    times = []
    for _ in range(repeats):
        copy = fresh()
        t = time.perf_counter()
        jax.block_until_ready(stage(copy, *rest))
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3)


def bench_profile(args, results: Results, base: dict[str, Any], compiled: Compiled) -> None:
    """Each stage's share of an epoch of every ``--exps`` at the first env count with ``--profile-seeds`` seeds
    (``profile_stages``); then E0's rollout and evaluation on each ``--profile-tasks`` task."""
    for exp in args.exps:
        config = sps_config(exp, args.envs[0], base, args.sps_cycles, args.profile_seeds)
        m = compiled.get(config)
        m.restart()
        epoch_s, _ = m.median_epoch(args.repeats)
        state = m.state
        stages = compile_stages(profile_stages(m.trainer), state, compiled.options)
        episodes = jax.block_until_ready(stages["rollout"](state))
        ms = {
            name: median_ms(stage, state, args.repeats, *((episodes,) if name == "insert" else ()))
            for name, stage in stages.items()
        }
        cycles = config.cycles_per_epoch
        seconds = {
            "env rollout": cycles * ms["rollout"] / 1e3,
            "buffer insert + normalizer": cycles * ms["insert"] / 1e3,
            "DDPG updates (without sampling)": cycles * (ms["updates"] - ms["sampling"]) / 1e3,
            "replay sample + priority update": cycles * ms["sampling"] / 1e3,
            "evaluation": ms["evaluate"] / 1e3,
        }
        seconds["rest (host, metrics, dispatch)"] = epoch_s - sum(seconds.values())
        results.add("profile", {**profile_row(exp, config, m.trainer), "compile_s": m.compile_s,
                                "epoch_s_median": epoch_s, "stage_ms_per_call": ms, "epoch_seconds": seconds,
                                "epoch_share": {k: v / epoch_s for k, v in seconds.items()}})
    for task in args.profile_tasks:
        config = sps_config("E0", args.envs[0], {**base, "env": task}, args.sps_cycles, args.profile_seeds)
        trainer = train.make_train(config)
        init, _ = train.batched(trainer)
        state = jax.block_until_ready(init(*train.run_inputs(trainer)))
        physics = {k: f for k, f in profile_stages(trainer).items() if k in ("rollout", "evaluate")}
        stages = compile_stages(physics, state, compiled.options)
        ms = {name: median_ms(stage, state, args.repeats) for name, stage in stages.items()}
        results.add("profile_tasks", {**profile_row("E0", config, trainer), "stage_ms_per_call": ms})


def profile_row(exp: str, config: cfg.Config, trainer: train.Trainer) -> dict[str, Any]:
    """What a profile row says of its config (the keys ``experiments.cost`` matches cells against)."""
    return {
        "exp": exp,
        "env": config.env,
        "physics": trainer.env.physics,
        "num_envs": config.num_envs,
        "seeds": config.seeds,
        "batch_size": config.batch_size,
        "eval_episodes": config.eval_episodes,
        "updates_per_cycle": config.updates_per_cycle,
        "cycles_per_epoch": config.cycles_per_epoch,
    }


def plot_to90(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Eval success of the ``to90`` rows against env steps and against wall seconds (compile excluded)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), dpi=120, sharey=True)
    for i, r in enumerate(rows):
        success = r["eval_success_by_epoch"]
        steps = [r["steps_per_epoch"] * (e + 1) for e in range(len(success))]
        label = f"E0 {r['env']}, {r['num_envs']} envs, {r['updates_per_cycle']} updates/cycle (compile {r['compile_s']:.0f} s)"
        axes[0].plot(steps, success, "o-", color=f"C{i}", label=label)
        axes[1].plot(r["wall_s_by_epoch"], success, "o-", color=f"C{i}", label=label)
    for ax, xlabel in zip(axes, ("env steps", "wall seconds, compile excluded")):
        ax.axhline(0.9, color="gray", linestyle=":", linewidth=0.8)
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
    axes[0].ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    axes[0].set_ylabel("eval success rate (380 episodes, one seed)")
    axes[0].set_ylim(-0.02, 1.02)
    axes[1].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def summary_table(data: dict[str, Any]) -> str:
    lines = [f"device: {data['device_kind']}  jax {data['jax_version']}"]
    if data["sps"]:
        lines.append(f"{'exp':<4} {'envs':>6} {'updates':>8} {'compile s':>10} {'epoch s':>9} {'SPS':>10}")
        for r in data["sps"]:
            lines.append(
                f"{r['exp']:<4} {r['num_envs']:>6} {r['updates_per_cycle']:>8} {r['compile_s']:>10.1f} "
                f"{r['epoch_s_median']:>9.3f} {r['sps']:>10.0f}"
            )
    for r in data["seeds"]:
        lines.append(f"seeds {r['seeds']}: epoch {r['epoch_s_median']:.3f} s, {r['time_ratio_vs_1_seed']:.2f}x one seed")
    for r in data["profile"]:
        shares = ", ".join(f"{k} {v:.0%}" for k, v in r["epoch_share"].items())
        lines.append(f"profile {r['exp']} {r['num_envs']} envs x {r['seeds']} seeds, epoch {r['epoch_s_median']:.2f} s "
                     f"(compile {r['compile_s']:.1f} s): {shares}")
    for r in data["profile_tasks"]:
        ms = ", ".join(f"{k} {v:.1f} ms" for k, v in r["stage_ms_per_call"].items())
        lines.append(f"profile E0 {r['env']} {r['num_envs']} envs x {r['seeds']} seeds: {ms}")
    for r in data["to90"]:
        lines.append(
            f"to 90% {r['env']}: epoch {r['reached_epoch']}, {r['wall_s_without_compile']} s without compile, "
            f"{r['wall_s_with_compile']} s with (compile {r['compile_s']:.1f} s)"
        )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], allow_abbrev=False)
    p.add_argument("--small", action="store_true", help="CPU-sized check (PointReach, tiny networks)")
    p.add_argument("--out", default="experiments/results", help="folder for bench_train[<tag>].json")
    p.add_argument("--tag", default="", help="suffix of the JSON file name")
    p.add_argument(
        "--parts", default="sps,seeds,to90", help="comma-separated subset of sps,seeds,to90,profile, run in that order"
    )
    p.add_argument("--envs", default=None, help="env counts for sps (default 256,1024,4096; --small: 4)")
    p.add_argument("--seeds", type=int, default=5, help="vmapped seeds compared with one (default 5)")
    p.add_argument("--repeats", type=int, default=None, help="timed epochs per variant (default 3; --small: 2)")
    p.add_argument("--to90-envs", default=None, help="tasks for to90 (default FetchReach,FetchPush; --small: PointReach)")
    p.add_argument("--exps", default=",".join(EXPERIMENTS), help="sps: experiments to time (default E0,E1,E2,E3)")
    p.add_argument("--sps-cycles", type=int, default=None, help="sps, seeds: cycles per epoch (default: the preset's)")
    p.add_argument("--to90-cycles", type=int, default=None, help="to90: cycles per epoch (default: the preset's)")
    p.add_argument("--to90-epochs", type=int, default=None, help="most epochs for to90 (default: the preset's)")
    p.add_argument("--sps-env", default=None, help="task of sps and seeds (default FetchPush; --small: PointReach)")
    p.add_argument("--profile-seeds", type=int, default=1, help="profile: vmapped seeds (default 1)")
    p.add_argument(
        "--profile-tasks", default="", help="profile: comma-separated tasks of E0's rollout and evaluation (default: none)"
    )
    p.add_argument(
        "--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
        help="a config key of every variant (not num_envs: --envs), after the data-to-update scaling, e.g. "
        "--set updates_per_cycle=40 --set env.impl=c; repeatable",
    )
    run.add_compile_cache(p, default="off")
    p.add_argument(
        "--replot", nargs="+", type=Path, default=None, metavar="JSON",
        help="only draw OUT/to90.png from the to90 rows of these bench_train JSON files",
    )
    args = p.parse_args()
    if args.replot:
        rows = [r for f in args.replot for r in json.loads(f.read_text())["to90"]]
        print(f"written {plot_to90(rows, Path(args.out) / 'to90.png')}")
        return
    run.use_compile_cache(args.compile_cache)
    small = args.small
    args.exps = args.exps.split(",")
    args.envs = [int(x) for x in (args.envs or ("4" if small else "256,1024,4096")).split(",")]
    args.repeats = args.repeats or (2 if small else 3)
    args.to90_envs = (args.to90_envs or ("PointReach" if small else "FetchReach,FetchPush")).split(",")
    args.profile_tasks = [t for t in args.profile_tasks.split(",") if t]
    parts = args.parts.split(",")
    compiled = Compiled(SMALL_COMPILE if small else {})
    base = {**SMALL} if small else {}
    base["env"] = args.sps_env or ("PointReach" if small else "FetchPush")
    for item in args.sets:
        key, value = cfg.parse_assignment(item)
        if key == "num_envs":
            p.error("--set num_envs: the env counts are --envs")
        base[key] = value
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    device = jax.devices()[0]
    header = {
        "benchmark": "bench_train",
        "device_kind": device.device_kind,
        "platform": device.platform,
        "jax_version": jax.__version__,
        "python": platform.python_version(),
        "small": small,
        "compiler_options": compiled.options,
        "targets": TARGETS,
        "args": {k: v for k, v in vars(args).items()},
    }
    results = Results(out / f"bench_train{args.tag}.json", header, ("sps", "seeds", "to90", "profile", "profile_tasks"))
    runners = {"sps": bench_sps, "seeds": bench_seeds, "to90": bench_to90, "profile": bench_profile}
    unknown = sorted(set(parts) - set(runners))
    if unknown:
        p.error(f"--parts: unknown {unknown}; choose from {sorted(runners)}")
    for part in parts:  # in the order given
        runners[part](args, results, base, compiled)
    data = results.data
    sps = {(r["exp"], r["num_envs"]): r["sps"] for r in data["sps"]}
    data["ratios"] = {
        f"e3_over_e0_sps@{n}": sps[("E3", n)] / sps[("E0", n)] for n in args.envs if ("E3", n) in sps and ("E0", n) in sps
    }
    results.write()
    if data["to90"]:
        plot_to90(data["to90"], out / f"to90{args.tag}.png")
    print(summary_table(data))
    for key, value in data["ratios"].items():
        print(f"{key}: {value:.2f}")
    print(f"written {results.path}")


if __name__ == "__main__":
    main()
