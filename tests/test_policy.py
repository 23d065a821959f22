"""Exported policies: NumPy actions equal the agent's deterministic actions; no JAX needed; clear errors; Gymnasium."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import toy_envs
import tqc_jax
from tqc_jax import export_policy, load_policy
from tqc_jax.config import LoopConfig, NormalizerConfig, TQCConfig, TrainConfig
from tqc_jax.core.obs import flat_obs
from tqc_jax.run.policy import NUMPY_ACTIVATIONS, PolicyError, check_spaces, numpy_policy, rescale_action, run_episode
from tqc_jax.training.loop import Loop

AGENT = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=0, actor_hidden=(32, 16), critic_hidden=(8,))


def make(env, activation="relu", normalizer=True):
    cfg = TrainConfig(env=env.name, agent=dataclasses.replace(AGENT, activation=activation),
                      normalizer=NormalizerConfig(enabled=normalizer, clip=2.0),
                      loop=LoopConfig(num_envs=2, total_steps=100, learning_starts=10, batch_size=8))
    loop = Loop(cfg, env=env)  # builds nothing until used: no compile here
    state = loop.agent.init(jax.random.PRNGKey(1), _norm(loop))
    rng = np.random.default_rng(0)
    # Non-trivial normaliser statistics, and larger weights so that the tanh is not near-linear.
    state = state.replace(
        obs_norm=state.obs_norm.update(jnp.asarray(rng.normal(1.0, 3.0, (64, loop.obs_size)), jnp.float32)),
        actor_params=jax.tree_util.tree_map(lambda x: x * 3.0, state.actor_params),
    )
    return loop, state


def _norm(loop):
    from tqc_jax.core.normalizer import RunningNorm

    n = loop.cfg.normalizer
    return RunningNorm.create(loop.obs_size, n.clip, n.eps, n.enabled)


def random_obs(loop, batch, seed=0):
    rng = np.random.default_rng(seed)
    shape = () if batch is None else (batch,)

    def leaf(x):
        return rng.normal(0.0, 4.0, shape + tuple(x.shape)).astype(np.float32)

    return jax.tree_util.tree_map(leaf, loop.obs_example)


def agent_action(loop, state, obs):
    return np.asarray(loop.agent.act(state, flat_obs(jax.tree_util.tree_map(jnp.asarray, obs)), deterministic=True))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    root = tmp_path_factory.mktemp("policies")
    out = {}
    for kind, env, normalizer in (("flat", toy_envs.CountingEnv(), True), ("goal", toy_envs.PointGoalEnv(), False),
                                  ("goal_norm", toy_envs.PointGoalEnv(), True)):
        loop, state = make(env, normalizer=normalizer)
        path = export_policy(loop, state, root / kind)
        out[kind] = (loop, state, path)
    return out


@pytest.mark.parametrize("kind", ["flat", "goal", "goal_norm"])
@pytest.mark.parametrize("batch", [None, 1, 37])
def test_numpy_policy_matches_the_agent(exported, kind, batch):
    loop, state, path = exported[kind]
    policy = load_policy(path)
    obs = random_obs(loop, batch, seed=batch or 0)
    expected = agent_action(loop, state, obs)
    got = policy(obs)
    assert got.dtype == np.float32 and got.shape == expected.shape
    assert got.shape == ((1,) if batch is None else (batch, 1))
    np.testing.assert_allclose(got, expected, atol=1e-5, rtol=0)
    assert np.all(np.abs(got) <= 1.0)
    assert np.abs(expected).max() > 0.3, "the test needs actions away from 0"
    if isinstance(obs, dict):  # the pre-concatenated [observation, desired_goal] works too
        np.testing.assert_allclose(policy(np.asarray(flat_obs(obs))), expected, atol=1e-5, rtol=0)


@pytest.mark.parametrize("activation", ["elu", "gelu", "silu", "tanh"])
def test_every_activation_matches(tmp_path, activation):
    loop, state = make(toy_envs.CountingEnv(), activation=activation)
    policy = load_policy(export_policy(loop, state, tmp_path / activation))
    obs = random_obs(loop, 50)
    np.testing.assert_allclose(policy(obs), agent_action(loop, state, obs), atol=1e-5, rtol=0)
    x = np.linspace(-30, 30, 2001, dtype=np.float32)
    from tqc_jax.core.networks import activation as jax_activation

    np.testing.assert_allclose(NUMPY_ACTIVATIONS[activation](x), np.asarray(jax_activation(activation)(x)), atol=2e-6, rtol=1e-5)


def test_activation_names_are_one_list():
    from tqc_jax.core.options import ACTIVATIONS
    from tqc_jax.core.networks import activation as jax_activation

    assert tuple(NUMPY_ACTIVATIONS) == ACTIVATIONS
    assert all(callable(jax_activation(name)) for name in ACTIVATIONS)


def test_bfloat16_actor_is_exported_as_such_and_runs_in_float32(tmp_path):
    """An actor trained with compute_dtype bfloat16 keeps float32 params; the NumPy loader computes in float32,
    and the export says both."""
    env = toy_envs.CountingEnv()
    cfg = TrainConfig(env=env.name, agent=dataclasses.replace(AGENT, compute_dtype="bfloat16"),
                      loop=LoopConfig(num_envs=2, total_steps=100, learning_starts=10, batch_size=8))
    loop = Loop(cfg, env=env)
    state = loop.agent.init(jax.random.PRNGKey(1))
    state = state.replace(actor_params=jax.tree_util.tree_map(lambda x: x * 3.0, state.actor_params))
    policy = load_policy(export_policy(loop, state, tmp_path / "bf16"))
    stored = json.loads((tmp_path / "bf16" / "config.json").read_text())["actor"]
    assert (stored["compute_dtype"], stored["inference_dtype"]) == ("bfloat16", "float32")
    assert policy.trained_compute_dtype == "bfloat16" and "trained in bfloat16, runs in float32" in repr(policy)
    obs = jnp.asarray(random_obs(loop, 64))
    f32_actor = dataclasses.replace(loop.agent.actor, compute_dtype="float32")
    f32_mean = np.asarray(f32_actor.apply(state.actor_params, obs)[0])
    np.testing.assert_allclose(policy(obs), np.tanh(f32_mean), atol=1e-5, rtol=0)  # float32, like the loader
    # What the actor computed while training (bfloat16 matmuls) differs from it by bfloat16 rounding only
    # (8 significand bits, ~0.4% per rounding, a few roundings deep, more where sums cancel): compared before
    # the tanh, relative to max(|mean|, 1). Measured here: median ~0.5%, worst ~10%.
    bf16_mean = np.asarray(loop.agent.actor.apply(state.actor_params, obs)[0])
    rel = np.abs(bf16_mean - f32_mean) / np.maximum(np.abs(f32_mean), 1.0)
    assert 0 < np.median(rel) < 0.02 and rel.max() < 0.3
    float32_policy = load_policy(export_policy(*make(env), tmp_path / "f32"))
    assert float32_policy.trained_compute_dtype == "float32" and "trained in" not in repr(float32_policy)


def test_export_files_and_config(exported):
    loop, state, path = exported["goal_norm"]
    assert sorted(p.name for p in Path(path).iterdir()) == ["actor.npz", "config.json", "normalizer.npz"]
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["obs_layout"] == {"kind": "goal", "keys": ["observation", "desired_goal"], "sizes": [2, 1], "size": 3,
                                 "achieved_goal_size": 1}
    assert cfg["action_size"] == 1 and cfg["env"] == "point_goal"
    assert cfg["actor"]["hidden"] == [32, 16] and cfg["actor"]["activation"] == "relu"
    assert (cfg["actor"]["log_std_min"], cfg["actor"]["log_std_max"]) == (-20.0, 2.0)
    assert cfg["train_config"]["agent"]["actor_hidden"] == [32, 16]
    assert cfg["versions"]["jax"] == jax.__version__ and cfg["versions"]["tqc-jax"] == tqc_jax.__version__
    with np.load(path / "actor.npz") as z:
        assert sorted(z.files) == sorted(f"params/MLP_0/Dense_{i}/{p}" for i in range(3) for p in ("kernel", "bias"))
        np.testing.assert_array_equal(z["params/MLP_0/Dense_0/kernel"],
                                      state.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"])
    with np.load(path / "normalizer.npz") as z:
        np.testing.assert_allclose(z["mean"], state.obs_norm.mean)
        np.testing.assert_allclose(z["std"], state.obs_norm.std)
        assert float(z["clip"]) == 2.0 and bool(z["enabled"])
    assert load_policy(exported["flat"][2]).layout == {"kind": "flat", "size": 2}


def numpy_only_site(tmp_path) -> Path:
    """A folder that holds NumPy and nothing else (links to the installed package and its bundled libraries)."""
    site = Path(np.__file__).resolve().parent.parent
    folder = tmp_path / "numpy_only"
    folder.mkdir()
    for name in ("numpy", "numpy.libs"):
        if (site / name).exists():
            (folder / name).symlink_to(site / name)
    return folder


def test_the_loader_runs_alone_beside_an_export(exported, tmp_path):
    """numpy_policy.py copied alone into a folder beside an export, run by `python -S` (no site-packages) with
    NumPy alone on its path: no tqc_jax, tqc_platform, JAX or gymnasium can be imported (the script checks)."""
    import shutil

    loop, state, path = exported["goal_norm"]
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(numpy_policy.__file__, alone / "numpy_policy.py")
    shutil.copytree(path, alone / "policy")
    obs = random_obs(loop, 5)
    np.savez(alone / "obs.npz", **obs)
    script = Path(__file__).parent / "scripts" / "standalone_policy.py"
    env = {"PATH": os.environ.get("PATH", ""), "PYTHONPATH": str(numpy_only_site(tmp_path))}
    out = subprocess.run([sys.executable, "-S", str(script), str(alone)], cwd=alone, env=env, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = out.stdout.strip().splitlines()
    assert lines[0] == f"loaded {alone / 'numpy_policy.py'}", lines
    np.testing.assert_allclose(np.array(json.loads(lines[1])), agent_action(loop, state, obs), atol=1e-5, rtol=0)


def test_bad_observations_are_named(exported):
    flat, goal = load_policy(exported["flat"][2]), load_policy(exported["goal"][2])
    with pytest.raises(PolicyError, match=r"observation has shape \(3,\), expected \(\.\.\., 2\)"):
        flat(np.zeros(3))
    with pytest.raises(PolicyError, match=r"observation has shape \(\), expected"):
        flat(np.float32(1.0))
    with pytest.raises(PolicyError, match="takes a flat observation of size 2, got a dict"):
        flat({"observation": np.zeros(2)})
    with pytest.raises(PolicyError, match=r"observation dict lacks key 'desired_goal'"):
        goal({"observation": np.zeros(2), "achieved_goal": np.zeros(1)})
    with pytest.raises(PolicyError, match=r"obs\['desired_goal'\] has shape \(4, 2\), expected \(\.\.\., 1\)"):
        goal({"observation": np.zeros((4, 2)), "desired_goal": np.zeros((4, 2))})
    with pytest.raises(PolicyError, match="different batch shapes"):
        goal({"observation": np.zeros((4, 2)), "desired_goal": np.zeros((3, 1))})
    with pytest.raises(PolicyError, match=r"\[observation, desired_goal\] has shape \(2,\), expected \(\.\.\., 3\)"):
        goal(np.zeros(2))


def test_bad_exports_are_named(exported, tmp_path):
    import shutil

    loop, state, path = exported["flat"]
    with pytest.raises(PolicyError, match=f"policy export {tmp_path / 'nope'} does not exist"):
        load_policy(tmp_path / "nope")

    def broken(name, edit):
        d = tmp_path / name
        shutil.copytree(path, d)
        edit(d)
        return d

    d = broken("no_actor", lambda d: (d / "actor.npz").unlink())
    with pytest.raises(PolicyError, match=f"incomplete: {d / 'actor.npz'} is missing"):
        load_policy(d)
    d = broken("bad_npz", lambda d: (d / "actor.npz").write_bytes(b"garbage"))
    with pytest.raises(PolicyError, match=f"{d / 'actor.npz'} is damaged"):
        load_policy(d)
    d = broken("bad_json", lambda d: (d / "config.json").write_text("{"))
    with pytest.raises(PolicyError, match=f"{d / 'config.json'} is damaged"):
        load_policy(d)
    d = broken("no_config", lambda d: (d / "config.json").unlink())
    with pytest.raises(PolicyError, match="config.json is missing"):
        load_policy(d)

    def wrong_kernel(d):
        with np.load(d / "actor.npz") as z:
            arrays = dict(z)
        arrays["params/MLP_0/Dense_1/kernel"] = np.zeros((31, 16), np.float32)
        np.savez(d / "actor.npz", **arrays)

    d = broken("edited", wrong_kernel)  # the checksum config.json records no longer matches
    with pytest.raises(PolicyError, match=f"{d / 'actor.npz'} is damaged: its sha256 is not the one"):
        load_policy(d)
    d = broken("wrong_shape", lambda d: (wrong_kernel(d), drop_checksums(d)))  # an export from before checksums
    with pytest.raises(PolicyError, match=r"params/MLP_0/Dense_1 has kernel \(31, 16\) and bias \(16,\), expected a kernel \(32, n\)"):
        load_policy(d)
    # Never overwritten by accident.
    with pytest.raises(FileExistsError, match="already exists"):
        export_policy(loop, state, path)
    export_policy(loop, state, path, overwrite=True)
    assert load_policy(path).action_size == 1


def drop_checksums(d: Path) -> None:
    """Makes the export `d` one of the format before checksums (config.json without its "files" entry)."""
    cfg = json.loads((d / "config.json").read_text())
    del cfg["files"]
    (d / "config.json").write_text(json.dumps(cfg))


# ------------------------------------------------------------------------- whole or absent to every reader
READER = Path(__file__).resolve().parent / "scripts" / "hammer_reader.py"  # loads the export again and again


def version(loop, state, i):
    """`state` made export number i: agent step i, the first bias of the first layer i, normaliser mean[0] i."""
    params = jax.tree_util.tree_map(np.array, state.actor_params)
    params["params"]["MLP_0"]["Dense_0"]["bias"][0] = i
    mean = np.array(state.obs_norm.mean)
    mean[0] = i
    return state.replace(step=np.asarray(i), actor_params=params, obs_norm=state.obs_norm.replace(mean=mean))


def hammer(tmp_path, min_reads: int, min_versions: int) -> dict:
    """This process exports again and again while a reader process loads the policy until it has done
    `min_reads` reads and seen `min_versions` different exports (a count, not a time: no machine speed)."""
    loop, state = make(toy_envs.CountingEnv())
    path = export_policy(loop, version(loop, state, 0), tmp_path / "policy")
    module = numpy_policy.__file__
    reader = subprocess.Popen([sys.executable, str(READER), module, str(path), str(min_reads), str(min_versions)],
                              stdout=subprocess.PIPE, text=True)
    assert reader.stdout.readline().strip() == "ready"
    i = 0
    while reader.poll() is None:
        i += 1
        export_policy(loop, version(loop, state, i), path, overwrite=True)
    result = json.loads(reader.stdout.read())
    assert reader.wait() == 0
    assert sorted(p.name for p in path.iterdir()) == ["actor.npz", "config.json", "normalizer.npz"]  # no temp left
    return result


def test_a_reader_never_sees_half_an_export_smoke(tmp_path):
    result = hammer(tmp_path, min_reads=150, min_versions=10)
    assert result["torn"] == 0 and result["n_errors"] == 0, result


@pytest.mark.slow
def test_a_reader_never_sees_half_an_export(tmp_path):
    result = hammer(tmp_path, min_reads=1000, min_versions=50)
    assert result["reads"] >= 1000 and result["torn"] == 0 and result["n_errors"] == 0, result


def test_a_reader_between_two_renames_waits_for_the_writer(exported, tmp_path):
    """The writer's state between its renames, made by hand: actor.npz of export 1 beside config.json of export 0,
    under the writer's flock. The reader sees the mix, waits on the lock, and reads export 1 whole once the
    writer's last rename is done (no timing: the lock orders them)."""
    import threading

    loop, state = make(toy_envs.CountingEnv())
    path = export_policy(loop, version(loop, state, 0), tmp_path / "a")
    staged = export_policy(loop, version(loop, state, 1), tmp_path / "b")
    done = {}
    with numpy_policy.folder_lock(path, exclusive=True) as held:
        assert held
        os.replace(staged / "actor.npz", path / "actor.npz")
        os.replace(staged / "normalizer.npz", path / "normalizer.npz")
        reader = threading.Thread(target=lambda: done.update(policy=load_policy(path)))
        reader.start()
        reader.join(timeout=0.5)
        assert reader.is_alive()  # it found the mix and waits for the lock
        os.replace(staged / "config.json", path / "config.json")
    reader.join(timeout=30)
    policy = done["policy"]
    assert policy.config["agent_step"] == 1 and policy.layers[0][1][0] == 1 and policy.normalizer["mean"][0] == 1


