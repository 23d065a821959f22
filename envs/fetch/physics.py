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


class CapsuleAsCylinder:
    """Contacts of boxes with a capsule geom turned into contacts with the cylinder of the same radius and
    half-length (MJX 3.11 has box-capsule, `capsule_convex`, but no box-cylinder).

    The signed distance of two convex shapes is the largest separation over all directions, and along a
    direction u a box and the cylinder are separated by ``(c_box - c_cyl).u - support_box(u) -
    support_cyl(u)``. `capsule_convex` gives one direction per contact, its normal n; the capsule's support
    along n exceeds the cylinder's by ``radius * (1 - |n_perp|)`` (|n_perp|: n's part across the axis, the
    cap point versus the rim or flat end), so the separation along n is the contact's distance plus that.
    The axis gives a second direction, the flat end facing the box, where the separation is exact and
    cheap. Each contact takes the larger of the two: a side contact is unchanged (n across the axis; the two
    rim points of `capsule_convex` are the cylinder's line contact), a box over the flat end touches it
    where the end is, not `radius` higher on the cap, and a box beside and above the end does not touch the
    cap at all. The end is used for a pair when the box's footprint reaches over the disc and the end's
    separation exceeds every slot's (also when `capsule_convex` found nothing: it misses a box whose face
    dips below the end while the axis is outside that face); its normal is the axis, its point above the
    box's centre (clipped to the disc) midway across the gap, in the pair's first slot (a second would
    double the row). Beside the disc a slot keeps its normal and takes the larger of the two separations.
    The result is a lower bound of the true distance that equals it for side and end contacts
    (``tests/test_fetch_slide_contacts.py``); near the rim, diagonally, a contact can start early.

    `capsule_convex` also finds contacts only between overlapping shapes (the pairs' margin ignored, as
    MJX's box-box test), so for collision detection the capsule's radius is grown by `margin`
    (`collision_model`; exact for a capsule, a segment's Minkowski shell) and `margin` added back.
    """

    END_DEPTH = 1e-3
    """m: the end is used only for boxes whose lowest point is at most this far below it (a contact's depth)."""

    def __init__(self, model: mujoco.MjModel, geom: int, margin: float):
        if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_CAPSULE:
            raise NotImplementedError("CapsuleAsCylinder needs a capsule geom")
        partners = {int(g) for i in range(model.npair) for g in (model.pair_geom1[i], model.pair_geom2[i])
                    if geom in (int(model.pair_geom1[i]), int(model.pair_geom2[i])) and int(g) != geom}
        if any(model.geom_type[g] != mujoco.mjtGeom.mjGEOM_BOX for g in partners):
            raise NotImplementedError("CapsuleAsCylinder handles box partners only")
        if np.any(model.geom_contype[geom] | model.geom_conaffinity[geom]):
            raise NotImplementedError("the capsule must collide through explicit pairs only")
        self.geom = int(geom)
        self.radius = float(model.geom_size[geom, 0])
        self.half_length = float(model.geom_size[geom, 1])
        self.margin = float(margin)
        self.box_size = np.asarray(model.geom_size, np.float64)

    def collision_model(self, mx: mjx.Model) -> mjx.Model:
        """`mx` with the capsule's radius grown by `margin` (NumPy, then one transfer: no XLA compile)."""
        size = np.array(mx.geom_size)
        size[self.geom, 0] += size.dtype.type(self.margin)
        return mx.replace(geom_size=jax.device_put(size))

    def apply(self, d: mjx.Data) -> mjx.Data:
        c = d._impl.contact
        ncon = c.dist.shape[0]
        if ncon == 0:
            return d
        mine = (c.geom1 == self.geom) | (c.geom2 == self.geom)
        other = jnp.where(c.geom1 == self.geom, c.geom2, c.geom1)
        n = c.frame[:, 0, :]
        centre = d.geom_xpos[self.geom]
        axis = d.geom_xmat[self.geom][:, 2]
        r, h = self.radius, self.half_length

        # along the contact normal: the capsule's distance (margin added back) plus the cap-to-rim difference;
        # a slot `capsule_convex` filled reports an overlap of the grown capsule (dist <= 0)
        found = mine & (c.dist <= 0.0)
        along = jnp.clip(jnp.abs(n @ axis), 0.0, 1.0)
        across = jnp.sqrt(jnp.maximum(1.0 - along * along, 0.0))
        sep_n = c.dist + self.margin + r * (1.0 - across)

        # along the axis: the flat end that faces the box
        box_c = d.geom_xpos[other]
        box_m = d.geom_xmat[other]  # (ncon, 3, 3), columns = box axes
        size = jnp.asarray(self.box_size, c.dist.dtype)[other]
        rel = box_c - centre
        height = rel @ axis
        side = jnp.where(height >= 0, 1.0, -1.0)
        cosines = jnp.einsum("cji,j->ci", box_m, axis)  # the box axes' components along the cylinder's axis
        sep_end = jnp.abs(height) - jnp.sum(jnp.abs(cosines) * size, axis=-1) - h
        # over the disc: the box's footprint (its two axes most across the cylinder's, a rectangle) reaches
        # within `radius` of the axis
        up = jnp.argmax(jnp.abs(cosines), axis=-1)
        local = jnp.einsum("cji,cj->ci", box_m, rel)  # the cylinder centre's offset in box coordinates (negated)
        outside = jnp.maximum(jnp.abs(local) - size, 0.0) * (jnp.arange(3)[None, :] != up[:, None])
        over = jnp.linalg.norm(outside, axis=-1) < r

        # per pair (its slots are consecutive): the best separation its found slots give
        same_pair = (c.geom1[:, None] == c.geom1[None, :]) & (c.geom2[:, None] == c.geom2[None, :])
        earlier = jnp.tril(jnp.ones((ncon, ncon), bool), k=-1)
        first = ~jnp.any(same_pair & earlier, axis=1)
        pair_best = jnp.max(jnp.where(same_pair & found[None, :], sep_n[None, :], -jnp.inf), axis=1)
        # only a box that is at most `END_DEPTH` below the end: deeper, a side hit (the hand is fast, its
        # penetration a few mm) would turn into a vertical push
        shallow = sep_end > -self.END_DEPTH
        end = mine & over & shallow & (sep_end > pair_best)

        flat = rel - height[:, None] * axis
        flat_len = jnp.linalg.norm(flat, axis=-1, keepdims=True)
        flat = flat * jnp.minimum(1.0, r / jnp.maximum(flat_len, 1e-9))
        end_pos = centre + flat + (side * (h + 0.5 * sep_end))[:, None] * axis
        sign = jnp.where(c.geom1 == self.geom, 1.0, -1.0)  # MuJoCo's normal points from geom1 to geom2
        end_frame = jax.vmap(mjx_math.make_frame)((sign * side)[:, None] * axis).astype(c.frame.dtype)

        # a side contact beside (not over) the disc: the better of the two lower bounds
        side_dist = jnp.where(over | ~shallow, sep_n, jnp.maximum(sep_n, sep_end))
        toward = jnp.where(jnp.sum((centre - c.pos) * n, axis=-1) >= 0, 1.0, -1.0)  # n's sign towards the axis
        side_pos = c.pos + (0.5 * (side_dist - c.dist) * toward)[:, None] * n

        dist = jnp.where(end, jnp.where(first, sep_end, 1.0), jnp.where(found, side_dist, c.dist))
        pos = jnp.where(end[:, None], end_pos, jnp.where(found[:, None], side_pos, c.pos))
        frame = jnp.where(end[:, None, None], end_frame, c.frame)
        return d.tree_replace({"_impl.contact.pos": pos, "_impl.contact.dist": dist, "_impl.contact.frame": frame})


