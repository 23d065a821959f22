"""Fetch task settings and the MuJoCo models behind the MJX Fetch envs.

Everything here runs once, on the host, with C MuJoCo:

* `TASKS`: the per-task settings of Gymnasium-Robotics ``Fetch*-v4`` (initial joint values, ranges, ...).
* `original_model(task)`: the task's MJCF file shipped in the installed ``gymnasium_robotics`` package,
  compiled unmodified. Used for the reset state and by the fidelity tests.
* `mjx_model(task, ...)`: the same MJCF, edited in memory with `mujoco.MjSpec` so that MJX (JAX
  implementation) can load it and step it cheaply. Every edit is listed in `MJX_EDITS` and measured in
  ``docs/ENV_FETCH.md``. No body, joint, inertia or actuator changes: ``nq``/``nv``/``nu`` and the qpos
  layout are those of the original, so states can be copied between the two models.
* `env_setup(model, task)`: the original ``MujocoFetchEnv._env_setup`` procedure (set the initial joints,
  reset the mocap weld, drive the mocap to the start pose for 10 x 20 substeps), returning the state
  every episode starts from plus ``initial_gripper_xpos`` and ``height_offset``.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
from typing import Dict, Optional, Tuple

import mujoco
import numpy as np

N_SUBSTEPS = 20
"""Physics substeps per env step of the original (``n_substeps`` of every Fetch env): 20 x 0.002 s = 0.04 s."""
EPISODE_LENGTH = 50
"""``max_episode_steps`` of every registered ``Fetch*-v4`` env."""
POS_CTRL_SCALE = 0.05
"""``_set_action``: ``pos_ctrl *= 0.05``."""
ROT_CTRL = (1.0, 0.0, 1.0, 0.0)
"""``_set_action``: the fixed quaternion added to the gripper's ``xquat`` (unnormalised, as the original)."""
SETUP_GRIPPER_OFFSET = (-0.498, 0.005, -0.431)
"""``_env_setup``: mocap target = grip site + this + (0, 0, gripper_extra_height)."""
SETUP_STEPS = 10
"""``_env_setup``: number of ``mj_step(nstep=n_substeps)`` calls."""
OBJECT_MIN_DIST = 0.1
"""``_reset_sim``: the object's xy is redrawn until it is at least this far from the gripper's."""
AIR_PROBABILITY = 0.5
AIR_HEIGHT = 0.45
"""``_sample_goal``: with ``target_in_the_air``, the goal z is raised by U(0, 0.45) with probability 0.5."""

GRIPPER_BODY = "robot0:gripper_link"
GRIP_SITE = "robot0:grip"
MOCAP_BODY = "robot0:mocap"
OBJECT_SITE = "object0"
OBJECT_JOINT = "object0:joint"
OBJECT_GEOM = "object0"
FINGER_GEOMS = ("robot0:r_gripper_finger_link", "robot0:l_gripper_finger_link")
PALM_GEOM = "robot0:palm_collision"
BASE_GEOM = "robot0:base_floor_collision"
BASE_BODY = "robot0:base_link"
FLOOR_GEOM = "floor0"
TABLE_GEOM = "table0"
TABLE_BODY = "table0"
TABLE_TOP_GEOM = "table0_top_for_puck"
PUCK_FOOT_GEOM = "object0_foot"
PUCK_FOOT_HALF_HEIGHT = 0.002
PUCK_HAND_GEOM = "object0_hand"
PUCK_HAND_COPY = "_for_puck"
PUCK_HAND_SHAPES = ("sphere", "cylinder")
"""What Slide's hand touches (`mjx_model(..., puck_hand=)`): a sphere of the puck's radius (the default), or the
cylinder itself as a capsule whose caps `physics.CapsuleAsCylinder` flattens (docs/ENV_FETCH.md, "Slide transfer")."""
"""Suffix of the margin-free copies of the finger and palm boxes that Slide's hand-puck pairs use."""

# Slide's puck as a convex prism (MJX has no cylinder-box or cylinder-mesh collision).
PUCK_SIDES = 16