def test_older_exports_load_unchecked_and_new_ones_keep_the_layout(exported, tmp_path):
    import shutil

    root = Path(tqc_jax.__file__).parent.parent / "policies"
    exports = sorted(p for p in root.iterdir() if (p / "config.json").is_file())  # policies/README.md is no export
    older = [d for d in exports if "files" not in json.loads((d / "config.json").read_text())]
    assert older, "the repository keeps exports written before the checksums"
    for d in exports:
        assert load_policy(d).action_size >= 1
    loop, state, path = exported["flat"]
    cfg = json.loads((path / "config.json").read_text())
    assert cfg["format"] == 1 and set(cfg["files"]) == {"actor.npz", "normalizer.npz"}
    old = tmp_path / "old"
    shutil.copytree(path, old)
    drop_checksums(old)
    np.testing.assert_array_equal(load_policy(old)(np.ones(2)), load_policy(path)(np.ones(2)))


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_export_modes_follow_the_umask(tmp_path, umask):
    loop, state = make(toy_envs.CountingEnv())
    previous = os.umask(umask)
    try:
        path = export_policy(loop, state, tmp_path / "policy")
        first = {p.name: p.stat().st_mode & 0o777 for p in path.iterdir()}
        export_policy(loop, state, path, overwrite=True)  # the in-place replacement too
        second = {p.name: p.stat().st_mode & 0o777 for p in path.iterdir()}
    finally:
        os.umask(previous)
    assert path.stat().st_mode & 0o777 == 0o777 & ~umask
    assert first == second == {n: 0o666 & ~umask for n in ("actor.npz", "config.json", "normalizer.npz")}