class ObjectIsland:
    """Solves a free object's contacts as their own constraint island when nothing else touches it.

    C MuJoCo (3.11) splits the constraint problem into islands and solves each with its own Newton iterations
    and line search. MJX (JAX) solves one global problem with one line search per iteration. For Slide's puck
    (friction 0.1 on a pyramidal cone, whose 4 rows per contact are then nearly parallel) that shared line
    search, in float32 and dominated by the arm's weld and finger-table contacts, leaves the puck's forces
    unconverged (e.g. 34 N of support for 19.6 N of weight right after a reset): the puck rocks, bounces and
    wanders by itself, by up to 15 cm in 50 steps, and a light touch of a finger launches it. After the
    global solve, this re-solves the object's rows (all rows acting on its 6 dofs) for the object's
    accelerations with a small exact Newton method of its own; rows that also act on the hand use the
    hand's acceleration from the global solution as known (one block Gauss-Seidel step). The object's dofs
    and rows take that solution; the rest keeps the global one.

    The object's rows are gathered first (at most `max_rows`, in row order): the solve works on those
    instead of every constraint row of the model (Slide: <= 64 of 207; its puck has at most 50 potential
    rows, 4 foot and 4 floor contacts of 4 pyramidal rows and 3 hand contacts of 6, and at most 28 were
    active in scripted episodes).
    """

    def __init__(self, model: mujoco.MjModel, joint: str, newton_iterations: int = 6, bisections: int = 24,
                 max_rows: int = 64):
        jnt = model.joint(joint)
        if jnt.type[0] != mujoco.mjtJoint.mjJNT_FREE:
            raise NotImplementedError("the object island is defined by a free joint")
        if model.opt.cone != mujoco.mjtCone.mjCONE_PYRAMIDAL:
            raise NotImplementedError("the object island solver handles pyramidal cones only")
        adr = int(jnt.dofadr[0])
        self.dof_idx = np.arange(adr, adr + 6)
        self.dofs = np.zeros(model.nv, bool)
        self.dofs[self.dof_idx] = True
        self.newton_iterations = int(newton_iterations)
        self.bisections = int(bisections)
        self.max_rows = int(max_rows)

    def _solve(self, mass, jac, aref, dfac, a_smooth, a0):
        """min_a 1/2 (a - a_s)' M (a - a_s) + sum_i 1/2 D_i min(J_i a - aref_i, 0)^2 (the pyramidal cost).

        Newton steps with an exact line search: along a direction p the cost is convex and piecewise
        quadratic in t, so its derivative g0 + t p'Mp + sum_i D_i (J p)_i min(J_i a - aref_i + t (J p)_i, 0)
        is bisected on [0, 2]; the products it needs are formed once per direction, and the bisection is
        unrolled (no loop: a fixed, short sequence of small elementwise operations)."""

        def newton(a, _):
            jar = jac @ a - aref
            active = (jar < 0).astype(a.dtype)
            grad = mass @ (a - a_smooth) + jac.T @ (dfac * active * jar)
            hess = mass + (jac.T * (dfac * active)) @ jac
            p = -jnp.linalg.solve(hess, grad)
            jp = jac @ p
            g0 = p @ (mass @ (a - a_smooth))
            pmp = p @ (mass @ p)
            djp = dfac * jp

            def bisect(bounds, _):
                lo, hi = bounds
                mid = 0.5 * (lo + hi)
                neg = g0 + mid * pmp + jnp.sum(djp * jnp.minimum(jar + mid * jp, 0.0)) < 0
                return (jnp.where(neg, mid, lo), jnp.where(neg, hi, mid)), None

            hi0 = jnp.asarray(2.0, a.dtype)
            bounds = (jnp.zeros((), a.dtype), hi0)
            (lo, hi), _ = jax.lax.scan(bisect, bounds, None, length=self.bisections, unroll=True)
            return a + 0.5 * (lo + hi) * p, None

        a, _ = jax.lax.scan(newton, a0, None, length=self.newton_iterations)
        jar = jac @ a - aref
        return a, -dfac * jnp.minimum(jar, 0.0)

    def apply(self, m: mjx.Model, d_pre: mjx.Data, d_global: mjx.Data) -> mjx.Data:
        """`d_pre`: data before the solve; `d_global`: after the global solve. Returns the combined data."""
        jac = d_pre._impl.efc_J
        nefc = jac.shape[0]
        if nefc == 0:
            return d_global
        dofs = jnp.asarray(self.dofs)
        row = jnp.arange(nefc)
        inequality = row >= (d_pre._impl.ne + d_pre._impl.nf)
        rows = jnp.any((jac != 0) & dofs, axis=1) & inequality
        # the object's rows first, in row order (a float key: top_k of the mask, ties broken by position)
        _, sel = jax.lax.top_k(rows.astype(jnp.float32) - row.astype(jnp.float32) / nefc, min(nefc, self.max_rows))
        picked = rows[sel]
        jac_rows = jac[sel]
        # Rows that also act on other dofs (hand on the object): their other-dof part is taken from the
        # global solution, as a known acceleration (a block Gauss-Seidel step; the hand is driven by the
        # far stiffer weld and arm, whose solution the global solver does get right).
        offset = jac_rows @ jnp.where(dofs, 0.0, d_global.qacc)
        idx = jnp.asarray(self.dof_idx)
        mass = mjx.full_m(m, d_pre)[idx][:, idx]
        dfac = jnp.where(picked, d_pre._impl.efc_D[sel], 0.0)
        a_obj, f_obj = self._solve(
            mass, jac_rows[:, idx], d_pre._impl.efc_aref[sel] - offset, dfac, d_pre.qacc_smooth[idx],
            d_global.qacc[idx],
        )
        qacc = d_global.qacc.at[idx].set(a_obj)
        qfrc = d_global.qfrc_constraint.at[idx].set(jac_rows[:, idx].T @ f_obj)
        global_force = d_global._impl.efc_force
        force = global_force.at[sel].set(jnp.where(picked, f_obj, global_force[sel]))
        return d_global.tree_replace({"qacc": qacc, "qfrc_constraint": qfrc, "_impl.efc_force": force})


