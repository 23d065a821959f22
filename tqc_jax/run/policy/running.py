"""Running a loaded `Policy` (`numpy_policy`) in an env: a Gymnasium env's spaces checked against the export
(`check_spaces`), its actions rescaled from [-1, 1] to the env's bounds (`rescale_action`, `PolicyActionWrapper`),
one episode run (`run_episode`, which the original-env evaluation repeats: `tqc_jax.analysis.evaluation`); and the same actor as a jnp function of flat observations (`jax_policy`) for
MJX envs. gymnasium and JAX are imported on first use, so that importing this module (and `tqc_jax`) needs
neither.
"""

from __future__ import annotations

from typing import Any, Callable, Dict, Mapping, Optional, Tuple

import numpy as np

from tqc_jax.run.policy.numpy_policy import GOAL_KEYS, Policy, PolicyError


def _box_shape(space, what: str) -> Tuple[int, ...]:
    shape = getattr(space, "shape", None)
    if type(space).__name__ != "Box" or shape is None:
        raise PolicyError(f"{what} must be a gymnasium Box, got {space!r}")
    return tuple(shape)


def check_spaces(policy: Policy, observation_space, action_space) -> None:
    """Raises `PolicyError` unless the Gymnasium spaces match the export (shapes of every used key)."""
    if policy.is_goal:
        spaces = getattr(observation_space, "spaces", None)
        if not isinstance(spaces, Mapping):
            raise PolicyError(f"goal policy needs a Dict observation space with {list(GOAL_KEYS)}, got {observation_space!r}")
        for key, size in zip(policy.layout["keys"], policy.layout["sizes"]):
            if key not in spaces:
                raise PolicyError(f"observation space lacks key {key!r} (has {sorted(spaces)})")
            shape = _box_shape(spaces[key], f"observation space [{key!r}]")
            if shape != (size,):
                raise PolicyError(f"observation space [{key!r}] has shape {shape}, the policy expects ({size},)")
    else:
        shape = _box_shape(observation_space, "observation space")
        if shape != (policy.obs_size,):
            raise PolicyError(f"observation space has shape {shape}, the policy expects ({policy.obs_size},)")
    shape = _box_shape(action_space, "action space")
    if shape != (policy.action_size,):
        raise PolicyError(f"action space has shape {shape}, the policy expects ({policy.action_size},)")
    low, high = np.asarray(action_space.low, np.float64), np.asarray(action_space.high, np.float64)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
        raise PolicyError(f"action space bounds must be finite with high > low, got low={low}, high={high}")


def jax_policy(policy):
    """The exported actor as a jnp function of flat observations (same weights as the NumPy forward)."""
    import jax.numpy as jnp  # here, not at the top: this module stays importable without JAX

    from tqc_jax.core.networks import activation

    act = activation(policy.activation)
    weights = [(jnp.asarray(w), jnp.asarray(b)) for w, b in policy.layers]
    norm = policy.normalizer
    mean, std, clip, enabled = jnp.asarray(norm["mean"]), jnp.asarray(norm["std"]), norm["clip"], norm["enabled"]

    def fn(x):
        if enabled:
            x = jnp.clip((x - mean) / std, -clip, clip)
        for i, (w, b) in enumerate(weights):
            x = x @ w + b
            if i < len(weights) - 1:
                x = act(x)
        return jnp.tanh(x[..., : policy.action_size])

    return fn


def rescale_action(action: np.ndarray, low, high) -> np.ndarray:
    """Maps [-1, 1] affinely onto [low, high] (clipped), elementwise."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    return np.clip(low + (a + 1.0) * 0.5 * (high - low), low, high)


_WRAPPER_CLASS = None


def _make_wrapper_class():
    import gymnasium as gym

    class PolicyActionWrapper(gym.ActionWrapper):
        """Makes a Gymnasium env take actions in [-1, 1] (the policy's range), rescaled to its Box bounds.

        With `policy`, the env's observation and action spaces are checked against the export first."""

        def __init__(self, env, policy: Optional[Policy] = None):
            super().__init__(env)
            if policy is not None:
                check_spaces(policy, env.observation_space, env.action_space)
            else:
                _box_shape(env.action_space, "action space")
            self.policy = policy
            space = env.action_space
            self._low, self._high = space.low, space.high
            self._dtype = space.dtype
            self.action_space = gym.spaces.Box(-1.0, 1.0, space.shape, np.float32)

        def action(self, action):
            return rescale_action(action, self._low, self._high).astype(self._dtype)

    return PolicyActionWrapper


def __getattr__(name: str):  # PEP 562: the wrapper class needs gymnasium, imported on first use only
    global _WRAPPER_CLASS
    if name == "PolicyActionWrapper":
        if _WRAPPER_CLASS is None:
            _WRAPPER_CLASS = _make_wrapper_class()
        return _WRAPPER_CLASS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run_episode(env, policy: Policy, seed: Optional[int] = None, max_steps: Optional[int] = None,
                on_step: Optional[Callable[[Any], None]] = None) -> Dict[str, float]:
    """Runs one episode of `policy` in the Gymnasium `env`: its spaces checked against the export, each action
    rescaled from [-1, 1] to the env's bounds (`rescale_action`, in float64). `on_step(env)`, where given, is
    called after the reset and after every step (e.g. to render a frame).

    Returns the return, the length and, where the last step's info reports it (``is_success``, or PointMaze's
    ``success``), the final success."""
    check_spaces(policy, env.observation_space, env.action_space)
    low, high = env.action_space.low, env.action_space.high
    obs, info = env.reset(seed=seed)
    if on_step is not None:
        on_step(env)
    total, steps = 0.0, 0
    while max_steps is None or steps < max_steps:
        obs, reward, terminated, truncated, info = env.step(rescale_action(policy(obs), low, high))
        total += float(reward)
        steps += 1
        if on_step is not None:
            on_step(env)
        if terminated or truncated:
            break
    out = {"return": total, "length": float(steps)}
    success = info.get("is_success", info.get("success"))
    if success is not None:
        out["success"] = float(success)
    return out