# ------------------------------------------------------------------------------------- gymnasium
class FlatGymEnv(gym.Env):
    """CountingEnv's spaces with an action Box of [-2, 4]; records the actions it receives."""

    observation_space = gym.spaces.Box(-np.inf, np.inf, (2,), np.float32)
    action_space = gym.spaces.Box(np.array([-2.0], np.float32), np.array([4.0], np.float32))

    def __init__(self):
        self.actions, self.t = [], 0

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.array([0.0, 0.0], np.float32), {}

    def step(self, action):
        self.actions.append(np.array(action))
        self.t += 1
        return np.array([self.t / 5, 0.0], np.float32), 1.0, False, self.t >= 3, {}


class GoalGymEnv(gym.Env):
    observation_space = gym.spaces.Dict({
        "observation": gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
        "achieved_goal": gym.spaces.Box(-np.inf, np.inf, (1,), np.float32),
        "desired_goal": gym.spaces.Box(-np.inf, np.inf, (1,), np.float32),
    })
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        self.x = 0.0
        return self._obs(), {}

    def _obs(self):
        return {"observation": np.array([self.x, 0.0], np.float32), "achieved_goal": np.array([self.x], np.float32),
                "desired_goal": np.array([0.5], np.float32)}

    def step(self, action):
        self.x += 0.1 * float(action[0])
        success = float(abs(self.x - 0.5) <= 0.1)
        return self._obs(), -(1.0 - success), bool(success), False, {"is_success": success}