@dataclasses.dataclass(frozen=True)
class FetchTask:
    """The constructor arguments of one Gymnasium-Robotics Fetch env (``envs/fetch/<task>.py``)."""

    name: str
    xml: str
    initial_qpos: Tuple[Tuple[str, Tuple[float, ...]], ...]
    has_object: bool
    block_gripper: bool
    gripper_extra_height: float
    target_in_the_air: bool
    target_offset: Tuple[float, float, float]
    obj_range: float
    target_range: float
    distance_threshold: float = 0.05


_BASE = (("robot0:slide1", (0.48,)), ("robot0:slide2", (0.0,)))
_BLOCK = (("object0:joint", (1.25, 0.53, 0.4, 1.0, 0.0, 0.0, 0.0)),)

TASKS: Dict[str, FetchTask] = {
    "Reach": FetchTask(
        name="Reach",
        xml="reach.xml",
        initial_qpos=(("robot0:slide0", (0.4049,)),) + _BASE,
        has_object=False,
        block_gripper=True,
        gripper_extra_height=0.2,
        target_in_the_air=True,
        target_offset=(0.0, 0.0, 0.0),
        obj_range=0.15,
        target_range=0.15,
    ),
    "Push": FetchTask(
        name="Push",
        xml="push.xml",
        initial_qpos=(("robot0:slide0", (0.405,)),) + _BASE + _BLOCK,
        has_object=True,
        block_gripper=True,
        gripper_extra_height=0.0,
        target_in_the_air=False,
        target_offset=(0.0, 0.0, 0.0),
        obj_range=0.15,
        target_range=0.15,
    ),
    "Slide": FetchTask(
        name="Slide",
        xml="slide.xml",
        initial_qpos=(("robot0:slide0", (0.05,)),)
        + _BASE
        + (("object0:joint", (1.7, 1.1, 0.41, 1.0, 0.0, 0.0, 0.0)),),
        has_object=True,
        block_gripper=True,
        gripper_extra_height=-0.02,
        target_in_the_air=False,
        target_offset=(0.4, 0.0, 0.0),
        obj_range=0.1,
        target_range=0.3,
    ),
    "PickAndPlace": FetchTask(
        name="PickAndPlace",
        xml="pick_and_place.xml",
        initial_qpos=(("robot0:slide0", (0.405,)),) + _BASE + _BLOCK,
        has_object=True,
        block_gripper=False,
        gripper_extra_height=0.2,
        target_in_the_air=True,
        target_offset=(0.0, 0.0, 0.0),
        obj_range=0.15,
        target_range=0.15,
    ),
}

# The original's solver settings (all four MJCF files use MuJoCo's defaults): Newton, 100 / 50 iterations.
ORIGINAL_SOLVER_ITERATIONS = 100
ORIGINAL_LS_ITERATIONS = 50

MJX_EDITS = (
    "robot mesh geoms are visual only (contype = conaffinity = 0): MJX would otherwise test 84 mesh-mesh and 56 "
    "box-mesh pairs per substep, and refuses meshes with a margin; the rare arm-head self-contacts go with them",
    f"a box '{BASE_GEOM}' under robot0:base_link (the footprint of the base mesh's lowest vertices) that collides with "
    "the floor only, with the mesh's contact parameters: the original base rests on the floor through margin contacts, "
    "and without them the constraint solver (which does not see the base joints' 1e11 damping) lets the base give way",
    f"a box '{PALM_GEOM}' on {GRIPPER_BODY}: the bounding box of the gripper_link mesh, with the mesh's contact "
    "parameters (margin 0.001, solref 0.01 1, solimp 0.99 0.99 0.01)",
    f"Slide only: the cylinder puck (MJX has no cylinder-box collision) rests on a square foot (corners on the "
    "cylinder's rim) standing on a table-top plane limited to the table's footprint; the hand (margin-free copies of "
    f"the finger and palm boxes) touches a sphere of the cylinder's radius, or (puck_hand='cylinder') the cylinder as "
    f"a capsule with flat ends (explicit pairs); a {PUCK_SIDES}-sided prism mesh touches the floor; the cylinder's mass "
    "and inertia are kept",
    "the mocap weld's eq_data[:7] = (0,0,0, 0,0,0, 1) is applied to the model (the original's reset_mocap_welds)",
    "solver iterations / line-search iterations lowered (overridable)",
)


def task_spec(task: str) -> FetchTask:
    if task not in TASKS:
        raise ValueError(f"unknown Fetch task {task!r}; valid tasks: {', '.join(TASKS)}")
    return TASKS[task]


