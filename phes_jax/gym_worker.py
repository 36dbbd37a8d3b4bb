"""Steps original gymnasium-robotics Fetch envs for ``phes_jax.evaluate --backend gymnasium``.

Runs as a script in the side environment of ``make reference-venv`` (mujoco
3.11.0, gymnasium 1.4.0, gymnasium-robotics 1.4.2), which has neither JAX nor
this project installed: at the top level it imports only the standard library
and numpy, and gymnasium inside :func:`serve`. ``phes_jax.evaluate`` imports the
framing functions (:func:`send`, :func:`receive`) from here, so both ends of the
pipe read and write the same messages.

    PYTHON phes_jax/gym_worker.py ENV_ID

Protocol, over stdin / stdout, every message one framed array (:func:`send`):

1. in: the reset seeds, int64 ``[n]``; the worker makes ``n`` envs of ``ENV_ID``
   and resets env ``j`` with ``seed=seeds[j]``;
2. out: a JSON header as uint8 (versions, ``max_episode_steps``,
   ``distance_threshold``, the sizes of ``observation`` / ``achieved_goal`` /
   ``desired_goal``);
3. out: the reset observations, float64 ``[n, obs + goal + goal + 1]``:
   ``observation | achieved_goal | desired_goal | is_success`` (0 after a reset);
4. then for every message in, actions float64 ``[n, action]``: each env steps
   once and the same ``[n, ...]`` layout comes out, ``is_success`` from the
   step's ``info``. The worker exits when its stdin closes.

Anything the libraries print goes to stderr; stdout carries only the messages.
"""

from __future__ import annotations

import io
import json
import os
import struct
import sys
from typing import BinaryIO

import numpy as np

_LENGTH = struct.Struct("<Q")


def send(stream: BinaryIO, array: np.ndarray) -> None:
    """Writes ``array`` as one message (an 8-byte length, then the array in ``.npy`` format) and flushes."""
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(array), allow_pickle=False)
    payload = buffer.getvalue()
    stream.write(_LENGTH.pack(len(payload)) + payload)
    stream.flush()


def receive(stream: BinaryIO) -> np.ndarray | None:
    """Reads one message written by :func:`send`; None where the stream ends before one starts.

    Raises:
      EOFError: the stream ended inside a message.
    """
    head = stream.read(_LENGTH.size)
    if not head:
        return None
    if len(head) < _LENGTH.size:
        raise EOFError("the stream ended inside a message's length")
    (length,) = _LENGTH.unpack(head)
    payload = stream.read(length)
    if len(payload) < length:
        raise EOFError(f"the stream ended {length - len(payload)} bytes short of a message")
    return np.load(io.BytesIO(payload), allow_pickle=False)


def _row(obs: dict, success: float) -> np.ndarray:
    return np.concatenate([obs["observation"], obs["achieved_goal"], obs["desired_goal"], [success]])


def serve(env_id: str, inbox: BinaryIO, outbox: BinaryIO) -> None:
    """Answers the protocol of the module docstring for envs of ``env_id`` until ``inbox`` ends."""
    import gymnasium as gym
    import gymnasium_robotics
    import mujoco

    gym.register_envs(gymnasium_robotics)
    seeds = receive(inbox)
    if seeds is None:
        return
    fleet = [gym.make(env_id) for _ in seeds]
    first = [env.reset(seed=int(seed))[0] for env, seed in zip(fleet, seeds)]
    base = fleet[0].unwrapped
    header = {
        "env_id": env_id,
        "versions": {"gymnasium": gym.__version__, "gymnasium_robotics": gymnasium_robotics.__version__,
                     "mujoco": mujoco.__version__},
        "max_episode_steps": fleet[0].spec.max_episode_steps,
        "distance_threshold": float(base.distance_threshold),
        "sizes": {key: int(first[0][key].shape[0]) for key in ("observation", "achieved_goal", "desired_goal")},
    }
    send(outbox, np.frombuffer(json.dumps(header).encode(), np.uint8))
    send(outbox, np.stack([_row(obs, 0.0) for obs in first]))
    while (actions := receive(inbox)) is not None:
        rows = []
        for env, action in zip(fleet, actions):
            obs, _, _, _, info = env.step(action)
            rows.append(_row(obs, float(info["is_success"])))
        send(outbox, np.stack(rows))


def main() -> None:
    """Serves ``sys.argv[1]`` on stdin / stdout, with the libraries' own prints moved to stderr."""
    outbox = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    serve(sys.argv[1], sys.stdin.buffer, outbox)


if __name__ == "__main__":
    main()
