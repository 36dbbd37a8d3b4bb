"""``python -m phes_jax.evaluate``: a trained run's policies on MJX and on the original Fetch environments.

    python -m phes_jax.evaluate runs/NAME [--backend mjx gymnasium] [--episodes 100] [--epoch E] \\
        [--seed 0] [--region train heldout] [--original-python .venv-ref/bin/python] [--workers N] [--out FILE]

Every run of the folder (each seed, each sweep point) plays ``--episodes``
deterministic episodes (no exploration noise) with its agent of the chosen
checkpoint (or, in a folder without checkpoints, of its policy file,
``phes_jax.policy``), on each backend:

* ``mjx``: the run's own MJX env (the trainer's evaluation episodes, as
  ``eval/success`` counts them), all runs in one jitted rollout;
* ``gymnasium``: gymnasium-robotics 1.4.2's ``Fetch*-v4`` (MuJoCo C on the CPU),
  in the side environment of ``make reference-venv``. Episode ``i`` of every run
  starts from ``reset(seed=--seed + i)``; ``--workers`` processes
  (``phes_jax/gym_worker.py``) step the envs while this process runs the
  policies, all runs and episodes as one batch per step.

An episode succeeds when its last step ends within the task's
``distance_threshold`` of the goal: the original's own ``info["is_success"]``,
the same test as ``eval/success``. The result is written to ``transfer.json``
in the run folder (or ``--out``), one section per backend, each kept while the
checkpoint, episodes and seed stay those of the call; the table printed last
gives each run's success on both and flags every run that loses more than a
fifth of its MJX success on the original.

A run trained on part of the goal range (``env.goal_box``) plays ``--episodes``
episodes per run in each of its two goal regions (``--region``, default both):
``train``, goals from the box (what ``eval/success`` scores), and ``heldout``,
goals from the rest of the range (``eval/heldout_success``). On MJX the run's
env draws them (``reset(rng, heldout)``); on the original, episode ``i`` of a
region resets with the seeds ``gym_worker.region_seed(--seed, i, 0)``,
``region_seed(--seed, i, 1)``, ... until the original's own sampled goal lies in
the region: its xy offset from the centre of the goal range (the initial
gripper xy, plus ``target_offset`` on the object tasks: the frame ``goal_box``
is given in, checked against the run's env to a millimetre) inside the box, or
outside it. This rejection over reset seeds keeps the original's sampler, so
the accepted goals are exactly uniform on the region, and the object's start,
drawn apart from the goal, keeps its distribution. Each region is reported on
its own in the result file (``goal_box`` and ``regions: {train: {mjx,
gymnasium}, heldout: {...}}``, instead of the top-level backend sections of a
run trained on the whole range); the printed table has a column group per
region.

Runs whose env config changes the task otherwise (anything but the physics
options of ``envs.fetch.PHYSICS_FIELDS`` and ``goal_box``) are refused: the
original plays its own task. So is ``--region`` for a run without a
``goal_box``. Bad input prints one line on stderr and exits with status 2
before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from envs.fetch import PHYSICS_FIELDS
from phes_jax import config as cfg
from phes_jax import ddpg, gym_worker, policy, run, runfolder, train

PROG = "phes_jax.evaluate"
BACKENDS = ("mjx", "gymnasium")
REGIONS = gym_worker.REGIONS  # a goal_box run's goals: from the box (train), from the rest of the range (heldout)
RESULT_FILE = "transfer.json"
ORIGINAL_VERSION = "v4"
DEFAULT_ORIGINAL_PYTHON = ".venv-ref/bin/python"
LOSS_FLAG = 0.2  # a run losing more than this fraction of its MJX success on the original is flagged
# the original's and the run's env's goal-range centres (the frame of goal_box) may differ by this much (metres)
CENTRE_TOLERANCE = 1e-3
WORKER = Path(gym_worker.__file__)

# a policy of the original's batch: (observation [n, obs], desired_goal [n, goal]) -> actions [n, action]
Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class Plan:
    """A checked evaluation, ready to run (nothing compiled yet).

    Attributes:
      config: the run's saved config.
      trainer: ``train.make_train`` of it, its env sized for every run's episodes at once.
      folder: the run folder.
      epoch: the epoch played (epochs done).
      backends: the backends to play, in ``BACKENDS`` order.
      episodes: episodes per run.
      seed: the first episode's reset seed (gymnasium) / the PRNG seed of the MJX episodes.
      original_python: the side environment's python (gymnasium backend).
      workers: processes stepping the original envs.
      out: the result file.
      regions: the goal regions to play (``REGIONS`` order), for a run with a ``goal_box``; () for one without.
      source: where the agents come from (``policy.choose``: the checkpoint of ``epoch``, or the policy file);
        None: the checkpoint of ``epoch``.
    """

    config: cfg.Config
    trainer: train.Trainer
    folder: Path
    epoch: int
    backends: tuple[str, ...]
    episodes: int
    seed: int
    original_python: Path
    workers: int
    out: Path
    regions: tuple[str, ...] = ()
    source: policy.Source | None = None

    @property
    def goal_box(self) -> tuple[float, ...] | None:
        """The run's training region (``env.goal_box``), or None."""
        box = self.trainer.env.config.goal_box
        return None if box is None else tuple(float(v) for v in box)