def asset_dir() -> str:
    """The folder of the Fetch MJCF files inside the installed gymnasium_robotics (found without importing it)."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise ImportError("gymnasium_robotics is not installed; the Fetch envs are built from its MJCF assets")
    path = os.path.join(list(spec.submodule_search_locations)[0], "envs", "assets", "fetch")
    if not os.path.isdir(path):
        raise FileNotFoundError(f"no Fetch assets at {path}")
    return path


def xml_path(task: str) -> str:
    return os.path.join(asset_dir(), task_spec(task).xml)


def original_model(task: str) -> mujoco.MjModel:
    """The unmodified task model, exactly as ``MujocoRobotEnv._initialize_simulation`` compiles it."""
    return mujoco.MjModel.from_xml_path(xml_path(task))


# ---------------------------------------------------------------------------------------------------------
# MJX edits


def _mesh_vertices_in_body(model: mujoco.MjModel, geom: str) -> np.ndarray:
    """A mesh geom's vertices in its body's frame (float64)."""
    g = model.geom(geom)
    mesh = model.geom_dataid[g.id]
    start, num = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    verts = model.mesh_vert[start : start + num].astype(np.float64)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, g.quat)
    return verts @ rot.reshape(3, 3).T + g.pos


def _mesh_geom_box(model: mujoco.MjModel, geom: str) -> Tuple[np.ndarray, np.ndarray]:
    """Centre and half-size, in the body frame, of the axis-aligned bounding box of a mesh geom's vertices."""
    body = _mesh_vertices_in_body(model, geom)
    lo, hi = body.min(0), body.max(0)
    return (lo + hi) / 2, (hi - lo) / 2


def _base_footprint_box(model: mujoco.MjModel, half_height: float = 0.01) -> Tuple[np.ndarray, np.ndarray]:
    """A thin box whose bottom face is the xy bounding box of the base mesh's lowest vertices (within 10 um)."""
    verts = _mesh_vertices_in_body(model, BASE_BODY)
    z0 = verts[:, 2].min()
    low = verts[verts[:, 2] < z0 + 1e-5]
    lo, hi = low[:, :2].min(0), low[:, :2].max(0)
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, z0 + half_height])
    half = np.array([(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, half_height])
    return centre, half


def _table_top(model: mujoco.MjModel) -> Tuple[np.ndarray, np.ndarray]:
    """World centre of the table box's top face and the face's half extents (the table is axis-aligned)."""
    body = model.body(TABLE_BODY)
    geom = model.geom(body.geomadr[0])
    if geom.type[0] != mujoco.mjtGeom.mjGEOM_BOX or not np.allclose(body.quat, [1, 0, 0, 0]):
        raise RuntimeError("the table is expected to be an axis-aligned box")
    centre = body.pos + geom.pos + np.array([0.0, 0.0, geom.size[2]])
    return centre, geom.size[:2].copy()


def table_top_gate(model: mujoco.MjModel):
    """The `physics.FootprintGate` that keeps Slide's table-top plane inside the table's footprint, or None."""
    from envs.fetch.physics import FootprintGate

    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TABLE_TOP_GEOM) < 0:
        return None
    plane = model.geom(TABLE_TOP_GEOM)
    return FootprintGate(
        geom_a=int(plane.id),
        geom_b=int(model.geom(PUCK_FOOT_GEOM).id),
        centre_xy=tuple(float(x) for x in plane.pos[:2]),
        half_xy=tuple(float(x) for x in plane.size[:2]),
    )


def puck_hand_cylinder(model: mujoco.MjModel):
    """The `physics.CapsuleAsCylinder` that makes Slide's hand-puck capsule the cylinder (``puck_hand="cylinder"``),
    or None."""
    from envs.fetch.physics import CapsuleAsCylinder

    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, PUCK_HAND_GEOM) < 0:
        return None
    geom = int(model.geom(PUCK_HAND_GEOM).id)
    if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_CAPSULE:
        return None
    margins = {float(model.pair_margin[i]) for i in range(model.npair)
               if geom in (int(model.pair_geom1[i]), int(model.pair_geom2[i]))}
    if len(margins) != 1:
        raise RuntimeError(f"the hand-puck pairs are expected to share one margin, got {sorted(margins)}")
    return CapsuleAsCylinder(model, geom, margins.pop())