def test_rescale_action():
    np.testing.assert_allclose(rescale_action(np.array([-1.0, 0.0, 1.0, 3.0]), -2.0, 4.0), [-2.0, 1.0, 4.0, 4.0])


def test_gymnasium_wrapper_runs_the_policy(exported):
    from tqc_jax.run.policy import PolicyActionWrapper

    policy = load_policy(exported["flat"][2])
    env = FlatGymEnv()
    result = run_episode(env, policy, seed=0)
    assert result == {"return": 3.0, "length": 3.0}
    first = policy(np.zeros(2, np.float32))
    np.testing.assert_allclose(env.actions[0], rescale_action(first, -2.0, 4.0), rtol=1e-6)
    wrapped = PolicyActionWrapper(FlatGymEnv(), policy)
    assert wrapped.action_space.shape == (1,) and float(wrapped.action_space.low[0]) == -1.0
    np.testing.assert_allclose(wrapped.action(np.array([0.5], np.float32)), [2.5])

    goal = load_policy(exported["goal"][2])
    out = run_episode(GoalGymEnv(), goal, seed=0, max_steps=20)
    assert 1 <= out["length"] <= 20 and "success" in out


def test_run_episode_calls_on_step_and_reads_either_success_key(exported):
    """`on_step` after the reset and after each of FlatGymEnv's 3 steps: 4 calls; a last step's info of
    {"success": True} (PointMaze's key) is the episode's success 1.0, {"is_success": 0.0} is 0.0."""
    policy = load_policy(exported["flat"][2])
    calls = []
    assert run_episode(FlatGymEnv(), policy, seed=0, on_step=lambda env: calls.append(env.t)) == {"return": 3.0,
                                                                                                "length": 3.0}
    assert calls == [0, 1, 2, 3]

    class Reports(FlatGymEnv):
        def __init__(self, info):
            super().__init__()
            self.info = info

        def step(self, action):
            obs, reward, terminated, truncated, _ = super().step(action)
            return obs, reward, terminated, truncated, dict(self.info)

    assert run_episode(Reports({"success": True}), policy)["success"] == 1.0
    assert run_episode(Reports({"is_success": 0.0, "success": True}), policy)["success"] == 0.0


