"""Training on ordinary Gymnasium vector envs (simulator on the host) with the same device-side machinery.

For users whose simulator is not MJX: the env steps on the host (`gymnasium.make_vec`, SAME_STEP
auto-reset so the true final observation comes back in `info["final_obs"]`), and everything else is
the on-device code of `tqc_jax.train.Trainer`: the same jitted action sampling, replay buffer insert,
HER relabeling (with a pure JAX `compute_reward`) and G updates per vector step. One host round trip
per vector step is unavoidable here; evaluation runs deterministic episodes on a separate host env.

    python scripts/train.py --host-env FetchReach-v4 --num-envs 4 ...   (see `tqc_jax.cli`)
"""

from __future__ import annotations

import math
from typing import Callable, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

from envs.gym_adapter import GymSpec, known_goal_reward
from envs.wrappers import Transition
from tqc_jax.config import TrainConfig
from tqc_jax.train import ChunkReport, Trainer, TrainCarry


def _f32(tree):
    return jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), tree)


def _stack_obs(items):
    if isinstance(items[0], dict):
        return {k: np.stack([np.asarray(o[k]) for o in items]) for k in items[0]}
    return np.stack(items)


def _set_rows(obs, rows, values):
    """obs[rows] = values for an array or a dict of arrays (values: list of per-env observations)."""
    if isinstance(obs, dict):
        for k in obs:
            obs[k][rows] = np.stack([v[k] for v in values])
    else:
        obs[rows] = np.stack(values)


