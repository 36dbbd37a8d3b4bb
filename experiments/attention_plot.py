"""Attention weights of a trained cross-attention actor or critic (E2/E3, or the attention half of a split
``network.kind``): state tokens x goal tokens, per head.

    python -m experiments.attention_plot RUN [--network actor|critic] [--out RUN/attention.json] [--png PATH] \\
        [--episodes 16]

Reads the run folder ``RUN``'s agents: from its last checkpoint
(``phes_jax.checkpoint``), or, in a folder without checkpoints, from its policy
file (``phes_jax.policy``). With a checkpoint the inputs are each seed's
``--episodes`` most recently stored episodes from its replay (observations and
the goals they were played for, as the actor saw them in the last cycle); a
policy file holds no replay, so the inputs are then ``--episodes``
deterministic episodes of each seed's policy played in the run's env
(``Trainer.rollout`` from ``PRNGKey(0)``), with their goals. Each seed's
inputs are normalised with that seed's running statistics and the network runs
on them: ``--network`` (default: the actor if it has attention, else the
critic; a half without attention is an error), the critic with the online
actor's deterministic action (it needs a checkpoint: a policy file holds only
the actor). The weights of every cross-attention block, averaged over those
observations, are written per seed to a small JSON file (the one the ablation
report draws; no checkpoint is needed after this; ``inputs`` says where they
came from) and drawn, averaged over the seeds, as one heat map per block and
head.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from phes_jax import ddpg, networks, policy, run, runfolder, train  # noqa: E402
from phes_jax.checkpoint import Checkpoints  # noqa: E402

PROG = "experiments.attention_plot"
FILE = "attention.json"


def restore(folder: Path, network: str | None = None) -> tuple[train.Trainer, policy.Source, str]:
    """The trainer of the run in ``folder``, the source of its agents (its last checkpoint, else its policy file)
    and the half whose attention is read: ``network`` (``"actor"`` or ``"critic"``), or for None the actor if it
    has attention, else the critic.

    Raises:
      ValueError: no run config, a network without attention or ``network`` a half without it, a sweep, neither
        a checkpoint nor a policy file, or the critic asked of a folder with only a policy file.
    """
    folder = Path(folder)
    if not (folder / run.CONFIG_FILE).is_file():
        raise ValueError(f"{folder} holds no run ({run.CONFIG_FILE} is missing)")
    config = runfolder.read_config(folder)
    network = choose_network(config.network, network, folder)
    if config.sweep:
        raise ValueError(f"{folder} is a sweep; attention is read from runs of one grid point (its seeds)")
    source = policy.choose(folder)
    if source.policy is not None and network != "actor":
        raise ValueError(
            f"{folder} holds a policy file ({policy.FILE}) and no checkpoint: the file holds only the actor, so "
            f"the {network}'s attention needs the run's checkpoints"
        )
    trainer = train.make_train(config)
    if source.policy is not None:
        policy.check_matches(source.policy, trainer, folder / policy.FILE)
    return trainer, source, network


def choose_network(config: networks.NetworkConfig, network: str | None, folder: Path) -> str:
    """The half (``"actor"`` or ``"critic"``) whose attention is read from the run in ``folder``: ``network``, or
    for None the actor if it has attention, else the critic.

    Raises:
      ValueError: ``config`` has no attention, or ``network`` names a half without it.
    """
    halves = config.attention_halves()
    if not halves:
        raise ValueError(f"{folder} trained network.kind={config.kind!r}, which has no attention")
    if network is None:
        return halves[0]
    if network not in halves:
        raise ValueError(
            f"{folder} trained network.kind={config.kind!r}, whose {network} has no attention; pass --network "
            f"{' or '.join(halves)}"
        )
    return network


def load_inputs(
    trainer: train.Trainer, source: policy.Source, episodes: int
) -> tuple[ddpg.AgentState, list[tuple[jax.Array, jax.Array]], str]:
    """Every seed's agent and the raw inputs its attention is averaged over, and a sentence saying what they are.

    From a checkpoint: the agents and each seed's ``episodes`` most recently stored episodes (``recent_inputs``);
    from a policy file: its agents and ``episodes`` deterministic episodes of each seed's policy (``played_inputs``).

    Returns:
      ``(agents, [(obs [n, obs_size], goal [n, goal_size]) per seed], about)``.
    """
    if source.policy is not None:
        agents = policy.restore(trainer, source)
        about = (f"{episodes} deterministic episodes of each seed's policy in the run's env (PRNGKey(0)), with their "
                 "goals (the run folder holds a policy file, no replay)")  # fmt: skip
        return agents, played_inputs(trainer, agents, episodes), about
    abstract = train.abstract_state(trainer)
    checkpoints = Checkpoints(source.folder / runfolder.CHECKPOINTS)
    try:
        fields = checkpoints.restore_fields(
            source.epoch, {"agent": abstract.agent, "buffer": abstract.buffer}, jax.devices()[0]
        )
    finally:
        checkpoints.close()
    inputs = [
        recent_inputs(jax.tree.map(lambda x: x[r], fields["buffer"].storage), episodes)
        for r in range(trainer.config.num_runs)
    ]
    about = f"the {episodes} most recently stored episodes of each seed's replay, with their original goals"
    return fields["agent"], inputs, about


def played_inputs(trainer: train.Trainer, agents: ddpg.AgentState, episodes: int) -> list[tuple[jax.Array, jax.Array]]:
    """Observations (before each action) and goals of ``episodes`` deterministic episodes of each run's agent,
    ``[(obs [episodes * T, obs_size], goal [episodes * T, goal_size]) per run]``."""
    play = jax.jit(lambda agent, rng: trainer.rollout(agent, rng, episodes, explore=False)[0])
    out = []
    for r in range(trainer.config.num_runs):
        played = play(jax.tree.map(lambda x: x[r], agents), jax.random.PRNGKey(0))
        obs, goal = played.obs[:, :-1], played.goal
        out.append((obs.reshape(-1, obs.shape[-1]), goal.reshape(-1, goal.shape[-1])))
    return out


def recent_inputs(storage: Any, episodes: int) -> tuple[jax.Array, jax.Array]:
    """Observations and goals of the ``episodes`` most recently stored episodes of one run's storage.

    Returns:
      ``(obs [episodes * T, obs_size], goal [episodes * T, goal_size])``.

    Raises:
      ValueError: the storage holds fewer episodes.
    """
    held = int(storage.size)
    if held < episodes:
        raise ValueError(f"the replay holds {held} episodes, fewer than the {episodes} asked for")
    capacity = storage.obs.shape[0]
    slots = (int(storage.ptr) - 1 - jnp.arange(episodes)) % capacity
    obs = storage.obs[slots, :-1]
    goal = storage.goal[slots]
    return obs.reshape(-1, obs.shape[-1]), goal.reshape(-1, goal.shape[-1])


def attention_record(
    trainer: train.Trainer,
    agents: ddpg.AgentState,
    inputs: list[tuple[jax.Array, jax.Array]],
    epoch: int,
    about: str,
    network: str = "actor",
) -> dict[str, Any]:
    """The attention weights of every seed's ``network`` (``"actor"`` or ``"critic"``), averaged over its inputs
    (``load_inputs``); the critic's action is the online actor's deterministic action.

    Returns:
      A JSON-able dict: ``weights`` ``[seeds][blocks][heads][state tokens][goal tokens]``
      (each row sums to 1 over the goal tokens), the half (``network``), the token names and where the inputs
      came from.

    Raises:
      ValueError: ``network`` has no attention.
    """
    config = trainer.config
    nets = trainer.networks
    weights = []
    for r, (obs, goal) in enumerate(inputs):
        agent = jax.tree.map(lambda x: x[r], agents)
        normalized = trainer.agent.normalize(agent, obs, goal)
        if network == "critic":
            normalized = (*normalized, nets.actor.apply(agent.online.actor, *normalized))
        w = networks.attention_weights(getattr(nets, network), getattr(agent.online, network), *normalized)
        weights.append(np.asarray(jnp.mean(w, axis=1), np.float64).round(6).tolist())
    if network == "critic":
        about += "; the critic's action: the online actor's deterministic action"
    return {
        "env": config.env,
        "epoch": epoch,
        "seeds": config.num_runs,
        "observations_per_seed": int(inputs[0][0].shape[0]),
        "inputs": about,
        "network": network,
        "state_tokens": [t.name for t in trainer.env.obs_tokens],
        "goal_tokens": networks.goal_token_names(config.network, trainer.env.goal_size),
        "weights": weights,
    }


def plot_attention(record: dict[str, Any], path: Path, title: str) -> Path:
    """Draws the seed-mean weights of ``record``: one heat map (state x goal tokens) per block and head.

    A record without ``network`` (written before the key existed, when only the actor's attention was read) is
    the actor's.
    """
    w = np.asarray(record["weights"], np.float64).mean(axis=0)  # [blocks, heads, S, G]
    blocks, heads, s, g = w.shape
    fig, axes = plt.subplots(
        blocks,
        heads,
        figsize=(1.6 + 1.0 * g * heads, 1.2 + 0.32 * s * blocks),
        dpi=120,
        squeeze=False,
        layout="constrained",
    )
    for b in range(blocks):
        for h in range(heads):
            ax = axes[b, h]
            image = ax.imshow(w[b, h], vmin=0.0, vmax=1.0, cmap="viridis", aspect="auto")
            for i in range(s):
                for j in range(g):
                    ax.text(j, i, f"{w[b, h, i, j]:.2f}", ha="center", va="center", fontsize=6, color="w")
            ax.set_xticks(range(g), record["goal_tokens"], fontsize=7)
            ax.set_yticks(range(s), record["state_tokens"] if h == 0 else [], fontsize=7)
            ax.set_title(f"block {b}, head {h}", fontsize=8)
    fig.colorbar(image, ax=axes, fraction=0.02)
    fig.suptitle(
        f"{title}: {record.get('network', 'actor')} attention at epoch {record['epoch']}\n"
        f"mean over {record['seeds']} seeds x {record['observations_per_seed']} replay observations",
        fontsize=8,
    )
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the command; returns 0, or 2 (one line on stderr) for a folder it cannot read."""
    p = argparse.ArgumentParser(prog=f"python -m {PROG}", description=__doc__.split("\n\n")[0])
    p.add_argument("run", metavar="RUN",
                   help=f"run folder of a run with attention (E2/E3, or a split network.kind), with checkpoints or "
                        f"a policy file ({policy.FILE})")
    p.add_argument("--network", choices=networks.HALVES,
                   help="whose attention: the actor's or the critic's (default: the actor if it has attention, "
                        "else the critic; the critic's needs checkpoints)")
    p.add_argument("--out", help=f"the JSON to write (default: RUN/{FILE})")
    p.add_argument("--png", help="the figure to write (default: the JSON's path with .png)")
    p.add_argument("--episodes", type=int, default=16,
                   help="recent replay episodes per seed, or, from a policy file, episodes played per seed (default: 16)")
    args = p.parse_args(argv)
    out = Path(args.out) if args.out else Path(args.run) / FILE
    try:
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        trainer, source, network = restore(Path(args.run), args.network)
        agents, inputs, about = load_inputs(trainer, source, args.episodes)
        record = attention_record(trainer, agents, inputs, source.epoch, about, network)
    except ValueError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1) + "\n")
    png = plot_attention(record, Path(args.png) if args.png else out.with_suffix(".png"), Path(args.run).name)
    print(f"{PROG}: wrote {out} and {png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
