"""A closed-loop hand-written Fetch policy, written once for NumPy and JAX (``xp`` is the array module).

Used by the fidelity tests (tests/test_fetch_env.py) and `benchmarks/fetch_fidelity.py` to drive contact-rich
episodes (push, strike, grasp and carry) in both our env and the original. Not a learned or tuned controller.
"""

from __future__ import annotations


def scripted_policy(xp, obs, goal, t, task):
    """A closed-loop hand-written policy (numpy or jax.numpy), for contact-rich comparisons.

    Reach: go to the goal. Push/Slide: go behind the object, lower, push (Slide: strike) it towards the
    goal. PickAndPlace: hover, descend with the fingers open, close, carry to the goal.
    """
    grip = obs[..., 0:3]
    zero = xp.zeros(grip.shape[:-1] + (1,))
    if task == "Reach":
        return xp.concatenate([xp.clip(10.0 * (goal - grip), -1.0, 1.0), zero], -1)
    obj = obs[..., 3:6]
    if task in ("Push", "Slide"):
        d = xp.concatenate([goal[..., :2] - obj[..., :2], zero], -1)
        u = d / (xp.linalg.norm(d, axis=-1, keepdims=True) + 1e-6)
        behind = obj - 0.07 * u
        above = behind + xp.asarray([0.0, 0.0, 0.08])
        low = behind + xp.asarray([0.0, 0.0, 0.005])
        push_to = (obj + 0.12 * u) if task == "Slide" else (goal - 0.045 * u)
        push_to = xp.concatenate([push_to[..., :2], low[..., 2:]], -1)
        target = xp.where(t < 10, above, xp.where(t < 18, low, push_to))
        gain = xp.where(t < 18, 10.0, 10.0 if task == "Slide" else 4.0)
        return xp.concatenate([xp.clip(gain * (target - grip), -1.0, 1.0), zero], -1)
    above = obj + xp.asarray([0.0, 0.0, 0.08])
    target = xp.where(t < 12, above, xp.where(t < 26, obj, goal))
    finger = xp.where(t < 22, 1.0, -1.0) * xp.ones(grip.shape[:-1] + (1,))
    return xp.concatenate([xp.clip(10.0 * (target - grip), -1.0, 1.0), finger], -1)
