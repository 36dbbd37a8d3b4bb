"""MuJoCo's C engine inside the jitted env step (``impl="c"``): ``mujoco.batch`` behind ``jax.pure_callback``.

A control step's substeps are one host callback for every env of a vmapped
call (``vmap_method="broadcast_all"``: seeds x envs arrive as one batch). The
envs' ``mjSTATE_INTEGRATION`` rows (time, qpos, qvel, act, the warm start
``qacc_warmstart``, ctrl, applied forces, ``eq_active``, mocap pose), packed
from the ``mjx.Data`` fields of the same names, are loaded into a
``mujoco.batch.Batch`` of that many simulations, which runs ``mj_step`` on a
thread pool of one thread per host core, kept alive between calls (one
``Batch`` per call size). The rows come back with the derived fields the env
reads (``DERIVED``), which, as after ``mj_step``, describe the state before
the last substep. ``mujoco.batch`` is bit-identical to ``mj_step`` on one
``MjData`` per env at any thread count, so with float64 state
(``jax_enable_x64``) a control step is ``mj_step``'s exactly; in float32 the
state is rounded to float32 between control steps (``docs/TRAINING.md`` says
what that costs).

``mujoco.rollout`` cannot carry a control step into the next: its state rows
(``mjSTATE_FULLPHYSICS``) leave out the warm start, which the solver's 10
iterations start from, and it returns no derived fields.

The ``mjx.Data`` of a ``"c"`` env holds no contacts or constraint rows (MuJoCo
C keeps its own, per call): only the state and ``DERIVED`` are current; the
other derived fields keep the values of the reset state's forward pass.
A simulation MuJoCo C finds unstable (it resets such a simulation itself, with
a bad qpos / qvel / qacc warning) comes back with a NaN qvel, so the env's
divergence guard replaces it and counts it.
"""

from __future__ import annotations

import copy
import functools
import os
import threading

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import batch as mj_batch
from mujoco import mjx

# mjSTATE_INTEGRATION's components, in its order, by the MjData / mjx.Data field that holds each
STATE = (
    ("time", mujoco.mjtState.mjSTATE_TIME),
    ("qpos", mujoco.mjtState.mjSTATE_QPOS),
    ("qvel", mujoco.mjtState.mjSTATE_QVEL),
    ("act", mujoco.mjtState.mjSTATE_ACT),
    ("history", mujoco.mjtState.mjSTATE_HISTORY),
    ("qacc_warmstart", mujoco.mjtState.mjSTATE_WARMSTART),
    ("ctrl", mujoco.mjtState.mjSTATE_CTRL),
    ("qfrc_applied", mujoco.mjtState.mjSTATE_QFRC_APPLIED),
    ("xfrc_applied", mujoco.mjtState.mjSTATE_XFRC_APPLIED),
    ("eq_active", mujoco.mjtState.mjSTATE_EQ_ACTIVE),
    ("mocap_pos", mujoco.mjtState.mjSTATE_MOCAP_POS),
    ("mocap_quat", mujoco.mjtState.mjSTATE_MOCAP_QUAT),
    ("userdata", mujoco.mjtState.mjSTATE_USERDATA),
    ("plugin_state", mujoco.mjtState.mjSTATE_PLUGIN),
)
# the derived fields the Fetch env reads: the control law (gripper body pose) and the observation
DERIVED = ("xpos", "xquat", "site_xpos", "site_xmat", "subtree_com", "cdof")
# the warnings with which MuJoCo C resets a simulation it finds unstable
_UNSTABLE = [int(w) for w in (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL,
                              mujoco.mjtWarning.mjWARN_BADQACC)]  # fmt: skip


def host_threads() -> int:
    """The CPU cores this process may run on."""
    return len(os.sched_getaffinity(0))


def put_data(model: mujoco.MjModel, data: mujoco.MjData) -> mjx.Data:
    """``data`` as the ``mjx.Data`` a ``"c"`` env carries: every field of ``data`` but the contacts and
    constraint rows, which MJX-JAX's layout could not hold for every model (the Slide cylinder)."""
    free = copy.copy(model)
    free.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    d = copy.copy(data)
    mujoco.mj_forward(free, d)
    return mjx.put_data(free, d, impl="jax")


