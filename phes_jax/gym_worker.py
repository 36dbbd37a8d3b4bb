"""Steps original gymnasium-robotics Fetch envs for ``phes_jax.evaluate --backend gymnasium``.

Runs as a script in the side environment of ``make reference-venv`` (mujoco
3.11.0, gymnasium 1.4.0, gymnasium-robotics 1.4.2), which has neither JAX nor
this project installed: at the top level it imports only the standard library
and numpy, and gymnasium inside :func:`serve`. ``phes_jax.evaluate`` imports the
framing functions (:func:`send`, :func:`receive`) from here, so both ends of the
pipe read and write the same messages.

    PYTHON phes_jax/gym_worker.py ENV_ID

Protocol, over stdin / stdout, every message one framed array (:func:`send`):

1. in: either the reset seeds, int64 ``[n]`` (the worker makes ``n`` envs of
   ``ENV_ID`` and resets env ``j`` with ``seed=seeds[j]``), or a goal-region
   request, a JSON object as uint8 (:func:`region_request`): ``{"seed": S,
   "episodes": [i_0, ..., i_{n-1}], "goal_box": [x_min, x_max, y_min, y_max],
   "region": "train" | "heldout"}``. Env ``j`` then resets with the seeds
   ``region_seed(S, i_j, 0)``, ``region_seed(S, i_j, 1)``, ... until the
   original's own sampled goal lies in the region (:func:`in_region`): its xy
   offset from the centre of the goal range (the initial gripper xy, plus
   ``target_offset`` on the object tasks, as the original's ``_sample_goal``
   adds it) inside the box (``train``) or outside it (``heldout``). The
   original's sampler is kept: the accepted goals are uniform on the region,
   and the object's start, drawn apart from the goal, keeps its distribution;
2. out: a JSON header as uint8 (versions, ``max_episode_steps``,
   ``distance_threshold``, the sizes of ``observation`` / ``achieved_goal`` /
   ``desired_goal``, and ``goal_centre``, the xy the goal offsets are measured
   from);
3. out, after a goal-region request only: int64 ``[n, 2]``, each env's accepted
   reset seed and the number of resets it took;
4. out: the reset observations, float64 ``[n, obs + goal + goal + 1]``:
   ``observation | achieved_goal | desired_goal | is_success`` (0 after a reset);
5. then for every message in, actions float64 ``[n, action]``: each env steps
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
REGIONS = ("train", "heldout")  # the goal box (the training region), the rest of the goal range
MAX_RESETS = 10_000  # resets an env may take to find a goal in the region asked


def region_seed(seed: int, episode: int, attempt: int) -> int:
    """The reset seed of try ``attempt`` (0, 1, ...) of episode ``episode`` in a goal-region request of ``seed``.

    A 32-bit word of numpy's ``SeedSequence([seed, episode, attempt])``: a fixed function of the three, and the
    tries of different episodes do not share seeds (but by a 32-bit collision).
    """
    return int(np.random.SeedSequence([int(seed), int(episode), int(attempt)]).generate_state(1, np.uint32)[0])


def in_region(offset: np.ndarray, box: "list[float] | tuple[float, ...]", region: str) -> np.ndarray:
    """Whether goal xy offsets ``[..., 2]`` (from the goal range's centre) lie in ``region`` of ``box``.

    ``train``: inside ``[x_min, x_max] x [y_min, y_max]``; ``heldout``: outside it (the original samples
    inside the goal range only, so outside the box is the rest of the range).

    Raises:
      ValueError: an unknown region, or a box that is not four numbers.
    """
    if region not in REGIONS:
        raise ValueError(f"unknown goal region {region!r}; one of {REGIONS}")
    x0, x1, y0, y1 = (float(v) for v in box)
    offset = np.asarray(offset, np.float64)
    inside = (offset[..., 0] >= x0) & (offset[..., 0] <= x1) & (offset[..., 1] >= y0) & (offset[..., 1] <= y1)
    return inside if region == "train" else ~inside


def region_request(seed: int, episodes: np.ndarray, box: "list[float] | tuple[float, ...]", region: str) -> np.ndarray:
    """The first message of a goal-region request (see the module docstring), as :func:`send` takes it."""
    if region not in REGIONS:
        raise ValueError(f"unknown goal region {region!r}; one of {REGIONS}")
    request = {"seed": int(seed), "episodes": [int(i) for i in episodes], "goal_box": [float(v) for v in box],
               "region": region}
    return np.frombuffer(json.dumps(request).encode(), np.uint8)


def goal_centre(base: object) -> np.ndarray:
    """The xy of the centre of an original Fetch env's goal range (``base``: the unwrapped env, after a reset):
    the initial gripper xy, plus ``target_offset`` where ``_sample_goal`` adds it (the object tasks)."""
    centre = np.asarray(base.initial_gripper_xpos[:2], np.float64).copy()
    if base.has_object:
        centre += np.broadcast_to(np.asarray(base.target_offset, np.float64), (3,))[:2]
    return centre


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
    message = receive(inbox)
    if message is None:
        return
    request = json.loads(message.tobytes()) if message.dtype == np.uint8 else None
    seeds = request["episodes"] if request is not None else message
    fleet = [gym.make(env_id) for _ in seeds]
    if request is None:
        first = [env.reset(seed=int(seed))[0] for env, seed in zip(fleet, seeds)]
        accepted = None
    else:
        first, accepted = [], []
        for env, episode in zip(fleet, request["episodes"]):
            for attempt in range(MAX_RESETS):
                seed = region_seed(request["seed"], episode, attempt)
                obs = env.reset(seed=seed)[0]
                offset = obs["desired_goal"][:2] - goal_centre(env.unwrapped)
                if in_region(offset, request["goal_box"], request["region"]):
                    break
            else:
                raise RuntimeError(
                    f"episode {episode}: no goal in the {request['region']} region of {request['goal_box']} after "
                    f"{MAX_RESETS} resets"
                )
            first.append(obs)
            accepted.append((seed, attempt + 1))
    base = fleet[0].unwrapped
    header = {
        "env_id": env_id,
        "versions": {"gymnasium": gym.__version__, "gymnasium_robotics": gymnasium_robotics.__version__,
                     "mujoco": mujoco.__version__},
        "max_episode_steps": fleet[0].spec.max_episode_steps,
        "distance_threshold": float(base.distance_threshold),
        "sizes": {key: int(first[0][key].shape[0]) for key in ("observation", "achieved_goal", "desired_goal")},
        "goal_centre": [float(v) for v in goal_centre(base)],
    }
    send(outbox, np.frombuffer(json.dumps(header).encode(), np.uint8))
    if accepted is not None:
        send(outbox, np.asarray(accepted, np.int64).reshape(len(fleet), 2))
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
