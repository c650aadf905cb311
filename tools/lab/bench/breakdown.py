"""Where the stage-1 step's time goes, measured by subtraction (``tools/experiments/step_breakdown.py``).

Every variant of a size is timed in the same interleaved rounds with the fp32 conv ceiling: the
real step, the trivial-loss network passes, the loss alone, the TF1-order step and the step with
named layers frozen.  ``value`` on a part is its share of the step.
"""
from __future__ import annotations

import keras
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.losses.confidence import confidence_masks
from flow2stereo_tf.losses.robust import ROBUST_EPSILON, ROBUST_Q, robust_loss_per_group
from flow2stereo_tf.losses.teacher import teacher_loss
from flow2stereo_tf.networks.all_pairs import forward_all_pairs
from flow2stereo_tf.ops.census import border_mask, census_distance_to, census_transform
from flow2stereo_tf.ops.warp import warp
from flow2stereo_tf.views import PAIRS
from tools.lab.bench.flops import ceiling_conv_fns, pwc_flops
from tools.lab.bench.rows import row, sid, table_cells
from tools.lab.bench.steps import stage1_setup, stage1_step, training_optimizer
from tools.lab.bench.timing import interleaved_ms


def _trivial_loss(outs):
    # Reaches every weight through the same graph as the real loss's flows, at no cost.
    return tf.add_n([tf.reduce_mean(v["full_res"]) * 0.01 for v in outs.values()])


def network_fns(model, images, opt):
    """{name: fn}: the forward alone, forward + backward, and + Adam, of a trivial loss."""
    @tf.function(autograph=False)
    def forward():
        return _trivial_loss(forward_all_pairs(model, images))

    @tf.function(autograph=False)
    def gradients():
        with tf.GradientTape() as tape:
            loss = _trivial_loss(forward_all_pairs(model, images))
        return tape.gradient(loss, model.trainable_variables)

    @tf.function(autograph=False)
    def trivial_step():
        grads = gradients()
        opt.apply_gradients(zip(grads, model.trainable_variables))
        return grads[0]

    return {"forward": forward, "gradients": gradients, "trivial_step": trivial_step}


def loss_fns(size):
    """{part: fn}: the stage-1 loss's parts, forward + backward, on fixed random flows."""
    h, w = size
    images = [tf.random.uniform([1, h, w, 3], seed=i) for i in range(4)]
    flows = {p: tf.Variable(tf.random.normal([1, h, w, 2], stddev=2.0, seed=7)) for p in PAIRS}

    def differentiated(loss_of):
        """forward + backward of ``loss_of(flows, masks)``, the masks from the flows."""
        @tf.function(autograph=False)
        def fn():
            with tf.GradientTape() as tape:
                current = {p: tf.identity(v) for p, v in flows.items()}
                masks = confidence_masks({p: tf.stop_gradient(v) for p, v in current.items()})
                loss = loss_of(current, masks)
            return tape.gradient(loss, list(flows.values()))
        return fn

    def terms(overrides):
        cfg = Config().override(overrides).loss
        return differentiated(lambda f, m: teacher_loss(images, f, m, cfg)["total"])

    @tf.function(autograph=False)
    def masks():
        return confidence_masks({p: tf.identity(v) for p, v in flows.items()})

    photometric_only = {"loss.weight_quadrilateral": 0.0, "loss.weight_triangle": 0.0}
    return {"photometric": terms(photometric_only),
            "photometric_census_tf": terms({**photometric_only, "loss.census_kernel": "tf"}),
            "photometric_rgb_warp": differentiated(lambda f, m: census_l_p_rgb_warp(images, f, m)),
            "geometric": terms({"loss.weight_photometric": 0.0}), "masks": masks}


def census_l_p_rgb_warp(images, flows, masks, r=3):
    """L_p in the TF1 order, batched as ``photometric_terms``: warp the RGB targets, then
    take their grey levels (the library warps the grey levels: same numbers)."""
    pairs = tuple(flows)
    flow = tf.concat([flows[p] for p in pairs], axis=0)
    warped = warp(tf.concat([images[j - 1] for _, j in pairs], axis=0), flow)
    t_views = [census_transform(img, r) for img in images]
    t_reference = tf.concat([t_views[i - 1] for i, _ in pairs], axis=0)
    diff = census_distance_to(t_reference, warped, r)
    mask = tf.concat([masks[p] for p in pairs], axis=0) * border_mask(diff, r)
    return tf.reduce_sum(robust_loss_per_group(diff, mask, len(pairs), ROBUST_EPSILON, ROBUST_Q))


def tf1_order_step(model, images):
    """``steps.stage1_step`` with L_p in the TF1 order (:func:`census_l_p_rgb_warp`) and
    ``keras.optimizers.Adam``: the step before the grey-level warp and the fused Adam."""
    cfg = Config().loss
    geometric_only = Config().override({"loss.weight_photometric": 0.0}).loss

    def loss_fn(images, flows, masks):
        return (cfg.weight_photometric * census_l_p_rgb_warp(images, flows, masks)
                + teacher_loss(images, flows, masks, geometric_only)["total"])
    return stage1_step(model, images, True, keras.optimizers.Adam(1e-4), loss_fn=loss_fn)


