"""How ``[train] batch_size`` (the global batch) is split over a strategy's replicas: said in the
training log, or refused in one line that says what to do (the paper's teacher batch is 1)."""
import os
import subprocess
import sys
import textwrap

import pytest

from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.training.distribute import split_batch

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.mark.parametrize("batch, replicas, per_replica", [(4, 1, 4), (4, 2, 2), (4, 4, 1), (1, 1, 1)])
def test_a_multiple_of_the_replicas_splits_evenly(batch, replicas, per_replica):
    assert split_batch(batch, replicas, "MirroredStrategy") == per_replica


def test_the_papers_teacher_batch_on_two_gpus_is_refused_with_what_to_do():
    with pytest.raises(ConfigError) as e:
        split_batch(1, 2, "MirroredStrategy")
    text = str(e.value)
    assert "\n" not in text
    assert "[train] batch_size = 1 (the global batch) cannot be split over the 2 replicas" in text
    assert "The paper's teacher batch is 1: train it on one GPU ([train] strategy = default)" in text
    assert "set [train] batch_size = 2 for 2 GPUs (not the paper's recipe: 2 times its batch" in text


@pytest.mark.parametrize("batch, replicas, fits, bigger, times", [
    (4, 3, "1, 2 or 4 GPUs", 6, "1.5"), (2, 4, "1 or 2 GPUs", 4, "2"), (6, 4, "1, 2, 3 or 6 GPUs", 8, "1.33333")])
def test_a_batch_that_does_not_split_names_the_gpu_counts_it_fits(batch, replicas, fits, bigger, times):
    with pytest.raises(ConfigError) as e:
        split_batch(batch, replicas, "MirroredStrategy")
    text = str(e.value)
    assert "\n" not in text
    assert f"Train batch {batch} on {fits}" in text
    assert f"batch_size = {bigger} for {replicas} GPUs (not this config's recipe: {times} times" in text


def test_one_replica_logs_no_split():
    import tensorflow as tf

    from flow2stereo_tf.training.distribute import log_batch_split
    logs = []
    log_batch_split(4, tf.distribute.get_strategy(), logs.append)
    assert logs == []


def test_two_logical_cpus_log_the_split_and_the_cli_refuses_batch_1(tmp_path):
    """On 2 replicas: batch 4 is logged as 2 x 2 before the run starts, and the CLI refuses the
    shipped teacher batch (1) in one line, writing nothing."""
    script = textwrap.dedent(f"""
        import contextlib, io, os, sys, tensorflow as tf
        cpu = tf.config.list_physical_devices("CPU")[0]
        tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
        sys.path.insert(0, {HERE!r})
        from test_train import ToyTask, toy_config
        from flow2stereo_tf.cli import main
        from flow2stereo_tf.training.loop import train
        out = {str(tmp_path)!r}
        cfg = toy_config(steps=1, batch_size=4, strategy="mirrored", checkpoint_every=1)
        logs = []
        result = train(cfg, os.path.join(out, "mirrored"), task=ToyTask(cfg), progress=False,
                       log=logs.append)
        split = [i for i, line in enumerate(logs) if line.startswith("global batch")]
        assert len(split) == 1, logs
        assert logs[split[0]].startswith("global batch 4 = 2 replicas x 2 (MirroredStrategy)"), logs
        assert result.final_step == 1 and result.last_checkpoint, result  # the run did train
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = main(["train", "--config", os.path.join({REPO!r}, "configs", "stage1_lp.ini"),
                       "--out", os.path.join(out, "teacher"), "--set", "train.strategy=mirrored",
                       "--set", "data.root=" + os.path.join(out, "no_kitti_here")])
        lines = err.getvalue().strip().splitlines()  # the compute choice, then the error
        errors = [line for line in lines if "error:" in line]
        assert rc == 2 and errors == lines[-1:], (rc, lines)
        assert "batch_size = 1 (the global batch) cannot be split over the 2 replicas" in errors[0]
        assert "train it on one GPU" in errors[0] and "batch_size = 2 for 2 GPUs" in errors[0]
        assert not os.path.exists(os.path.join(out, "teacher"))
        print("OK")
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300, cwd=REPO, env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"})
    assert proc.returncode == 0 and "OK" in proc.stdout, proc.stdout + proc.stderr[-3000:]
