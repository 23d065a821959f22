"""Checkpoints: bit-exact round trip, exact resume, buffer-less checkpoints, SIGKILL mid-write, damage, keep-last-K."""

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny
import toy_envs
from tqc_jax.run.checkpoint import Checkpointer, CheckpointError
from tqc_jax.config import LoopConfig, NormalizerConfig, TrainConfig, from_dict, to_dict
from tqc_jax.agents.tqc import TQC
from tqc_jax.training.loop import TrainCarry
from tqc_jax.training.programs import Trainer

AGENT = tiny.TQC_TWO_LAYERS
CHUNK = 25 * 4  # env steps per chunk
N_CHUNKS = 4
TIMING_KEYS = ("wall_time", "sps")


def make_cfg() -> TrainConfig:
    """A goal env with HER and the normaliser on, so every part of the carry changes while training."""
    return TrainConfig(
        env="point_goal", agent=AGENT, normalizer=NormalizerConfig(enabled=True),
        loop=LoopConfig(num_envs=4, total_steps=N_CHUNKS * CHUNK, learning_starts=20, batch_size=32,
                        grad_updates_per_step=2, steps_per_chunk=25, eval_every=CHUNK, num_eval_envs=2, seed=3),
    )


def host_copy(tree):
    """An owned NumPy copy (device_get can alias CPU buffers that the next chunk donates)."""
    return jax.tree_util.tree_map(lambda x: np.array(x, copy=True), jax.device_get(tree))


def assert_trees_equal(a, b):
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)


def strip_timing(history):
    return [{k: v for k, v in m.items() if k not in TIMING_KEYS} for m in history]


@pytest.fixture(scope="module")
def run_a(tmp_path_factory):
    """One uninterrupted run of N_CHUNKS chunks that checkpoints (with the buffer) after every chunk."""
    directory = tmp_path_factory.mktemp("ckpt") / "run_a"
    trainer = Trainer(make_cfg(), env=toy_envs.PointGoalEnv())
    ckpt = Checkpointer(directory, keep=3)
    saved, history_so_far = {}, []

    def on_chunk(carry, step, metrics):
        history_so_far.append(metrics)
        meta = {"config": to_dict(trainer.loop.cfg), "history": list(history_so_far)}
        ckpt.save(step, carry, meta)  # the next chunk donates `carry`: save must have copied it
        saved[step] = (host_copy(carry), json.loads(json.dumps(meta)))

    carry, history = trainer.train(on_chunk=on_chunk)
    ckpt.close()
    return dict(trainer=trainer, directory=directory, carry=carry, history=history, saved=saved)


def test_keep_last_k(run_a):
    ckpt = Checkpointer(run_a["directory"], keep=3)
    steps = [CHUNK * i for i in range(1, N_CHUNKS + 1)]
    assert sorted(run_a["saved"]) == steps
    assert ckpt.all_steps() == steps[-3:]
    assert ckpt.latest_step() == steps[-1]
    assert sorted(os.listdir(run_a["directory"])) == sorted(str(s) for s in steps[-3:])


def test_round_trip_is_bit_exact(run_a):
    trainer = run_a["trainer"]
    ckpt = Checkpointer(run_a["directory"])
    template = trainer.init()
    for step in ckpt.all_steps():
        carry, meta = ckpt.restore(template, step)
        expected, expected_meta = run_a["saved"][step]
        assert_trees_equal(jax.device_get(carry), expected)
        assert carry.key.dtype == jnp.uint32 and carry.key.shape == (2,)
        assert json.dumps(meta, sort_keys=True) == json.dumps(dict(expected_meta, versions=meta["versions"]), sort_keys=True)
        assert meta["versions"]["jax"] == jax.__version__
    latest, _ = ckpt.restore(template)  # step=None: the latest
    assert_trees_equal(jax.device_get(latest), run_a["saved"][ckpt.latest_step()][0])
    # The meta alone (to rebuild the config and the Trainer before restoring) needs no template.
    meta = ckpt.read_meta()
    assert from_dict(meta["config"]) == trainer.loop.cfg and len(meta["history"]) == N_CHUNKS
    assert ckpt.read_meta(CHUNK * 2)["history"] == run_a["saved"][CHUNK * 2][1]["history"]
    # An abstract template (no second buffer allocated) restores the same arrays.
    abstract = jax.eval_shape(trainer.init)
    carry, _ = ckpt.restore(abstract, ckpt.latest_step())
    assert_trees_equal(jax.device_get(carry), run_a["saved"][ckpt.latest_step()][0])


