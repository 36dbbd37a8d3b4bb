"""The physics of a Fetch control step on each implementation: MuJoCo C, MJX-Warp or MJX-JAX.

Three implementations (``IMPLS``): MuJoCo's C engine itself (``"c"``, on the
host, through one ``jax.pure_callback`` per control step: ``envs.fetch.c_engine``;
the default on a CPU), and MJX 3.17's two behind one API (``mjx.Model.impl``):
MJX-Warp (``"warp"``, MuJoCo Warp's kernels through XLA custom calls; the
default on CUDA GPUs, and slowly the CPU) and MJX-JAX (``"jax"``, pure XLA).
:func:`advance` runs a control step's substeps on any of them. MJX-Warp's
``mjx.step`` already takes the C engine's steps; MJX-JAX's does not, and
:func:`substep` corrects it:

MuJoCo's C engine (the original's, and 3.17's) subtracts ``Jdot * qvel`` from
the reference acceleration of connect and weld constraints
(``mj_referenceConstraint`` -> ``mj_Jdotv``); MJX 3.17 does not. The Fetch
arm hangs on a mocap weld that pulls hard (``solref 0.02``), so without the
term the MJX arm follows the original's free-space paths 7-12 mm off instead
of within 1 mm. :func:`substep` is ``mjx.step`` (Euler) with that correction
inserted after the velocity stage, where ``cvel`` and ``cdof_dot`` exist.

The correction is written for body-to-body welds (the Fetch mocap weld) and
:func:`check_model` refuses models it does not cover.

MJX-Warp flags what its fixed buffers could not hold in ``Data``'s per-world
``overflow`` bitmask (never cleared by the engine): :func:`clear_overflow`
and :func:`overflowed` turn it into a per-step flag, so a dropped contact or
constraint row is counted, never silent.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src.support import jac_dot
from mujoco.mjx._src.types import tree_path_to_attr_str
from mujoco.mjx.warp.types import DATA_NON_VMAP

from envs.base import require
from envs.fetch.c_engine import Engine, put_data
from envs.fetch.model import bounds


IMPLS = ("jax", "warp", "c")
# MJX-Warp's overflow bits that mean lost work (contacts, constraint rows, collision candidates);
# reaching the solver's iteration limits is not among them (it is the expected case in float32).
_ITERATION_BITS = 1 << 9 | 1 << 10  # mujoco_warp OverflowType.ITERATIONS | LS_ITERATIONS
_ALL_BITS = (1 << 12) - 1  # mujoco_warp OverflowType.ALL
LOSSY_OVERFLOW = _ALL_BITS & ~_ITERATION_BITS


def warp_available() -> bool:
    """True when MuJoCo Warp and its runtime warp-lang import."""
    from mujoco.mjx import warp as mjx_warp

    return bool(mjx_warp.WARP_INSTALLED) and mjx_warp.mujoco_warp is not None


def cuda_default() -> bool:
    """True when JAX's default device is a CUDA GPU."""
    return jax.devices()[0].platform == "gpu" and "cuda" in jax.devices()[0].client.platform_version.lower()


def resolve_impl(impl: str) -> str:
    """The implementation ``"auto"``, ``"c"``, ``"jax"`` or ``"warp"`` stands for here.

    ``"auto"``: MJX-Warp where the default device is a CUDA GPU and warp-lang
    imports, MuJoCo C where it is the CPU, else MJX-JAX.

    Raises:
      ConfigError: an unknown name, ``"c"`` on a device that is not the CPU, or
        ``"warp"`` without warp-lang or on a device that is neither a CUDA GPU nor the CPU.
    """
    require(impl in ("auto", *IMPLS), "impl", f"must be 'auto' or one of {IMPLS}, got {impl!r}")
    platform = jax.devices()[0].platform
    if impl == "auto":
        return "warp" if cuda_default() and warp_available() else "c" if platform == "cpu" else "jax"
    if impl == "c":
        require(
            platform == "cpu",
            "impl",
            f"'c' steps MuJoCo's C engine on the host, for a CPU device, not {platform} (each step would copy "
            "the envs to the host and back); use impl='warp' or 'auto' (or JAX_PLATFORMS=cpu)",
        )
    if impl == "warp":
        require(
            warp_available(),
            "impl",
            "'warp' needs MuJoCo Warp's runtime warp-lang 1.18.0: pip install -e '.[warp]' "
            "(or impl='c'/'jax'/'auto')",
        )
        require(
            cuda_default() or platform == "cpu",
            "impl",
            f"'warp' runs on CUDA GPUs and the CPU, not on {platform}; use impl='jax'",
        )
    return impl