def test_spaces_that_do_not_match_are_named(exported):
    flat, goal = load_policy(exported["flat"][2]), load_policy(exported["goal"][2])
    box = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    with pytest.raises(PolicyError, match=r"observation space has shape \(3,\), the policy expects \(2,\)"):
        check_spaces(flat, gym.spaces.Box(-1, 1, (3,)), box)
    with pytest.raises(PolicyError, match=r"action space has shape \(2,\), the policy expects \(1,\)"):
        check_spaces(flat, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-1, 1, (2,)))
    with pytest.raises(PolicyError, match="action space must be a gymnasium Box"):
        check_spaces(flat, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Discrete(3))
    with pytest.raises(PolicyError, match="bounds must be finite"):
        check_spaces(flat, gym.spaces.Box(-1, 1, (2,)), gym.spaces.Box(-np.inf, np.inf, (1,)))
    with pytest.raises(PolicyError, match="needs a Dict observation space"):
        check_spaces(goal, gym.spaces.Box(-1, 1, (3,)), box)
    no_goal = gym.spaces.Dict({"observation": gym.spaces.Box(-1, 1, (2,))})
    with pytest.raises(PolicyError, match="observation space lacks key 'desired_goal'"):
        check_spaces(goal, no_goal, box)
    wrong = gym.spaces.Dict({"observation": gym.spaces.Box(-1, 1, (2,)), "desired_goal": gym.spaces.Box(-1, 1, (3,))})
    with pytest.raises(PolicyError, match=r"observation space \['desired_goal'\] has shape \(3,\), the policy expects \(1,\)"):
        check_spaces(goal, wrong, box)


