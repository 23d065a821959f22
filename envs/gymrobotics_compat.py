"""Makes gymnasium-robotics 1.4.2's Fetch envs build with mujoco >= 3.12 (a no-op where not needed).

``gymnasium_robotics.utils.mujoco_utils.set_joint_qpos`` (and the other joint helpers) check
``assert joint_type in (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)`` with ``joint_type`` an
``np.int32`` read from ``model.jnt_type``. From mujoco 3.12 on, the enum members no longer compare equal to
NumPy integers inside ``in``, the assertion fails and ``gym.make("FetchReach-v4")`` raises.

`apply()` gives that module a view of ``mujoco`` in which ``mjtJoint`` is a namespace of plain ``int``
values (everything else is the real ``mujoco``), so the joint-type comparisons are integer comparisons.
It only patches when the failing comparison actually fails (never on mujoco 3.11), is idempotent, and is
meant for tests and comparison scripts that build the original envs: import it (or call `apply()`)
before ``gym.make``.
"""

from __future__ import annotations

import types

import numpy as np

_PATCHED_ATTR = "_tqc_jax_int_joint_enums"


def needs_patch() -> bool:
    """True when ``np.int32(hinge) in (mjJNT_HINGE, mjJNT_SLIDE)`` is False (the mujoco >= 3.12 failure)."""
    import mujoco

    hinge = mujoco.mjtJoint.mjJNT_HINGE
    return not (np.int32(int(hinge)) in (hinge, mujoco.mjtJoint.mjJNT_SLIDE))


def _int_enum_namespace(enum_cls) -> types.SimpleNamespace:
    return types.SimpleNamespace(**{name: int(member) for name, member in enum_cls.__members__.items()})


class _MujocoIntJoints(types.ModuleType):
    """The ``mujoco`` module, except that ``mjtJoint`` holds plain ints."""

    def __init__(self, real):
        super().__init__(real.__name__)
        object.__setattr__(self, "_real", real)
        object.__setattr__(self, "mjtJoint", _int_enum_namespace(real.mjtJoint))

    def __getattr__(self, item):  # only for names not set above
        return getattr(object.__getattribute__(self, "_real"), item)


def import_quietly() -> types.ModuleType:
    """``import gymnasium_robotics`` without the release notice it prints to stderr (farama_notifications' text
    for its version, about the Adroit envs we do not use); anything else it prints is kept."""
    import contextlib
    import io
    import sys

    if "gymnasium_robotics" in sys.modules:
        return sys.modules["gymnasium_robotics"]
    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            import gymnasium_robotics
    finally:
        text = captured.getvalue()
        try:
            from farama_notifications import notifications

            for notice in notifications.get("gymnasium_robotics", {}).values():
                text = text.replace(notice + "\n", "")
        except ImportError:
            pass
        sys.stderr.write(text)
    return gymnasium_robotics


def apply(force: bool = False) -> bool:
    """Patches ``gymnasium_robotics.utils.mujoco_utils`` if needed (or if `force`). Returns whether it is patched."""
    import_quietly()
    from gymnasium_robotics.utils import mujoco_utils

    if getattr(mujoco_utils, _PATCHED_ATTR, False):
        return True
    if not (force or needs_patch()):
        return False
    mujoco_utils.mujoco = _MujocoIntJoints(mujoco_utils.mujoco)
    setattr(mujoco_utils, _PATCHED_ATTR, True)
    return True


def undo() -> None:
    """Restores the real ``mujoco`` in ``mujoco_utils`` (for tests of the patch itself)."""
    from gymnasium_robotics.utils import mujoco_utils

    if getattr(mujoco_utils, _PATCHED_ATTR, False):
        mujoco_utils.mujoco = object.__getattribute__(mujoco_utils.mujoco, "_real")
        setattr(mujoco_utils, _PATCHED_ATTR, False)


PATCHED = apply()
"""Whether importing this module patched gymnasium-robotics (False on mujoco 3.11)."""


def robotics_gym():
    """``gymnasium`` with the Gymnasium-Robotics envs registered and this shim applied: what every place that
    builds an original env (``gym.make("FetchPush-v4")``, ``"PointMaze_UMaze-v3"``, ...) needs first."""
    import gymnasium as gym

    gymnasium_robotics = import_quietly()
    apply()
    gym.register_envs(gymnasium_robotics)
    return gym
