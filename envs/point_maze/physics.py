"""Analytic point-mass physics for PointMaze: one MuJoCo step of `point.xml` + wall boxes, in closed form.

What C MuJoCo (3.11, the reference) computes for this model in one `mj_step`, and what this module
reproduces (every constant below was read back from a C `mjData` after a wall contact; see
`docs/ENV_POINTMAZE.md` and `tests/test_point_maze_env.py::test_constants_match_c_mujoco`):

* Bodies: one sphere, radius 0.1, density 1000, so mass m = 4/3·π·0.1³·1000 on two slide joints
  (x, y): M = m·I. No gravity (and the ball-ground contact has a zero Jacobian, so it does nothing).
* Smooth dynamics: qfrc = 100·ctrl (gear 100) − 1·qvel (joint damping 1); qacc_smooth = qfrc / m.
* Contacts: every wall box within the contact margin 0.004 (MuJoCo adds the two geoms' margins,
  0.002 + 0.002) gives one frictionless (condim 1) contact with the exact sphere-box distance ``dist``
  and normal ``n`` (box → ball). Each is a soft unilateral constraint with solref (0.02, 1) and
  solimp (0.9, 0.95, 0.001, 0.5, 2):
    r = dist − margin,  imp = solimp sigmoid of |r| / 0.001,
    k = 1 / (dmax²·timeconst²·dampratio²),  b = 2 / (dmax·timeconst),
    aref = −b·(n·qvel) − k·imp·r,  R = (1 − imp)/imp · (1/m),  D = 1/R.
* Constraint solve: qacc minimises ½(qacc − qacc_smooth)ᵀM(qacc − qacc_smooth)
  + Σᵢ ½·Dᵢ·min(0, nᵢ·qacc − arefᵢ)². MuJoCo's Newton solver finds this minimiser (to 1e-8); we find
  it exactly by trying every active set of the (at most three) candidate contacts and keeping the one
  that satisfies its own optimality conditions.
* Euler with implicit joint damping: qvel ← qvel + h·(M + h·B)⁻¹·M·qacc, then qpos ← qpos + h·qvel
  (the new velocity), h = 0.01.

Broad phase: a ball of radius 0.1 whose centre is in free cell (i, j) can only be within 0.104 of the
wall boxes of the three cells on its near side (the row neighbour, the column neighbour and the
diagonal between them). So each step tests three boxes, whatever the map size; MuJoCo tests all
of them (18 to 62) and finds the same contacts.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.point_maze.maps import CELL_SIZE, MazeLayout

# ---- model constants (point.xml + Maze.make_maze in Gymnasium-Robotics 1.4.2; MuJoCo 3.11 semantics) ----
TIMESTEP = 0.01
RADIUS = 0.1
MASS = 4.0 / 3.0 * math.pi * RADIUS**3 * 1000.0  # inertiafromgeom, density 1000: 4.18879 kg
DAMPING = 1.0
GEAR = 100.0
VELOCITY_CLIP = 5.0  # PointEnv._clip_velocity, applied before each step
MARGIN = 0.004  # contact includemargin: geom margins 0.002 + 0.002
SOLREF = (0.02, 1.0)  # timeconst, dampratio (>= 2·timestep, so MuJoCo's refsafe leaves it alone)
SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)  # dmin, dmax, width, midpoint, power

_DMIN, _DMAX, _WIDTH, _MID, _POWER = SOLIMP
_K = 1.0 / (_DMAX**2 * SOLREF[0] ** 2 * SOLREF[1] ** 2)
_B = 2.0 / (_DMAX * SOLREF[0])
# (M + h·B)⁻¹·M for a diagonal M = m·I and B = damping·I.
_IMPLICIT = MASS / (MASS + TIMESTEP * DAMPING)
# Every subset of the 3 candidate contacts, as 0/1 rows.
_SUBSETS = np.array([[(s >> k) & 1 for k in range(3)] for s in range(8)], np.float32)


class Contacts(NamedTuple):
    """The three candidate ball-wall contacts of one step (leading axes: batch, then 3)."""

    active: jax.Array  # (..., 3) bool: a wall box there and dist < MARGIN
    dist: jax.Array  # (..., 3) signed sphere-box distance
    normal: jax.Array  # (..., 3, 2) unit normal, box -> ball


def impedance(r: jax.Array) -> jax.Array:
    """MuJoCo's solimp sigmoid d(r) for violation r (the power-2 polynomial with midpoint 0.5)."""
    x = jnp.minimum(jnp.abs(r) / _WIDTH, 1.0)
    a = 1.0 / _MID ** (_POWER - 1.0)
    b = 1.0 / (1.0 - _MID) ** (_POWER - 1.0)
    y = jnp.where(x <= _MID, a * x**_POWER, 1.0 - b * (1.0 - x) ** _POWER)
    return _DMIN + y * (_DMAX - _DMIN)