class Engine:
    """MuJoCo C stepping batches of one model; the ``sys`` of a ``"c"`` env (see the module docstring).

    Attributes:
      model: the ``mujoco.MjModel`` stepped.
      nthread: threads of each ``mujoco.batch.Batch`` (the host's cores).
    """

    def __init__(self, model: mujoco.MjModel, nthread: int | None = None):
        self.model = model
        self.nthread = host_threads() if nthread is None else nthread
        self._slices, start = {}, 0
        for name, bit in STATE:
            size = mujoco.mj_stateSize(model, int(bit))
            self._slices[name], start = slice(start, start + size), start + size
        if start != mujoco.mj_stateSize(model, int(mujoco.mjtState.mjSTATE_INTEGRATION)):
            raise ValueError("mjSTATE_INTEGRATION holds components that envs.fetch.c_engine.STATE does not list")
        self._batches: dict[int, mj_batch.Batch] = {}
        self._lock = threading.Lock()

    def _batch(self, n: int) -> mj_batch.Batch:
        if n not in self._batches:
            b = mj_batch.Batch(self.model, n, self.nthread)
            for name in DERIVED:
                b.bind(name)
            self._batches[n] = b
        return self._batches[n]

    def _host(
        self, rows: np.ndarray, nstep: int, pin: tuple[int, ...], shapes: tuple[tuple[int, ...], ...]
    ) -> tuple[np.ndarray, ...]:
        """Steps the ``[..., nstate]`` rows ``nstep`` substeps (0: a forward pass only), zeroes the ``pin``
        qpos and runs a forward pass; returns the new rows and ``DERIVED`` (one env's shapes: ``shapes``)."""
        lead, dtype = rows.shape[:-1], rows.dtype
        flat = np.asarray(rows, np.float64).reshape(-1, rows.shape[-1])
        with self._lock:
            b = self._batch(flat.shape[0])
            b.state[:] = flat
            unstable = np.zeros(flat.shape[0], bool)
            if nstep:
                b.warning[...] = 0  # the counters are kept per simulation across calls
                b.step(nstep=nstep)
                unstable = b.warning[:, _UNSTABLE, 1].sum(axis=1) > 0
            if pin or not nstep:
                b.bind("qpos")[:, list(pin)] = 0.0
                b.forward()
            out = b.state.copy()
            derived = [b.bind(name).copy() for name in DERIVED]
        out[unstable, self._slices["qvel"]] = np.nan
        shaped = [x.reshape(*lead, *shape) for shape, x in zip(shapes, derived)]
        return tuple(x.astype(dtype) for x in (out.reshape(*lead, -1), *shaped))

    def _pack(self, d: mjx.Data) -> jax.Array:
        """One env's ``mjSTATE_INTEGRATION`` row from ``d`` (in ``d``'s float dtype)."""
        dtype = d.qpos.dtype
        return jnp.concatenate([jnp.ravel(getattr(d, name)).astype(dtype) for name, _ in STATE])

    def _unpack(self, d: mjx.Data, row: jax.Array, derived: tuple[jax.Array, ...]) -> mjx.Data:
        """``d`` with its state from ``row`` and ``DERIVED`` from ``derived``."""
        fields = {}
        for name, part in self._slices.items():
            old = getattr(d, name)
            fields[name] = row[part].reshape(old.shape).astype(old.dtype)
        return d.replace(**fields, **dict(zip(DERIVED, derived)))

    def run(self, d: mjx.Data, nstep: int, pin: tuple[int, ...] = ()) -> mjx.Data:
        """``nstep`` calls of ``mj_step`` from ``d`` (0: ``mj_forward`` only), then, with ``pin``, those qpos
        set to 0 and ``mj_forward``; traceable, and under ``vmap`` one callback for the whole batch."""
        row = self._pack(d)
        shapes = (jax.ShapeDtypeStruct(row.shape, row.dtype),) + tuple(
            jax.ShapeDtypeStruct(getattr(d, name).shape, getattr(d, name).dtype) for name in DERIVED
        )
        pin = tuple(int(i) for i in pin)
        host = functools.partial(self._host, nstep=nstep, pin=pin, shapes=tuple(s.shape for s in shapes[1:]))
        row, *derived = jax.pure_callback(host, shapes, row, vmap_method="broadcast_all")
        return self._unpack(d, row, tuple(derived))

