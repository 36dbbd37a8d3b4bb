"""A peer on the same machine: Stable-Baselines3 DDPG + HER or TQC + HER on the original gymnasium-robotics task.

    .venv-peers/bin/python experiments/peers/sb3_her.py --algo ddpg --env FetchPush-v4 --seed 0 \\
        --max-seconds 600 --out experiments/results/peers/sb3_ddpg_FetchPush_seed0_cpu.json

Runs in the peers' side environment (``make peers-venv``: MuJoCo 3.11, gymnasium-robotics 1.4.2, PyTorch CPU,
Stable-Baselines3 and sb3-contrib), not in the project's: it imports neither JAX nor the project. One env, as a
CPU user runs these libraries. The rule is the project's: train, and every ``--eval-every`` env steps play
``--eval-episodes`` deterministic episodes on a second env; the run ends at the first evaluation whose success
rate reaches ``--target`` (or after ``--max-seconds``). Wall clock counts from the start of this process, imports
and evaluations included. The JSON (rewritten after every evaluation, so a run cut short keeps its curve) holds
the settings, every evaluation (env steps, wall clock, success) and whether and when the target was reached.

Settings:
- ``ddpg``: DDPG + HER (future, k = 4), batch 256, actor and critic 3 x 256, one gradient step per env step, and
  OpenAI baselines HER's constants where SB3 has them: gamma 0.98, tau 0.05 (polyak 0.95), Adam 1e-3, Gaussian
  action noise 0.2, a buffer of 1e6, 1,000 env steps before the first update.
- ``tqc``: TQC + HER with rl-baselines3-zoo's settings for the Fetch tasks (hyperparams/her.yml: FetchPush,
  FetchSlide, FetchPickAndPlace: TimeFeatureWrapper, batch 2048 (PickAndPlace 1024), gamma 0.95, tau 0.05,
  Adam 1e-3, 2 critics of 3 x 512, buffer 1e6; FetchReach: batch 256, 1 critic of 2 x 64, 1,000 steps before the
  first update).
"""

from __future__ import annotations

import time

STARTED = time.monotonic()

import argparse  # noqa: E402
import json  # noqa: E402
import os  # noqa: E402
import platform  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import gymnasium_robotics  # noqa: E402
import numpy as np  # noqa: E402
import sb3_contrib  # noqa: E402
import stable_baselines3 as sb3  # noqa: E402
import torch  # noqa: E402
from sb3_contrib.common.wrappers import TimeFeatureWrapper  # noqa: E402
from stable_baselines3.common.noise import NormalActionNoise  # noqa: E402

HER = {"replay_buffer_class": sb3.HerReplayBuffer,
       "replay_buffer_kwargs": {"goal_selection_strategy": "future", "n_sampled_goal": 4}}  # fmt: skip


def settings(algo: str, env_id: str) -> dict:
    """The model's keyword arguments (see the module docstring)."""
    if algo == "ddpg":
        return {**HER, "batch_size": 256, "gamma": 0.98, "tau": 0.05, "learning_rate": 1e-3, "buffer_size": 1_000_000,
                "learning_starts": 1000, "train_freq": 1, "gradient_steps": 1,
                "policy_kwargs": {"net_arch": [256, 256, 256]}}  # fmt: skip
    if env_id.startswith("FetchReach"):
        return {**HER, "batch_size": 256, "gamma": 0.95, "learning_rate": 1e-3, "buffer_size": 1_000_000,
                "ent_coef": "auto", "learning_starts": 1000,
                "policy_kwargs": {"net_arch": [64, 64], "n_critics": 1}}  # fmt: skip
    return {**HER, "batch_size": 1024 if env_id.startswith("FetchPickAndPlace") else 2048, "gamma": 0.95,
            "tau": 0.05, "learning_rate": 1e-3, "buffer_size": 1_000_000,
            "policy_kwargs": {"net_arch": [512, 512, 512], "n_critics": 2}}  # fmt: skip


def make_env(algo: str, env_id: str) -> gym.Env:
    """The original env (TQC: with rl-baselines3-zoo's time feature)."""
    gym.register_envs(gymnasium_robotics)
    env = gym.make(env_id)
    return TimeFeatureWrapper(env) if algo == "tqc" else env


def evaluate(model, env: gym.Env, episodes: int, seed: int) -> float:
    """Success rate of ``episodes`` deterministic episodes (success: the last step's ``is_success``)."""
    wins = 0
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        wins += int(info["is_success"])
    return wins / episodes


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", choices=("ddpg", "tqc"), required=True)
    p.add_argument("--env", default="FetchPush-v4", help="the original env id (default FetchPush-v4)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--target", type=float, default=0.9, help="eval success that ends the run (default 0.9)")
    p.add_argument("--eval-every", type=int, default=2000, help="env steps between evaluations (default 2000)")
    p.add_argument("--eval-episodes", type=int, default=20, help="episodes per evaluation (default 20)")
    p.add_argument("--max-seconds", type=float, default=600.0, help="wall clock after which it stops (default 600)")
    p.add_argument("--threads", type=int, default=os.cpu_count(), help="torch threads (default: the CPU count)")
    p.add_argument("--out", type=Path, required=True, help="the JSON file")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    env, test_env = make_env(args.algo, args.env), make_env(args.algo, args.env)
    kwargs = settings(args.algo, args.env)
    if args.algo == "ddpg":
        n = env.action_space.shape[0]
        model = sb3.DDPG("MultiInputPolicy", env, seed=args.seed, device="cpu", **kwargs,
                         action_noise=NormalActionNoise(np.zeros(n), 0.2 * np.ones(n)))  # fmt: skip
    else:
        model = sb3_contrib.TQC("MultiInputPolicy", env, seed=args.seed, device="cpu", **kwargs)
    record = {
        "benchmark": "peers", "library": f"stable-baselines3 {sb3.__version__}, sb3-contrib {sb3_contrib.__version__}",
        "algo": args.algo, "env": args.env, "seed": args.seed, "target": args.target, "eval_every": args.eval_every,
        "eval_episodes": args.eval_episodes, "max_seconds": args.max_seconds, "threads": args.threads,
        "settings": {k: v for k, v in kwargs.items() if k != "replay_buffer_class"} | {"replay": "HerReplayBuffer"},
        "versions": {"torch": torch.__version__, "gymnasium": gym.__version__,
                     "gymnasium_robotics": gymnasium_robotics.__version__,
                     "mujoco": __import__("mujoco").__version__, "python": platform.python_version()},
        "cpu_count": os.cpu_count(), "load_average_1_5_15_before": os.getloadavg(),
        "evaluations": [], "reached": False, "wall_to_target_s": None,
    }  # fmt: skip
    args.out.parent.mkdir(parents=True, exist_ok=True)
    steps = 0
    while time.monotonic() - STARTED < args.max_seconds:
        model.learn(args.eval_every, reset_num_timesteps=False, progress_bar=False)
        steps += args.eval_every
        success = evaluate(model, test_env, args.eval_episodes, 10_000 * (args.seed + 1))
        wall = time.monotonic() - STARTED
        record["evaluations"].append({"env_steps": steps, "wall_s": wall, "success": success})
        record["load_average_1_5_15_after"] = os.getloadavg()
        print(f"{args.algo} {args.env} seed {args.seed}: {steps} env steps, {wall:.0f} s, success {success:.2f}",
              flush=True)  # fmt: skip
        if success >= args.target:
            record.update(reached=True, wall_to_target_s=wall, env_steps_to_target=steps)
        args.out.write_text(json.dumps(record, indent=1) + "\n")
        if record["reached"]:
            break


if __name__ == "__main__":
    main()