class HostTrainer:
    """`Trainer` for a Gymnasium env id stepped on the host. `run()` mirrors `Trainer.run`."""

    def __init__(self, cfg: TrainConfig, gym_id: str, vectorization_mode: str = "sync",
                 compute_reward: Optional[Callable] = None, **env_kwargs):
        from envs._gymrobotics_compat import robotics_gym  # imports gymnasium-robotics: only on this path

        gym = robotics_gym()
        n = cfg.loop.num_envs
        self.gym_id = gym_id
        self.cfg = cfg
        try:
            spec = gym.spec(gym_id)
        except Exception as e:  # noqa: BLE001
            raise ValueError(f"unknown Gymnasium env id {gym_id!r}: {e}") from None
        length = cfg.episode_length or spec.max_episode_steps
        if not length:
            raise ValueError(f"{gym_id} has no time limit; pass --episode-length")
        kw = dict(env_kwargs)
        if cfg.episode_length:
            kw["max_episode_steps"] = cfg.episode_length
        auto = gym.vector.AutoresetMode.SAME_STEP
        self.vec = gym.make_vec(gym_id, num_envs=n, vectorization_mode=vectorization_mode,
                                vector_kwargs={"autoreset_mode": auto}, **kw)
        self.eval_vec = gym.make_vec(gym_id, num_envs=cfg.loop.num_eval_envs, vectorization_mode=vectorization_mode,
                                     vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.DISABLED}, **kw)
        reward, success = (compute_reward, None) if compute_reward is not None else known_goal_reward(gym_id)
        self.spec = GymSpec(gym_id, self.vec.single_observation_space, self.vec.single_action_space, length,
                            compute_reward=reward, compute_success=success)
        self.trainer = Trainer(cfg, env=self.spec)
        self.episode_length = length
        self._act = jax.jit(self._act_fn)
        self._learn = jax.jit(self.trainer._learn, donate_argnums=0)
        self._summarize = jax.jit(self.trainer.summarize)
        self._act_det = jax.jit(lambda agent, obs: self.trainer.agent.act(agent, obs, deterministic=True))

    def _act_fn(self, carry: TrainCarry, obs):
        from tqc_jax.obs import flat_obs

        key, k_act, k_learn = jax.random.split(carry.key, 3)
        return carry.replace(key=key), self.trainer._act(carry, flat_obs(obs), k_act), k_learn

    @property
    def total_env_steps(self) -> int:
        n = self.cfg.loop.num_envs
        return math.ceil(self.cfg.loop.total_steps / n) * n

    def init(self, seed: Optional[int] = None) -> TrainCarry:
        return self.trainer.init(seed).replace(env=None)

    def evaluate(self, carry: TrainCarry, seed: int) -> Dict[str, float]:
        from tqc_jax.obs import flat_obs

        n = self.cfg.loop.num_eval_envs
        obs, info = self.eval_vec.reset(seed=seed)
        alive = np.ones(n, bool)
        ret = np.zeros(n)
        success = np.zeros(n)
        for _ in range(self.episode_length):
            a = np.asarray(self._act_det(carry.agent, flat_obs(_f32(obs))))
            obs, r, term, trunc, info = self.eval_vec.step(self.spec.to_env_action(a))
            ret += alive * r
            s = info.get("is_success", info.get("success"))
            done = term | trunc
            if s is not None:
                success = np.where(alive & done, np.asarray(s, float), success)
            alive &= ~done
            if not alive.any():
                break
        out = {"eval_return": float(ret.mean()), "eval_return_std": float(ret.std())}
        if self.spec.is_goal_env:
            out["eval_success"] = float(success.mean())
        return out

    def run(self, carry: Optional[TrainCarry] = None, progress_fn=None, on_chunk=None):
        loop = self.cfg.loop
        carry = self.init() if carry is None else carry
        n = loop.num_envs
        obs, _ = self.vec.reset(seed=loop.seed)
        obs = _f32(obs)
        ep_ret, ep_len = np.zeros(n, np.float32), np.zeros(n, np.float32)
        total_vec = self.total_env_steps // n
        report = ChunkReport(self.trainer.agent.metric_shapes(), loop.eval_every, int(carry.vec_step) * n,
                             self.total_env_steps)
        chunk_outs, history = [], []
        for _ in range(int(carry.vec_step), total_vec):
            carry, action, k_learn = self._act(carry, obs)
            action = np.asarray(action)
            next_obs, r, term, trunc, info = self.vec.step(self.spec.to_env_action(action))
            next_obs = _f32(next_obs)
            done = np.logical_or(term, trunc)
            true_next = jax.tree_util.tree_map(np.copy, next_obs)
            success = np.asarray(info.get("is_success", info.get("success", np.zeros(n))), np.float32)
            if done.any():
                rows = np.nonzero(done)[0]
                _set_rows(true_next, rows, [_f32(info["final_obs"][i]) for i in rows])
                final = info.get("final_info", {})
                fs = final.get("is_success", final.get("success"))
                if fs is not None:
                    success = np.where(done, np.asarray(fs, np.float32), success)
            ep_ret += r
            ep_len += 1
            tr = Transition(obs=obs, action=action, reward=np.asarray(r, np.float32),
                            terminated=np.asarray(term, np.float32), truncated=np.asarray(trunc, np.float32),
                            next_obs=true_next, done=done.astype(np.float32), episode_return=ep_ret.copy(),
                            episode_length=ep_len.copy(), is_success=success)
            carry, out = self._learn(carry, tr, k_learn)
            chunk_outs.append(out)
            ep_ret[done], ep_len[done] = 0.0, 0.0
            obs = next_obs
            if len(chunk_outs) == loop.steps_per_chunk or int(carry.vec_step) == total_vec:
                stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *chunk_outs)
                chunk_outs = []
                step = int(carry.vec_step) * n
                m = report.metrics(self._summarize(stacked), step)
                if report.eval_due(step):
                    m.update(self.evaluate(carry, seed=loop.seed + 1_000_003 + step))
                report.finish(m, step)
                history.append(m)
                if progress_fn is not None:
                    progress_fn(step, m)
                if on_chunk is not None and on_chunk(carry, step, m):
                    break
        return carry, history

    def close(self):
        self.vec.close()
        self.eval_vec.close()