class BoxBoxContacts:
    """Makes MJX's box-box contacts what C MuJoCo reports: margin honoured, no duplicates, mid-depth points.

    MJX's box-box test (SAT + face clipping, 4 contact slots per pair) differs from C MuJoCo's in three
    ways that matter for the Fetch finger and palm boxes (margin 0.001) against the table and the block:

    * it finds contacts only between overlapping boxes, so the geoms' margin is ignored: C MuJoCo starts the
      contact 1 mm before touch. Here the margin-carrying boxes are inflated by their margin for collision
      detection only (`collision_model`), and the margin is added back to the reported distance.
    * when the clipped polygon has fewer than 4 distinct points, it fills the slots with copies of the same
      point, each an active contact; copies are extra constraint rows, i.e. a stiffer contact (at the first
      touch of a finger on the block, enough to kick the block away). Copies are switched off, for every
      pair type (MJX's box-mesh and mesh-mesh tests do the same).
    * it reports each point on the reference face; C MuJoCo (and the other MJX colliders) report the point
      halfway between the two surfaces. The reference face is found per point (the box whose surface it
      lies on) and the point is moved to mid-depth.
    """

    def __init__(self, model: mujoco.MjModel):
        self.is_box = np.asarray(model.geom_type == mujoco.mjtGeom.mjGEOM_BOX)
        self.size = np.asarray(model.geom_size, np.float64)
        margin = np.asarray(model.geom_margin, np.float64)
        if np.any(np.asarray(model.geom_gap) != 0):
            raise NotImplementedError("geom gap is not handled")
        self.inflate = np.where(self.is_box, margin, 0.0)

    def collision_model(self, mx: mjx.Model) -> mjx.Model:
        """`mx` with the margin-carrying boxes grown by their margin (used by collision detection only). NumPy in
        `mx`'s dtype, then one transfer: no XLA compile, and the bits eager JAX gives (one multiply by 0 or 1, one
        correctly rounded add per entry)."""
        size = np.asarray(mx.geom_size)
        grow = self.inflate.astype(size.dtype)[:, None] * self.is_box[:, None]
        return mx.replace(geom_size=jax.device_put(size + grow))

    def apply(self, d: mjx.Data) -> mjx.Data:
        c = d._impl.contact
        ncon = c.dist.shape[0]
        if ncon == 0:
            return d
        is_box = jnp.asarray(self.is_box)
        infl = jnp.asarray(self.inflate, c.dist.dtype)
        m1, m2 = infl[c.geom1], infl[c.geom2]
        both = is_box[c.geom1] & is_box[c.geom2]
        raw = c.dist  # distance between the grown boxes
        dist = raw + m1 + m2  # distance between the true surfaces
        active = dist < c.includemargin

        # copies: same pair, same point, an earlier active slot
        same_pair = (c.geom1[:, None] == c.geom1[None, :]) & (c.geom2[:, None] == c.geom2[None, :])
        same_point = jnp.all(jnp.abs(c.pos[:, None, :] - c.pos[None, :, :]) <= 1e-7, axis=-1)
        earlier = jnp.tril(jnp.ones((ncon, ncon), bool), k=-1)
        copy = jnp.any(same_pair & same_point & earlier & active[None, :], axis=1)
        dist = jnp.where(copy, jnp.maximum(c.includemargin, 0.0) + 1.0, dist)

        # mid-depth points between the true surfaces
        n = c.frame[:, 0, :]
        size = jnp.asarray(self.size, c.pos.dtype) + infl[:, None]

        def box_sdf(g):
            local = jnp.einsum("cji,cj->ci", d.geom_xmat[g], c.pos - d.geom_xpos[g])
            q = jnp.abs(local) - size[g]
            return jnp.linalg.norm(jnp.maximum(q, 0.0), axis=-1) + jnp.minimum(jnp.max(q, axis=-1), 0.0)

        on_geom1 = jnp.abs(box_sdf(c.geom1)) <= jnp.abs(box_sdf(c.geom2))
        shift = jnp.where(on_geom1, 0.5, -0.5) * raw + 0.5 * (m2 - m1)
        pos = jnp.where((both & active)[:, None], c.pos + shift[:, None] * n, c.pos)
        return d.tree_replace({"_impl.contact.pos": pos, "_impl.contact.dist": dist})