class WallGrid:
    """The jit-side view of a layout: a padded wall grid and the cell <-> xy maps."""

    def __init__(self, lay: MazeLayout):
        self.layout = lay
        h, w = lay.shape
        padded = np.zeros((h + 2, w + 2), bool)  # a ring of free cells: no box outside the map
        padded[1:-1, 1:-1] = lay.walls
        self.padded = padded
        self.h, self.w = h, w

    def candidates(self, qpos: jax.Array) -> Contacts:
        """Distances and normals to the (up to) three wall boxes a ball at `qpos` (..., 2) can touch."""
        lay = self.layout
        x, y = qpos[..., 0], qpos[..., 1]
        fi = (lay.y_map_center - y) / CELL_SIZE
        fj = (x + lay.x_map_center) / CELL_SIZE
        i, j = jnp.floor(fi), jnp.floor(fj)
        di = jnp.where(fi - i >= 0.5, 1.0, -1.0)  # the nearer neighbouring row
        dj = jnp.where(fj - j >= 0.5, 1.0, -1.0)  # the nearer neighbouring column
        ci = jnp.stack([i + di, i, i + di], axis=-1)
        cj = jnp.stack([j, j + dj, j + dj], axis=-1)
        pi = jnp.clip(ci + 1, 0, self.h + 1).astype(jnp.int32)
        pj = jnp.clip(cj + 1, 0, self.w + 1).astype(jnp.int32)
        is_wall = jnp.asarray(self.padded)[pi, pj]
        bx, by = lay.cell_xy(ci, cj)
        half = 0.5 * CELL_SIZE
        dx = x[..., None] - jnp.clip(x[..., None], bx - half, bx + half)
        dy = y[..., None] - jnp.clip(y[..., None], by - half, by + half)
        centre_dist = jnp.sqrt(dx * dx + dy * dy)
        # A ball centre on a box's boundary (never reached: it would mean 10 cm of penetration) falls
        # back to the direction from the box centre, so the normal stays finite.
        fallback = jnp.stack([x[..., None] - bx, y[..., None] - by], axis=-1)
        fallback = fallback / jnp.linalg.norm(fallback, axis=-1, keepdims=True)
        safe = centre_dist > 1e-9
        normal = jnp.where(
            safe[..., None],
            jnp.stack([dx, dy], axis=-1) / jnp.where(safe, centre_dist, 1.0)[..., None],
            fallback,
        )
        dist = centre_dist - RADIUS
        return Contacts(active=is_wall & (dist < MARGIN), dist=dist, normal=normal)


def solve_acceleration(qvel: jax.Array, ctrl: jax.Array, con: Contacts) -> jax.Array:
    """Constrained acceleration (..., 2): the exact minimiser of MuJoCo's primal constraint problem."""
    qacc_smooth = (GEAR * ctrl - DAMPING * qvel) / MASS
    n = con.normal  # (..., 3, 2)
    r = con.dist - MARGIN
    imp = impedance(r)
    aref = -_B * jnp.sum(n * qvel[..., None, :], axis=-1) - _K * imp * r  # (..., 3)
    stiff = jnp.where(con.active, imp / (1.0 - imp) * MASS, 0.0)  # D = 1/R, R = (1-imp)/imp · diagA, diagA = 1/m
    # For each active set s: (m·I + Σ s_i D_i n_i n_iᵀ) q = m·qacc_smooth + Σ s_i D_i aref_i n_i.
    w = _SUBSETS * stiff[..., None, :]  # (..., 8, 3)
    nx, ny = n[..., None, :, 0], n[..., None, :, 1]  # (..., 1, 3)
    a00 = MASS + jnp.sum(w * nx * nx, axis=-1)
    a01 = jnp.sum(w * nx * ny, axis=-1)
    a11 = MASS + jnp.sum(w * ny * ny, axis=-1)
    wa = w * aref[..., None, :]
    b0 = MASS * qacc_smooth[..., None, 0] + jnp.sum(wa * nx, axis=-1)
    b1 = MASS * qacc_smooth[..., None, 1] + jnp.sum(wa * ny, axis=-1)
    det = a00 * a11 - a01 * a01
    q = jnp.stack([(a11 * b0 - a01 * b1) / det, (a00 * b1 - a01 * b0) / det], axis=-1)  # (..., 8, 2)
    # Optimality of a candidate: contacts in its set pull (n·q <= aref), the others do not (n·q >= aref).
    jar = jnp.sum(q[..., :, None, :] * n[..., None, :, :], axis=-1) - aref[..., None, :]  # (..., 8, 3)
    wrong = jnp.where(_SUBSETS > 0, jnp.maximum(jar, 0.0), jnp.maximum(-jar, 0.0))
    violation = jnp.sum(jnp.where(con.active[..., None, :], wrong, 0.0), axis=-1)  # (..., 8)
    best = jnp.argmin(violation, axis=-1)
    return jnp.take_along_axis(q, best[..., None, None], axis=-2)[..., 0, :]


def step(grid: WallGrid, qpos: jax.Array, qvel: jax.Array, action: jax.Array):
    """One env step: clip the action and velocity as PointEnv does, then one MuJoCo Euler step."""
    ctrl = jnp.clip(action, -1.0, 1.0)
    qvel = jnp.clip(qvel, -VELOCITY_CLIP, VELOCITY_CLIP)
    qacc = solve_acceleration(qvel, ctrl, grid.candidates(qpos))
    qvel = qvel + TIMESTEP * _IMPLICIT * qacc
    qpos = qpos + TIMESTEP * qvel
    return qpos, qvel
