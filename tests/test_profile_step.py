"""experiments.profile_step on the CPU: the states it copies into MuJoCo Warp, its trace, its counts."""

import json

import jax
import numpy as np
import pytest

import envs
from envs.fetch import physics
from experiments import profile_step

pytestmark = pytest.mark.warp


def test_flatten_gives_each_scope_per_env_step_parents_first():
    trace = {
        "step": ((1.0, 3.0), {"forward": ((0.5, 2.5), {"solve": ((0.25, 0.25, 1.0), {})}), "euler": ((0.1, 0.1), {})}),
    }
    flat = profile_step.flatten(trace, env_steps=2)
    assert list(flat) == ["step", "step/forward", "step/forward/solve", "step/euler"]
    assert flat["step"] == {"ms": 2.0, "calls": 1.0}
    assert flat["step/forward/solve"] == {"ms": 0.75, "calls": 1.5}
    assert flat["step/euler"]["ms"] == pytest.approx(0.1)


def test_the_copied_states_step_as_the_env_physics_does():
    """MuJoCo Warp's own step from the copied states lands where the env's substeps (through XLA) land."""
    from mujoco.mjx.third_party import mujoco_warp as mjw

    batch = 2
    env = envs.make("FetchPush", impl="warp").sized_for(batch)
    data = profile_step.random_states(env, batch, steps=3)
    mw, dw = profile_step.warp_world(env, data, batch)
    n = env.config.n_substeps
    for _ in range(n):
        mjw.step(mw, dw)
    pin = np.zeros(0, np.int32)
    expect = jax.jit(jax.vmap(lambda d: physics.advance(env.sys, d, n, pin)))(data)
    assert np.abs(np.asarray(data.qvel)).max() > 1e-3  # the arm is moving: a state left out would show
    # float32 rounding of the two paths, through the contact solve, moves joints by ~2e-5 in 20 substeps; leaving
    # qpos, qvel or the mocap target out of the copy moves them by 0.02-1.7 and the velocities by 0.1-50
    np.testing.assert_allclose(dw.qpos.numpy(), np.asarray(expect.qpos), atol=1e-4)
    np.testing.assert_allclose(dw.qvel.numpy(), np.asarray(expect.qvel), atol=2e-3)


def test_a_profile_on_the_cpu_traces_every_substep_and_counts_the_contacts(tmp_path):
    profile_step.main(
        ["--out", str(tmp_path), "--tasks", "FetchPush", "--batches", "2", "--steps", "1", "--repeats", "1",
         "--warm-steps", "2", "--trace-steps", "1"]
    )
    result = json.loads((tmp_path / "profile_step.json").read_text())
    assert result["host"]["cpus"] >= 1
    (p,) = result["profiles"]
    n = p["options"]["n_substeps"]
    scopes = p["trace"]["scopes"]
    assert scopes["step"]["calls"] == n and scopes["step"]["share"] == 1.0
    assert {"step/forward/fwd_position/collision", "step/forward/solve"} <= set(scopes)
    for name, s in scopes.items():  # a scope's children fit inside it
        children = [c for k, c in scopes.items() if k.rsplit("/", 1)[0] == name and k != name]
        assert sum(c["ms"] for c in children) <= s["ms"] * 1.001 + 1e-3, name
    c, bound = p["trace"]["counts"], p["options"]["bounds"]
    # the block rests on the table: contacts in every world (a count that is not read, or is not divided by the
    # worlds, falls outside these: 0, or twice the per-world bound at 2 worlds)
    assert c["contacts_per_world"]["mean"] >= 1 and c["contacts_per_world"]["max"] <= bound["contacts"]
    # the weld's 6 rows in every world, at most the per-world bound
    assert c["rows_per_world"]["mean"] >= 6 and c["rows_per_world"]["max"] <= bound["rows"]
    # the solver runs at least once a substep and never past its limit
    assert c["solver_iterations"]["mean"] >= 1 and c["solver_iterations"]["max"] <= p["options"]["iterations"]
    assert p["raw"]["steps_per_s"] > 0 and p["env"]["steps_per_s"] > 0 and not p["raw"]["cuda_graph"]
    assert "kernels" not in p  # CUDA activity timing: GPUs only


@pytest.mark.parametrize("flag", ["--batches", "--trace-steps", "--steps"])
def test_sizes_below_one_are_refused(flag, tmp_path):
    with pytest.raises(SystemExit):
        profile_step.main(["--out", str(tmp_path), flag, "0"])