def make_step(
    model: mujoco.MjModel,
    mjx_model: mjx.Model,
    contact_fixes: Sequence = (),
    island: "ObjectIsland | None" = None,
):
    """``mjx.step`` (Euler) with C MuJoCo's weld J̇v term: ``step(data) -> data``.

    `contact_fixes`: objects with ``apply(data) -> data`` run between collision detection and constraint
    construction (`BoxBoxContacts`, `FootprintGate`); `island`: an `ObjectIsland` re-solved after the solver.
    """
    if model.opt.integrator != mujoco.mjtIntegrator.mjINT_EULER:
        raise NotImplementedError("the Fetch models use the Euler integrator")
    jdotv = WeldJdotv(model)
    m = mjx_model
    contact_fixes = tuple(contact_fixes)
    m_collision = m
    for fix in contact_fixes:
        if hasattr(fix, "collision_model"):
            m_collision = fix.collision_model(m_collision)

    def fwd_position(d: mjx.Data) -> mjx.Data:
        # mjx.fwd_position, with the contact fixes between collision and constraint construction.
        d = mjx.kinematics(m, d)
        d = mjx.com_pos(m, d)
        d = mjx.camlight(m, d)
        d = mjx.tendon(m, d)
        d = mjx.crb(m, d)
        d = mjx.tendon_armature(m, d)
        d = mjx.factor_m(m, d)
        d = mjx.collision(m_collision, d)
        for fix in contact_fixes:
            d = fix.apply(d)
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
        solved = mjx.solve(m, d)
        if island is not None:
            solved = island.apply(m, d, solved)
        return mjx.sensor_acc(m, solved)

    def step(d: mjx.Data) -> mjx.Data:
        return mjx.euler(m, forward(d))

    step.forward = forward
    return step