def check_model(model: mujoco.MjModel, impl: str) -> None:
    """Raises ``ValueError`` unless :func:`substep` on ``impl`` reproduces ``mj_step`` for ``model``.

    MJX-JAX (the weld correction): the Euler integrator, no sensors, equality
    constraints that are all body-to-body welds (their rows come first in the
    constraint arrays), and no cylinder-box pair (MJX-JAX has no collision
    function for it). MJX-Warp: contacts and rows that ``model.bounds`` can bound.
    MuJoCo C: any model (it is ``mj_step``).
    """
    if impl not in IMPLS:
        raise ValueError(f"physics implementation must be one of {IMPLS}, got {impl!r}")
    if impl == "c":
        return
    if impl == "warp":
        bounds(model)
        return
    types = [{int(model.geom_type[model.pair_geom1[p]]), int(model.geom_type[model.pair_geom2[p]])} for p in range(model.npair)]
    if {int(mujoco.mjtGeom.mjGEOM_CYLINDER), int(mujoco.mjtGeom.mjGEOM_BOX)} in types:
        raise ValueError("MJX-JAX has no cylinder-box collision: use the Slide puck prism (puck='prism') or impl='c' or 'warp'")
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        raise ValueError("envs.fetch.physics.substep implements the Euler integrator only")
    if model.nsensor:
        raise ValueError("envs.fetch.physics.substep does not compute sensors")
    if not np.all(model.eq_type == mujoco.mjtEq.mjEQ_WELD) or not np.all(model.eq_objtype == mujoco.mjtObj.mjOBJ_BODY):
        raise ValueError("envs.fetch.physics.substep corrects body-to-body weld equalities only")


def place(model: mujoco.MjModel, data: mujoco.MjData, impl: str, worlds: int) -> tuple[mjx.Model | Engine, mjx.Data]:
    """``model`` and ``data`` on the default device for ``impl``.

    MuJoCo C: a ``c_engine.Engine`` of ``model`` and ``c_engine.put_data``'s ``mjx.Data``.
    MJX-Warp: the contact pool holds ``bounds(model).contacts`` per world for
    ``worlds`` worlds stepped in one call (every vmapped axis multiplied), the
    constraint arrays ``bounds(model).rows`` per world, and only lossy overflows
    print a warning (not the solver reaching its iteration limits).
    """
    if impl == "c":
        return Engine(model), put_data(model, data)
    if impl == "jax":
        return mjx.put_model(model, impl="jax"), mjx.put_data(model, data, impl="jax")
    import warp

    warp.config.quiet = True  # no start-up banner
    warp.config.log_level = max(warp.config.log_level, warp.LOG_WARNING)  # no line per loaded kernel module
    b = bounds(model)
    m = mjx.put_model(model, impl="warp")
    m = m.tree_replace({"opt._impl.warn_overflow": LOSSY_OVERFLOW})
    d = mjx.put_data(model, data, impl="warp", naconmax=b.contacts * worlds, njmax=b.rows)
    return m, d


def fresh(template: mjx.Data) -> mjx.Data:
    """``template`` (from :func:`place`) with MJX-Warp's shared contact pool made anew inside the trace.

    The pool (``contact``, ``nacon``, ...: one set of arrays for every world of a
    call) is rewritten by each collision pass, so zeros do; building them here
    keeps hundreds of MB of pool out of the compiled program's constants.
    """
    if template.impl != mjx.Impl.WARP:
        return template

    def leaf(path, x):
        return jnp.zeros(x.shape, x.dtype) if tree_path_to_attr_str(path) in DATA_NON_VMAP else x

    return jax.tree_util.tree_map_with_path(leaf, template)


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
    """One ``mj_step``: MJX-Warp's ``mjx.step``, or MJX-JAX's with the C engine's weld reference
    correction (see the module docstring)."""
    if m.impl == mjx.Impl.WARP:
        return mjx.step(m, d)
    d = mjx.fwd_position(m, d)
    d = mjx.fwd_velocity(m, d)
    d = correct_reference(m, d)
    d = mjx.fwd_actuation(m, d)
    d = mjx.fwd_acceleration(m, d)
    d = mjx.solve(m, d)
    return mjx.euler(m, d)


def advance(m: mjx.Model | Engine, d: mjx.Data, n_substeps: int, pin: np.ndarray) -> mjx.Data:
    """``n_substeps`` calls of ``mj_step`` (:func:`substep` on MJX) from ``d``; then, when ``pin`` (qpos
    addresses) is not empty, those qpos set to 0 and the forward pass that refreshes what the observation
    and the next control read (MuJoCo C: ``mj_forward``; MJX: kinematics and ``com_pos``)."""
    if isinstance(m, Engine):
        return m.run(d, n_substeps, tuple(pin))
    d = jax.lax.fori_loop(0, n_substeps, lambda _, x: substep(m, x), d)
    if len(pin):
        # the next substep recomputes everything else
        d = d.replace(qpos=d.qpos.at[pin].set(0.0))
        d = mjx.com_pos(m, mjx.kinematics(m, d))
    return d


def forward(m: mjx.Model | Engine, d: mjx.Data) -> mjx.Data:
    """``mj_forward`` (MJX: ``mjx.forward``) at ``d``'s state."""
    return m.run(d, 0) if isinstance(m, Engine) else mjx.forward(m, d)


def clear_overflow(d: mjx.Data) -> mjx.Data:
    """``d`` with MJX-Warp's overflow flags cleared (MJX-JAX data: unchanged)."""
    if d.impl != mjx.Impl.WARP:
        return d
    return d.tree_replace({"_impl.overflow": jnp.zeros_like(d._impl.overflow)})


def overflowed(d: mjx.Data) -> jax.Array:
    """True where MJX-Warp dropped contacts or constraint rows since :func:`clear_overflow` (MJX-JAX: False).

    Per world inside ``vmap``; one contact pool serves every world of a call, so
    when it overflows every world of the call is flagged.
    """
    if d.impl != mjx.Impl.WARP:
        return jnp.zeros((), bool)
    return (d._impl.overflow & LOSSY_OVERFLOW) != 0
