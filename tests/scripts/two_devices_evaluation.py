"""Two fake CPU devices: the evaluation inside the chunk's program (tests/test_parallel.py::
test_two_devices_evaluation).

One seed and 2 seeds x devices, 3 episodes (a row masked) and 6 (two rounds): every run gets the metrics of its
separate rollout; the program traces the env's step once. Run in a process started with
XLA_FLAGS=--xla_force_host_platform_device_count=2; prints OK when every check passed.
"""

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import conftest  # noqa: F401 - registers the toy envs
import jax

import toy_envs
from close import RUN, assert_metrics_close
from tiny import goal_cfg
from tqc_jax.training.loop import eval_key
from tqc_jax.training.parallel import DataParallelTrainer
from tqc_jax.training.programs import select_seed

assert jax.device_count() == 2, jax.devices()

# 3 episodes (one round, device 1's last row masked) and 6 (two rounds) on 2 rows per device, one seed and
# 2 seeds x devices: each run's metrics are those of the separate rollout (`Loop.evaluate`) of its agent with
# its key. The chunk and the jitted `Loop.evaluate` are two programs: the metrics agree to close.RUN.
for n_eval, k in ((3, 1), (6, 1), (6, 2)):
    ecfg = goal_cfg(num_eval_envs=n_eval, eval_every=100, seed=1)
    et = DataParallelTrainer(ecfg, env=toy_envs.PointGoalEnv(episode_length=9, terminate_on_success=True),
                             num_seeds=k)
    assert et.loop.eval_rounds == (1 if n_eval == 3 else 2) and et.loop.num_envs == 2
    reference = jax.jit(et.loop.evaluate)
    agent_of = (lambda a, i: select_seed(a, i)) if k > 1 else (lambda a, i: a)
    want = {}

    def hook(c, step, ms):
        for i, s in enumerate(et.seeds):
            got = reference(agent_of(c.agent, i), eval_key(jax.random.PRNGKey(s), step))
            want[step, s] = {kk: float(v) for kk, v in got.items()}

    ec, eh = et.train(on_chunk=hook)
    hists = eh if k > 1 else [eh]
    for s, hist in zip(et.seeds, hists):
        evaluated = [h for h in hist if "eval_return" in h]
        assert [h["env_steps"] for h in evaluated] == [100, 200, 300]
        for h in evaluated:
            assert_metrics_close({kk: h[kk] for kk in want[h["env_steps"], s]}, want[h["env_steps"], s], **RUN,
                                 what=(n_eval, k, s, h["env_steps"]))
    ec, evs = et.evaluate(ec, 4321)
    for i, (s, ev) in enumerate(zip(et.seeds, evs)):
        got = reference(agent_of(ec.agent, i), eval_key(jax.random.PRNGKey(s), 4321))
        assert_metrics_close(ev, {kk: float(v) for kk, v in got.items()}, **RUN)
# the data-parallel program traces the env's step once (see tests/test_train_loop.py)
ct = DataParallelTrainer(goal_cfg(), env=toy_envs.CountingEnv())
cc = ct.init()
mid = dict(toy_envs.TRACES)
assert set(ct.compile(cc).compile_times) == {"chunk"}
assert toy_envs.TRACES["step"] - mid["step"] == 1 and toy_envs.TRACES["reset"] - mid["reset"] == 1

print("OK")
