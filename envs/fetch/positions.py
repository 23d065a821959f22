"""The position stage of an MJX data (``mjx.kinematics`` + ``mjx.com_pos``) computed with C MuJoCo on the host.

`position_stage(model, data)` runs ``mj_kinematics`` and ``mj_comPos`` (float64) on `data`'s qpos and mocap
pose and writes what the two MJX functions write into `data`, each field rounded to its own dtype; every other
field is `data`'s. No JAX program is compiled or run: the Fetch envs' setup state costs ~3 ms where the same
stage compiled in MJX cost 7-40 s on a 2-core CPU and 26 s on an H200 (docs/BENCHMARKS.md, "Startup").

The values are MJX's to float32 rounding, not bit for bit: C computes in float64 from the float64 model and
rounds once, MJX in float32 from the float32 model, rounding at each operation
(`tests/test_fetch_positions.py` measures the difference on every task: docs/ENV_FETCH.md, "Reset").

MJX's layouts, which differ from C's: rotation matrices are (n, 3, 3) (C: (n, 9)); ``kinematics`` also
writes the free and ball joints' normalised quaternions back into ``qpos`` (C leaves qpos alone, so they are
normalised here). ``cinert`` (MJX ``_impl.cinert``) and ``cdof`` have C's layout.
"""

from __future__ import annotations

import mujoco
import numpy as np
from mujoco import mjx

# MJX field (a path below mjx.Data) -> C MjData field, for what mjx.kinematics and mjx.com_pos write.
FIELDS = {
    "xanchor": "xanchor", "xaxis": "xaxis", "xpos": "xpos", "xquat": "xquat", "xmat": "xmat",
    "xipos": "xipos", "ximat": "ximat", "geom_xpos": "geom_xpos", "geom_xmat": "geom_xmat",
    "site_xpos": "site_xpos", "site_xmat": "site_xmat", "subtree_com": "subtree_com", "cdof": "cdof",
    "_impl.cinert": "cinert",
}


def normalized_qpos(model: mujoco.MjModel, qpos: np.ndarray) -> np.ndarray:
    """`qpos` with every free and ball joint's quaternion normalised (what mjx.kinematics writes back)."""
    qpos = np.array(qpos, np.float64)
    for j in range(model.njnt):
        kind = model.jnt_type[j]
        if kind in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_BALL):
            a = int(model.jnt_qposadr[j]) + (3 if kind == mujoco.mjtJoint.mjJNT_FREE else 0)
            quat = qpos[a : a + 4]
            qpos[a : a + 4] = quat / np.linalg.norm(quat) if np.linalg.norm(quat) >= mujoco.mjMINVAL else (1, 0, 0, 0)
    return qpos


def host_data(model: mujoco.MjModel, data: mjx.Data) -> mujoco.MjData:
    """A C MjData at `data`'s qpos and mocap pose, through ``mj_kinematics`` and ``mj_comPos``."""
    c = mujoco.MjData(model)
    c.qpos[:] = np.asarray(data.qpos, np.float64)
    c.mocap_pos[:] = np.asarray(data.mocap_pos, np.float64)
    c.mocap_quat[:] = np.asarray(data.mocap_quat, np.float64)
    mujoco.mj_kinematics(model, c)
    mujoco.mj_comPos(model, c)
    return c


def position_stage(model: mujoco.MjModel, data: mjx.Data) -> mjx.Data:
    """`data` through ``mjx.kinematics`` and ``mjx.com_pos``, computed with C MuJoCo (see the module docstring).

    `model` is the MjModel `data`'s MJX model was put from. The arrays are NumPy arrays of `data`'s dtypes and
    shapes; the caller places them (``jax.device_put``)."""
    if data.qpos.shape != (model.nq,):
        raise ValueError(f"data.qpos has shape {data.qpos.shape}, the model needs ({model.nq},): one state, unbatched")
    c = host_data(model, data)
    new = {"qpos": normalized_qpos(model, c.qpos)}
    for path, name in FIELDS.items():
        new[path] = getattr(c, name)
    leaves = {}
    for path, value in new.items():
        old = _at(data, path)
        leaves[path] = np.asarray(value).reshape(old.shape).astype(old.dtype)
    return data.tree_replace(leaves)


def _at(tree, path: str):
    for part in path.split("."):
        tree = getattr(tree, part)
    return tree


__all__ = ["position_stage", "host_data", "normalized_qpos", "FIELDS"]
