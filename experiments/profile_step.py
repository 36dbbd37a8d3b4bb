"""Where MJX-Warp's env step spends its time: one Fetch task's substeps on MuJoCo Warp itself, scope by scope.

For each task and batch size, from the states of ``--warm-steps`` random-action
env steps of the project's env (``jax.vmap(env.step)`` on MJX-Warp, so the
arm moves and the object's contacts are there):

- ``env``: the project's env step at that size (``bench_envs.time_steps``:
  MuJoCo Warp through XLA's custom calls, with the observation, reward and
  divergence guard), env steps/s;
- ``raw``: the same states copied into MuJoCo Warp's own ``Data``, the env
  step's ``n_substeps`` calls of ``mujoco_warp.step`` (on a CUDA GPU captured
  in one CUDA graph), env steps/s: the physics alone, the ceiling of ``env``;
- ``trace``: MuJoCo Warp's ``EventTracer`` over uncaptured substeps, the
  milliseconds per env step and the calls of every ``event_scope`` (nested:
  ``step/forward/fwd_position/collision/...``), with each one's share of the
  traced step. On a CUDA GPU the scopes are timed by CUDA events, so a scope
  whose kernels finish before the host has launched the next one also counts
  the wait; on the CPU, where Warp's kernels run as they are launched, by the
  host clock;
- ``kernels`` (CUDA GPUs): Warp's CUDA activity timing of the same substeps,
  milliseconds per env step and launches of every kernel (and memset), most
  first: the GPU's own time, free of launch gaps; set against ``raw``'s time
  per env step it says how much of the captured step is kernels at work;
- ``counts``: the contacts per world, constraint rows per world and solver
  iterations per substep (mean, median, 95th percentile, largest, and the
  share of substeps that reached the ``iterations`` limit), seen at every
  traced substep.

Writes ``profile_step.json`` (``--out``) after every measurement, so a time
limit keeps what was measured.

    python -m experiments.profile_step --out experiments/results --tasks FetchPush --batches 16384 65536
    python -m experiments.profile_step --out /tmp --tasks FetchPush --batches 4 --steps 2   # CPU check
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path
from typing import Iterator

import jax
import numpy as np

import envs
from envs.fetch import physics
from envs.fetch.model import bounds
from experiments import bench_envs
from phes_jax import report

# the state MuJoCo Warp's step reads: what one world carries from one substep to the next, and its controls
STATE_FIELDS = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart", "time")


def random_states(env, batch: int, steps: int, seed: int = 0):
    """``env``'s batched ``mjx.Data`` after ``steps`` vmapped env steps of uniform random actions from resets."""
    reset = jax.jit(jax.vmap(env.reset))
    step = jax.jit(jax.vmap(env.step))
    state = reset(jax.random.split(jax.random.PRNGKey(seed), batch))
    for k in jax.random.split(jax.random.PRNGKey(seed + 1), steps):
        state = step(state, jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0))
    return jax.block_until_ready(state.pipeline_state)


def warp_world(env, data, batch: int):
    """MuJoCo Warp's ``Model`` and ``Data`` of ``env``'s model with ``batch`` worlds in ``data``'s states.

    The contact pool and constraint arrays are sized as ``physics.place`` sizes
    the env's (``bounds``), so neither can overflow.
    """
    from mujoco.mjx.third_party import mujoco_warp as mjw

    mj_model = env.fm.mj_model
    b = bounds(mj_model)
    mw = mjw.put_model(mj_model)
    dw = mjw.make_data(mj_model, nworld=batch, naconmax=b.contacts * batch, njmax=b.rows)
    for name in STATE_FIELDS:
        getattr(dw, name).assign(np.asarray(getattr(data, name)))
    return mw, dw


def snapshot(dw) -> dict[str, np.ndarray]:
    """The state fields of ``dw`` (``STATE_FIELDS``) on the host."""
    return {name: getattr(dw, name).numpy().copy() for name in STATE_FIELDS}


def restore(dw, saved: dict[str, np.ndarray]) -> None:
    """Writes :func:`snapshot`'s arrays back into ``dw``."""
    for name, value in saved.items():
        getattr(dw, name).assign(value)


def raw_rate(mw, dw, n_substeps: int, calls: int, repeats: int) -> dict:
    """Env steps/s of ``n_substeps`` ``mujoco_warp.step`` calls per env step over ``dw``'s worlds.

    On a CUDA GPU one env step's substeps are captured in one CUDA graph (the
    env's custom calls launch a graph per substep) and launched ``calls`` times
    per timed repeat; on the CPU the substeps are called directly. Each repeat
    starts from the same states.
    """
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw

    def env_step():
        for _ in range(n_substeps):
            mjw.step(mw, dw)

    saved = snapshot(dw)
    cuda = wp.get_device().is_cuda
    graph = None
    t0 = time.perf_counter()
    env_step()  # compiles and loads the kernels
    if cuda:
        env_step()
        with wp.ScopedCapture() as capture:
            env_step()
        graph = capture.graph
    wp.synchronize()
    first_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        restore(dw, saved)
        wp.synchronize()
        t0 = time.perf_counter()
        for _ in range(calls):
            if cuda:
                wp.capture_launch(graph)
            else:
                env_step()
        wp.synchronize()
        times.append(time.perf_counter() - t0)
    restore(dw, saved)
    med = float(np.median(times))
    return {
        "cuda_graph": cuda,
        "env_steps_per_call": calls,
        "first_call_s": first_s,
        "median_s": med,
        "steps_per_s": dw.nworld * calls / med,
    }


