"""One MJX physics substep that matches C MuJoCo 3.11 on the Fetch models (mocap weld included).

Since MuJoCo 3.7 (commit 412cee2, "Add Jdot correction for connect and weld constraints") C MuJoCo
subtracts the centripetal/Coriolis term J̇v from the reference acceleration ``efc_aref`` of connect and
weld equality rows (``mj_Jdotv`` in ``engine_core_constraint.c``). MJX's JAX implementation (3.11) does not
(its own tests damp velocities "to minimize Jdotv effect (not in MJX)"). The Fetch arm is driven through a
mocap weld, so without the term the gripper lags differently: ~0.4 mm per env step, ~2 cm after 50 random
steps (measured in docs/ENV_FETCH.md). `step` is ``mjx.step`` (Euler) with that term added for the weld
rows; with it, MJX in float64 follows C MuJoCo to machine precision on Reach (1e-15 in qpos after 200
substeps; measured in docs/ENV_FETCH.md).

The term is computed for body-to-body welds, which is what the Fetch models have (one weld, mocap to
gripper); `WeldJdotv.__init__` refuses anything else. Layout facts relied on (checked at construction):
MJX orders equality rows first (connect, then weld), 6 rows per weld.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src import support as mjx_support


def _deriv_quat(quat: jax.Array, omega: jax.Array) -> jax.Array:
    """``mju_derivQuat``: 0.5 * (0, omega) * quat, the derivative of `quat` under world-frame angular velocity omega."""
    return 0.5 * mjx_math.quat_mul(jnp.concatenate([jnp.zeros((1,), omega.dtype), omega]), quat)


class WeldJdotv:
    """Computes and applies C MuJoCo's J̇v correction to the weld rows of ``efc_aref``."""

    def __init__(self, model: mujoco.MjModel):
        weld = mujoco.mjtEq.mjEQ_WELD
        if np.any(model.eq_type == mujoco.mjtEq.mjEQ_CONNECT):
            raise NotImplementedError("connect equalities are not handled (the Fetch models have none)")
        self.eq_ids = np.nonzero(model.eq_type == weld)[0]
        for i in self.eq_ids:
            if model.eq_objtype[i] != mujoco.mjtObj.mjOBJ_BODY:
                raise NotImplementedError("only body-to-body welds are handled (the Fetch weld is)")
        self.body1 = np.asarray(model.eq_obj1id[self.eq_ids])
        self.body2 = np.asarray(model.eq_obj2id[self.eq_ids])

    def correction(self, m: mjx.Model, d: mjx.Data) -> jax.Array:
        """J̇v of every weld, (6 * nweld,): what C subtracts from the rows' ``efc_aref``. Needs cvel/cdof_dot."""

        def one(eq, b1, b2):
            data = m.eq_data[eq]
            pos1 = d.xmat[b1] @ data[3:6] + d.xpos[b1]
            pos2 = d.xmat[b2] @ data[0:3] + d.xpos[b2]
            jp1, jr1 = mjx_support.jac_dot(m, d, pos1, b1)
            jp2, jr2 = mjx_support.jac_dot(m, d, pos2, b2)
            trans = d.qvel @ jp1 - d.qvel @ jp2

            relpose, torquescale = data[6:10], data[10]
            q0r = mjx_math.quat_mul(d.xquat[b1], relpose)
            negq1 = mjx_math.quat_inv(d.xquat[b2])
            omega1, omega2 = d.cvel[b1, :3], d.cvel[b2, :3]
            domega = omega1 - omega2
            qdot0r = mjx_math.quat_mul(_deriv_quat(d.xquat[b1], omega1), relpose)
            negqdot1 = mjx_math.quat_inv(_deriv_quat(d.xquat[b2], omega2))
            djrdv = d.qvel @ jr1 - d.qvel @ jr2
            t1 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negqdot1, domega), q0r)
            t2 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negq1, djrdv), q0r)
            t3 = mjx_math.quat_mul(mjx_math.quat_mul_axis(negq1, domega), qdot0r)
            rot = 0.5 * (t1 + t2 + t3)[1:] * torquescale
            active = d.eq_active[eq].astype(trans.dtype)
            return jnp.concatenate([trans, rot]) * active

        rows = [one(int(e), int(b1), int(b2)) for e, b1, b2 in zip(self.eq_ids, self.body1, self.body2)]
        return jnp.concatenate(rows) if rows else jnp.zeros((0,))

    def apply(self, m: mjx.Model, d: mjx.Data) -> mjx.Data:
        if not len(self.eq_ids):
            return d
        corr = self.correction(m, d)
        aref = d._impl.efc_aref
        return d.tree_replace({"_impl.efc_aref": aref.at[: corr.shape[0]].add(-corr.astype(aref.dtype))})


