"""Training on ordinary Gymnasium vector envs (simulator on the host) with the same device-side machinery.

For users whose simulator is not MJX: the env steps on the host (`gymnasium.make_vec`, SAME_STEP
auto-reset so the true final observation comes back in `info["final_obs"]`), and everything else is
the loop's own pieces (`tqc_jax.training.loop.Loop`): the same jitted action sampling (`act`), replay buffer insert,
HER relabeling (with a pure JAX `compute_reward`) and G updates per vector step (`learn`). `HostTrainer` is
a program (`tqc_jax.training.programs.Program`) whose `chunk` steps the host env `steps_per_chunk` times between
those, so the host driver (`tqc_jax.training.driver.train_chunks`) and the training run (`tqc_jax.run.training_run.TrainingRun`)
are the same as for MJX envs. One host round trip per vector step is unavoidable here; evaluation runs
deterministic episodes on a separate host env (after the chunk's steps when the driver asks for it, or alone
through `evaluate`).

Resume: the Gymnasium simulators' state is not part of the carry, so a resumed run cannot continue the
episodes that were running when it stopped. Its first chunk ends each env's open episode in the restored
buffer at its last stored entry (the replay bundle's `end_episodes`, so HER never draws a goal from across the
restart; that entry keeps terminated = truncated = 0, so the critic still bootstraps from it), and resets the
envs with the seed `seed + num_envs * vec_step` (`train_seed`; a new run's is `seed`), so it does not replay
the opening episodes. Everything else (agent, buffer, keys, step counters) continues exactly.

    python scripts/train.py --host-env FetchReach-v4 --num-envs 4 ...   (see `tqc_jax.cli.main`)
"""

from __future__ import annotations

from typing import Callable, Dict, Optional

import jax
import jax.numpy as jnp
import numpy as np

from envs.gym_adapter import GymSpec, known_goal_reward
from envs.wrappers import Transition
from tqc_jax.config import TrainConfig
from tqc_jax.training.loop import EVAL_KEY_OFFSET, EVAL_RETURN, EVAL_SUCCESS, Loop, TrainCarry
from tqc_jax.core.obs import flat_obs
from tqc_jax.training.programs import Program
from tqc_platform.errors import InputValueError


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


def train_seed(seed: int, num_envs: int, vec_step: int) -> int:
    """The Gymnasium seed of the training envs of a run started (vec_step 0) or resumed at vector step
    `vec_step`: env i gets seed + num_envs * vec_step + i, so no two starts share an env seed."""
    return seed + num_envs * vec_step


class HostTrainer(Program):
    """The loop for a Gymnasium env id stepped on the host (one run). The host env's own state (its
    observations and running episode sums) lives here, between chunks."""

    def __init__(self, cfg: TrainConfig, gym_id: str, vectorization_mode: str = "sync",
                 compute_reward: Optional[Callable] = None, **env_kwargs):
        from envs.gymrobotics_compat import robotics_gym  # imports gymnasium-robotics: only on this path

        gym = robotics_gym()
        n = cfg.loop.num_envs
        self.gym_id = gym_id
        try:
            spec = gym.spec(gym_id)
        except Exception as e:  # noqa: BLE001
            raise InputValueError(f"unknown Gymnasium env id {gym_id!r}: {e}") from None
        length = cfg.episode_length or spec.max_episode_steps
        if not length:
            raise InputValueError(f"{gym_id} has no time limit; pass --episode-length")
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
        self.loop = Loop(cfg, env=self.spec, whole_chunks=False)  # the last chunk cut at total_steps
        self.seeds = [cfg.loop.seed]
        self._act = jax.jit(self._act_fn)
        self._learn = jax.jit(self.loop.learn, donate_argnums=0)
        self._summarize = jax.jit(self.loop.summarize)
        self._act_det = jax.jit(lambda agent, obs: self.loop.agent.act(agent, obs, deterministic=True))
        self._obs = None  # the host env's current observations; reset at the first chunk

    def _act_fn(self, carry: TrainCarry, obs):
        key, k_act, k_learn = jax.random.split(carry.key, 3)
        return carry.replace(key=key), self.loop.act(carry, flat_obs(obs), k_act), k_learn

    def init(self, seed: Optional[int] = None) -> TrainCarry:
        key = jax.random.PRNGKey(self.seeds[0] if seed is None else seed)
        key, k_agent, _ = self.loop.split_init_key(key)
        return TrainCarry(agent=self.loop.init_agent(k_agent), env=None, buffer=jax.jit(self.loop.replay.init)(),
                          key=key, vec_step=jnp.zeros((), jnp.int32), returns=self.loop.init_returns())

    def evaluate(self, carry: TrainCarry, step: int):
        """Deterministic episodes on the host eval envs, seeded with seed + EVAL_KEY_OFFSET + step. Returns
        (carry, [metrics]) like `Program.evaluate` (the carry untouched)."""
        return carry, [self.host_evaluate(carry, step)]

    def host_evaluate(self, carry: TrainCarry, step: int) -> Dict[str, float]:
        """The evaluation metrics of `carry`'s agent at `step` (see `evaluate`)."""
        n = self.loop.cfg.loop.num_eval_envs
        obs, info = self.eval_vec.reset(seed=self.seeds[0] + EVAL_KEY_OFFSET + step)
        alive = np.ones(n, bool)
        ret = np.zeros(n)
        success = np.zeros(n)
        for _ in range(self.loop.episode_length):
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
        out = {EVAL_RETURN: float(ret.mean()), "eval_return_std": float(ret.std())}
        if self.spec.is_goal_env:
            out[EVAL_SUCCESS] = float(success.mean())
        return out

    def compile(self, carry: TrainCarry) -> "HostTrainer":
        """Nothing to compile ahead (the host env steps in Python; `act`/`learn` compile at their first call):
        this program, with no `compile_times`."""
        return self

    def describe(self) -> str:
        return f"host env {self.gym_id} ({self.loop.cfg.loop.num_envs} envs stepped on the host)"

    def chunk(self, carry: TrainCarry, eval_step: Optional[int] = None):
        """Up to `steps_per_chunk` host vector steps (fewer at the end of the run), each followed by the jitted
        insert and updates, and with `eval_step` (the env step the chunk ends at) the evaluation after them;
        returns the carry and the chunk's summarised metrics (the evaluation's among them)."""
        loop = self.loop.cfg.loop
        n = loop.num_envs
        if self._obs is None:  # the first chunk of this process: a new run, or a resumed one
            if int(carry.vec_step) > 0:
                carry = carry.replace(buffer=jax.jit(self.loop.replay.end_episodes)(carry.buffer))
            obs, _ = self.vec.reset(seed=train_seed(loop.seed, n, int(carry.vec_step)))
            self._obs = _f32(obs)
            self._ep_ret, self._ep_len = np.zeros(n, np.float32), np.zeros(n, np.float32)
        obs, ep_ret, ep_len = self._obs, self._ep_ret, self._ep_len
        total_vec = self.loop.total_env_steps // n
        steps = min(loop.steps_per_chunk, total_vec - int(carry.vec_step))
        outs = []
        for _ in range(steps):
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
            outs.append(out)
            ep_ret[done], ep_len[done] = 0.0, 0.0
            obs = next_obs
        self._obs = obs
        stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *outs)
        metrics = self._summarize(stacked)
        if eval_step is not None:
            metrics = dict(metrics, **self.host_evaluate(carry, eval_step))
        return carry, metrics

    def close(self):
        self.vec.close()
        self.eval_vec.close()