class _HostClock:
    """What ``warp_util``'s tracer uses of ``warp``, with events that read the host clock (CPU kernels are synchronous)."""

    def __init__(self, warp):
        self._warp = warp

    def __getattr__(self, name):
        return getattr(self._warp, name)

    class Event:
        def __init__(self, enable_timing: bool = True):
            self.t = None

    @staticmethod
    def record_event(event) -> None:
        event.t = time.perf_counter()

    @staticmethod
    def get_event_elapsed_time(begin, end) -> float:
        return (end.t - begin.t) * 1e3


class _Frame:
    def __init__(self, function: str):
        self.function = function


class _Frames:
    """What ``warp_util``'s tracer uses of ``inspect``: ``stack()`` names the calling frames without reading their
    source files (``inspect.stack`` reads them at every scope, milliseconds that the trace would count)."""

    @staticmethod
    def stack() -> list[_Frame]:
        frames, f = [], sys._getframe(1)
        while f is not None:
            frames.append(_Frame(f.f_code.co_name))
            f = f.f_back
        return frames


@contextlib.contextmanager
def tracer(cuda: bool) -> Iterator:
    """MuJoCo Warp's ``EventTracer``, its scopes' frame check made cheap (``_Frames``); off a CUDA GPU its events
    read the host clock (``_HostClock``) instead of CUDA events."""
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src import warp_util

    real = warp_util.wp, warp_util.inspect
    warp_util.inspect = _Frames
    if not cuda:
        warp_util.wp = _HostClock(wp)
    try:
        with warp_util.EventTracer() as t:
            yield t
    finally:
        warp_util.wp, warp_util.inspect = real


def flatten(trace: dict, env_steps: int, prefix: str = "") -> dict[str, dict]:
    """``EventTracer.trace()``'s nested ``{name: (elapsed ms per call, sub-trace)}`` as ``{"a/b": ...}``.

    Each scope: ``ms`` per env step (its calls' sum over ``env_steps``) and
    ``calls`` per env step; parents before their children.
    """
    out = {}
    for name, (events, sub) in trace.items():
        path = f"{prefix}{name}"
        out[path] = {"ms": float(sum(events)) / env_steps, "calls": len(events) / env_steps}
        out.update(flatten(sub, env_steps, path + "/"))
    return out


def spread(values: np.ndarray) -> dict:
    """Mean, median, 95th percentile and largest of ``values``."""
    v = np.asarray(values, float)
    return {"mean": float(v.mean()), "p50": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}


def traced(mw, dw, n_substeps: int, env_steps: int, iterations: int) -> dict:
    """The event trace and counts of ``env_steps`` env steps from ``dw``'s states (which it leaves as they were)."""
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw

    saved = snapshot(dw)
    nworld = dw.nworld
    niter, contacts, rows = [], [], []
    with tracer(wp.get_device().is_cuda) as t:
        for _ in range(env_steps * n_substeps):
            mjw.step(mw, dw)
            niter.append(dw.solver_niter.numpy().copy())
            contacts.append(int(dw.nacon.numpy()[0]) / nworld)
            rows.append(dw.nefc.numpy().copy())
        wp.synchronize()
        scopes = flatten(t.trace(), env_steps)
    restore(dw, saved)
    top = sum(s["ms"] for k, s in scopes.items() if "/" not in k)
    for s in scopes.values():
        s["share"] = s["ms"] / top if top else 0.0
    niter, rows = np.concatenate(niter), np.concatenate(rows)
    return {
        "env_steps": env_steps,
        "ms_per_env_step": top,
        "scopes": scopes,
        "counts": {
            "contacts_per_world": spread(np.asarray(contacts)),
            "rows_per_world": spread(rows),
            "solver_iterations": spread(niter),
            "at_iteration_limit": float(np.mean(niter >= iterations)),
        },
    }


def kernel_times(mw, dw, n_substeps: int, env_steps: int) -> dict:
    """Warp's CUDA activity timing of ``env_steps`` uncaptured env steps from ``dw``'s states (left as they were).

    ``ms_per_env_step``: the kernels' and memsets' summed GPU time; ``kernels``:
    each one's milliseconds and launches per env step and share of that sum,
    most first.
    """
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw

    saved = snapshot(dw)
    wp.timing_begin(cuda_filter=wp.TIMING_KERNEL | wp.TIMING_KERNEL_BUILTIN | wp.TIMING_MEMSET)
    for _ in range(env_steps * n_substeps):
        mjw.step(mw, dw)
    results = wp.timing_end()
    restore(dw, saved)
    summed: dict[str, list] = {}
    for r in results:
        entry = summed.setdefault(r.name, [0.0, 0])
        entry[0] += r.elapsed
        entry[1] += 1
    total = sum(ms for ms, _ in summed.values())
    rows = sorted(summed.items(), key=lambda kv: -kv[1][0])
    return {
        "ms_per_env_step": total / env_steps,
        "kernels": {
            name: {"ms": ms / env_steps, "launches": n / env_steps, "share": ms / total if total else 0.0}
            for name, (ms, n) in rows
        },
    }