# ---------------------------------------------------------------------------------------- argument types
def test_export_records_the_seed_it_is_given(exported, tmp_path):
    """Seed i of a K-seed run shares the run's loop config, which holds the run's first seed: `seed=s` records s in
    config.json (its only change there); without it, the loop config's seed."""
    loop, state, path = exported["flat"]
    plain = json.loads((path / "config.json").read_text())
    seeded = json.loads((export_policy(loop, state, tmp_path / "s", seed=5) / "config.json").read_text())
    assert plain["train_config"]["loop"]["seed"] == loop.cfg.loop.seed != 5
    assert seeded["train_config"]["loop"]["seed"] == 5
    seeded["train_config"]["loop"]["seed"] = loop.cfg.loop.seed
    assert seeded == plain
    with pytest.raises(TypeError, match=r"export_policy: seed must be an integer or None, got '1'"):
        export_policy(loop, state, tmp_path / "t", seed="1")
    assert not (tmp_path / "t").exists()


def test_load_and_export_check_their_argument_types(exported, tmp_path):
    from tqc_platform.errors import InputError

    loop, state, path = exported["flat"]
    for bad in (None, 3, {"path": "x"}):
        with pytest.raises(PolicyError, match=r"load_policy: path must be a str or os.PathLike") as e:
            load_policy(bad)
        assert isinstance(e.value, TypeError) and isinstance(e.value, InputError)  # the project's input error
    program = type("Program", (), {"loop": loop})()
    with pytest.raises(TypeError, match=r"export_policy: loop must be a tqc_jax.training.loop.Loop .*; pass program.loop"):
        export_policy(program, state, tmp_path / "p")
    carry = type("Carry", (), {"agent": state})()
    with pytest.raises(TypeError, match=r"agent_state must be an agent state .*; pass program.agent_state\(carry\)"):
        export_policy(loop, carry, tmp_path / "p")
    with pytest.raises(TypeError, match=r"export_policy: path must be a str or os.PathLike .*got NoneType"):
        export_policy(loop, state, None)
    with pytest.raises(TypeError, match=r"overwrite must be True or False, got 'yes'"):
        export_policy(loop, state, tmp_path / "p", overwrite="yes")
    assert not (tmp_path / "p").exists()


