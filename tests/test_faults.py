"""Faults a user meets outside a training run's own checks (issue 31): the Python API's argument types, platform
and launch faults at the entry points, non-finite weights. Each is one line naming what to do (an `InputError`,
exit status 2 at the CLI, or the documented exit status), never a traceback, an assert or a segfault."""

import pytest

import envs
import tqc_jax
from tqc_jax.config import TrainConfig
from tqc_platform.errors import InputError, InputTypeError, InputValueError


# ------------------------------------------------------------------------------ the Python API's types
@pytest.mark.parametrize("args,kwargs,message", [
    (({"env": "FetchPush"},), {}, r"make_train: cfg must be a tqc_jax.TrainConfig, .*got a dict; "
                                  r"tqc_jax.config.from_dict\(d\) builds one"),
    ((None,), {}, r"make_train: cfg must be a tqc_jax.TrainConfig, .*got None$"),
    ((TrainConfig(env="toy_counting"),), {"env": "FetchPush"},
     r"make_train: env must be None \(the env of cfg.env\) or an env object such as envs.make\(name\), got the str "
     r"'FetchPush'; to train on an env by name set cfg.env='FetchPush'"),
    ((TrainConfig(env="toy_counting"),), {"agent_factory": "tqc"}, r"agent_factory must be None .* or a callable"),
])
def test_make_train_checks_its_argument_types(args, kwargs, message):
    with pytest.raises(InputTypeError, match=message) as e:
        tqc_jax.make_train(*args, **kwargs)
    assert isinstance(e.value, TypeError) and "\n" not in str(e.value)


def test_envs_make_checks_types_and_override_values():
    with pytest.raises(InputTypeError, match=r"envs.make: the env name must be a str .*got None"):
        envs.make(None)
    with pytest.raises(InputValueError, match=r"env 'FetchPush': substeps must divide 20 \(one of 1, 2, 4, 5, 10, "
                                              r"20.*got 7") as e:
        envs.make("FetchPush", substeps=7)
    assert isinstance(e.value, ValueError) and e.value.__cause__ is not None  # the env's own check, chained
    with pytest.raises(InputValueError, match=r"env 'PointMaze_UMaze': PointMaze: invalid continuing_task 'x'"):
        envs.make("PointMaze_UMaze", continuing_task="x")
    assert issubclass(InputTypeError, InputError)


# ------------------------------------------------------------------------------------ non-finite weights
def test_evaluate_refuses_an_actor_with_non_finite_weights(tmp_path, capsys):
    import shutil
    from pathlib import Path

    import numpy as np

    from tqc_jax.cli.main import EXIT_BAD_INPUT, evaluate_main
    from tqc_jax.run.policy import PolicyError, load_policy

    d = tmp_path / "nan_policy"
    shutil.copytree(Path(__file__).resolve().parent.parent / "policies" / "PointMaze_UMaze", d)  # no checksums
    with np.load(d / "actor.npz") as z:
        arrays = dict(z)
    arrays["params/MLP_0/Dense_1/kernel"][0, 0] = np.nan
    np.savez(d / "actor.npz", **arrays)
    with pytest.raises(PolicyError, match=r"params/MLP_0/Dense_1 holds non-finite weights \(NaN or Inf\)"):
        load_policy(d)
    assert evaluate_main(["--policy", str(d), "--episodes", "2"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {d / 'actor.npz'}: params/MLP_0/Dense_1 holds non-finite"), err
