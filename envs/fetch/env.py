"""The four Gymnasium-Robotics Fetch tasks (``Fetch{Reach,Push,Slide,PickAndPlace}-v4``) as MJX envs.

One env step is what ``MujocoFetchEnv.step`` does:

1. clip the action to [-1, 1]^4; ``pos_ctrl = a[:3] * 0.05``;
2. gripper (PickAndPlace only, the other tasks have no actuators): ``ctrl[i] = qpos[finger_i] + a[3]``;
3. mocap: ``mocap_pos = xpos[gripper_link] + pos_ctrl``, ``mocap_quat = xquat[gripper_link] + (1, 0, 1, 0)``
   (unnormalised; MuJoCo and MJX normalise it in kinematics), from the positions left by the previous step;
4. 20 physics substeps of 0.002 s (`mjx.step` plus C MuJoCo's weld J̇v term, see `envs.fetch.physics`); the
   ``substeps`` override takes fewer, longer ones with the same 0.04 s control period (docs/ENV_FETCH.md);
5. ``block_gripper`` tasks (Reach, Push, Slide): both finger joints set to 0, then positions recomputed
   (the original calls ``mj_forward``; only its position stage is observable, see `_refresh_positions`);
6. observation as ``generate_mujoco_observations`` (velocities x dt = 0.04), reward and ``is_success``.

Reset restores the state ``_env_setup`` reached (computed once with C MuJoCo on the original model), moves
the object to a random xy at least 0.1 from the gripper and samples a goal, with the original's ranges. The
setup state's position stage (what ``mjx.kinematics`` + ``mjx.com_pos`` give) is computed once, with C MuJoCo on
the host (`envs.fetch.positions`: no XLA compile; MJX's values to float32 rounding); a reset rewrites only
the entries that depend on the object's xy (`FetchEnv.reset_to`), which gives the state the full position
stage gives (`FetchEnv.reset_to_full`, the reference; tests/test_fetch_physics_options.py).

The goal is carried in ``obs["desired_goal"]``; ``info`` holds ``is_success`` only, with the same shape
after `reset` and `step`. The model is the original MJCF with the collision edits of
`envs.fetch.model.MJX_EDITS`; ``docs/ENV_FETCH.md`` lists and measures every deviation.
"""

from __future__ import annotations

import contextlib
import math
from typing import Dict

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from mujoco.mjx._src import math as mjx_math

from envs.core import GoalEnv, State, make_state
from envs.fetch import model as fm
from envs.fetch.physics import BoxBoxContacts, ObjectIsland, make_step
from envs.fetch.positions import position_stage
from tqc_platform import host_device
from tqc_platform.startup import timed_span

# rotations.mat2euler's threshold (4 x float64 eps), kept as in the original.
_EPS4 = float(np.finfo(np.float64).eps * 4.0)

# Defaults of the overrides. Solver settings: see docs/ENV_FETCH.md ("Solver iterations").
DEFAULT_SOLVER_ITERATIONS = 4
DEFAULT_LS_ITERATIONS = 8


def mat2euler(mat: jax.Array) -> jax.Array:
    """``gymnasium_robotics.utils.rotations.mat2euler`` in JAX: (..., 3, 3) rotation matrices -> (..., 3)."""
    cy = jnp.sqrt(mat[..., 2, 2] ** 2 + mat[..., 1, 2] ** 2)
    ok = cy > _EPS4
    z = jnp.where(ok, -jnp.arctan2(mat[..., 0, 1], mat[..., 0, 0]), -jnp.arctan2(-mat[..., 1, 0], mat[..., 1, 1]))
    y = -jnp.arctan2(-mat[..., 0, 2], cy)
    x = jnp.where(ok, -jnp.arctan2(mat[..., 1, 2], mat[..., 2, 2]), 0.0)
    return jnp.stack([x, y, z], axis=-1)


def goal_distance(goal_a: jax.Array, goal_b: jax.Array) -> jax.Array:
    return jnp.linalg.norm(goal_a - goal_b, axis=-1)


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    return int(value)


