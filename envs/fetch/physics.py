"""One physics substep as MuJoCo's C engine takes it, on MJX.

MuJoCo's C engine (the original's, and 3.17's) subtracts ``Jdot * qvel`` from
the reference acceleration of connect and weld constraints
(``mj_referenceConstraint`` -> ``mj_Jdotv``); MJX 3.17 does not. The Fetch
arm hangs on a mocap weld that pulls hard (``solref 0.02``), so without the
term the MJX arm follows the original's free-space paths 7-12 mm off instead
of within 1 mm. :func:`substep` is ``mjx.step`` (Euler) with that correction
inserted after the velocity stage, where ``cvel`` and ``cdof_dot`` exist.

The correction is written for body-to-body welds (the Fetch mocap weld) and
:func:`check_model` refuses models it does not cover.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src.support import jac_dot


def check_model(model: mujoco.MjModel) -> None:
    """Raises ``ValueError`` unless :func:`substep` reproduces ``mj_step`` for ``model``.

    Covered: the Euler integrator, no sensors, and equality constraints that are
    all body-to-body welds (their rows come first in the constraint arrays).
    """
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        raise ValueError("envs.fetch.physics.substep implements the Euler integrator only")
    if model.nsensor:
        raise ValueError("envs.fetch.physics.substep does not compute sensors")
    if not np.all(model.eq_type == mujoco.mjtEq.mjEQ_WELD) or not np.all(model.eq_objtype == mujoco.mjtObj.mjOBJ_BODY):
        raise ValueError("envs.fetch.physics.substep corrects body-to-body weld equalities only")


def _derive_quat(q: jax.Array, omega: jax.Array) -> jax.Array:
    """``mju_derivQuat``: ``0.5 * (0, omega) * q``, ``omega`` in world axes."""
    return 0.5 * mjx_math.quat_mul(jnp.concatenate([jnp.zeros(1, q.dtype), omega]), q)


def weld_jdotv(m: mjx.Model, d: mjx.Data, eq: int) -> jax.Array:
    """``Jdot * qvel`` of weld ``eq``'s six rows, as ``mj_Jdotv`` computes it.

    Needs ``d`` after the velocity stage (``cvel``, ``cdof_dot``).
    """
    body1, body2 = int(m.eq_obj1id[eq]), int(m.eq_obj2id[eq])
    data = m.eq_data[eq]
    relpose, torquescale = data[6:10], data[10]
    pos1 = d.xmat[body1] @ data[3:6] + d.xpos[body1]
    pos2 = d.xmat[body2] @ data[0:3] + d.xpos[body2]
    jacp1, jacr1 = jac_dot(m, d, pos1, body1)
    jacp2, jacr2 = jac_dot(m, d, pos2, body2)
    trans = d.qvel @ (jacp1 - jacp2)
    djrdv = d.qvel @ (jacr1 - jacr2)

    q0, q1 = d.xquat[body1], d.xquat[body2]
    omega1, omega2 = d.cvel[body1, :3], d.cvel[body2, :3]
    domega = omega1 - omega2
    q0r = mjx_math.quat_mul(q0, relpose)
    qdot0r = mjx_math.quat_mul(_derive_quat(q0, omega1), relpose)
    negq1 = mjx_math.quat_inv(q1)
    negqdot1 = mjx_math.quat_inv(_derive_quat(q1, omega2))
    t1 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negqdot1, domega), q0r)
    t2 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negq1, djrdv), q0r)
    t3 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negq1, domega), qdot0r)
    rot = 0.5 * (t1 + t2 + t3)[1:] * torquescale
    return jnp.concatenate([trans, rot])


def correct_reference(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """Subtracts every weld's :func:`weld_jdotv` from its rows' ``efc_aref`` (``d`` after the velocity stage)."""
    if m.neq == 0:
        return d
    jdv = jnp.concatenate([weld_jdotv(m, d, eq) for eq in range(m.neq)])
    # inactive welds have all-zero rows (MJX multiplies every row by eq_active)
    active = jnp.repeat(d.eq_active.astype(jdv.dtype), 6)
    aref = d._impl.efc_aref.at[: jdv.shape[0]].add(-jdv * active)
    return d.tree_replace({"_impl.efc_aref": aref})


def substep(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``mjx.step`` with the C engine's weld reference correction (see the module docstring)."""
    d = mjx.fwd_position(m, d)
    d = mjx.fwd_velocity(m, d)
    d = correct_reference(m, d)
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    d = mjx.solve(m, d)
    return mjx.euler(m, d)
