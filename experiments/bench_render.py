"""Time per frame of ``phes_jax.render``'s drawing, both styles, on this machine's OpenGL (``MUJOCO_GL``).

    python -m experiments.bench_render --out experiments/results [--original-python .venv-ref/bin/python] \\
        [--frames 100] [--note TEXT]

Draws the FetchPush reset state (MuJoCo's C engine) at 640 x 480 with the
original's camera through ``render.SceneRenderer``, in each style of
``render.STYLES`` (``meshes`` reads the original's assets from the side
environment of ``--original-python``): what the command does per frame, the
forward pass of the drawn model, the scene update, the OpenGL render and the
read-back of the picture. After a warm-up of ``WARMUP`` frames, ``--frames``
frames are timed one by one (median and quartiles); then the drawn pictures are
encoded as ``render.write_video`` encodes them (H.264), whose time per frame is
recorded too. The file records the GL backend and renderer, the host
(``report.host``), the load average before and after, and ``--note`` (say what
else ran). Writes ``OUT/bench_render_<platform>.json``; the rendering runs
on the CPU wherever OpenGL is software (Mesa's llvmpipe).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before MuJoCo is imported, as phes_jax.render sets it

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from OpenGL import GL  # noqa: E402  (after MuJoCo, which picks PyOpenGL's platform)

import envs  # noqa: E402
from phes_jax import evaluate, render, report  # noqa: E402

TASK = "FetchPush"
WIDTH, HEIGHT = 640, 480
WARMUP = 5


def time_style(env: envs.GoalEnv, style: str, original_python: Path, frames: int) -> dict:
    """Per-frame drawing and encoding times of ``frames`` frames of ``env``'s reset state in ``style``."""
    scene = render.make_scene(env, style, original_python)
    state = jax.tree.map(np.asarray, render.frames_of(env.reset(jax.random.PRNGKey(0))))
    with render.SceneRenderer(scene, render.DEFAULT_CAMERA, HEIGHT, WIDTH) as renderer:
        gl = GL.glGetString(GL.GL_RENDERER).decode()
        for _ in range(WARMUP):
            renderer.draw(state)
        draw, pictures = [], []
        for _ in range(frames):
            t = time.perf_counter()
            pictures.append(renderer.draw(state))
            draw.append(time.perf_counter() - t)
    with tempfile.TemporaryDirectory() as folder:
        t = time.perf_counter()
        render.write_video(Path(folder) / "video.mp4", pictures, 1.0 / env.dt)
        encode = time.perf_counter() - t
    q1, median, q3 = np.percentile(np.asarray(draw) * 1e3, [25, 50, 75])
    return {
        "style": style,
        "gl_renderer": gl,
        "frames": frames,
        "draw_ms_median": float(median),
        "draw_ms_quartiles": [float(q1), float(q3)],
        "encode_ms_per_frame": encode / frames * 1e3,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder for bench_render_<platform>.json")
    p.add_argument(
        "--original-python",
        type=Path,
        default=Path(evaluate.DEFAULT_ORIGINAL_PYTHON),
        help="python of the side environment with gymnasium-robotics 1.4.2 (its assets are drawn)",
    )
    p.add_argument("--frames", type=int, default=100, help="frames timed per style (default: 100)")
    p.add_argument("--note", default="", help="what else ran on the machine meanwhile, for the record")
    args = p.parse_args()
    if args.frames < 1:
        p.error(f"--frames {args.frames}: time at least one frame")
    env = envs.make(TASK, impl="c")
    result = {
        "benchmark": "bench_render",
        "device": jax.devices()[0].platform,
        "host": report.host(),
        "mujoco": mujoco.__version__,
        "mujoco_gl": os.environ["MUJOCO_GL"],
        "python": platform.python_version(),
        "task": TASK,
        "size": [WIDTH, HEIGHT],
        "note": args.note,
        "load_before": os.getloadavg(),
        "styles": [time_style(env, style, args.original_python, args.frames) for style in render.STYLES],
    }
    result["load_after"] = os.getloadavg()
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"bench_render_{jax.devices()[0].platform}.json"
    path.write_text(json.dumps(result, indent=2) + "\n")
    for s in result["styles"]:
        q1, q3 = s["draw_ms_quartiles"]
        print(
            f"{s['style']:10s} draw {s['draw_ms_median']:6.1f} ms/frame (quartiles {q1:.1f}-{q3:.1f}), "
            f"encode {s['encode_ms_per_frame']:.1f} ms/frame; {s['gl_renderer']}"
        )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