def frozen_step(size, name, images):
    model, _ = stage1_setup(None, size)
    layers = [layer for layer in model._flatten_layers() if layer.name == name]
    if not layers:
        names = sorted({layer.name for layer in model._flatten_layers(include_self=False)})
        raise SystemExit(f"--freeze: no layer {name!r}; layers: {', '.join(names)}")
    for layer in layers:
        layer.trainable = False
    return stage1_step(model, images, True, training_optimizer())


def size_rows(size, repeats, freeze):
    s = sid(size)
    model, images = stage1_setup(None, size)
    opt = training_optimizer()
    fns = {"step": stage1_step(model, images, True, opt), **network_fns(model, images, opt)}
    # Keras's own Adam on the same gradients: what the fused kernel saves.
    fns["trivial_step_keras_adam"] = network_fns(model, images, keras.optimizers.Adam(1e-4))["trivial_step"]
    fns["tf1_order_step"] = tf1_order_step(model, images)
    tf_census = Config().override({"loss.census_kernel": "tf"}).loss
    fns["step_census_tf"] = stage1_step(model, images, True, opt,
                                        loss_fn=lambda im, f, m: teacher_loss(im, f, m, tf_census)["total"])
    for name in freeze:
        fns[("frozen", name)] = frozen_step(size, name, images)
    convs = ceiling_conv_fns(tf.float32)
    fns.update({("ceiling", k): fn for k, (fn, _) in convs.items()})
    t = interleaved_ms(fns, repeats, warmup=1, rewarm={("ceiling", k) for k in convs})
    ceiling = max(flops / (t[("ceiling", k)] * 1e-3) / 1e9 for k, (_, flops) in convs.items())
    fwd_gflop = pwc_flops(*size, pairs=12) / 1e9  # counted as the bench counts the step

    def rate(gflop, ms):
        return (gflop / (ms / 1e3), gflop / (ms / 1e3) / ceiling) if ms > 0 else (None, None)

    step = t["step"]
    parts = {"forward": (t["forward"], fwd_gflop),
             "backward": (t["gradients"] - t["forward"], 2 * fwd_gflop),
             "adam": (t["trivial_step"] - t["gradients"], None),
             "adam_keras": (t["trivial_step_keras_adam"] - t["gradients"], None),
             "loss": (step - t["trivial_step"], None)}
    rows = [row(f"breakdown_ceiling_fp32_{s}", f"fp32 conv ceiling, interleaved ({s})", gflops=ceiling),
            row(f"breakdown_step_{s}", f"stage-1 step {s}", step, *rate(3 * fwd_gflop, step),
                note="GFLOP/s: fwd+bwd = 3x fwd FLOPs"),
            row(f"breakdown_step_tf1_order_{s}", "  the step with the TF1-order L_p and Keras's Adam",
                t["tf1_order_step"], *rate(3 * fwd_gflop, t["tf1_order_step"]),
                value=t["tf1_order_step"] / step, unit="x", note="value: its time / the step's"),
            row(f"breakdown_step_census_tf_{s}", "  the step with [loss] census_kernel = tf",
                t["step_census_tf"], *rate(3 * fwd_gflop, t["step_census_tf"]),
                value=t["step_census_tf"] / step, unit="x", note="value: its time / the step's")]
    for name, (ms, gflop) in parts.items():
        g, c = rate(gflop, ms) if gflop else (None, None)
        label = ("  adam with keras.optimizers.Adam instead (not in the step)"
                 if name == "adam_keras" else f"  {name} of the step")
        rows.append(row(f"breakdown_{name}_{s}", label, ms, g, c, value=ms / step, unit="of step"))
    for name in freeze:
        saved = step - t[("frozen", name)]
        rows.append(row(f"breakdown_frozen_{name}_{s}", f"  step with {name} frozen", t[("frozen", name)],
                        value=saved / step, unit="of step saved",
                        note="no filter/bias gradient for the layer"))
    what = {"photometric": "L_p under the masks, fwd+bwd",
            "photometric_census_tf": "the same L_p, census_kernel = tf",
            "photometric_rgb_warp": "the same L_p, RGB warped (TF1 order; not in the step)",
            "geometric": "L_q + L_t, fwd+bwd", "masks": "the fb check, forward"}
    for name, ms in interleaved_ms(loss_fns(size), repeats, warmup=1).items():
        rows.append(row(f"breakdown_loss_{name}_{s}", f"  loss alone on fixed flows: {what[name]}",
                        ms, value=ms / step, unit="of step"))
    return rows


def cells(r):
    """rows.table_cells, with the shares as percentages."""
    out = list(table_cells(r))
    if r["value"] is not None and r["unit"] != "x":
        out[6] = f"{r['value']:.1%} {r['unit']}"
    return out
