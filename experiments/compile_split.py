"""How much of the trainer's compile is the evaluation rollout: compile time and HLO size of both.

The epoch program holds two rollouts (training and evaluation), each with its
own copy of the env step; this measures the evaluation's share on the current
backend, at a small size (the program's structure, not its batch, sets the
compile time). Writes ``OUT/compile_split_<impl>_<platform>.json``.

    python -m experiments.compile_split --out experiments/results
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from phes_jax import config as cfg
from phes_jax import train

SMALL = {
    "num_envs": 16,
    "seeds": 1,
    "cycles_per_epoch": 2,
    "updates_per_cycle": 4,
    "batch_size": 64,
    "eval_episodes": 8,
    "replay.capacity": 10000,
}


def measure(fn, *args) -> dict:
    """Lowering and compile seconds of ``jax.jit(fn)`` at ``args``, and the size of its HLO text."""
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    return {"lower_s": t1 - t0, "compile_s": t2 - t1, "hlo_chars": len(lowered.as_text())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--exp", default="E0", help="preset (default E0)")
    p.add_argument("--env", default="FetchPush", help="task (default FetchPush)")
    p.add_argument("--impl", default="auto", choices=("auto", "c", "jax", "warp"), help="physics (env.impl; default auto)")
    p.add_argument("--out", type=Path, required=True, help="folder for the JSON")
    args = p.parse_args()
    data = cfg.set_key(cfg.load_preset(args.exp), "env", args.env)
    for key, value in {**SMALL, "env.impl": args.impl}.items():
        data = cfg.set_key(data, key, value)
    config = cfg.from_dict(data)
    trainer = train.make_train(config)
    hparams = jax.tree.map(jnp.float32, config.hparams)
    state = jax.eval_shape(trainer.init, jax.random.PRNGKey(0), hparams)
    result = {
        "device": jax.devices()[0].device_kind,
        "jax": jax.__version__,
        "exp": args.exp,
        "env": args.env,
        "physics": trainer.env.physics,
        "sizes": SMALL,
        "evaluate": measure(trainer.evaluate, state.agent, jax.random.PRNGKey(0)),
        "epoch": measure(trainer.epoch, state),
    }
    result["evaluate_share"] = {
        k: result["evaluate"][k] / result["epoch"][k] for k in ("compile_s", "hlo_chars")
    }
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"compile_split_{trainer.env.config.impl}_{jax.devices()[0].platform}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
