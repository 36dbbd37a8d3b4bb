"""Test setup: CPU only, float32, offscreen MuJoCo rendering, one compiled Fetch env per task and physics per test
process, and each test's compile and child-process seconds recorded for ``experiments.test_times``.

Tests that need physics but do not test an MJX implementation step MuJoCo's C engine (``impl="c"``).
"""

import os

os.environ["JAX_PLATFORMS"] = "cpu"
# before any test module imports MuJoCo (which picks its GL backend on import), as phes_jax.render does
os.environ.setdefault("MUJOCO_GL", "egl")

import functools  # noqa: E402
import resource  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

FETCH_TASKS = ("FetchReach", "FetchPush", "FetchSlide", "FetchPickAndPlace")
# Cheaper XLA:CPU code generation for training subprocesses: compiling dominates these short runs.
FAST_ENV = {**os.environ, "XLA_FLAGS": "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"}


# Where each test's time goes, as properties of its test case in ``pytest --junitxml`` (read by
# ``experiments.test_times``): seconds lowering and compiling JAX programs in this process (tracing, whose events
# nest, is not counted), and CPU seconds of the child processes it waited for (training runs, the side
# environment), setup and teardown included.
COMPILE_EVENTS = frozenset(
    {
        "/jax/core/compile/jaxpr_to_mlir_module_duration",
        "/jax/core/compile/backend_compile_duration",
    }
)
_compile_s = [0.0]


def _count_compile(event: str, duration: float, **_) -> None:
    if event in COMPILE_EVENTS:
        _compile_s[0] += duration


jax.monitoring.register_event_duration_secs_listener(_count_compile)


def _children_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    item.time_start = (_compile_s[0], _children_cpu_s())


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    if call.when == "teardown" and hasattr(item, "time_start"):
        compile0, children0 = item.time_start
        item.user_properties += [("compile_s", _compile_s[0] - compile0), ("children_cpu_s", _children_cpu_s() - children0)]
    yield


@functools.lru_cache(maxsize=None)
def fetch_env(name: str, impl: str = "c"):
    """One env object per task and physics implementation per test process, so jitted functions keyed on it compile
    once."""
    import envs

    return envs.make(name, impl=impl)


@functools.lru_cache(maxsize=None)
def reference():
    """The original's recorded data (``tests/data/fetch_reference.*``)."""
    from envs.fetch import fidelity

    return fidelity.load_reference()


@functools.lru_cache(maxsize=None)
def fetch_run(name: str, impl: str = "c"):
    """Every recorded run, a divergence kick and 16 random-action episodes of ``name`` on ``impl``, once per test
    process."""
    from envs.fetch import fidelity

    arrays, meta = reference()
    return fidelity.run_task(fetch_env(name, impl), arrays, meta, n_random=16)


def control_start(env):
    """``(m, d)``: MuJoCo C data at the start of ``env``'s first recorded free-space run, with the controls of
    its first action set (what one control step of the env steps from)."""
    import mujoco

    from envs.fetch import fidelity

    arrays, meta = reference()
    p, name = fidelity.PREFIX[env.name], fidelity.sequences(arrays, env.name)[0]
    m, fm = env.fm.mj_model, env.fm
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = fidelity.map_state(env, meta, arrays[f"{p}/{name}/start_qpos"], arrays[f"{p}/{name}/start_qvel"])
    mujoco.mj_forward(m, d)
    a = arrays[f"{p}/{name}/actions"][0]
    fidelity.set_controls(d, a, fm.gripper_body, fm.finger_act, fm.finger_qpos_adr, env.config.block_gripper)
    return m, d


def finger_edge_in_puck(env):
    """``(qpos, towards)``: the reset state of the Slide ``env`` with the puck pressed 0.5 mm onto the right finger's
    front-outer edge, its centre 30 degrees off the front face's normal, in the direction ``towards`` (xy, unit)
    from the edge."""
    import mujoco
    import numpy as np

    m, fm = env.fm.mj_model, env.fm
    d = mujoco.MjData(m)
    d.qpos[:] = fm.qpos0
    mujoco.mj_forward(m, d)
    finger = m.geom("robot0:r_gripper_finger_link").id
    axes = d.geom_xmat[finger].reshape(3, 3)
    front, outer = axes[:, 2] * np.sign(axes[0, 2]), axes[:, 1] * np.sign(axes[1, 1])  # world +x, +y faces
    half = m.geom_size[finger]
    edge = d.geom_xpos[finger] + front * half[2] + outer * half[1]
    towards = np.cos(np.radians(30)) * front[:2] + np.sin(np.radians(30)) * outer[:2]
    towards /= np.linalg.norm(towards)
    qpos = fm.qpos0.copy()
    qpos[fm.object_qpos_adr : fm.object_qpos_adr + 3] = [*(edge[:2] + 0.0245 * towards), fm.height_offset]
    return qpos, towards


def tiny(env: str, **top):
    """The CPU default of E0 on ``env``, shrunk; ``top`` overrides top-level keys."""
    from phes_jax import config as cfg

    data = cfg.merge(cfg.load_preset("E0"), cfg.load_preset(cfg.CPU_PRESET))
    data = cfg.merge(data, {"env": env, "num_envs": 2, "batch_size": 32, "replay": {"capacity": 1000}, **top})
    return cfg.from_dict(cfg.set_key(data, "network.hidden", 8))


def write_run(folder, config, epochs=()):
    """A run folder as ``phes_jax.run`` leaves it: ``config.json`` and a checkpoint of the fresh state per epoch;
    returns that state (None without epochs)."""
    from phes_jax import config as cfg
    from phes_jax import run, runfolder, train
    from phes_jax.checkpoint import Checkpoints

    folder.mkdir(parents=True)
    (folder / run.CONFIG_FILE).write_text(cfg.dumps(config))
    if not epochs:
        return None
    init, _ = train.batched(train.make_train(config))
    state = init(train.run_keys(config), cfg.batched_hparams(config))
    checkpoints = Checkpoints(folder / runfolder.CHECKPOINTS)
    for epoch in epochs:
        checkpoints.save(epoch, state, {"wall_s": 0.0, "epoch": epoch, "compile_s": 0.0})
    checkpoints.close()
    return state


@pytest.fixture(params=FETCH_TASKS)
def task(request):
    return request.param


def write_results(job, folder, config=None, epochs=2):
    """A results folder as ``copy_results`` leaves it (metrics of 2 seeds), with ``config`` or the job's."""
    import json

    from experiments import ablation
    from phes_jax import config as cfg
    from phes_jax import report, run, runlog

    folder.mkdir(parents=True)
    rows = [
        {"epoch": e, "seed": s, report.SUCCESS: 0.5, runlog.STEP_KEY: 100 * e, "time/sps": 1.0, "time/wall_s": 1.0}
        for e in range(1, epochs + 1)
        for s in range(2)
    ]
    (folder / runlog.JSONL).write_text("".join(json.dumps(r) + "\n" for r in rows))
    (folder / run.CONFIG_FILE).write_text(json.dumps(config or cfg.to_dict(ablation.resolve(job))))
    report.write_summary(folder / run.SUMMARY_FILE, report.summarize(rows, {"params": {"total": 1}}))
