"""tf.distribute and mixed precision with the real teacher.

The 2-replica check runs in a subprocess: logical CPU devices must be configured
before TensorFlow initialises its devices.
"""
import json
import os
import subprocess
import sys
import textwrap

import keras
import numpy as np
import pytest
import tensorflow as tf

import flow2stereo_tf as f2s
from flow2stereo_tf.config import Config
from flow2stereo_tf.networks.precision import precision_policy

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_two_replicas_of_the_real_teacher_update_like_one_replica(tmp_path, draw, gap, planted):
    """One stage-1 step (PWCFlow, 12 pairs, L_p + L_q + L_t) on 2 logical CPUs x batch 1
    gives the same weights as one step on 1 device x batch 2.

    Compared: the weight update w1 - w0 of the whole model in relative L2, and the logged loss.
    Adam's first step is lr * g / (|g| + eps): with the default eps = 1e-8 it is ~lr * sign(g),
    which turns rounding-level differences of near-zero gradients into 2 lr jumps; eps = 1
    makes the step about linear in g, so the update's difference is the gradient's.  The two
    paths round the flows differently (batch 2 vs 1 per device), so fb-check masks may flip at
    a few pixels (discrete: not held here, the loop builds its own masks), which the whole
    update's L2 absorbs while one weight's difference does not.  The bug this exists for, the
    per-replica instead of the global batch in the loss's division (planted with --plant),
    doubles the replicas' gradients.  Measured over draws with tools/dev/tolerance_sweep.py (its
    record is not committed yet): see docs/tests.md.
    """
    world = tmp_path / "world"
    script = textwrap.dedent(f"""
        import json, keras, numpy as np, tensorflow as tf
        cpu = tf.config.list_physical_devices("CPU")[0]
        tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
        from flow2stereo_tf.config import Config
        from flow2stereo_tf.data.synthetic import render_world
        from flow2stereo_tf.training import step
        from flow2stereo_tf.training.loop import train
        from flow2stereo_tf.networks.model_io import build_model, load_model
        if {planted!r}:  # the bug: each replica divides by its own batch
            init = step.TrainStep.__init__
            def per_replica(self, *args, **kwargs):
                init(self, *args, **kwargs)
                self.global_batch = self.replica_batch
            step.TrainStep.__init__ = per_replica
        render_world({str(world)!r}, scenes=1, size=(64, 128), seed={3 + draw}, difficulty="easy",
                     correspondences="none")
        weights, losses = {{}}, {{}}
        for strategy in ("default", "mirrored"):
            cfg = Config().override({{
                "data.root": {str(world)!r}, "data.splits": "training", "data.crop_height": 64,
                "data.crop_width": 128, "train.batch_size": 2, "train.steps": 1,
                "train.learning_rate": 0.1, "train.epsilon": 1.0, "train.strategy": strategy,
                "train.seed": {5 + draw}, "train.deterministic": True, "train.checkpoint_every": 1,
                "train.log_every": 1, "train.precision": "float32"}})  # explicit, whatever auto picks
            r = train(cfg, {str(tmp_path)!r} + "/" + strategy, progress=False, log=lambda m: None)
            weights[strategy] = load_model(r.out_dir).get_weights()
            losses[strategy] = r.metrics[0]["loss"]
        keras.utils.set_random_seed(cfg.train.seed)  # the loop's initial weights (loop.py)
        w0 = build_model(cfg).get_weights()
        a, b = weights["default"], weights["mirrored"]
        assert len(a) == len(b) == len(w0) == 98, len(a)
        update = np.concatenate([(x - x0).ravel() for x, x0 in zip(a, w0)])
        diff = np.concatenate([(x - y).ravel() for x, y in zip(a, b)])
        print(json.dumps({{"loss": abs(losses["default"] - losses["mirrored"]) / abs(losses["default"]),
                          "update": float(np.linalg.norm(diff) / np.linalg.norm(update)),
                          "largest_step": float(np.abs(update).max())}}))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600, cwd=REPO, env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"})
    assert proc.returncode == 0, proc.stdout + proc.stderr[-3000:]
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    # Adam's first step is below lr per weight: else w0 is not the loop's initial weights
    assert 1e-3 < r["largest_step"] <= 0.1 * (1 + 1e-5), r
    flips = "fb-check masks may flip (not held); L2 of the whole update absorbs them"
    gap.check("weight update, relative L2", r["update"], 1e-2, flips)
    gap.check("logged loss, relative", r["loss"], 1e-5, flips)


@pytest.mark.parametrize("policy", ["mixed_bfloat16", "mixed_float16"])
def test_mixed_precision_keeps_flows_and_losses_float32(policy, rng, draw, gap):
    from flow2stereo_tf.losses.confidence import confidence_masks
    from flow2stereo_tf.losses.teacher import teacher_loss
    from flow2stereo_tf.networks.all_pairs import forward_all_pairs
    keras.utils.set_random_seed(draw)
    ref = f2s.PWCFlow()
    with precision_policy(policy):
        model = f2s.PWCFlow()
    assert keras.mixed_precision.global_policy().name == "float32"  # restored
    model.set_weights(ref.get_weights())
    assert model.feature_extractor.conv1_1.compute_dtype != "float32"
    assert all(w.dtype == "float32" for w in model.weights)  # variables stay float32
    images = [tf.constant(rng.random((1, 64, 96, 3)).astype(np.float32)) for _ in range(4)]
    outs = forward_all_pairs(model, images)
    flows = {p: o["full_res"] for p, o in outs.items()}
    assert all(f.dtype == tf.float32 for f in flows.values())
    loss = teacher_loss(images, flows, confidence_masks(flows), Config().loss)
    assert all(v.dtype == tf.float32 and np.isfinite(v.numpy()) for v in loss.values())
    # 16-bit compute stays close to float32 on the same weights (coarse levels: few rounding steps)
    out32 = ref([images[0], images[1]])
    out16 = model([images[0], images[1]])
    diff = np.abs(out32["level_4"].numpy() - out16["level_4"].numpy()).mean()
    scale = np.abs(out32["level_4"].numpy()).mean()
    gap.check("level_4, mean |16-bit - float32| px", diff, 0.1 * scale + 0.05,
              "none (a forward; no threshold)")


def test_mixed_float16_uses_loss_scaling():
    from flow2stereo_tf.training.optimizer import make_optimizer
    with precision_policy("mixed_float16"):
        opt = make_optimizer(Config().override({"train.precision": "mixed_float16"}).train)
    assert isinstance(opt, keras.optimizers.LossScaleOptimizer)
    with precision_policy("float32"):
        opt = make_optimizer(Config().train)
    assert not isinstance(opt, keras.optimizers.LossScaleOptimizer)


def test_jit_compiled_forward_matches_graph_forward(rng, draw, gap):
    keras.utils.set_random_seed(draw)
    model = f2s.PWCFlow()
    a, b = (tf.constant(rng.random((1, 64, 128, 3)).astype(np.float32)) for _ in range(2))
    graph = tf.function(lambda x, y: model([x, y])["level_3"])(a, b).numpy()
    xla = tf.function(lambda x, y: model([x, y])["level_3"], jit_compile=True)(a, b).numpy()
    gap.check("level_3, max |XLA - graph| px", float(np.abs(xla - graph).max()), 1e-3,
              "none (a forward; no threshold)")