def test_resume_is_equivalent_to_an_uninterrupted_run(run_a):
    """Restore the checkpoint after N/2 chunks into a fresh Trainer, train N/2 more: same metrics, same params."""
    half = CHUNK * N_CHUNKS // 2
    fresh = Trainer(make_cfg(), env=toy_envs.PointGoalEnv())
    carry, meta = Checkpointer(run_a["directory"]).restore(fresh.init(), step=half)
    assert int(carry.vec_step) * 4 == half and int(carry.buffer.insert_count) == half // 4
    carry, history = fresh.train(carry)
    resumed = strip_timing(meta["history"]) + strip_timing(history)
    assert resumed == strip_timing(run_a["history"])
    assert "eval_success" in history[-1] and "critic_loss" in history[-1]
    assert_trees_equal(jax.device_get(carry), jax.device_get(run_a["carry"]))


def test_checkpoint_without_buffer_keeps_the_template_buffer(run_a, tmp_path):
    trainer, final = run_a["trainer"], run_a["carry"]
    small = Checkpointer(tmp_path / "nobuf", save_buffer=False)
    small.save(7, final, {"note": "no buffer"})
    template = trainer.init()
    carry, meta = Checkpointer(tmp_path / "nobuf").restore(template)  # the restoring side needs no flag
    assert meta["note"] == "no buffer"
    assert_trees_equal(jax.device_get(carry.buffer), jax.device_get(template.buffer))
    assert int(carry.buffer.insert_count) == 0
    assert_trees_equal(jax.device_get(carry.replace(buffer=None)), jax.device_get(final.replace(buffer=None)))

    def size(d):
        return sum(f.stat().st_size for f in Path(d).rglob("*") if f.is_file())

    assert size(tmp_path / "nobuf") < size(run_a["directory"] / str(CHUNK * N_CHUNKS))
    with pytest.raises(CheckpointError, match="abstract"):
        small.restore(jax.eval_shape(trainer.init))


def test_typed_prng_key_round_trips(run_a, tmp_path):
    carry = run_a["carry"].replace(key=jax.random.key(11))
    ckpt = Checkpointer(tmp_path / "typed", save_buffer=False)
    ckpt.save(1, carry, {})
    restored, _ = ckpt.restore(run_a["trainer"].init().replace(key=jax.random.key(0)))
    assert restored.key.dtype == carry.key.dtype
    np.testing.assert_array_equal(jax.random.key_data(restored.key), jax.random.key_data(carry.key))


def test_incompatible_template_is_named(run_a):
    ckpt = Checkpointer(run_a["directory"])
    template = run_a["trainer"].init()
    wider = TQC(dataclasses.replace(AGENT, actor_hidden=(32, 16)), 3, 1)
    other = template.replace(agent=wider.init(jax.random.PRNGKey(0), template.agent.obs_norm))
    with pytest.raises(CheckpointError, match=r"agent/actor_params/params/MLP_0/Dense_0/bias is float32\[16\] in the "
                                              r"checkpoint but float32\[32\] in the template") as e:
        ckpt.restore(other)
    assert str(run_a["directory"]) in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(CheckpointError, match="vec_step is int32.*float32"):
        ckpt.restore(template.replace(vec_step=jnp.zeros((), jnp.float32)))
    with pytest.raises(CheckpointError, match="key is uint32.*key<fry>"):
        ckpt.restore(template.replace(key=jax.random.key(0)))
    flat_env = template.replace(env=template.env.replace(env=template.env.env.replace(obs=jnp.zeros((4, 3)))))
    with pytest.raises(CheckpointError, match="does not match the template.*missing env/env/obs.*unexpected env/env/obs/"):
        ckpt.restore(flat_env)