@dataclasses.dataclass(frozen=True)
class GoalRegion:
    """Which goals ``play_original`` asks of the original (``gym_worker``'s goal-region request).

    Attributes:
      seed: the ``--seed`` the episodes' reset seeds derive from (``gym_worker.region_seed``).
      box: the run's ``goal_box`` (metres from the centre of the goal range).
      region: ``train`` (goals in the box) or ``heldout`` (goals in the rest of the range).
    """

    seed: int
    box: tuple[float, float, float, float]
    region: str


@dataclasses.dataclass(frozen=True)
class OriginalEpisodes:
    """What ``play_original`` returns.

    Attributes:
      header: the workers' JSON header (versions, ``max_episode_steps``, ``distance_threshold``, sizes).
      success: ``[n]`` 1.0 where episode ``j``'s last step succeeded.
      path: ``[steps + 1, n, obs + goal + goal + 1]`` the rows after the reset and after every step
        (``gym_worker``'s layout).
      seconds: wall time of the episodes (workers' start included).
      reset_seeds: ``[n]`` the seed each episode was reset with.
      resets: ``[n]`` resets each episode took (1 without a goal region).
    """

    header: dict[str, Any]
    success: np.ndarray
    path: np.ndarray
    seconds: float
    reset_seeds: np.ndarray | None = None
    resets: np.ndarray | None = None

    @property
    def final(self) -> np.ndarray:
        """``[n, obs + goal + goal + 1]`` the last step's rows."""
        return self.path[-1]


def build_parser() -> run.Parser:
    """The command-line parser; its help lists every option with its default."""
    p = run.Parser(
        prog=f"python -m {PROG}",
        description="Play a trained phes_jax.run run's deterministic policies (every seed) on its MJX env and on "
        f"the original gymnasium-robotics Fetch*-{ORIGINAL_VERSION} envs, and write the success rates side by side.",
        allow_abbrev=False,
    )
    p.add_argument("run", metavar="RUN", help="the run folder (phes_jax.run --out)")
    p.add_argument(
        "--backend",
        nargs="+",
        choices=BACKENDS,
        default=list(BACKENDS),
        help="where to play: mjx (the run's env) and/or gymnasium (the original, MuJoCo C) (default: both)",
    )
    p.add_argument("--episodes", type=run.number(int, 1), default=100, metavar="N",
                   help="episodes per run (seed) on each backend (default: 100)")
    p.add_argument("--epoch", type=run.number(int, 1), default=None, metavar="E",
                   help="the checkpoint to play, by epochs done (default: the latest)")
    p.add_argument("--seed", type=run.number(int, 0), default=0, metavar="S",
                   help="reset seed of the first episode (gymnasium: episode i resets with S + i, in a goal region "
                   "with the first of gym_worker.region_seed(S, i, 0, 1, ...) whose goal lies in it; mjx: "
                   "PRNGKey(S)) (default: 0)")
    p.add_argument("--region", nargs="+", choices=REGIONS, default=None,
                   help="a run trained on part of the goal range (env.goal_box): play goals from the box (train) "
                   "and/or from the rest of the range (heldout), each region reported on its own (default: both)")
    p.add_argument("--original-python", default=DEFAULT_ORIGINAL_PYTHON, metavar="PYTHON",
                   help="python of the side environment with gymnasium-robotics 1.4.2 (make reference-venv) "
                   f"(default: {DEFAULT_ORIGINAL_PYTHON})")
    p.add_argument("--workers", type=run.number(int, 1), default=None, metavar="W",
                   help="processes stepping the original envs (default: the CPU count, at most one per episode)")
    p.add_argument("--out", default=None, metavar="FILE.json",
                   help=f"the result file (default: RUN/{RESULT_FILE}; sections of other backends are kept "
                   "while they are of the same checkpoint, episodes and seed)")
    run.add_compile_cache(p)
    return p