@dataclasses.dataclass(frozen=True)
class FootprintGate:
    """Contacts of `geom_a` with `geom_b` count only where the contact point's xy lies in a world rectangle.

    Used for Slide's table top, which is a plane for the puck (MJX's box-mesh test is unreliable for a flat
    puck resting on a box, see docs/ENV_FETCH.md): outside the table's footprint the plane does not exist.
    """

    geom_a: int
    geom_b: int
    centre_xy: Sequence[float]
    half_xy: Sequence[float]

    def apply(self, d: mjx.Data) -> mjx.Data:
        c = d._impl.contact
        pair = ((c.geom1 == self.geom_a) & (c.geom2 == self.geom_b)) | (
            (c.geom1 == self.geom_b) & (c.geom2 == self.geom_a)
        )
        centre = jnp.asarray(self.centre_xy, c.pos.dtype)
        half = jnp.asarray(self.half_xy, c.pos.dtype)
        inside = jnp.all(jnp.abs(c.pos[:, :2] - centre) <= half, axis=-1)
        dist = jnp.where(pair & ~inside, jnp.ones_like(c.dist), c.dist)
        return d.tree_replace({"_impl.contact.dist": dist})


def make_step(model: mujoco.MjModel, mjx_model: mjx.Model, gates: Sequence[FootprintGate] = ()):
    """``mjx.step`` (Euler) with C MuJoCo's weld J̇v term and optional contact `gates`: ``step(data) -> data``."""
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        raise NotImplementedError("the Fetch models use the Euler integrator")
    jdotv = WeldJdotv(model)
    m = mjx_model
    gates = tuple(gates)

    def fwd_position(d: mjx.Data) -> mjx.Data:
        # mjx.fwd_position, with the contact gates between collision and constraint construction.
        d = mjx.kinematics(m, d)
        d = mjx.com_pos(m, d)
        d = mjx.camlight(m, d)
        d = mjx.tendon(m, d)
        d = mjx.crb(m, d)
        d = mjx.tendon_armature(m, d)
        d = mjx.factor_m(m, d)
        d = mjx.collision(m, d)
        for gate in gates:
            d = gate.apply(d)
        d = mjx.make_constraint(m, d)
        return mjx.transmission(m, d)

    def forward(d: mjx.Data) -> mjx.Data:
        # mjx.forward, with the J̇v correction between the velocity stage (cvel, cdof_dot) and the solver.
        d = fwd_position(d)
        d = mjx.sensor_pos(m, d)
        d = mjx.fwd_velocity(m, d)
        d = mjx.sensor_vel(m, d)
        d = jdotv.apply(m, d)
        d = mjx.fwd_actuation(m, d)
        d = mjx.fwd_acceleration(m, d)
        if d._impl.efc_J.size == 0:
            return d.replace(qacc=d.qacc_smooth)
        d = mjx.solve(m, d)
        return mjx.sensor_acc(m, d)

    def step(d: mjx.Data) -> mjx.Data:
        return mjx.euler(m, forward(d))

    step.forward = forward
    return step