def _contact_params(model: mujoco.MjModel, g1: int, g2: int) -> dict:
    """The parameters MuJoCo gives a dynamic contact between two geoms of equal priority (for an explicit pair)."""
    mix1, mix2 = float(model.geom_solmix[g1]), float(model.geom_solmix[g2])
    if mix1 < mujoco.mjMINVAL and mix2 < mujoco.mjMINVAL:
        mix = 0.5
    elif mix1 < mujoco.mjMINVAL:
        mix = 0.0
    elif mix2 < mujoco.mjMINVAL:
        mix = 1.0
    else:
        mix = mix1 / (mix1 + mix2)
    ref1, ref2 = model.geom_solref[g1], model.geom_solref[g2]
    if ref1[0] > 0 and ref2[0] > 0:
        solref = mix * ref1 + (1 - mix) * ref2
    else:
        solref = np.minimum(ref1, ref2)
    friction = np.maximum(model.geom_friction[g1], model.geom_friction[g2])
    if model.geom_priority[g1] != model.geom_priority[g2]:
        raise NotImplementedError("geoms with different priorities")
    return dict(
        condim=int(max(model.geom_condim[g1], model.geom_condim[g2])),
        friction=[friction[0], friction[0], friction[1], friction[2], friction[2]],
        solref=solref.tolist(),
        solimp=(mix * model.geom_solimp[g1] + (1 - mix) * model.geom_solimp[g2]).tolist(),
    )


def puck_prism_vertices(radius: float, half_height: float, sides: int = PUCK_SIDES) -> np.ndarray:
    """Vertices of a regular `sides`-gon prism with the same perimeter (hence mean width) as the cylinder.

    The circumradius R = r (pi/n) / sin(pi/n) makes the prism's support distance, averaged over directions,
    equal to r; it stays within r * [cos(pi/n), 1] * (pi/n)/sin(pi/n), i.e. -1.3 % .. +0.6 % for n = 16.
    """
    circum = radius * (math.pi / sides) / math.sin(math.pi / sides)
    angles = 2 * math.pi * (np.arange(sides) + 0.5) / sides
    ring = np.stack([circum * np.cos(angles), circum * np.sin(angles)], axis=1)
    top = np.concatenate([ring, np.full((sides, 1), half_height)], axis=1)
    bottom = np.concatenate([ring, np.full((sides, 1), -half_height)], axis=1)
    return np.concatenate([top, bottom], axis=0)


def check_puck_hand(value, task: str = "Slide") -> str:
    """`value` if it is one of `PUCK_HAND_SHAPES` (and the task is Slide, or it is the default), else a one-line
    ValueError naming it."""
    if not isinstance(value, str) or value not in PUCK_HAND_SHAPES:
        raise ValueError(f"puck_hand must be one of {', '.join(PUCK_HAND_SHAPES)}, got {value!r}")
    if task != "Slide" and value != PUCK_HAND_SHAPES[0]:
        raise ValueError(f"puck_hand={value!r}: only FetchSlide has a puck")
    return value


def mjx_spec(task: str, puck_hand: str = PUCK_HAND_SHAPES[0]) -> mujoco.MjSpec:
    """The task's MJCF as an `MjSpec` with the collision edits of `MJX_EDITS` applied (no solver settings)."""
    task_spec(task)
    puck_hand = check_puck_hand(puck_hand, task)
    original = original_model(task)
    spec = mujoco.MjSpec.from_file(xml_path(task))

    for geom in spec.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.name.startswith("robot0:"):
            geom.contype = 0
            geom.conaffinity = 0

    def mesh_contact_params(name):
        g = original.geom(name)
        return dict(
            condim=int(g.condim[0]),
            friction=g.friction.tolist(),
            solref=g.solref.tolist(),
            solimp=g.solimp.tolist(),
            margin=float(g.margin[0]),
            gap=float(g.gap[0]),
        )

    # The base rests on the floor: a thin box on contype bit 2, which only the floor accepts.
    centre, half = _base_footprint_box(original)
    spec.body(BASE_BODY).add_geom(
        name=BASE_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=centre.tolist(),
        size=half.tolist(),
        contype=2,
        conaffinity=0,
        rgba=[0.0, 0.0, 0.0, 0.0],
        group=3,
        **mesh_contact_params(BASE_BODY),
    )
    floor = spec.geom(FLOOR_GEOM)
    floor.conaffinity = floor.conaffinity | 2

    centre, half = _mesh_geom_box(original, GRIPPER_BODY)
    spec.body(GRIPPER_BODY).add_geom(
        name=PALM_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=centre.tolist(),
        size=half.tolist(),
        contype=1,
        conaffinity=1,
        rgba=[0.0, 0.0, 0.0, 0.0],
        group=3,
        **mesh_contact_params(GRIPPER_BODY),
    )

    if task == "Slide":
        _edit_slide_puck(spec, original, puck_hand)
    return spec


