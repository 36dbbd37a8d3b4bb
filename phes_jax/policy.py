"""A run's trained policy in one small file: what the deterministic actor needs to act, without the train state.

    python -m phes_jax.policy RUN [--epoch E] [--out RUN/policy.msgpack] [--dtype float16|float32]

A checkpoint (``phes_jax.checkpoint``) holds the whole train state: both
networks and their targets, the optimizers, the replay buffers (hundreds of
MB). Acting deterministically needs only the actor's parameters and the
running statistics of observations and goals (``ddpg.Agent.act`` with
``explore=False``). The policy file, ``policy.msgpack`` (msgpack, written by
``flax.serialization``), holds those for every run of a run folder (each seed,
each sweep point: a leading runs axis, as in the train state) and what rebuilds
the actor without the env:

* ``format``: ``FORMAT``;
* ``spec``: JSON text of ``Spec``: the task, the epoch, the runs' labels, the
  ``NetworkConfig``, the sizes, the observation's tokens, the ``DDPGConfig``
  (its input clipping and normalisation constants) and the parameters' dtype;
* ``actor``: the actor's parameters, ``[runs, ...]`` per leaf, in ``Spec.dtype``;
* ``obs_norm``, ``goal_norm``: the ``normalizer.NormState`` of each run
  (``count``, ``mean``, ``m2``), float32 as trained.

The parameters are stored as float32 by default (``DTYPE``), exactly as
trained: a run's policy file plays exactly as its checkpoint does. That is
about 562 KB a run for the 140k-parameter actors of FetchPush (E0: 140,036
parameters; E2: 142,532). ``--dtype float16`` halves it (281 KB), and the actor
then computes in float32 on parameters rounded to float16; that is not the
default because it changes how the policies play. Played on the same 1,000
episodes of the original FetchPush-v4 in float32 and in float16
(``experiments.policy_precision``, ``experiments/results/policy_precision_cpu.json``),
four FetchPush policies changed the outcome of 3-13% of the episodes and their
success by -0.003 to +0.013 (E0 of the attention screen: 0.935 against 0.948,
the paired difference's 95% interval [+0.001, +0.025]), where float32 files
reproduce every one of the checkpoints' numbers.

``export`` writes the file from a run folder's checkpoint (the last one by
default), ``read`` reads it back; ``agent_state`` turns a policy into the part
of a ``ddpg.AgentState`` that ``act`` reads, so the trainer's rollout
(``Trainer.rollout``), ``phes_jax.render``, ``phes_jax.evaluate`` and
``experiments.attention_plot`` play it as they play a checkpoint's agent.
``choose`` and ``restore`` pick a run folder's source of agents: its checkpoint
where it holds one of the epoch asked for, else its policy file, and say what
is missing when it holds neither.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from envs.base import Token
from phes_jax import config as cfg
from phes_jax import ddpg, networks, normalizer, run, runfolder, train
from phes_jax.checkpoint import saved_epochs

PROG = "phes_jax.policy"
FILE = "policy.msgpack"
FORMAT = "phes_jax.policy/1"
DTYPES = ("float16", "float32")
DTYPE = "float32"


@dataclasses.dataclass(frozen=True)
class Spec:
    """What a policy file says besides its arrays: enough to rebuild the actor and to check it against a run.

    Attributes:
      env: the task it was trained on.
      epoch: epochs done at the checkpoint it was written from.
      runs: one label per run, in the order of the runs axis (``run_labels``).
      network: the actor's ``NetworkConfig``.
      ddpg: the ``DDPGConfig`` (input clipping and normalisation).
      obs_size, goal_size, action_size: the actor's input and output sizes.
      obs_tokens: the observation's tokens (the attention actor's state tokens).
      dtype: the stored parameters' dtype, one of ``DTYPES``.
    """

    env: str
    epoch: int
    runs: tuple[str, ...]
    network: networks.NetworkConfig
    ddpg: ddpg.DDPGConfig
    obs_size: int
    goal_size: int
    action_size: int
    obs_tokens: tuple[Token, ...]
    dtype: str = DTYPE

    def to_json(self) -> dict[str, Any]:
        """The JSON form stored in the file."""
        return {
            "env": self.env,
            "epoch": self.epoch,
            "runs": list(self.runs),
            "network": dataclasses.asdict(self.network),
            "ddpg": dataclasses.asdict(self.ddpg),
            "obs_size": self.obs_size,
            "goal_size": self.goal_size,
            "action_size": self.action_size,
            "obs_tokens": [[t.name, t.start, t.stop] for t in self.obs_tokens],
            "dtype": self.dtype,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Spec:
        """Inverts ``to_json``."""
        return cls(
            env=data["env"],
            epoch=int(data["epoch"]),
            runs=tuple(data["runs"]),
            network=networks.NetworkConfig(**data["network"]),
            ddpg=ddpg.DDPGConfig(**data["ddpg"]),
            obs_size=int(data["obs_size"]),
            goal_size=int(data["goal_size"]),
            action_size=int(data["action_size"]),
            obs_tokens=tuple(Token(str(n), int(a), int(b)) for n, a, b in data["obs_tokens"]),
            dtype=data["dtype"],
        )


@struct.dataclass
class Policy:
    """The deterministic policies of every run of a run folder (a pytree; leaves ``[runs, ...]``).

    Attributes:
      actor: the actor's parameters, stored in ``spec.dtype``.
      obs_norm: running statistics of the observations.
      goal_norm: running statistics of the goals.
      spec: what rebuilds the actor (static).
    """

    actor: Any
    obs_norm: normalizer.NormState
    goal_norm: normalizer.NormState
    spec: Spec = struct.field(pytree_node=False)

    @property
    def num_runs(self) -> int:
        """Runs on the leading axis."""
        return len(self.spec.runs)


def run_labels(config: cfg.Config) -> list[str]:
    """``"seed 0"``, ... (``"<sweep point> seed 0"`` with a sweep): one label per run, in the runs axis' order."""
    return [f"{label + ' ' if label else ''}seed {s}" for label, _ in cfg.point_hparams(config) for s in range(config.seeds)]