def check_original_task(config: cfg.Config) -> None:
    """Raises ``ConfigError`` unless the run's env is the original's task: only physics options overridden, and
    ``goal_box`` (whose regions the original's goals are restricted to, by rejection over reset seeds)."""
    changed = sorted(k for k in config.env_kwargs if k not in PHYSICS_FIELDS and k != "goal_box")
    if changed:
        setting = ", ".join(f"env.{k}={config.env_kwargs[k]!r}" for k in changed)
        raise cfg.ConfigError(
            f"the run changes the task ({setting}); the original plays its own task, so only the physics options "
            f"({', '.join(PHYSICS_FIELDS)}) and the training goals' region (goal_box) may differ"
        )


def check_regions(config: cfg.Config, asked: Sequence[str] | None) -> tuple[str, ...]:
    """The goal regions to play: those ``asked`` (``--region``; None: both) of a run with a ``goal_box``, ``()``
    for a run without one.

    Raises:
      ConfigError: regions asked of a run without a ``goal_box``.
    """
    if config.env_kwargs.get("goal_box") is None:
        if asked is not None:
            raise cfg.ConfigError(
                f"--region {' '.join(asked)}: the run has no env.goal_box, so its goals come from the whole goal range "
                "and it has no training or held-out region; drop --region"
            )
        return ()
    return tuple(r for r in REGIONS if asked is None or r in asked)


def prepare(args: Any) -> Plan:
    """Checks every input of the command line; compiles nothing.

    Raises:
      ValueError: (``ConfigError`` and the stages' own config errors) the first bad input.
    """
    folder = Path(args.run)
    config = runfolder.read_config(folder, "evaluate plays")
    backends = tuple(b for b in BACKENDS if b in args.backend)
    regions = check_regions(config, args.region)
    if "gymnasium" in backends:
        check_original_task(config)
        if not Path(args.original_python).is_file():
            raise cfg.ConfigError(
                f"--original-python {args.original_python} does not exist: make reference-venv builds the side "
                "environment with gymnasium-robotics 1.4.2"
            )
    source = policy.choose(folder, args.epoch)
    out = Path(args.out) if args.out else folder / RESULT_FILE
    if out.suffix.lower() != ".json":
        raise cfg.ConfigError(f"--out {out}: the result is written as JSON; name a .json file")
    run.check_writable(out.parent)
    # the env is sized for every run's episodes in one call (MJX-Warp's contact pool)
    sized = dataclasses.replace(config, eval_episodes=max(config.eval_episodes, args.episodes))
    trainer = train.make_train(sized)
    if source.policy is not None:
        policy.check_matches(source.policy, trainer, folder / policy.FILE)
    envs_total = config.num_runs * args.episodes
    workers = min(args.workers or os.cpu_count() or 1, envs_total)
    return Plan(
        config=config,
        trainer=trainer,
        folder=folder,
        epoch=source.epoch,
        backends=backends,
        episodes=args.episodes,
        seed=args.seed,
        original_python=Path(args.original_python),
        workers=workers,
        out=out,
        regions=regions,
        source=source,
    )