def test_copy_export_is_whole_and_adds_checksums(exported, tmp_path):
    from tqc_jax.run.policy import copy_export

    old = Path(tqc_jax.__file__).parent.parent / "policies" / "PointMaze_UMaze"  # an export before checksums
    dst = copy_export(old, tmp_path / "policies" / "PointMaze_UMaze")
    assert set(json.loads((dst / "config.json").read_text())["files"]) == {"actor.npz", "normalizer.npz"}
    obs = {"observation": np.ones(4, np.float32), "desired_goal": np.zeros(2, np.float32)}
    np.testing.assert_array_equal(load_policy(dst)(obs), load_policy(old)(obs))
    loop, state, path = exported["flat"]
    copy_export(path, dst)  # replaces the export there, file by file
    assert load_policy(dst).obs_size == 2 and sorted(p.name for p in dst.iterdir()) == [
        "actor.npz", "config.json", "normalizer.npz"]
    broken = tmp_path / "broken"
    import shutil

    shutil.copytree(path, broken)
    (broken / "normalizer.npz").write_bytes(b"truncated")
    before = (dst / "config.json").read_bytes()
    with pytest.raises(PolicyError, match="normalizer.npz is damaged"):
        copy_export(broken, dst)
    assert (dst / "config.json").read_bytes() == before

# ------------------------------------------------------------------------- the committed exports
COMMITTED = sorted(p for p in (Path(__file__).parent.parent / "policies").iterdir() if (p / "config.json").is_file())


@pytest.mark.parametrize("path", [pytest.param(p, marks=() if p.name == "PointMaze_UMaze" else pytest.mark.slow)
                                  for p in COMMITTED], ids=[p.name for p in COMMITTED])  # one in the smoke tier
def test_committed_policies_load_and_are_what_the_factory_exports(path):
    """Every committed export under policies/ loads, and today's export of an actor of its config writes the same
    actor entry and the same array names (the built-in factory keeps the on-disk format). Older exports lack the
    dtype fields, which the loader reads as float32."""
    from tqc_jax.agents import registry
    from tqc_jax.config import from_dict

    policy = load_policy(path)
    stored = json.loads((path / "config.json").read_text())
    x = np.zeros((3, policy.obs_size), np.float32)
    assert policy(x).shape == (3, policy.action_size) and np.all(np.isfinite(policy(x)))
    cfg = from_dict(stored["train_config"])
    agent = registry.agent_class(cfg.algo)(cfg.agent, policy.obs_size, policy.action_size)
    params, entry = agent.networks.export_actor(agent.init(jax.random.PRNGKey(0)).actor_params)
    dtypes = ("compute_dtype", "inference_dtype")
    assert {k: v for k, v in entry.items() if k not in dtypes} == {k: v for k, v in stored["actor"].items()
                                                                   if k not in dtypes}
    assert "kind" not in entry and stored["actor"].get("compute_dtype", "float32") == entry["compute_dtype"]
    with np.load(path / "actor.npz") as z:
        assert sorted(z.files) == sorted("/".join(p.key for p in k) for k, _ in
                                         jax.tree_util.tree_flatten_with_path(params)[0])