def make_spec(trainer: train.Trainer, epoch: int, dtype: str = DTYPE) -> Spec:
    """The ``Spec`` of the trainer's runs at ``epoch``.

    Raises:
      ValueError: ``dtype`` is not one of ``DTYPES``.
    """
    if dtype not in DTYPES:
        raise ValueError(f"dtype must be one of {DTYPES}, got {dtype!r}")
    nets = trainer.networks
    return Spec(
        env=trainer.config.env,
        epoch=int(epoch),
        runs=tuple(run_labels(trainer.config)),
        network=nets.config,
        ddpg=trainer.agent.config,
        obs_size=nets.obs_size,
        goal_size=nets.goal_size,
        action_size=nets.action_size,
        obs_tokens=tuple(trainer.env.obs_tokens),
        dtype=dtype,
    )


def _host(tree: Any) -> Any:
    return jax.tree.map(np.asarray, jax.device_get(tree))


def from_agents(agents: ddpg.AgentState, spec: Spec) -> Policy:
    """The policy of every run of ``agents`` (leading axis: the runs): their online actors, cast to ``spec.dtype``,
    and their normalisers, as host arrays."""
    dtype = np.dtype(spec.dtype)

    def cast(x: np.ndarray) -> np.ndarray:
        return x.astype(dtype) if np.issubdtype(x.dtype, np.floating) else x

    actor = jax.tree.map(cast, _host(serialization.to_state_dict(agents.online.actor)))
    return Policy(actor=actor, obs_norm=_host(agents.obs_norm), goal_norm=_host(agents.goal_norm), spec=spec)


def agent_state(policy: Policy) -> ddpg.AgentState:
    """The part of a ``ddpg.AgentState`` that ``Agent.act(..., explore=False)`` reads: the online actor (computing
    in float32) and the normalisers; the critic, the targets, the optimizers and the hparams are None.

    Leaves keep the runs axis; ``jax.tree.map(lambda x: x[r], ...)`` picks run ``r``.
    """
    actor = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32 if np.issubdtype(x.dtype, np.floating) else x.dtype),
                         policy.actor)  # fmt: skip
    norms = jax.tree.map(jnp.asarray, (policy.obs_norm, policy.goal_norm))
    return ddpg.AgentState(
        online=ddpg.Params(actor=actor, critic=None),
        target=None,
        actor_opt=None,
        critic_opt=None,
        obs_norm=norms[0],
        goal_norm=norms[1],
        hparams=None,
    )


def make_agent(spec: Spec) -> ddpg.Agent:
    """The ``ddpg.Agent`` whose ``act`` plays a policy of ``spec`` (no env needed): its networks rebuilt from the
    spec with ``networks.make_networks``."""
    sizes = dict(obs_size=spec.obs_size, goal_size=spec.goal_size, action_size=spec.action_size)
    nets = networks.make_networks(spec.network, obs_tokens=spec.obs_tokens, **sizes)
    return ddpg.make_agent(spec.ddpg, nets, **sizes)


