"""The computations the benchmarks time: the network, and the stage-1 / stage-2 training steps
as the training loop runs them (same loss, same optimizer)."""
from __future__ import annotations

import keras
import tensorflow as tf

import flow2stereo_tf.losses.photometric as photometric
from flow2stereo_tf.config import Config
from flow2stereo_tf.losses.confidence import confidence_masks
from flow2stereo_tf.losses.teacher import teacher_loss
from flow2stereo_tf.networks.all_pairs import forward_all_pairs, forward_pairs_separately
from flow2stereo_tf.networks.model_io import load_model
from flow2stereo_tf.networks.pwc_net import PWCFlow
from flow2stereo_tf.ops.census import census_transform_grey, soft_hamming
from flow2stereo_tf.training.micro_batch import accumulate_micro_batches, micro_batch_size
from flow2stereo_tf.training.optimizer import make_optimizer
from flow2stereo_tf.training.stage2.task import BATCH_SEED_KEY, SEED_KEY, StudentTask
from flow2stereo_tf.views import PAIRS, conf_key, flow_key


def bench_model(checkpoint, correlation="auto", policy="float32", recompute="none"):
    keras.mixed_precision.set_global_policy(policy)
    try:
        if checkpoint:
            src = load_model(checkpoint)
            model = PWCFlow(correlation=correlation, recompute=recompute)
            model.set_weights(src.get_weights())
        else:
            keras.utils.set_random_seed(0)  # the same weights for every recompute setting
            model = PWCFlow(correlation=correlation, recompute=recompute)
        return model
    finally:
        keras.mixed_precision.set_global_policy("float32")


def training_optimizer():
    """The optimizer training builds (``make_optimizer``: the fused Adam), at lr 1e-4."""
    return make_optimizer(Config().override({"train.learning_rate": 1e-4}).train, "float32")


def stage1_step(model, images, shared: bool, opt, loss_recompute: bool = False, loss_fn=None):
    """One stage-1 teacher step (12 pairs, forward + backward + Adam) as a tf.function.

    ``loss_fn(images, flows, masks)``: the scalar loss; default the default config's
    ``teacher_loss`` (L_p + L_q + L_t with masks), as training computes it.  A
    LossScaleOptimizer's loss is scaled as ``training.step.TrainStep`` scales it (its
    ``apply_gradients`` unscales and skips a step whose gradients are not finite).
    """
    scaled = isinstance(opt, keras.optimizers.LossScaleOptimizer)
    forward = forward_all_pairs if shared else forward_pairs_separately
    if loss_fn is None:
        loss_cfg = Config().override({"loss.recompute": loss_recompute}).loss
        loss_fn = lambda im, f, m: teacher_loss(im, f, m, loss_cfg)["total"]  # noqa: E731

    @tf.function(autograph=False)
    def step():
        with tf.GradientTape() as tape:
            outs = forward(model, images)
            flows = {k: v["full_res"] for k, v in outs.items()}
            masks = confidence_masks({k: tf.stop_gradient(v) for k, v in flows.items()})
            loss = loss_fn(images, flows, masks)
            target = opt.scale_loss(loss) if scaled else loss
        grads = tape.gradient(target, model.trainable_variables)
        opt.apply_gradients(zip(grads, model.trainable_variables))
        return loss
    return step


def autodiff_census_step(model, images):
    """``stage1_step`` traced with autodiff through the census chain: the photometric loss's
    ``census_distance_to_grey`` (``[loss] census_kernel = tf``) is swapped for
    ``soft_hamming(t_ref, census_transform_grey(grey))`` while the step is traced (same numbers,
    TF's own gradients)."""
    fused = photometric.census_distance_to_grey
    photometric.census_distance_to_grey = lambda t_ref, grey, r=3: soft_hamming(
        t_ref, census_transform_grey(grey, r))
    cfg = Config().override({"loss.census_kernel": "tf"}).loss
    try:
        step = stage1_step(model, images, True, training_optimizer(),
                           loss_fn=lambda im, f, m: teacher_loss(im, f, m, cfg)["total"])
        step.get_concrete_function()  # trace now, with the autodiff census
    finally:
        photometric.census_distance_to_grey = fused
    return step


def stage1_setup(checkpoint, size, recompute="none"):
    h, w = size
    return (bench_model(checkpoint, recompute=recompute),
            [tf.random.uniform([1, h, w, 3], seed=i) for i in range(4)])


# The low-memory stage-1 step: [model] recompute = estimators and [loss] recompute = true
# (at 320x896 it peaked at 4.76 GB against 4.80 GB with recompute = all, at less time).
LOWMEM = {"recompute": "estimators", "loss_recompute": True}


def stage2_setup(checkpoint, size):
    h, w = size
    # The paper's patch/crop ratio (224x640 of 320x896), so smaller crops still crop.
    ph, pw = max(16, h * 7 // 10 // 16 * 16), max(16, w * 5 // 7 // 16 * 16)
    cfg = Config().override({"train.stage": 2, "train.batch_size": 4,
                             "self_supervision.patch_height": ph,
                             "self_supervision.patch_width": pw,
                             "self_supervision.init_from_teacher": False,
                             "self_supervision.noise_probability": 1.0,
                             "self_supervision.scale_probability": 0.0})
    batch = {f"image_{v}": tf.random.uniform([4, h, w, 3], seed=v) for v in range(1, 5)}
    for p in PAIRS:
        batch[flow_key(p)] = tf.random.normal([4, h, w, 2])
        batch[conf_key(p)] = tf.ones([4, h, w, 1])
    batch[SEED_KEY] = tf.random.uniform([4, 2], maxval=2 ** 30, dtype=tf.int64)
    batch[BATCH_SEED_KEY] = tf.tile(batch[SEED_KEY][:1], [4, 1])
    return StudentTask(cfg), bench_model(checkpoint), batch, (ph, pw)


def stage2_step(task, model, batch, micro: int, opt):
    """One student step at batch 4 in passes of ``micro`` examples (0 = one pass), as the loop
    runs it (``training.micro_batch.accumulate_micro_batches``)."""
    micro = micro_batch_size(micro, 4)
    variables = model.trainable_variables

    def loss_and_grads(chunk):
        with tf.GradientTape() as tape:
            loss = tf.reduce_sum(task.per_example_losses(model, chunk, {}, micro)["total"]) / 4.0
        return {"total": loss}, tape.gradient(loss, variables)

    @tf.function(autograph=False)
    def step():
        terms, grads = accumulate_micro_batches(loss_and_grads, batch, 4, micro)
        opt.apply_gradients(zip(grads, variables))
        return terms["total"]

    return step