def _check_positive_float(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return value


class _FreeBody:
    """The position-stage entries of one free-jointed child of the world without children (the object).

    ``mjx.kinematics`` gives such a body ``xpos = qpos[:3]`` and ``xquat = normalize(qpos[3:7])``, and places its
    inertial frame, geoms and sites from them; ``mjx.com_pos`` gives it its own subtree centre of mass (it is
    its own root), the world's subtree centre of mass a mass-weighted share of it, and computes its cinert and
    its 6 cdof rows relative to that centre. `move` recomputes exactly these entries, with those functions'
    formulas, for a new xy (the orientation and z stay the cached state's); nothing else in the tree depends
    on the body. The world's subtree centre of mass is moved by the mass-weighted shift instead of re-summed
    over the tree (equal to float32 rounding; it is read by no observation and recomputed by every substep).
    """

    def __init__(self, model: mujoco.MjModel, joint: str):
        jnt = model.joint(joint)
        body = int(jnt.bodyid[0])
        if jnt.type[0] != mujoco.mjtJoint.mjJNT_FREE or int(model.body_jntnum[body]) != 1:
            raise NotImplementedError(f"{joint!r}: a body with one free joint is expected")
        if model.body_parentid[body] != 0 or np.any(model.body_parentid[1:] == body):
            raise NotImplementedError(f"{joint!r}: the body must be a child of the world, without children")
        self.body, self.joint = body, int(jnt.id)
        self.qpos = int(jnt.qposadr[0])
        self.dof = int(jnt.dofadr[0])
        self.geoms = np.nonzero(model.geom_bodyid == body)[0]
        self.sites = np.nonzero(model.site_bodyid == body)[0]
        self.mass = float(model.body_mass[body])
        self.world_share = self.mass / float(model.body_mass.sum())

    def move(self, m: mjx.Model, d: mjx.Data, xy: jax.Array) -> mjx.Data:
        b, a = self.body, self.qpos
        qpos = d.qpos.at[a : a + 2].set(xy)
        pos = qpos[a : a + 3]
        quat, xmat = d.xquat[b], d.xmat[b]
        place = jax.vmap(lambda local: pos + mjx_math.rotate(local, quat))
        xipos = pos + mjx_math.rotate(m.body_ipos[b], quat)
        mass = m.body_mass[b]
        com = (xipos * mass) / jnp.maximum(mass, mujoco.mjMINVAL)
        world_com = d.subtree_com[0] + (com - d.subtree_com[b]) * self.world_share

        # cinert (com_pos's inert_com): inertia about the subtree com, in the world frame
        off = xipos - com
        h = jnp.cross(off, -jnp.eye(3))
        inert = mjx_math.matmul_unroll(d.ximat[b] * m.body_inertia[b], d.ximat[b].T)
        inert = inert + mjx_math.matmul_unroll(h, h.T) * mass
        inert = inert[(np.array([0, 1, 2, 0, 0, 1]), np.array([0, 1, 2, 1, 2, 2]))]
        cinert = jnp.concatenate([inert, off * mass, mass[None]])
        # cdof (com_pos's cdof_fn for a free joint): 3 translations, then rotations about the xmat axes
        offset = com - pos
        rot = jax.vmap(lambda axis: jnp.concatenate([axis, jnp.cross(axis, offset)]))(xmat.T)
        cdof = d.cdof.at[self.dof + 3 : self.dof + 6].set(rot)

        d = d.replace(
            qpos=qpos,
            xpos=d.xpos.at[b].set(pos),
            xanchor=d.xanchor.at[self.joint].set(pos),
            xipos=d.xipos.at[b].set(xipos),
            geom_xpos=d.geom_xpos.at[self.geoms].set(place(m.geom_pos[self.geoms])),
            site_xpos=d.site_xpos.at[self.sites].set(place(m.site_pos[self.sites])),
            subtree_com=d.subtree_com.at[b].set(com).at[0].set(world_com),
            cdof=cdof,
        )
        return d.tree_replace({"_impl.cinert": d._impl.cinert.at[b].set(cinert)})


def device_model_and_data(m: mujoco.MjModel) -> tuple[mjx.Model, mjx.Data]:
    """``(mjx.put_model(m), mjx.make_data(m))`` on JAX's default device (where MJX puts them), built on the
    host's CPU device (`tqc_platform.host_device`) and then transferred: the eager JAX ops inside the two (the
    weak-typed scalars' casts, ``jnp.zeros(1, float).dtype``, the qpos0 cast; 6 for a Fetch model) compile for
    XLA:CPU, not the accelerator, where each would be an XLA compile of 0.1-1 s before the run's start lines.
    The same arrays, bits and dtypes (a transfer copies them). On a CPU-only machine the two devices are one."""
    with timed_span("MJX model"):
        host, target = host_device(), jax.devices()[0]  # MJX's own default: jax.devices()[0]
        with jax.default_device(host) if host is not None else contextlib.nullcontext():
            model = mjx.put_model(m, device=host or target)
            data = mjx.make_data(m, device=host or target)
        return jax.device_put(model, target), jax.device_put(data, target)


class FetchEnv(GoalEnv):
    """One Fetch task in MJX. See the module docstring for the step semantics."""

    def __init__(
        self,
        task: str,
        reward_type: str = "sparse",
        *,
        solver_iterations: int = DEFAULT_SOLVER_ITERATIONS,
        ls_iterations: int = DEFAULT_LS_ITERATIONS,
        distance_threshold: float | None = None,
        episode_length: int = fm.EPISODE_LENGTH,
        substeps: int = fm.N_SUBSTEPS,
        puck_hand: str = fm.PUCK_HAND_SHAPES[0],
    ):
        self.spec = fm.task_spec(task)
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}")
        self.task = task
        self.reward_type = reward_type
        self.name = f"Fetch{task}{'Dense' if reward_type == 'dense' else ''}"
        self.solver_iterations = _check_int("solver_iterations", solver_iterations, 1)
        self.ls_iterations = _check_int("ls_iterations", ls_iterations, 1)
        threshold = self.spec.distance_threshold if distance_threshold is None else distance_threshold
        self.distance_threshold = _check_positive_float("distance_threshold", threshold)
        self.episode_length = _check_int("episode_length", episode_length, 1)
        self.n_substeps = fm.check_substeps(substeps)
        self.puck_hand = fm.check_puck_hand(puck_hand, task)

        # Reset state: the original _env_setup, run on the original (unedited) model.
        original = fm.original_model(task)
        setup = fm.env_setup(original, task)
        self.initial_gripper_xpos = setup.initial_gripper_xpos
        self.height_offset = setup.height_offset

        # The edited model MJX steps.
        self.mj_model = fm.mjx_model(task, self.solver_iterations, self.ls_iterations, self.n_substeps, self.puck_hand)
        m = self.mj_model
        self.mjx_model, data0 = device_model_and_data(m)
        # mjx.step plus C MuJoCo's weld Jdot*v term (envs.fetch.physics).
        fixes = [BoxBoxContacts(m)]
        for fix in (fm.table_top_gate(m), fm.puck_hand_cylinder(m)):
            if fix is not None:
                fixes.append(fix)
        island = ObjectIsland(m, fm.OBJECT_JOINT) if task == "Slide" else None
        self.substep = make_step(m, self.mjx_model, contact_fixes=fixes, island=island)  # one physics substep
        # The control period, the original's 20 x 0.002 s whatever the substeps (obs velocities are x dt).
        self.dt = float(original.opt.timestep) * fm.N_SUBSTEPS

        # Ids, once.
        self.grip_body = m.body(fm.GRIPPER_BODY).id  # the mocap-driven gripper link
        self._grip_site = m.site(fm.GRIP_SITE).id
        self._grip_site_body = int(m.site_bodyid[self._grip_site])
        self._mocap = int(m.body_mocapid[m.body(fm.MOCAP_BODY).id])
        robot_joints = [j for j in range(m.njnt) if m.joint(j).name.startswith("robot")]
        fingers = robot_joints[-2:]  # robot_get_obs(...)[-2:]: r then l finger, in model order
        self._finger_qpos = np.array([m.jnt_qposadr[j] for j in fingers])
        self._finger_qvel = np.array([m.jnt_dofadr[j] for j in fingers])
        self._act_qpos = np.array([m.jnt_qposadr[m.actuator_trnid[i, 0]] for i in range(m.nu)], dtype=np.int64)
        if self.spec.has_object:
            self._obj_site = m.site(fm.OBJECT_SITE).id
            self._obj_site_body = int(m.site_bodyid[self._obj_site])
            self._obj_qpos = int(m.joint(fm.OBJECT_JOINT).qposadr[0])
            self._object = _FreeBody(m, fm.OBJECT_JOINT)

        # Template data: what mj_resetData + the restored qpos/qvel/time give (mocap at the model's pose,
        # ctrl, act and warm start zero). Made from the MjModel (`device_model_and_data`) and cast with NumPy,
        # then transferred: from `self.mjx_model` (device arrays) MJX gathers the mocap rows with eager JAX ops,
        # and a jnp cast is one more, each an XLA compile of its own (the same values:
        # tests/test_fetch_positions.py).
        self._data0 = data0.replace(
            qpos=jax.device_put(np.asarray(setup.qpos, data0.qpos.dtype)),
            qvel=jax.device_put(np.asarray(setup.qvel, data0.qvel.dtype)),
            time=jax.device_put(np.asarray(setup.time, data0.time.dtype)),
        )
        self._setup_positions = None  # the position stage of _data0, computed on first use (`_setup_data`)
        self._grip0 = np.asarray(self.initial_gripper_xpos, np.float32)  # constants of the traced reset
        self._target_offset = np.asarray(self.spec.target_offset, np.float32)

    # -- GoalEnv ------------------------------------------------------------------------------------------
    @property
    def action_size(self) -> int:
        return 4

    @property
    def observation_size(self) -> Dict[str, int]:
        return {"observation": 25 if self.spec.has_object else 10, "achieved_goal": 3, "desired_goal": 3}

    def compute_reward(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        d = goal_distance(achieved_goal, desired_goal)
        if self.reward_type == "sparse":
            return -(d > self.distance_threshold).astype(jnp.float32)
        return -d.astype(jnp.float32)

    def compute_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        return (goal_distance(achieved_goal, desired_goal) < self.distance_threshold).astype(jnp.float32)

    def compute_terminated(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        shape = jnp.broadcast_shapes(achieved_goal.shape[:-1], desired_goal.shape[:-1])
        return jnp.zeros(shape, jnp.float32)

    # -- reset --------------------------------------------------------------------------------------------
    def _sample_object_xy(self, key: jax.Array) -> jax.Array:
        """``_reset_sim``: U(+-obj_range)^2 around the gripper, redrawn until >= 0.1 from it (exact rejection)."""
        r = self.spec.obj_range

        def draw(k):
            return jax.random.uniform(k, (2,), jnp.float32, -r, r)

        def cond(carry):
            _, offset = carry
            return jnp.linalg.norm(offset) < fm.OBJECT_MIN_DIST

        def body(carry):
            k, _ = carry
            k, k_draw = jax.random.split(k)
            return k, draw(k_draw)

        # The original starts from offset 0 (invalid), so the first draw always happens.
        _, offset = jax.lax.while_loop(cond, body, (key, jnp.zeros((2,), jnp.float32)))
        return self._grip0[:2] + offset

    def _sample_goal(self, key: jax.Array) -> jax.Array:
        k_xyz, k_air, k_height = jax.random.split(key, 3)
        tr = self.spec.target_range
        goal = self._grip0 + jax.random.uniform(k_xyz, (3,), jnp.float32, -tr, tr)
        if self.spec.has_object:
            goal = goal + self._target_offset
            z = jnp.asarray(self.height_offset, jnp.float32)
            if self.spec.target_in_the_air:
                up = jax.random.uniform(k_air) < fm.AIR_PROBABILITY
                z = z + jnp.where(up, jax.random.uniform(k_height, (), jnp.float32, 0.0, fm.AIR_HEIGHT), 0.0)
            goal = goal.at[2].set(z)
        return goal

    def sample_reset(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """The random part of a reset: (object xy, goal), as ``_reset_sim`` and ``_sample_goal`` draw them."""
        k_obj, k_goal = jax.random.split(key)
        if self.spec.has_object:
            object_xy = self._sample_object_xy(k_obj)
        else:
            object_xy = jnp.zeros((2,), jnp.float32)  # Reach has no object; ignored by `reset_to`
        return object_xy, self._sample_goal(k_goal)

    def _setup_data(self) -> mjx.Data:
        """The setup state through the position stage, object where ``_env_setup`` left it: a constant,
        computed once (also when first asked for inside a trace, where it is baked into the program) with C
        MuJoCo on the host (`envs.fetch.positions`: no JAX program compiled; MJX's `_refresh_positions` to
        float32 rounding, tests/test_fetch_positions.py)."""
        if self._setup_positions is None:
            with timed_span("env constants"):
                host = position_stage(self.mj_model, self._data0)
                with jax.ensure_compile_time_eval():
                    self._setup_positions = jax.device_put(host)
        return self._setup_positions

    def _reset_state(self, data: mjx.Data, goal: jax.Array) -> State:
        goal = jnp.asarray(goal, jnp.float32)
        obs = self._get_obs(data, goal)
        success = self.compute_success(obs["achieved_goal"], goal)
        return make_state(data, obs, reward=0.0, terminated=0.0, info={"is_success": success})

    def reset_to(self, object_xy: jax.Array, goal: jax.Array) -> State:
        """The reset state with a given object xy (ignored for Reach) and goal. Pure and jittable.

        Only the object (a free body) differs between resets: its entries of the cached setup state's
        position stage are rewritten (`_FreeBody.move`), the rest of the tree is the constant."""
        data = self._setup_data()
        if self.spec.has_object:
            data = self._object.move(self.mjx_model, data, jnp.asarray(object_xy, data.qpos.dtype))
        return self._reset_state(data, goal)

    def reset_to_full(self, object_xy: jax.Array, goal: jax.Array) -> State:
        """`reset_to` by the full position stage (kinematics and com_pos of the whole tree, as the original's
        ``mj_forward``): the reference the cheaper `reset_to` is checked and measured against."""
        qpos = self._data0.qpos
        if self.spec.has_object:
            xy = jnp.asarray(object_xy, qpos.dtype)
            qpos = qpos.at[self._obj_qpos : self._obj_qpos + 2].set(xy)
        return self._reset_state(self._refresh_positions(self._data0.replace(qpos=qpos)), goal)

    def reset(self, key: jax.Array) -> State:
        return self.reset_to(*self.sample_reset(key))

    # -- step ---------------------------------------------------------------------------------------------
    def _refresh_positions(self, data: mjx.Data) -> mjx.Data:
        """The position stage of ``mj_forward``: everything the observation and the next action read.

        The original calls a full ``mj_forward`` here (after a reset and after zeroing the fingers). Its
        velocity, force and constraint outputs are never observed and are recomputed by the first
        ``mj_step`` of the next env step (``mj_forward`` does not touch the warm start), so stopping after
        kinematics and the com/Jacobian frames gives the same observations and the same next step.
        """
        data = mjx.kinematics(self.mjx_model, data)
        return mjx.com_pos(self.mjx_model, data)

    def step(self, state: State, action: jax.Array) -> State:
        m = self.mjx_model
        data = state.data
        goal = state.obs["desired_goal"]
        a = jnp.clip(jnp.asarray(action, jnp.float32), -1.0, 1.0)

        if m.nu:
            grip = jnp.zeros((), jnp.float32) if self.spec.block_gripper else a[3]
            data = data.replace(ctrl=data.qpos[self._act_qpos] + grip)
        mocap_pos = data.xpos[self.grip_body] + a[:3] * fm.POS_CTRL_SCALE
        mocap_quat = data.xquat[self.grip_body] + jnp.asarray(fm.ROT_CTRL, data.xquat.dtype)
        data = data.replace(
            mocap_pos=data.mocap_pos.at[self._mocap].set(mocap_pos),
            mocap_quat=data.mocap_quat.at[self._mocap].set(mocap_quat),
        )

        data = jax.lax.fori_loop(0, self.n_substeps, lambda _, d: self.substep(d), data)

        if self.spec.block_gripper:
            data = data.replace(qpos=data.qpos.at[self._finger_qpos].set(0.0))
            data = self._refresh_positions(data)

        obs = self._get_obs(data, goal)
        reward = self.compute_reward(obs["achieved_goal"], goal)
        success = self.compute_success(obs["achieved_goal"], goal)
        return make_state(data, obs, reward=reward, terminated=0.0, info={**state.info, "is_success": success})

    # -- observation --------------------------------------------------------------------------------------
    def _site_vel(self, data: mjx.Data, site: int, body: int):
        jacp, jacr = mjx.jac(self.mjx_model, data, data.site_xpos[site], body)
        return data.qvel @ jacp, data.qvel @ jacr

    def _get_obs(self, data: mjx.Data, goal: jax.Array) -> Dict[str, jax.Array]:
        dt = self.dt
        grip_pos = data.site_xpos[self._grip_site]
        grip_velp = self._site_vel(data, self._grip_site, self._grip_site_body)[0] * dt
        gripper_state = data.qpos[self._finger_qpos]
        gripper_vel = data.qvel[self._finger_qvel] * dt
        if self.spec.has_object:
            object_pos = data.site_xpos[self._obj_site]
            object_rot = mat2euler(data.site_xmat[self._obj_site].reshape(3, 3))
            velp, velr = self._site_vel(data, self._obj_site, self._obj_site_body)
            parts = [
                grip_pos,
                object_pos,
                object_pos - grip_pos,
                gripper_state,
                object_rot,
                velp * dt - grip_velp,
                velr * dt,
                grip_velp,
                gripper_vel,
            ]
            achieved = object_pos
        else:
            parts = [grip_pos, gripper_state, grip_velp, gripper_vel]
            achieved = grip_pos
        return {
            "observation": jnp.concatenate(parts).astype(jnp.float32),
            "achieved_goal": achieved.astype(jnp.float32),
            "desired_goal": goal.astype(jnp.float32),
        }


def make_fetch(
    task: str,
    reward_type: str = "sparse",
    *,
    solver_iterations: int = DEFAULT_SOLVER_ITERATIONS,
    ls_iterations: int = DEFAULT_LS_ITERATIONS,
    distance_threshold: float | None = None,
    episode_length: int = fm.EPISODE_LENGTH,
    substeps: int = fm.N_SUBSTEPS,
    puck_hand: str = fm.PUCK_HAND_SHAPES[0],
) -> FetchEnv:
    """Builds ``Fetch<task>`` (``Fetch<task>Dense`` with ``reward_type="dense"``).

    Overrides (the registry reads them from this signature):
      solver_iterations: MJX Newton iterations per substep (the original uses 100).
      ls_iterations: line-search iterations per Newton iteration (the original uses 50).
      distance_threshold: success radius in metres (0.05).
      episode_length: the time limit `TimeLimit` applies (50).
      substeps: physics substeps per env step (20, the original's); one of 1, 2, 4, 5, 10, 20, each substep
        then 0.04 s / substeps long, so the env step stays 0.04 s (fidelity per value: docs/ENV_FETCH.md).
      puck_hand: FetchSlide only: what the hand touches, "sphere" (default) or "cylinder" (the puck's own
        shape; docs/ENV_FETCH.md, "Slide transfer").
    """
    return FetchEnv(
        task,
        reward_type,
        solver_iterations=solver_iterations,
        ls_iterations=ls_iterations,
        distance_threshold=distance_threshold,
        episode_length=episode_length,
        substeps=substeps,
        puck_hand=puck_hand,
    )