def profile(task: str, batch: int, args: argparse.Namespace) -> dict:
    """Every measurement of one task at one batch size (see the module docstring)."""
    env = envs.make(task, impl="warp").sized_for(batch)
    cfg = env.config
    m = env.fm.mj_model
    out = {
        "task": task,
        "batch": batch,
        "options": {
            "n_substeps": cfg.n_substeps,
            "timestep": float(m.opt.timestep),
            "iterations": int(m.opt.iterations),
            "ls_iterations": int(m.opt.ls_iterations),
            "solver": int(m.opt.solver),
            "cone": int(m.opt.cone),
            "bounds": {"contacts": bounds(m).contacts, "rows": bounds(m).rows},
        },
    }
    out["env"] = bench_envs.time_steps(env, batch, args.steps, args.repeats)
    mw, dw = warp_world(env, random_states(env, batch, args.warm_steps), batch)
    out["raw"] = raw_rate(mw, dw, cfg.n_substeps, args.steps, args.repeats)
    out["raw_over_env"] = out["raw"]["steps_per_s"] / out["env"]["steps_per_s"]
    out["trace"] = traced(mw, dw, cfg.n_substeps, args.trace_steps, int(m.opt.iterations))
    if out["raw"]["cuda_graph"]:  # CUDA activity timing: GPUs only
        out["kernels"] = kernel_times(mw, dw, cfg.n_substeps, args.trace_steps)
        out["kernels"]["busy_share_of_raw"] = out["kernels"]["ms_per_env_step"] / (1e3 * out["raw"]["median_s"] / out["raw"]["env_steps_per_call"])
    return out


def print_profile(p: dict, depth: int, top: int = 15) -> None:
    """One profile's rates, counts, its scopes down to ``depth`` levels and its ``top`` kernels."""
    c = p["trace"]["counts"]
    print(
        f"{p['task']} x{p['batch']}: env {p['env']['steps_per_s']:,.0f}  raw {p['raw']['steps_per_s']:,.0f} env steps/s "
        f"(raw / env {p['raw_over_env']:.2f}); contacts/world {c['contacts_per_world']['mean']:.1f}, "
        f"rows/world {c['rows_per_world']['mean']:.1f}, solver iterations mean {c['solver_iterations']['mean']:.1f} "
        f"max {c['solver_iterations']['max']:.0f} ({c['at_iteration_limit']:.0%} at the limit "
        f"{p['options']['iterations']})",
        flush=True,
    )
    for name, s in p["trace"]["scopes"].items():
        if name.count("/") < depth:
            print(f"  {name:<60} {s['ms']:9.3f} ms {s['share']:6.1%}  x{s['calls']:g}", flush=True)
    if "kernels" in p:
        k = p["kernels"]
        print(f"  kernels: {k['ms_per_env_step']:.3f} ms of GPU time per env step, {k['busy_share_of_raw']:.0%} of the captured step's", flush=True)
        for name, s in list(k["kernels"].items())[:top]:
            print(f"    {name:<70} {s['ms']:9.3f} ms {s['share']:6.1%}  x{s['launches']:g}", flush=True)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for profile_step.json")
    p.add_argument("--tasks", nargs="+", choices=bench_envs.TASKS, default=["FetchPush"])
    p.add_argument("--batches", nargs="+", type=int, default=[16384, 65536], help="envs per call")
    p.add_argument("--steps", type=int, default=10, help="env steps per timed call (env and raw)")
    p.add_argument("--repeats", type=int, default=3, help="timed calls (median reported)")
    p.add_argument("--warm-steps", type=int, default=10, help="random env steps before the states are copied")
    p.add_argument("--trace-steps", type=int, default=3, help="env steps under the event trace")
    p.add_argument("--depth", type=int, default=3, help="scope levels printed (the JSON has all)")
    args = p.parse_args(argv)
    for name in ("batches", "steps", "repeats", "trace_steps"):
        values = getattr(args, name)
        if min(values if isinstance(values, list) else [values]) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.warm_steps < 0:
        p.error("--warm-steps must be at least 0")
    physics.resolve_impl("warp")  # a clear error without warp-lang, before any env is built
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "profile_step.json"
    result = {
        "device": bench_envs.device_name(),
        "jax": jax.__version__,
        "host": report.host(),
        "settings": {k: getattr(args, k) for k in ("steps", "repeats", "warm_steps", "trace_steps")},
        "profiles": [],
    }
    for task in args.tasks:
        for batch in args.batches:
            result["profiles"].append(profile(task, batch, args))
            path.write_text(json.dumps(result, indent=2))
            print_profile(result["profiles"][-1], args.depth)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