def act(policy: Policy, run: int, obs: jax.Array, goal: jax.Array) -> jax.Array:
    """The deterministic actions ``[B, action_size]`` of run ``run`` for raw ``obs [B, obs_size]``, ``goal [B,
    goal_size]``."""
    state = jax.tree.map(lambda x: x[run], agent_state(policy))
    return make_agent(policy.spec).act(state, obs, goal, jax.random.PRNGKey(0), False)


def to_bytes(policy: Policy) -> bytes:
    """The file's content (msgpack)."""
    return serialization.msgpack_serialize(
        {
            "format": FORMAT,
            "spec": json.dumps(policy.spec.to_json()),
            "actor": policy.actor,
            "obs_norm": serialization.to_state_dict(policy.obs_norm),
            "goal_norm": serialization.to_state_dict(policy.goal_norm),
        }
    )


def from_bytes(data: bytes) -> Policy:
    """Inverts ``to_bytes``: the same arrays, dtypes and tree.

    Raises:
      ValueError: not a policy file (of this ``FORMAT``).
    """
    try:
        raw = serialization.msgpack_restore(data)
    except Exception as e:  # msgpack's own errors: the bytes are no msgpack
        raise ValueError(f"it cannot be read as a policy file ({type(e).__name__}: {e})") from e
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        found = raw.get("format") if isinstance(raw, dict) else type(raw).__name__
        raise ValueError(f"it cannot be read as a policy file (its format is {found!r}, not {FORMAT!r})")
    try:
        spec = Spec.from_json(json.loads(raw["spec"]))
        norms = [normalizer.NormState(**{k: raw[n][k] for k in ("count", "mean", "m2")}) for n in ("obs_norm", "goal_norm")]
        actor = raw["actor"]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"it cannot be read as a policy file ({type(e).__name__}: {e})") from e
    return Policy(actor=actor, obs_norm=norms[0], goal_norm=norms[1], spec=spec)


def write(policy: Policy, path: Path) -> Path:
    """Writes ``policy`` to ``path`` (through a temporary file beside it, so a reader never sees half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_bytes(to_bytes(policy))
    partial.replace(path)
    return path


def read(path: Path) -> Policy:
    """Reads a policy file.

    Raises:
      ConfigError: no such file, or not a policy file.
    """
    path = Path(path)
    if not path.is_file():
        raise cfg.ConfigError(f"no policy file {path}")
    try:
        return from_bytes(path.read_bytes())
    except ValueError as e:
        raise cfg.ConfigError(f"{path}: {e}") from None


def export(folder: Path, epoch: int | None = None, out: Path | None = None, dtype: str = DTYPE) -> Path:
    """Writes the policy file of a run folder from its checkpoint.

    Args:
      folder: a ``phes_jax.run`` run folder with checkpoints (any task).
      epoch: the checkpoint (epochs done); None: the last one.
      out: the file to write (default: ``folder/FILE``).
      dtype: the stored parameters' dtype (``DTYPES``).

    Returns:
      The file written.

    Raises:
      ConfigError: no config, no checkpoint (of ``epoch``), or a bad ``dtype``.
    """
    folder = Path(folder)
    config = runfolder.read_config(folder)
    if dtype not in DTYPES:
        raise cfg.ConfigError(f"--dtype {dtype}: choose one of {', '.join(DTYPES)}")
    chosen = runfolder.choose_epoch(folder, epoch)
    trainer = train.make_train(config)
    agents = runfolder.restore_agents(trainer, folder, chosen)
    return write(from_agents(agents, make_spec(trainer, chosen, dtype)), Path(out) if out else folder / FILE)


# ---------------------------------------------------------------- a run folder's source of agents


@dataclasses.dataclass(frozen=True)
class Source:
    """Where a run folder's agents of one epoch come from (``choose``).

    Attributes:
      folder: the run folder.
      epoch: epochs done.
      policy: None: its checkpoint of ``epoch``; else the policy read from its policy file.
    """

    folder: Path
    epoch: int
    policy: Policy | None = None

    @property
    def what(self) -> str:
        """``"checkpoint"`` or ``"policy file"``, for messages."""
        return "checkpoint" if self.policy is None else "policy file"


def choose(folder: Path, epoch: int | None = None) -> Source:
    """The source of a run folder's agents of ``epoch`` (None: the latest): its checkpoint of that epoch where it
    holds one, else its policy file where that is of the epoch.

    Raises:
      ConfigError: the folder holds neither a checkpoint nor a policy file (the message names both), or neither of
        the epoch asked for, or an unreadable policy file.
    """
    folder = Path(folder)
    epochs = saved_epochs(folder / runfolder.CHECKPOINTS)
    if epochs and (epoch is None or epoch in epochs):
        return Source(folder, epochs[-1] if epoch is None else epoch)
    path = folder / FILE
    if not path.is_file():
        if epochs:
            raise cfg.ConfigError(f"--epoch {epoch}: {folder} holds checkpoints of epochs {epochs} only")
        raise cfg.ConfigError(
            f"{folder} holds neither a checkpoint ({runfolder.CHECKPOINTS}/: phes_jax.run saves one every "
            f"checkpoint_every epochs and at the end) nor a policy file ({FILE}: python -m {PROG} writes it from a "
            "checkpoint)"
        )
    policy = read(path)
    if epoch is not None and epoch != policy.spec.epoch:
        held = f"checkpoints of epochs {epochs} and" if epochs else "no checkpoint, only"
        raise cfg.ConfigError(f"--epoch {epoch}: {folder} holds {held} a policy file ({FILE}) of epoch {policy.spec.epoch}")
    return Source(folder, policy.spec.epoch, policy)


def check_matches(policy: Policy, trainer: train.Trainer, where: Path) -> None:
    """Raises ``ConfigError`` unless the policy was written for the trainer's task, network, sizes and runs."""
    ours = make_spec(trainer, policy.spec.epoch, policy.spec.dtype)
    fields = ("env", "runs", "network", "ddpg", "obs_size", "goal_size", "action_size", "obs_tokens")
    differ = [f for f in fields if getattr(policy.spec, f) != getattr(ours, f)]
    if differ:
        raise cfg.ConfigError(
            f"{where} does not match the run's {run.CONFIG_FILE} in {', '.join(differ)} (the file's {differ[0]}: "
            f"{getattr(policy.spec, differ[0])!r}; the run's: {getattr(ours, differ[0])!r})"
        )