def play_mjx(
    trainer: train.Trainer, agents: ddpg.AgentState, episodes: int, seed: int, heldout: bool | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Every run's deterministic episodes in its MJX env, one jitted rollout.

    Every run plays the same episodes (``PRNGKey(seed)``'s resets). ``heldout`` (an env with a ``goal_box``
    only): draw the goals from the held-out region (True) or from the box (False); None: as the env draws them.

    Returns:
      ``([runs, episodes]`` successes, ``[episodes, goal]`` the episodes' goals).

    Raises:
      ValueError: the physics dropped contacts, or ``heldout`` is asked of an env without a ``goal_box``.
    """
    env = trainer.env
    marks = None if heldout is None else jnp.full((episodes,), bool(heldout))
    if heldout is not None and not env.has_heldout_goals:
        raise ValueError("held-out goals need a goal_box (the training region); the run has none")

    def one(agent: ddpg.AgentState, rng: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        played, metrics, _ = trainer.rollout(agent, rng, episodes, explore=False, heldout=marks)
        success = env.is_success(played.ag[:, -1], played.goal[:, -1])
        return success, played.goal[:, 0], metrics.get("overflow", jnp.zeros(()))

    rng = jax.random.PRNGKey(seed)
    success, goals, overflow = jax.device_get(jax.jit(jax.vmap(one, in_axes=(0, None)))(agents, rng))
    if np.max(overflow) > 0:
        raise ValueError("the physics dropped contacts in the MJX episodes; pass fewer --episodes")
    return np.asarray(success), np.asarray(goals[0])


def goal_centre(env: Any) -> np.ndarray:
    """``[2]`` the xy of the centre of a Fetch env's goal range, the frame of ``goal_box``: the initial grip xy,
    plus ``target_offset`` on the object tasks (as ``FetchEnv.sample_goal`` adds it)."""
    centre = np.asarray(env.fm.initial_grip[:2], np.float64)
    if env.config.has_object:
        centre = centre + np.asarray(env.config.target_offset[:2], np.float64)
    return centre


def check_goals(where: str, goals: np.ndarray, centre: np.ndarray, box: Sequence[float], region: str) -> None:
    """Raises ``ValueError`` unless every goal ``[n, >= 2]``'s xy offset from ``centre`` lies in ``region``."""
    outside = ~gym_worker.in_region(np.asarray(goals, np.float64)[:, :2] - centre, box, region)
    if outside.any():
        raise ValueError(
            f"{where}: {int(outside.sum())} of {len(goals)} goals lie outside the {region} region of goal_box "
            f"{list(box)} (e.g. offset {np.round(goals[np.argmax(outside), :2] - centre, 4).tolist()})"
        )


def _worker_error(process: subprocess.Popen, log: Any) -> RuntimeError:
    """The error of a worker that stopped answering, with its stderr's tail (it is given 10 s to exit first)."""
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
    log.seek(0)
    tail = log.read().decode(errors="replace").strip().splitlines()[-15:]
    return RuntimeError(
        f"a gymnasium worker ({WORKER.name}) stopped with status {process.returncode}:\n" + "\n".join(tail)
    )


def play_original(
    python: Path,
    env_id: str,
    seeds: np.ndarray,
    policy: Policy,
    workers: int,
    steps: int,
    progress: bool = True,
    goals: GoalRegion | None = None,
) -> OriginalEpisodes:
    """Plays one episode of ``steps`` steps per seed on the original ``env_id``, ``policy`` acting for all at once.

    Args:
      python: the side environment's python (gymnasium-robotics 1.4.2).
      env_id: a gymnasium id, e.g. ``FetchPush-v4``.
      seeds: ``[n]`` reset seeds, one per episode; with ``goals``, the episodes' indices ``i``, each reset with
        the seeds ``gym_worker.region_seed(goals.seed, i, 0)``, ``(..., 1)``, ... until its goal lies in the region.
      policy: actions of the whole batch from its observations and desired goals.
      workers: processes stepping the envs (each a contiguous share of the episodes).
      steps: the episode length; must be the env's ``max_episode_steps``.
      progress: show a progress bar over the steps.
      goals: restrict the goals to a region of a ``goal_box`` (see ``gym_worker``'s goal-region request).

    Raises:
      RuntimeError: a worker failed (its stderr's tail in the message).
      ValueError: the env's episode length is not ``steps``, the workers disagree on the env, or (``goals``) a
        reset goal lies outside the region.
    """
    start = time.perf_counter()
    shares = [s for s in np.array_split(np.asarray(seeds, np.int64), workers) if len(s)]
    logs = [tempfile.TemporaryFile() for _ in shares]
    procs = [
        subprocess.Popen([str(python), "-P", str(WORKER), env_id], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         stderr=log)
        for log in logs
    ]

    def read(proc: subprocess.Popen, log: Any) -> np.ndarray:
        try:
            reply = gym_worker.receive(proc.stdout)
        except EOFError:
            reply = None
        if reply is None:
            raise _worker_error(proc, log)
        return reply

    def post(messages: Sequence[np.ndarray]) -> None:
        for proc, log, message in zip(procs, logs, messages):
            try:
                gym_worker.send(proc.stdin, message)
            except BrokenPipeError:
                raise _worker_error(proc, log) from None

    def collect() -> list[np.ndarray]:
        return [read(proc, log) for proc, log in zip(procs, logs)]

    try:
        if goals is None:
            post(shares)
        else:
            post([gym_worker.region_request(goals.seed, share, goals.box, goals.region) for share in shares])
        headers = [json.loads(reply.tobytes()) for reply in collect()]
        header = headers[0]
        if any(h != header for h in headers):
            raise ValueError(f"the gymnasium workers disagree on {env_id}: {headers}")
        if header["max_episode_steps"] != steps:
            raise ValueError(
                f"{env_id} ends its episodes after {header['max_episode_steps']} steps; the run's env after {steps}"
            )
        sizes = header["sizes"]
        cut = np.cumsum([sizes["observation"], sizes["achieved_goal"], sizes["desired_goal"]])
        bounds = np.cumsum([0] + [len(s) for s in shares])
        accepted = np.stack([np.asarray(seeds, np.int64), np.ones(len(seeds), np.int64)], axis=1)
        if goals is not None:
            accepted = np.concatenate(collect())
        path = [np.concatenate(collect())]
        if goals is not None:
            check_goals(f"{env_id}'s reset goals", path[0][:, cut[1] : cut[2]], np.asarray(header["goal_centre"]),
                        goals.box, goals.region)
        bar = tqdm(range(steps), desc=f"{env_id} steps", unit="step", disable=not progress, dynamic_ncols=True)
        for _ in bar:
            rows = path[-1]
            actions = np.asarray(policy(rows[:, : cut[0]], rows[:, cut[1] : cut[2]]), np.float64)
            post([actions[a:b] for a, b in zip(bounds[:-1], bounds[1:])])
            path.append(np.concatenate(collect()))
        for proc in procs:
            proc.stdin.close()
        for proc, log in zip(procs, logs):
            if proc.wait() != 0:
                raise _worker_error(proc, log)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for log in logs:
            log.close()
    return OriginalEpisodes(header=header, success=path[-1][:, -1].copy(), path=np.stack(path),
                            seconds=time.perf_counter() - start, reset_seeds=accepted[:, 0], resets=accepted[:, 1])


def agent_policy(agent: ddpg.Agent, agents: ddpg.AgentState, runs: int) -> Policy:
    """The deterministic actions of every run's agent for a batch laid out ``[runs * episodes, ...]`` (run-major)."""

    def act(obs: jax.Array, goal: jax.Array) -> jax.Array:
        key = jax.random.PRNGKey(0)  # no exploration: the key is not drawn from

        def one(state: ddpg.AgentState, o: jax.Array, g: jax.Array) -> jax.Array:
            return agent.act(state, o, g, key, False)

        return jax.vmap(one)(agents, obs.reshape(runs, -1, obs.shape[-1]), goal.reshape(runs, -1, goal.shape[-1]))

    jitted = jax.jit(act)

    def policy(obs: np.ndarray, goal: np.ndarray) -> np.ndarray:
        actions = jitted(jnp.asarray(obs, jnp.float32), jnp.asarray(goal, jnp.float32))
        return np.asarray(actions).reshape(obs.shape[0], -1)

    return policy


def _section(success: np.ndarray, seconds: float, **extra: Any) -> dict[str, Any]:
    per_run = np.asarray(success, np.float64).mean(axis=1)
    return {"success": [float(s) for s in per_run], "mean": float(per_run.mean()), "seconds": round(seconds, 2),
            **extra}


def _merge(out: Path, result: dict[str, Any]) -> dict[str, Any]:
    """``result`` with the earlier file's sections of the backends (of a ``goal_box`` run: the regions' backends)
    not played now, where they are of the same checkpoint, episodes, seed and goal box (otherwise they are stale
    and dropped)."""
    if not out.is_file():
        return result
    try:
        earlier = json.loads(out.read_text())
    except json.JSONDecodeError:
        return result
    same = all(earlier.get(k) == result.get(k) for k in ("env", "epoch", "episodes", "seed", "runs", "goal_box"))
    if not same:
        return result
    if "regions" in result:
        for region in REGIONS:
            kept = earlier.get("regions", {}).get(region, {})
            mine = result["regions"].setdefault(region, {})
            for backend in BACKENDS:
                if backend in kept and backend not in mine:
                    mine[backend] = kept[backend]
            if not mine:
                del result["regions"][region]
        result["regions"] = {r: result["regions"][r] for r in REGIONS if r in result["regions"]}
    else:
        for backend in BACKENDS:
            if backend in earlier and backend not in result:
                result[backend] = earlier[backend]
    return result


def sections(result: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """``(region, {backend: section})`` of a result: one per played region of a ``goal_box`` run, or one
    ``("", result)`` for a run trained on the whole goal range."""
    if "regions" in result:
        return [(r, result["regions"][r]) for r in REGIONS if r in result["regions"]]
    return [("", result)]


def compare(result: dict[str, Any]) -> list[str]:
    """The printed table: per run, success on each backend (per goal region of a ``goal_box`` run), and the
    original's loss where both were played."""
    groups = sections(result)
    head = f"{'run':<28}"
    for region, played in groups:
        width = 12 if not region else max(12, len(region) + 12)
        head += "".join(f"{(region + ' ' if region else '') + b:>{width}}" for b in BACKENDS if b in played)
        head += "    change" if all(b in played for b in BACKENDS) else ""
    lines = [head]
    for i, label in enumerate(result["runs"]):
        line = f"{label:<28}"
        for region, played in groups:
            width = 12 if not region else max(12, len(region) + 12)
            line += "".join(f"{played[b]['success'][i]:>{width}.3f}" for b in BACKENDS if b in played)
            if all(b in played for b in BACKENDS):
                mjx, original = played["mjx"]["success"][i], played["gymnasium"]["success"][i]
                line += f"  {original - mjx:+8.3f}" + ("  loses > 1/5" if original < (1 - LOSS_FLAG) * mjx else "")
        lines.append(line)
    return lines


def execute(plan: Plan) -> dict[str, Any]:
    """Plays the plan's backends and writes the result file; returns what it wrote."""
    config, trainer = plan.config, plan.trainer
    agents = policy.restore(trainer, plan.source or policy.Source(plan.folder, plan.epoch))
    labels = policy.run_labels(config)
    result: dict[str, Any] = {"env": config.env, "epoch": plan.epoch, "episodes": plan.episodes, "seed": plan.seed,
                              "runs": labels}
    box, env = plan.goal_box, trainer.env
    if plan.regions:
        result["goal_box"] = list(box)
        result["regions"] = {}
    acting = agent_policy(trainer.agent, agents, config.num_runs) if "gymnasium" in plan.backends else None
    for region in plan.regions or (None,):
        played_here: dict[str, Any] = {}
        if "mjx" in plan.backends:
            t = time.perf_counter()
            success, goals = play_mjx(trainer, agents, plan.episodes, plan.seed,
                                      heldout=None if region is None else region == "heldout")
            if region is not None:
                check_goals(f"the run's env ({region})", goals, goal_centre(env), box, region)
            played_here["mjx"] = _section(success, time.perf_counter() - t, physics=env.physics)
        if "gymnasium" in plan.backends:
            played_here["gymnasium"] = play_region(plan, acting, region)
        if region is None:
            result.update(played_here)
        else:
            result["regions"][region] = played_here
    result = _merge(plan.out, result)
    plan.out.parent.mkdir(parents=True, exist_ok=True)
    partial = plan.out.with_name(plan.out.name + ".partial")
    partial.write_text(json.dumps(result, indent=2) + "\n")
    partial.replace(plan.out)
    return result


def play_plan_original(plan: Plan, policy: Policy, region: str | None) -> OriginalEpisodes:
    """The plan's episodes on the original, every run's in one batch: episode ``i`` reset with ``--seed + i``
    (``region`` None), or with the first of ``gym_worker.region_seed(--seed, i, 0, 1, ...)`` whose goal lies in
    ``region`` of the run's ``goal_box``. ``success`` is ``[runs * episodes]``, run-major."""
    config = plan.config
    episodes = np.arange(plan.episodes)
    if region is None:
        seeds, goals = np.tile(plan.seed + episodes, config.num_runs), None
    else:
        seeds, goals = np.tile(episodes, config.num_runs), GoalRegion(plan.seed, plan.goal_box, region)
    env_id = f"{config.env}-{ORIGINAL_VERSION}"
    return play_original(plan.original_python, env_id, seeds, policy, plan.workers, plan.trainer.env.episode_length,
                         goals=goals)  # fmt: skip


def play_region(plan: Plan, policy: Policy, region: str | None) -> dict[str, Any]:
    """The ``gymnasium`` section of the plan's runs on the original (``play_plan_original``).

    Raises:
      ValueError: the original's threshold, or its goal-range centre, differs from the run's env's.
    """
    config, env = plan.config, plan.trainer.env
    env_id = f"{config.env}-{ORIGINAL_VERSION}"
    played = play_plan_original(plan, policy, region)
    if abs(played.header["distance_threshold"] - env.config.distance_threshold) > 1e-12:
        raise ValueError(f"{env_id}'s distance_threshold is {played.header['distance_threshold']}, the run's "
                         f"{env.config.distance_threshold}")
    extra: dict[str, Any] = {}
    if region is not None:
        theirs, ours = np.asarray(played.header["goal_centre"]), goal_centre(env)
        if np.max(np.abs(theirs - ours)) > CENTRE_TOLERANCE:
            raise ValueError(
                f"{env_id} centres its goal range at xy {np.round(theirs, 5).tolist()}, the run's env at "
                f"{np.round(ours, 5).tolist()}: goal_box would mean other goals on the two"
            )
        extra = {"goal_centre": [round(float(v), 6) for v in theirs], "env_goal_centre": [round(float(v), 6) for v in ours],
                 "resets_per_episode": round(float(np.mean(played.resets)), 3)}  # fmt: skip
    return _section(played.success.reshape(config.num_runs, plan.episodes), played.seconds, env_id=env_id,
                    versions=played.header["versions"], workers=plan.workers, **extra)


def main(argv: Sequence[str] | None = None) -> int:
    """Evaluates the run; returns the exit status (2 for bad input, before anything is compiled)."""
    checked = run.check_inputs(PROG, build_parser(), prepare, argv)
    if checked is None:
        return 2
    args, plan = checked
    run.use_compile_cache(args.compile_cache)
    regions = f" in each goal region ({', '.join(plan.regions)})" if plan.regions else ""
    source = plan.source.what if plan.source is not None else "checkpoint"
    print(f"{PROG}: {args.run}: {plan.config.env} epoch {plan.epoch} (its {source}), {plan.config.num_runs} run(s) x "
          f"{plan.episodes} episodes{regions} on {', '.join(plan.backends)}", file=sys.stderr)
    try:
        result = execute(plan)
    except (ValueError, RuntimeError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    print("\n".join(compare(result)))
    print(f"{PROG}: wrote {plan.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