def test_changed_static_settings_are_refused(run_a):
    template = run_a["trainer"].init()
    other = template.replace(agent=template.agent.replace(obs_norm=template.agent.obs_norm.replace(clip=9.0)))
    with pytest.raises(CheckpointError, match="the agent's static settings differ"):
        Checkpointer(run_a["directory"]).restore(other)


def test_zero_size_and_numpy_leaves_round_trip(tmp_path):
    carry = TrainCarry(agent={"w": np.arange(6, dtype=np.float32).reshape(2, 3)},
                       env={"contacts": np.zeros((4, 0, 3), np.float32), "flag": np.array(True), "n": np.int64(7)},
                       buffer={"x": np.arange(10, dtype=np.int16)}, key=jax.random.PRNGKey(5),
                       vec_step=np.asarray(3, np.int32))
    ckpt = Checkpointer(tmp_path / "z")
    ckpt.save(0, carry, {"a": [1, None, "x"]})
    template = jax.tree_util.tree_map(np.zeros_like, carry)
    restored, meta = ckpt.restore(template)
    assert meta["a"] == [1, None, "x"]
    assert_trees_equal(restored, jax.tree_util.tree_map(np.asarray, carry))
    with pytest.raises(CheckpointError, match="not JSON-serialisable"):
        ckpt.save(1, carry, {"bad": object()})
    with pytest.raises(CheckpointError, match="non-negative integer, got -1"):
        ckpt.save(-1, carry, {})


def test_missing_and_empty_directories(tmp_path):
    template = {"buffer": None}
    with pytest.raises(CheckpointError, match=f"checkpoint directory {tmp_path / 'nope'} does not exist"):
        Checkpointer(tmp_path / "nope").restore(template)
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "5.orbax-checkpoint-tmp-123").mkdir()  # an unfinished write does not count
    assert Checkpointer(tmp_path / "empty").latest_step() is None
    with pytest.raises(CheckpointError, match=f"no finished checkpoint in {tmp_path / 'empty'}"):
        Checkpointer(tmp_path / "empty").restore(template)
    with pytest.raises(CheckpointError, match="no finished checkpoint"):
        Checkpointer(tmp_path / "empty").read_meta()


def test_steps_must_increase(run_a, tmp_path):
    d = tmp_path / "inc"
    shutil.copytree(run_a["directory"], d)
    before = {p: p.stat().st_mtime_ns for p in d.rglob("*")}
    ckpt = Checkpointer(d)
    for step in (CHUNK * N_CHUNKS, CHUNK):
        with pytest.raises(CheckpointError, match=f"cannot save step {step}, checkpoint step {CHUNK * N_CHUNKS} already exists"):
            ckpt.save(step, run_a["carry"], {})
    assert {p: p.stat().st_mtime_ns for p in d.rglob("*")} == before
    with pytest.raises(CheckpointError, match=r"no checkpoint step 123 in .* \(available: "):
        ckpt.restore(run_a["trainer"].init(), step=123)