def _edit_slide_puck(spec: mujoco.MjSpec, original: mujoco.MjModel, puck_hand: str) -> None:
    """Slide's puck for MJX: a square foot on a table-top plane, a sphere or the cylinder for the hand, a prism.

    MJX (JAX) has no cylinder-box or cylinder-mesh collision, so the cylinder becomes a prism mesh. A flat
    prism face resting on a box or plane is fragile in MJX: box-mesh picks a single edge contact, and
    plane-mesh re-picks 4 of the 16 rim vertices every substep, which in float32 makes the puck rock and
    bounce. So the puck's weight is carried by a thin box "foot" whose bottom face is the square inscribed in
    the cylinder's bottom disc (4 fixed contacts on the rim, like C MuJoCo's cylinder-box contacts), standing
    on a plane at the table top that exists only over the table (`table_top_gate`). The fingers and the palm
    (margin-free copies of their boxes) touch a sphere of the cylinder's radius at its centre, or with
    ``puck_hand="cylinder"`` the cylinder, as a capsule whose caps `puck_hand_cylinder` flattens (explicit
    pairs, the original's 1 mm margin): the normal is radial like the cylinder side's, where a prism's facets
    would deflect a strike; the capsule gives a side strike the cylinder's two rim contacts. The prism
    collides with the floor only (after a fall) and is what is drawn; the table box ignores the puck.
    """
    cyl = original.geom(OBJECT_GEOM)
    if cyl.type[0] != mujoco.mjtGeom.mjGEOM_CYLINDER:
        raise RuntimeError("Slide's object0 is expected to be a cylinder")
    radius, half_height = float(cyl.size[0]), float(cyl.size[1])
    body = original.body(original.geom_bodyid[cyl.id])
    sbody = spec.body(body.name)
    contact = dict(
        condim=int(cyl.condim[0]),
        friction=cyl.friction.tolist(),
        solref=cyl.solref.tolist(),
        solimp=cyl.solimp.tolist(),
        margin=float(cyl.margin[0]),
        gap=float(cyl.gap[0]),
    )

    # Keep the cylinder's mass properties exactly.
    sbody.explicitinertial = True
    sbody.mass = float(body.mass[0])
    sbody.ipos = body.ipos.tolist()
    sbody.iquat = body.iquat.tolist()
    sbody.inertia = body.inertia.tolist()

    # The prism: the floor (dynamic pair) and the hand (explicit pairs below). The table box is excluded.
    spec.add_mesh(name="object0_prism", uservert=puck_prism_vertices(radius, half_height).ravel().tolist())
    puck = spec.geom(OBJECT_GEOM)
    puck.type = mujoco.mjtGeom.mjGEOM_MESH
    puck.meshname = "object0_prism"

    # Bottom: the foot, only on conaffinity bit 4 (the table-top plane).
    half_side = radius / math.sqrt(2.0)
    foot_pos = np.asarray(cyl.pos) + np.array([0.0, 0.0, -half_height + PUCK_FOOT_HALF_HEIGHT])
    sbody.add_geom(
        name=PUCK_FOOT_GEOM,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        pos=foot_pos.tolist(),
        quat=cyl.quat.tolist(),
        size=[half_side, half_side, PUCK_FOOT_HALF_HEIGHT],
        contype=0,
        conaffinity=4,
        rgba=[0.0, 0.0, 0.0, 0.0],
        group=3,
        **contact,
    )
    table = original.geom(original.body(TABLE_BODY).geomadr[0])
    top_centre, top_half = _table_top(original)
    spec.worldbody.add_geom(
        name=TABLE_TOP_GEOM,
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        pos=top_centre.tolist(),
        size=[float(top_half[0]), float(top_half[1]), 0.01],
        contype=4,
        conaffinity=0,
        condim=int(table.condim[0]),
        friction=table.friction.tolist(),
        solref=table.solref.tolist(),
        solimp=table.solimp.tolist(),
        margin=float(table.margin[0]),
        gap=float(table.gap[0]),
        rgba=[0.0, 0.0, 0.0, 0.0],
        group=3,
    )
    spec.add_exclude(bodyname1=TABLE_BODY, bodyname2=body.name)

    # Hand-puck contacts, through explicit pairs with the original's margin (finger/palm 0.001 + puck 0):
    # "sphere": a sphere of the cylinder's radius at its centre; its normal is radial like the cylinder
    # side's, where a prism's facets would turn the contact normal of a strike by up to pi/n (16 sides:
    # ~11 deg; measured in C MuJoCo: the struck puck ends 5 cm (median) from where the cylinder ends after a
    # 0.7 m slide). It meets a side strike in one point at the centre's height, where the cylinder has a line
    # contact at its rims: in C MuJoCo, with the policy's strikes, the puck then turns 1.4 deg (median) from
    # the original's direction and its end point moves 4.5 cm; with the cylinder 0.4 deg and 1.4 cm (C's own
    # 1 mm sensitivity: 0.7 deg, 2.6 cm; docs/ENV_FETCH.md, "Slide transfer").
    # "cylinder": the cylinder, as a capsule of its radius and half-height (MJX has box-capsule, not
    # box-cylinder) whose caps `physics.CapsuleAsCylinder` flattens (`puck_hand_cylinder`).
    capsule = puck_hand == "cylinder"
    sbody.add_geom(
        name=PUCK_HAND_GEOM,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE if capsule else mujoco.mjtGeom.mjGEOM_SPHERE,
        pos=np.asarray(cyl.pos).tolist(),
        quat=cyl.quat.tolist(),
        size=[radius, half_height if capsule else 0.0, 0.0],
        contype=0,
        conaffinity=0,
        rgba=[0.0, 0.0, 0.0, 0.0],
        group=3,
        **contact,
    )
    # The pairs' hand side: a margin-free copy of each finger / palm box (`PUCK_HAND_COPY`). The boxes
    # themselves carry a 1 mm margin, and `physics.BoxBoxContacts` grows every margin-carrying box by its
    # margin for collision detection (MJX's box-box test ignores margins). A grown box is not the box plus
    # a 1 mm shell: its edges sit 1.4 mm further out, which turned the normal of an edge strike on the
    # puck, and the struck puck's direction, by 3-4 degrees (docs/ENV_FETCH.md, "Slide transfer"). The
    # copy is not grown; the pair keeps the original's margin.
    for name in FINGER_GEOMS + (PALM_GEOM,):
        hand = spec.geom(name)
        hand.parent.add_geom(
            name=name + PUCK_HAND_COPY,
            type=hand.type,
            pos=list(hand.pos),
            quat=list(hand.quat),
            size=list(hand.size),
            contype=0,
            conaffinity=0,
            condim=int(hand.condim),
            friction=list(hand.friction),
            solref=list(hand.solref),
            solimp=list(hand.solimp),
            solmix=float(hand.solmix),
            margin=0.0,
            gap=0.0,
            rgba=[0.0, 0.0, 0.0, 0.0],
            group=3,
        )
    compiled = spec.compile()
    puck_hand = compiled.geom(PUCK_HAND_GEOM).id
    for name in FINGER_GEOMS + (PALM_GEOM,):
        g_hand = compiled.geom(name).id
        spec.add_pair(
            name=f"{name}-puck",
            geomname1=name + PUCK_HAND_COPY,
            geomname2=PUCK_HAND_GEOM,
            margin=float(compiled.geom_margin[g_hand] + compiled.geom_margin[puck_hand]),
            gap=0.0,
            solreffriction=[0.0, 0.0],
            **_contact_params(compiled, g_hand, puck_hand),
        )
        spec.add_exclude(bodyname1=compiled.body(compiled.geom_bodyid[g_hand]).name, bodyname2=body.name)