def restore(trainer: train.Trainer, source: Source) -> ddpg.AgentState:
    """Every run's agent from ``source`` (leading axis: the runs): of a checkpoint only the agent is read; of a
    policy file the ``agent_state``, checked against the trainer first.

    Raises:
      ConfigError: the policy file was written for another task, network or runs than the trainer's.
    """
    if source.policy is None:
        return runfolder.restore_agents(trainer, source.folder, source.epoch)
    check_matches(source.policy, trainer, source.folder / FILE)
    return agent_state(source.policy)


__all__ = [
    "DTYPE",
    "DTYPES",
    "FILE",
    "FORMAT",
    "Policy",
    "Source",
    "Spec",
    "act",
    "agent_state",
    "check_matches",
    "choose",
    "export",
    "from_agents",
    "from_bytes",
    "make_agent",
    "make_spec",
    "read",
    "restore",
    "run_labels",
    "to_bytes",
    "write",
]


# ---------------------------------------------------------------- the command


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser."""
    p = run.Parser(
        prog=f"python -m {PROG}",
        description="Write a run folder's trained policies (actor parameters and normalisers of every run) from its "
        "checkpoint to one small file.",
        allow_abbrev=False,
    )
    p.add_argument("run", metavar="RUN", help="the run folder (phes_jax.run --out), with checkpoints")
    p.add_argument("--epoch", type=run.number(int, 1), default=None, metavar="E",
                   help="the checkpoint to write, by epochs done (default: the latest)")
    p.add_argument("--out", default=None, metavar="FILE", help=f"the file to write (default: RUN/{FILE})")
    p.add_argument("--dtype", choices=DTYPES, default=DTYPE,
                   help=f"dtype of the stored actor parameters (default: {DTYPE})")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Writes the policy file; returns 0, or 2 (one line on stderr) for bad input."""
    try:
        args = build_parser().parse_args(argv)
        path = export(Path(args.run), args.epoch, Path(args.out) if args.out else None, args.dtype)
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    policy = read(path)
    print(f"{PROG}: wrote {path}: {policy.spec.env} epoch {policy.spec.epoch}, {policy.num_runs} run(s), "
          f"{networks.param_count(policy.actor) // policy.num_runs:,} actor parameters a run as {policy.spec.dtype}, "
          f"{path.stat().st_size:,} bytes")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())

