"""``python -m phes_jax.render``: a video of a trained run's deterministic policy, drawn headless.

    python -m phes_jax.render runs/NAME --out video.mp4 [--episodes 3] [--seed-index 0] [--point 0] \\
        [--epoch E] [--seed 0] [--width 640] [--height 480] [--fps F] [--style meshes] \\
        [--original-python .venv-ref/bin/python] [--frame N] \\
        [--azimuth 132] [--elevation -14] [--distance 2.5] [--lookat 1.3,0.75,0.55]

The run folder's ``config.json`` is read as ``phes_jax.run --resume`` reads it,
and ``train.make_train`` rebuilds its env and agent; of the checkpoint only
the agent is read (not the replay buffers), and of its vmapped runs axis one
run is kept. A folder without checkpoints plays its policy file
(``phes_jax.policy``, ``policy.msgpack``: the actors and normalisers alone)
instead. The episodes are the trainer's evaluation episodes
(``Trainer.rollout`` without exploration), played as one batch in one jitted
``lax.scan``. Each env state is then drawn with MuJoCo, in one of two styles:
``meshes`` (the default) draws the original's own scene, gymnasium-robotics
1.4.2's task MJCF with its meshes, materials and lighting (``envs.fetch.visual``:
read from the side environment of ``--original-python``, with the physics
model's joints), ``primitives`` the ``MjModel`` the env was built from. The
state's ``qpos``, ``mocap_pos`` and ``mocap_quat`` go into the drawn model's
``MjData`` (joint by joint and mocap body by mocap body, by name, checked before
anything is compiled), ``mj_forward`` places every body, and the MJCF's
``target0`` site (the original's red goal sphere) is put at the desired goal.
An episode of ``T`` steps gives ``T + 1`` frames: the reset state, then the
state after each step. An ``--out`` ending in ``.png`` gets one of the video's
frames (``--frame``) instead of the video.

``MUJOCO_GL`` is set to ``egl`` (offscreen, no display needed) before MuJoCo is
imported unless it is set already (``osmesa`` and ``glfw`` are the others), so
importing this module after MuJoCo leaves the backend MuJoCo picked. Bad input
prints one line on stderr and exits with status 2 before anything is compiled.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported: render without a display

import argparse  # noqa: E402
import copy  # noqa: E402
import dataclasses  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable, Iterable, Sequence  # noqa: E402

import imageio.v2 as imageio  # noqa: E402
import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from flax import struct  # noqa: E402
from tqdm import tqdm  # noqa: E402

import envs  # noqa: E402
from envs.fetch import visual  # noqa: E402
from phes_jax import config as cfg  # noqa: E402
from phes_jax import ddpg, evaluate, policy, run, runfolder, train  # noqa: E402

PROG = "phes_jax.render"
MARKER_SITE = "target0"
STYLES = ("meshes", "primitives")  # the original's visual scene, the physics model's collision primitives
OUTPUTS = (".mp4", ".png")  # the video, one of its frames


@dataclasses.dataclass(frozen=True)
class Camera:
    """A free MuJoCo camera (``mjCAMERA_FREE``).

    Attributes:
      lookat: the point it looks at (metres, world frame).
      distance: from that point (metres).
      azimuth: heading, degrees.
      elevation: pitch, degrees (negative: looking down).
    """

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float
    elevation: float


# The original's render camera (gymnasium-robotics 1.4.2 fetch_env.py, DEFAULT_CAMERA_CONFIG).
DEFAULT_CAMERA = Camera(lookat=(1.3, 0.75, 0.55), distance=2.5, azimuth=132.0, elevation=-14.0)


@struct.dataclass
class Frames:
    """What the picture of an env state needs; leaves ``[episodes, T + 1, ...]`` (or one state's).

    Attributes:
      qpos: joint positions ``[..., nq]``.
      mocap_pos: mocap body positions ``[..., nmocap, 3]``.
      mocap_quat: mocap body orientations ``[..., nmocap, 4]``.
      goal: the desired goal ``[..., 3]``.
    """

    qpos: np.ndarray
    mocap_pos: np.ndarray
    mocap_quat: np.ndarray
    goal: np.ndarray


@dataclasses.dataclass(frozen=True)
class Scene:
    """What the frames draw: a MuJoCo model, and where its state comes from in the env's.

    Attributes:
      model: the drawn model.
      mapping: its joints and mocap bodies in the env's physics model (``visual.mapping``).
      style: one of ``STYLES``.
    """

    model: mujoco.MjModel
    mapping: visual.Mapping
    style: str


def make_scene(env: envs.GoalEnv, style: str, original_python: Path) -> Scene:
    """The scene of ``style`` for a Fetch env: ``meshes``, the original's task MJCF from the side environment of
    ``original_python`` (``visual.build``); ``primitives``, the env's own physics model.

    Raises:
      ValueError: an unknown style; for ``meshes``, no original assets (the message says what to install) or
        a joint or mocap body that the two models do not share (the message names it).
    """
    physics = env.fm.mj_model
    if style == "primitives":
        return Scene(physics, visual.mapping(physics, physics), style)
    if style != "meshes":
        raise cfg.ConfigError(f"--style {style!r}: one of {', '.join(STYLES)}")
    try:
        assets = visual.original_assets(original_python)
    except ValueError as e:
        raise cfg.ConfigError(
            f"--style meshes (the default) draws the original's meshes, from the gymnasium-robotics of "
            f"--original-python: {e}; --style primitives draws the physics model's collision primitives without it"
        ) from e
    drawn = visual.build(assets, env.config.xml, env.config.base)
    try:
        return Scene(drawn, visual.mapping(physics, drawn), style)
    except ValueError as e:
        where = assets / env.config.xml
        raise ValueError(f"the original's {where} cannot draw the {env.name} physics model: {e}") from e


@dataclasses.dataclass(frozen=True)
class Plan:
    """A checked render, ready to run (nothing compiled yet).

    Attributes:
      config: the run's saved config.
      trainer: ``train.make_train(config)``.
      folder: the run folder.
      epoch: the epoch drawn (epochs done).
      run: the chosen run's index on the vmapped runs axis (``point * seeds + seed index``).
      label: its sweep point (``""`` without a sweep).
      out: the video file (``.mp4``) or the picture (``.png``).
      scene: what the frames draw.
      frame: for a picture, the index of its frame in the video; None for the video.
      source: where the agent comes from (``policy.choose``: the checkpoint of ``epoch``, or the policy file);
        None: the checkpoint of ``epoch``.
    """

    config: cfg.Config
    trainer: train.Trainer
    folder: Path
    epoch: int
    run: int
    label: str
    out: Path
    scene: Scene
    frame: int | None = None
    source: policy.Source | None = None


def _point(text: str) -> tuple[float, float, float]:
    """An argparse ``type`` reading ``X,Y,Z`` (three finite numbers)."""
    try:
        point = tuple(float(v) for v in text.split(","))
    except ValueError:
        point = ()
    if len(point) != 3 or not all(map(math.isfinite, point)):
        raise argparse.ArgumentTypeError(f"expected X,Y,Z (three numbers), got {text!r}")
    return point


def build_parser() -> argparse.ArgumentParser:
    """The command-line parser; its help lists every option with its default."""
    p = run.Parser(
        prog=f"python -m {PROG}",
        description="Render episodes of a trained phes_jax.run run's deterministic policy (Fetch tasks) "
        "to an mp4 (or one frame to a png), headless, with the goal marked by a red sphere.",
        allow_abbrev=False,
    )
    p.add_argument("run", metavar="RUN", help="the run folder (phes_jax.run --out)")
    p.add_argument(
        "--out",
        required=True,
        metavar="FILE.mp4|FILE.png",
        help="the video to write, or with .png one frame of it (--frame); overwritten if it exists",
    )
    p.add_argument("--episodes", type=run.number(int, 1), default=3, metavar="N", help="episodes to play (default: 3)")
    for flag, metavar, minimum, default, meaning in (
        ("--seed-index", "I", 0, 0, "which of the run's vmapped seeds (0 ... seeds - 1) plays (default: 0)"),
        (
            "--point",
            "P",
            0,
            0,
            "with a --sweep run: which grid point (0 ... points - 1, in the grid order of the --sweep values) "
            "plays (default: 0)",
        ),
        ("--epoch", "E", 1, None, "the checkpoint to draw, by epochs done (default: the latest)"),
        ("--seed", "S", 0, 0, "PRNG seed of the episodes' resets (initial states and goals) (default: 0)"),
    ):
        p.add_argument(flag, type=run.number(int, minimum), default=default, metavar=metavar, help=meaning)
    for flag, default in (("--width", 640), ("--height", 480)):
        size = run.number(int, 16, even=True)
        p.add_argument(flag, type=size, default=default, help=f"frame {flag[2:]}, pixels (default: {default})")
    p.add_argument(
        "--fps",
        type=run.number(float, 1e-3),
        default=None,
        help="frames per second of the video (default: real time, 1 / the env step: 25 for Fetch)",
    )
    p.add_argument(
        "--frame",
        type=run.number(int, 0),
        default=None,
        metavar="N",
        help="with a .png --out: which frame of the video it holds, 0 ... episodes x (T + 1) - 1, where frame "
        "e x (T + 1) is episode e's reset state (default: the last)",
    )
    p.add_argument(
        "--style",
        choices=STYLES,
        default=STYLES[0],
        help="meshes: the original gymnasium-robotics scene (the Fetch meshes, materials, textures, floor, "
        "table and object), read from the side environment of --original-python; primitives: the physics "
        "model's collision primitives, which need nothing else (default: meshes)",
    )
    p.add_argument(
        "--original-python",
        type=Path,
        default=Path(evaluate.DEFAULT_ORIGINAL_PYTHON),
        metavar="PYTHON",
        help="with --style meshes: the python of the side environment with gymnasium-robotics 1.4.2, whose "
        f"assets are drawn (make reference-venv builds it; default: {evaluate.DEFAULT_ORIGINAL_PYTHON})",
    )
    cam = DEFAULT_CAMERA
    p.add_argument(
        "--azimuth",
        type=run.number(float),
        default=cam.azimuth,
        help=f"camera heading, degrees (default: {cam.azimuth:g})",
    )
    p.add_argument(
        "--elevation",
        type=run.number(float),
        default=cam.elevation,
        help=f"camera pitch, degrees, negative looks down (default: {cam.elevation:g})",
    )
    p.add_argument(
        "--distance",
        type=run.number(float, 1e-3),
        default=cam.distance,
        help=f"camera distance from --lookat, metres (default: {cam.distance:g})",
    )
    p.add_argument(
        "--lookat",
        type=_point,
        default=cam.lookat,
        metavar="X,Y,Z",
        help="the point the camera looks at, metres (default: {:g},{:g},{:g}; the defaults are the original "
        "gymnasium-robotics Fetch camera)".format(*cam.lookat),
    )
    run.add_compile_cache(p)
    return p


def prepare(args: argparse.Namespace) -> Plan:
    """Checks every input of the command line; compiles nothing.

    Raises:
      ValueError: (``ConfigError`` and the stages' own config errors) the first bad input.
    """
    folder = Path(args.run)
    config = runfolder.read_config(folder, "rendering draws")
    labels = [label for label, _ in cfg.point_hparams(config)]
    if args.seed_index >= config.seeds:
        raise cfg.ConfigError(
            f"--seed-index {args.seed_index} is out of range: the run has {config.seeds} seeds "
            f"(0 ... {config.seeds - 1})"
        )
    if args.point >= len(labels):
        grid = "; ".join(f"{i}: {label}" for i, label in enumerate(labels)) if labels != [""] else "it has no sweep"
        raise cfg.ConfigError(
            f"--point {args.point} is out of range: the run has {len(labels)} sweep point(s) ({grid})"
        )
    source = policy.choose(folder, args.epoch)
    out = Path(args.out)
    if out.suffix.lower() not in OUTPUTS:
        raise cfg.ConfigError(f"--out {out}: the video is written as mp4, one frame as png; name a .mp4 or .png file")
    still = out.suffix.lower() == ".png"
    if args.frame is not None and not still:
        raise cfg.ConfigError(f"--frame {args.frame} picks the frame of a .png --out; a video holds every frame")
    if args.fps is not None and still:
        raise cfg.ConfigError(f"--fps {args.fps:g} is the video's frame rate; a .png holds one frame")
    run.check_writable(out.parent)
    trainer = train.make_train(config)
    total = args.episodes * (trainer.env.episode_length + 1)  # frames of the video
    if args.frame is not None and args.frame >= total:
        raise cfg.ConfigError(
            f"--frame {args.frame} is out of range: {args.episodes} episodes of {trainer.env.episode_length} steps "
            f"give {total} frames (0 ... {total - 1})"
        )
    if source.policy is not None:
        policy.check_matches(source.policy, trainer, folder / policy.FILE)
    scene = make_scene(trainer.env, args.style, args.original_python)
    return Plan(
        config=config,
        trainer=trainer,
        folder=folder,
        epoch=source.epoch,
        run=args.point * config.seeds + args.seed_index,
        label=labels[args.point],
        out=out,
        scene=scene,
        frame=(total - 1 if args.frame is None else args.frame) if still else None,
        source=source,
    )


def restore_policy(plan: Plan) -> ddpg.AgentState:
    """The chosen run's agent at the chosen epoch: of a checkpoint only the agent is read; of a policy file the
    actor and normalisers (``policy.agent_state``)."""
    agents = policy.restore(plan.trainer, plan.source or policy.Source(plan.folder, plan.epoch))
    return jax.tree.map(lambda x: x[plan.run], agents)


def frames_of(state: envs.State) -> Frames:
    """What the picture of a Fetch env state needs (its MuJoCo state and desired goal), of any batch shape."""
    data = state.pipeline_state
    return Frames(qpos=data.qpos, mocap_pos=data.mocap_pos, mocap_quat=data.mocap_quat, goal=state.obs["desired_goal"])


def make_rollout(
    trainer: train.Trainer, episodes: int
) -> Callable[[ddpg.AgentState, jax.Array], tuple[Frames, jax.Array, jax.Array]]:
    """The jitted ``rollout(agent_state, rng) -> (frames, success, overflow)`` of ``episodes`` deterministic episodes.

    They are the trainer's evaluation episodes (``Trainer.rollout`` with
    ``explore=False``); ``success [episodes]`` is 1 where the last step reaches the
    goal, as ``eval/success`` counts it; ``overflow`` the fraction of steps in which
    the physics dropped contacts (MJX-Warp's contact pool is sized for the run's
    envs per call; :func:`play` refuses what it drops).
    """
    env = trainer.env

    def rollout(agent_state: ddpg.AgentState, rng: jax.Array) -> tuple[Frames, jax.Array, jax.Array]:
        played, metrics, frames = trainer.rollout(agent_state, rng, episodes, explore=False, trace=frames_of)
        success = env.is_success(played.ag[:, -1], played.goal[:, -1])
        return frames, success, metrics.get("overflow", 0.0)

    return jax.jit(rollout)


def play(plan: Plan, agent: ddpg.AgentState, episodes: int, seed: int) -> tuple[Frames, np.ndarray]:
    """Compiles and plays ``episodes`` deterministic episodes from ``PRNGKey(seed)``; host arrays back.

    Raises:
      ValueError: the physics dropped contacts (more episodes than the run's envs per call).
    """
    rng = jax.random.PRNGKey(seed)
    t = time.perf_counter()
    compiled = make_rollout(plan.trainer, episodes).lower(agent, rng).compile()
    print(
        f"{PROG}: compiled the rollout of {episodes} episodes in {time.perf_counter() - t:.1f} s "
        "(or loaded it from the cache)",
        file=sys.stderr,
    )
    frames, success, overflow = jax.device_get(compiled(agent, rng))
    if overflow > 0:
        raise ValueError(
            f"the physics dropped contacts playing {episodes} episodes at once (more than the run's envs per call); "
            "pass fewer --episodes"
        )
    return frames, success


class SceneRenderer:
    """Draws env states in a scene offscreen, with the goal marked by the ``target0`` site.

    Use as a context manager (or call ``close``): the GL context is released on exit.

    Args:
      scene: what is drawn (:func:`make_scene`); its model is copied (its offscreen buffer is
        enlarged to the frame size in the copy), never changed.
      camera: the view.
      height, width: frame size in pixels.

    Raises:
      ValueError: the model has no ``target0`` site.
    """

    def __init__(self, scene: Scene, camera: Camera, height: int, width: int):
        self._model = copy.deepcopy(scene.model)
        self._mapping = scene.mapping
        buffer = self._model.vis.global_
        buffer.offwidth, buffer.offheight = max(buffer.offwidth, width), max(buffer.offheight, height)
        self._site = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_SITE, MARKER_SITE)
        if self._site < 0:
            raise ValueError(f"the model has no site {MARKER_SITE!r} to mark the goal with")
        self._data = mujoco.MjData(self._model)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._camera.lookat[:] = camera.lookat
        self._camera.distance = camera.distance
        self._camera.azimuth = camera.azimuth
        self._camera.elevation = camera.elevation
        self._renderer = mujoco.Renderer(self._model, height, width)

    def draw(self, frame: Frames) -> np.ndarray:
        """The picture of one state (of the env's physics model), ``[height, width, 3]`` uint8, with the marker at
        ``frame.goal``.

        The marker's world position is written after the forward pass, which is
        where the scene reads it; the marker has no mass or contact.
        """
        data, mapping = self._data, self._mapping
        data.qpos[:] = frame.qpos[mapping.qpos]
        data.mocap_pos[:] = frame.mocap_pos[mapping.mocap]
        data.mocap_quat[:] = frame.mocap_quat[mapping.mocap]
        mujoco.mj_forward(self._model, data)
        data.site_xpos[self._site] = frame.goal
        self._renderer.update_scene(data, camera=self._camera)
        return self._renderer.render()

    def close(self) -> None:
        """Releases the renderer and its GL context."""
        self._renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_video(path: Path, pictures: Iterable[np.ndarray], fps: float) -> int:
    """Writes ``pictures`` (equal-size, even-sided uint8 RGB) to the mp4 ``path`` (H.264); returns how many."""
    count = 0
    with warnings.catch_warnings():
        # ffmpeg starts as a subprocess, whose fork is followed at once by exec: JAX's warning that
        # forking a multithreaded process may deadlock does not apply (no Python runs in the child)
        warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning)
        writer = imageio.get_writer(path, format="FFMPEG", mode="I", fps=fps, codec="libx264", macro_block_size=2)
        with writer:
            for picture in pictures:
                writer.append_data(picture)
                count += 1
    return count


def main(argv: Sequence[str] | None = None) -> int:
    """Renders the video; returns the exit status (2 for bad input, before anything is compiled)."""
    checked = run.check_inputs(PROG, build_parser(), prepare, argv)
    if checked is None:
        return 2
    args, plan = checked
    which = f"{plan.config.env} epoch {plan.epoch}, seed index {args.seed_index}"
    source = plan.source.what if plan.source is not None else "checkpoint"
    which += f", sweep point {plan.label}" if plan.label else ""
    print(f"{PROG}: rendering {args.run}: {which} (from its {source}), style {plan.scene.style}", file=sys.stderr)
    run.use_compile_cache(args.compile_cache)
    env = plan.trainer.env
    fps = args.fps or 1.0 / env.dt
    camera = Camera(args.lookat, args.distance, args.azimuth, args.elevation)
    # the GL context first: a machine that cannot render fails in seconds, not after the compile
    with SceneRenderer(plan.scene, camera, args.height, args.width) as scene:
        try:
            frames, success = play(plan, restore_policy(plan), args.episodes, args.seed)
        except ValueError as e:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            return 2
        steps, size = frames.qpos.shape[1], f"{args.width}x{args.height}"
        plan.out.parent.mkdir(parents=True, exist_ok=True)
        if plan.frame is not None:
            imageio.imwrite(plan.out, scene.draw(jax.tree.map(lambda x: x[divmod(plan.frame, steps)], frames)))
            wrote = f"frame {plan.frame} of {args.episodes * steps} ({args.episodes} episodes x {steps}), {size}"
        else:
            pictures = (
                scene.draw(jax.tree.map(lambda x: x[e, t], frames)) for e in range(args.episodes) for t in range(steps)
            )
            bar = tqdm(pictures, total=args.episodes * steps, desc="frames", unit="frame", dynamic_ncols=True)
            count = write_video(plan.out, bar, fps)
            wrote = f"{count} frames ({args.episodes} episodes x {steps}), {size} at {fps:g} fps"
    successes = [int(s) for s in success]
    print(
        f"{PROG}: wrote {plan.out}: {wrote}, {plan.scene.style} style; {which}; "
        f"episode successes {successes} ({sum(successes)} of {args.episodes})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