def reset_mocap_welds(model: mujoco.MjModel) -> None:
    """``mujoco_utils.reset_mocap_welds`` applied to the model: weld ``eq_data[:7] = (0,0,0, 0,0,0, 1)``."""
    for i in range(model.neq):
        if model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
            model.eq_data[i, :7] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def substep_divisors() -> Tuple[int, ...]:
    """The substep counts an env step can be split into with the original's 0.04 s control period kept:
    the divisors of `N_SUBSTEPS` (each substep then lasts a whole number of the original's 0.002 s steps)."""
    return tuple(n for n in range(1, N_SUBSTEPS + 1) if N_SUBSTEPS % n == 0)


def check_substeps(value) -> int:
    """`value` as an int if it is one of `substep_divisors()`, else a one-line ValueError naming it."""
    choices = substep_divisors()
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) not in choices:
        raise ValueError(f"substeps must divide {N_SUBSTEPS} (one of {', '.join(map(str, choices))}: the env step "
                         f"stays {N_SUBSTEPS} x 0.002 s = 0.04 s), got {value!r}")
    return int(value)


def mjx_model(task: str, solver_iterations: int, ls_iterations: int, substeps: int = N_SUBSTEPS,
              puck_hand: str = PUCK_HAND_SHAPES[0]) -> mujoco.MjModel:
    """The compiled, edited C model that `mjx.put_model` receives.

    `substeps` (a divisor of `N_SUBSTEPS`): physics steps per env step; the timestep becomes the original's
    x ``N_SUBSTEPS / substeps``, so that substeps x timestep stays the original's control period (0.04 s).
    The default leaves the model's timestep untouched."""
    substeps = check_substeps(substeps)
    model = mjx_spec(task, puck_hand).compile()
    reset_mocap_welds(model)
    model.opt.iterations = int(solver_iterations)
    model.opt.ls_iterations = int(ls_iterations)
    if substeps != N_SUBSTEPS:
        model.opt.timestep = model.opt.timestep * (N_SUBSTEPS // substeps)
    return model


# ---------------------------------------------------------------------------------------------------------
# Reset state (C MuJoCo, once)


@dataclasses.dataclass(frozen=True)
class SetupState:
    """What ``_env_setup`` leaves behind: the state every episode starts from, and the sampling anchors."""

    qpos: np.ndarray
    qvel: np.ndarray
    time: float
    initial_gripper_xpos: np.ndarray
    height_offset: Optional[float]


def _set_joint_qpos(model: mujoco.MjModel, data: mujoco.MjData, name: str, value) -> None:
    joint = model.joint(name)
    width = {mujoco.mjtJoint.mjJNT_FREE: 7, mujoco.mjtJoint.mjJNT_BALL: 4}.get(int(joint.type[0]), 1)
    value = np.asarray(value, np.float64).reshape(-1)
    if value.size != width:
        raise ValueError(f"joint {name!r} takes {width} qpos values, got {value.size}")
    adr = int(joint.qposadr[0])
    data.qpos[adr : adr + width] = value


def env_setup(model: mujoco.MjModel, task: str) -> SetupState:
    """Runs the original ``MujocoFetchEnv._env_setup`` on `model` (edited in place: the weld reset)."""
    spec = task_spec(task)
    data = mujoco.MjData(model)
    for name, value in spec.initial_qpos:
        _set_joint_qpos(model, data, name, value)
    reset_mocap_welds(model)
    mujoco.mj_forward(model, data)  # reset_mocap_welds ends with one
    mujoco.mj_forward(model, data)

    grip = model.site(GRIP_SITE).id
    target = np.array(SETUP_GRIPPER_OFFSET) + (0.0, 0.0, spec.gripper_extra_height) + data.site_xpos[grip]
    mocap = model.body_mocapid[model.body(MOCAP_BODY).id]
    data.mocap_pos[mocap] = target
    data.mocap_quat[mocap] = ROT_CTRL
    for _ in range(SETUP_STEPS):
        mujoco.mj_step(model, data, nstep=N_SUBSTEPS)

    height = float(data.site_xpos[model.site(OBJECT_SITE).id][2]) if spec.has_object else None
    return SetupState(
        qpos=data.qpos.copy(),
        qvel=data.qvel.copy(),
        time=float(data.time),
        initial_gripper_xpos=data.site_xpos[grip].copy(),
        height_offset=height,
    )