def _damaged_copy(src: Path, dst: Path, how: str) -> Path:
    shutil.copytree(src, dst)
    step_dir = dst / sorted(os.listdir(dst), key=int)[-1]
    data = [f for f in (step_dir / "state").rglob("*") if f.is_file() and f.parent.name == "d"]
    assert data
    # Every data file is damaged: parts of an OCDBT data file can be unreferenced, so one file is not enough.
    if how == "truncate":
        for f in data:
            with open(f, "r+b") as fh:
                fh.truncate(f.stat().st_size // 2)
    elif how == "delete":
        for f in data:
            f.unlink()
    elif how == "flip":
        for f in data:
            raw = bytearray(f.read_bytes())
            for i in range(0, len(raw), 64):
                raw[i] ^= 0xFF
            f.write_bytes(bytes(raw))
    elif how == "checksum":  # data that decodes but is not what was saved (e.g. a silent bit flip)
        meta_file = step_dir / "manifest" / "metadata"
        manifest = json.loads(meta_file.read_text())
        manifest["leaves"]["agent/log_alpha"]["crc32"] ^= 1
        meta_file.write_text(json.dumps(manifest))
    elif how == "manifest":
        for f in (step_dir / "manifest").iterdir():
            if f.name != "commit_success.txt":
                f.write_text("{ not json")
    return step_dir


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # orbax's event loop, after the error
@pytest.mark.parametrize("how", ["truncate", "delete", "flip", "checksum", "manifest"])
def test_damaged_checkpoint_raises_checkpoint_error(run_a, tmp_path, how):
    step_dir = _damaged_copy(run_a["directory"], tmp_path / how, how)
    with pytest.raises(CheckpointError) as e:
        Checkpointer(tmp_path / how).restore(run_a["trainer"].init())
    msg = str(e.value)
    assert str(step_dir) in msg and "\n" not in msg and "other checkpoints:" in msg, msg
    if how == "checksum":
        assert "agent/log_alpha is damaged (checksum mismatch)" in msg


BIG = 30_000_000  # random float32 (incompressible): 120 MB, long enough to be caught mid-write


def _tmp_bytes(d: Path) -> int:
    """Bytes written so far under the unfinished folder of step 2 (-1 while there is none)."""
    tmp = [p for p in d.glob("2.*") if p.is_dir()]
    if not tmp:
        return -1
    total = 0
    for root, _, files in os.walk(tmp[0]):  # the writer renames folders inside it while we look
        for name in files:
            try:
                total += os.stat(os.path.join(root, name)).st_size
            except FileNotFoundError:
                pass
    return total


def test_sigkill_mid_write_leaves_the_last_checkpoint_usable(tmp_path):
    """A writer saving step 2 (120 MB) is SIGKILLed once its tmp folder holds 40 MB: step 1 stays the latest
    and restores exactly; the resumed run saves step 2 and the unfinished folder is removed."""
    kill_after_bytes = 40_000_000
    script = Path(__file__).parent / "scripts" / "checkpoint_writer.py"
    d = tmp_path / "ckpt"
    proc = subprocess.Popen([sys.executable, str(script), str(d), str(BIG)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    try:
        assert proc.stdout.readline() == b"saved 1\n", proc.stderr.read().decode()[-2000:]
        # Driven by the bytes the writer has put on disk, polled every millisecond (the 80 MB left to write take
        # far longer than that on any disk); the deadline only guards against a hung writer.
        deadline = time.monotonic() + 600
        while _tmp_bytes(d) < kill_after_bytes and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.001)
        if proc.poll() is not None:
            pytest.fail(f"the writer exited ({proc.returncode}) before 40 MB of step 2 were seen: {os.listdir(d)}")
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert _tmp_bytes(d) >= kill_after_bytes, f"the kill did not land inside the write: {os.listdir(d)}"
    assert not (d / "2").exists()

    ckpt = Checkpointer(d, keep=2)
    assert ckpt.latest_step() == 1 and ckpt.all_steps() == [1]
    template = TrainCarry(agent={"w": np.zeros((4, 4), np.float32)}, env={"t": np.arange(3)},
                          buffer={"big": np.zeros((BIG,), np.float32)}, key=jax.random.PRNGKey(0),
                          vec_step=np.asarray(0, np.int32))
    restored, meta = ckpt.restore(template)
    assert meta["k"] == 1 and int(restored.vec_step) == 1
    np.testing.assert_array_equal(restored.key, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(restored.buffer["big"], np.random.default_rng(1).random(BIG, np.float32))
    # The run resumes: saving step 2 again succeeds and the unfinished folder is cleaned up.
    ckpt.save(2, restored.replace(vec_step=np.asarray(2, np.int32)), {"k": 2})
    assert ckpt.all_steps() == [1, 2] and sorted(os.listdir(d)) == ["1", "2"]
    ckpt.close()
