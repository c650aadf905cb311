"""The DDFlow/SelFlow PWC-Net variant as Keras models.

* :class:`PWCFlow` - DDFlow's 2-frame network (``DDFlow/network.py``:
  ``pyramid_processing``), which Flow2Stereo runs on all 12 ordered pairs of the
  4 stereo-video images with shared weights. 4,273,628 parameters.
* :class:`SelFlowNet` - SelFlow's 3-frame network (``SelFlow/network.py``:
  ``pyramid_processing_three_frame``), forward t->t+1 and backward t->t-1 flows
  on the grid of the centre frame. 4,790,876 parameters.

Both return flows in pixels of each level's own grid, (u, v) order, with no
x20 scaling: ``level_6`` ... ``level_2``, ``refined`` (context network, 1/4
resolution) and ``full_res`` (``refined`` resized to the input size).

The pyramid and the estimator are separate public methods (``pyramid`` and
``estimate``) so that stage 1 computes each image's pyramid once and runs the
estimator on the 12 pairs as one batch (see ``networks.all_pairs.forward_all_pairs``).
"""
from __future__ import annotations

from typing import Dict, Sequence

import keras
import tensorflow as tf

from flow2stereo_tf.networks.layers import (
    LEVELS,
    PYRAMID_CHANNELS,
    ContextNetwork,
    Correlation,
    FeaturePyramid,
    FlowEstimator,
    resolve_correlation,
)
from flow2stereo_tf.networks.precision import float32_pieces
from flow2stereo_tf.ops.correlation import l2_normalize
from flow2stereo_tf.ops.recompute import checkpointed
from flow2stereo_tf.ops.resize import flow_resize
from flow2stereo_tf.ops.warp import warp

CV_CHANNELS = 81
OUTPUT_KEYS = tuple(f"level_{level}" for level in LEVELS) + ("refined", "full_res")
# What runs under tf.recompute_grad (activations dropped after the forward pass and
# recomputed in the backward pass): nothing; the 5 flow estimators and the context
# network; or each whole level (warp, cost volume, estimator) and each pyramid level too.
RECOMPUTE = ("none", "estimators", "all")


def standardize_images(images: tf.Tensor) -> tf.Tensor:
    """Per-image, per-channel ``(x - mean) / sqrt(var + 1e-12)``: SelFlow's ``utils.mvn``.

    Only SelFlow's supervised Sintel model was trained with it
    (``is_normalize_img=True``); DDFlow and SelFlow's KITTI model use raw [0, 1].
    """
    mean, var = tf.nn.moments(images, axes=[1, 2], keepdims=True)
    return (images - mean) / tf.sqrt(var + 1e-12)


def _flow_first(estimator, on: bool):
    """``x -> (flow, net)`` of a FlowEstimator, optionally recomputed in the backward pass.

    The flow comes first because ``tf.recompute_grad`` holds the recomputation back
    until the gradient of the *first* output exists; the ``net`` output of levels 6-3
    gets none (zeros at once), which would start every recomputation early."""
    def run(x):
        net, flow = estimator(x)
        return flow, net
    return checkpointed(run, on)


def _check_images(images: Sequence[tf.Tensor], count: int) -> list:
    if not isinstance(images, (list, tuple)) or len(images) != count:
        raise ValueError(f"expected a list of {count} image tensors [B,H,W,3]")
    out = []
    for x in images:
        x = tf.convert_to_tensor(x)
        if x.shape.rank is not None and (x.shape.rank != 4 or (x.shape[-1] not in (None, 3))):
            raise ValueError(f"images must be [B,H,W,3], got shape {x.shape}")
        if not x.dtype.is_floating:
            raise ValueError(f"images must be float in [0, 1], got {x.dtype.name}")
        out.append(x)
    return out


class _PyramidNetwork(keras.Model):
    """What the DDFlow and SelFlow networks share: pyramid, per-level estimators,
    context network, correlation, config.  Subclasses define ``estimate`` and ``call``."""

    # (extra estimator input channels besides the level's features, context input
    # channels, whether the correlation normalises its inputs itself)
    _estimator_extra = CV_CHANNELS + 2
    _context_in = 32 + 2
    _correlation_normalizes = False

    def __init__(self, correlation: str = "auto", normalize_images: bool = False,
                 name: str = "pwc", recompute: str = "none", float32_flow_path=True, **kwargs):
        super().__init__(name=name, **kwargs)
        if recompute not in RECOMPUTE:
            raise ValueError(f"recompute must be one of {RECOMPUTE}, got {recompute!r}")
        self.recompute = recompute  # no weights of its own: checkpoints are unaffected
        # Which pieces of the flow path stay float32 under a mixed-precision policy
        # (networks.precision.FLOW_PATH_PIECES; no weights, no effect under float32).
        self.float32_flow_path = float32_pieces(float32_flow_path)
        self.correlation_implementation = resolve_correlation(correlation)
        self._correlation_setting = correlation
        self.normalize_images = bool(normalize_images)
        self.feature_extractor = FeaturePyramid()
        cv_dtype = {"dtype": "float32"} if "cost_volume" in self.float32_flow_path else {}
        self.correlation = Correlation(4, normalize=self._correlation_normalizes,
                                       implementation=self.correlation_implementation,
                                       name="correlation", **cv_dtype)
        flow_convs = "flow_convs" in self.float32_flow_path
        for level in LEVELS:  # attributes, not a list: see layers._ConvStack
            setattr(self, f"estimator_level_{level}",
                    FlowEstimator(level, self._estimator_extra + PYRAMID_CHANNELS[level],
                                  float32_flow=flow_convs))
        self.context_network = ContextNetwork(self._context_in, float32_flow=flow_convs)
        for stack in [self.feature_extractor, self.context_network] + self.estimators:
            for conv in stack.convs:
                conv.float32_bias_gradient = "bias_gradients" in self.float32_flow_path
        self.feature_extractor.recompute_levels = recompute == "all"
        for layer in [self.feature_extractor, self.context_network] + self.estimators:
            layer.build()
        # Every weight exists now, so count_params() and weight loading work before a call.
        self.built = True

    def build(self, input_shape=None):
        self.built = True

    @property
    def estimators(self):
        """The per-level estimators, coarse (6) to fine (2)."""
        return [getattr(self, f"estimator_level_{level}") for level in LEVELS]

    def _warp_features(self, features: tf.Tensor, flow: tf.Tensor) -> tf.Tensor:
        """``warp(features, flow)``, sampled in float32 under a mixed-precision policy when the
        ``warp`` piece is on (``networks.precision``); the result is float32 then."""
        if "warp" in self.float32_flow_path:
            features = tf.cast(features, tf.float32)
        return warp(features, flow)

    def _cost_volume_inputs(self, x1: tf.Tensor, x2: tf.Tensor):
        """Both inputs of the correlation: float32 when the ``cost_volume`` piece is on (the
        channel sum then runs in float32), else the features' own dtype."""
        dtype = tf.float32 if "cost_volume" in self.float32_flow_path else x1.dtype
        return tf.cast(x1, dtype), tf.cast(x2, dtype)

    def pyramid(self, images: tf.Tensor) -> Dict[int, tf.Tensor]:
        """[N, H, W, 3] images -> ``{level: [N, h_l, w_l, C_l]}`` for levels 2..6."""
        if self.normalize_images:
            images = standardize_images(images)
        return self.feature_extractor(images)

    def get_config(self):
        return {"name": self.name, "correlation": self._correlation_setting,
                "normalize_images": self.normalize_images, "recompute": self.recompute}

    @classmethod
    def from_config(cls, config):
        return cls(**config)


def _float32(outputs: Dict[str, tf.Tensor]) -> Dict[str, tf.Tensor]:
    # Under a mixed-precision policy the flows still leave the model as float32.
    return {k: tf.cast(v, tf.float32) for k, v in outputs.items()}


class PWCFlow(_PyramidNetwork):
    """DDFlow's 2-frame PWC-Net (also the network of every Flow2Stereo pair).

    Call: ``model([image1, image2], training=False)`` with float images in
    [0, 1] of shape [B, H, W, 3], any H and W.  Returns a dict with keys
    ``level_6`` ... ``level_2``, ``refined``, ``full_res``; each a [B, h, w, 2]
    flow from image1 to image2 in pixels of its own grid.

    Args:
      correlation: cost-volume implementation ("auto", "extract_patches",
        "shifted", "matmul"); all give the same numbers.
      normalize_images: apply SelFlow's per-image standardisation first.
      recompute: what the backward pass recomputes instead of keeping (less
        memory, more time; the same weights and numbers): "none", "estimators"
        (the 5 flow estimators and the context network) or "all" (each whole
        level: warp, cost volume and estimator; the context network; each
        pyramid level). See docs/performance.md.
    """

    def __init__(self, correlation: str = "auto", normalize_images: bool = False,
                 name: str = "pwc_flow", recompute: str = "none", **kwargs):
        # DDFlow normalises x1 and the warped x2 itself (the normalised x1 also
        # feeds the estimator), so the correlation must not normalise again.
        super().__init__(correlation, normalize_images, name=name, recompute=recompute, **kwargs)

    # -------------------------------------------------------------- pieces
    def _level_step(self, estimator):
        """``(x1, x2, flow) -> (new flow float32, conv5 features)`` of one level."""
        estimate_flow = _flow_first(estimator, self.recompute == "estimators")

        def step(x1, x2, flow):
            compute = x1.dtype  # the policy's compute dtype (float32 under float32)
            # Level 6 warps too (with zero flow): the last row/column go to 0.
            # With the cost_volume piece the normalised x1 is not rounded to 16 bits before
            # the channel sum (l2_normalize computes in float32 either way).
            x1n = l2_normalize(x1 if "cost_volume" not in self.float32_flow_path
                               else tf.cast(x1, tf.float32))
            x2n = l2_normalize(self._warp_features(x2, flow))
            cv = tf.cast(self.correlation(list(self._cost_volume_inputs(x1n, x2n))), compute)
            x1n = tf.cast(x1n, compute)
            new_flow, net = estimate_flow(tf.concat([cv, x1n, tf.cast(flow, compute)], axis=3))
            # Flows stay float32 between levels under a mixed-precision policy.
            return tf.cast(new_flow, tf.float32), net
        return checkpointed(step, self.recompute == "all")

    def estimate(self, features_1: Dict[int, tf.Tensor], features_2: Dict[int, tf.Tensor],
                 image_size) -> Dict[str, tf.Tensor]:
        """Coarse-to-fine flow from image 1 to image 2 given both pyramids.

        Args:
          features_1, features_2: pyramids from :meth:`pyramid`, batch N each.
          image_size: (H, W) of the input images, the size of ``full_res``.

        Returns the output dict (see the class docstring), float32.
        Mirrors ``network.pyramid_processing`` / ``estimator`` / ``context_network``.
        """
        outputs: Dict[str, tf.Tensor] = {}
        flow = None
        net = None
        for level, estimator in zip(LEVELS, self.estimators):
            x1, x2 = features_1[level], features_2[level]
            if flow is None:
                flow = tf.zeros_like(x1[..., :2], dtype=tf.float32)  # level 6 starts from zero flow
            else:
                flow = flow_resize(flow, tf.shape(x1)[1:3])
            flow, net = self._level_step(estimator)(x1, x2, flow)
            outputs[f"level_{level}"] = flow
        context_in = tf.concat([net, tf.cast(flow, net.dtype)], axis=3)
        context = checkpointed(self.context_network, self.recompute != "none")
        refined = tf.cast(context(context_in), tf.float32) + flow  # residual
        outputs["refined"] = refined
        outputs["full_res"] = flow_resize(refined, image_size)
        return _float32(outputs)

    # ---------------------------------------------------------------- call
    def call(self, inputs, training=False):
        image1, image2 = _check_images(inputs, 2)
        batch = tf.shape(image1)[0]
        # One pyramid pass over both images (same weights; batch-independent maths).
        feats = self.pyramid(tf.concat([image1, image2], axis=0))
        f1 = {k: v[:batch] for k, v in feats.items()}
        f2 = {k: v[batch:] for k, v in feats.items()}
        return self.estimate(f1, f2, tf.shape(image1)[1:3])


class SelFlowNet(_PyramidNetwork):
    """SelFlow's 3-frame network: frames (t-1, t, t+1) in, two flows out.

    Call: ``model([image0, image1, image2])`` (float [B,H,W,3] in [0,1]) returns
    ``{"forward": {...}, "backward": {...}}`` with the same keys as
    :class:`PWCFlow` in each; forward = t -> t+1, backward = t -> t-1, both on the
    grid of the centre frame ``image1``.

    Differences from DDFlow (SelFlow ``network.py``): the cost volumes normalise
    internally and the estimator receives the *raw* centre features; one
    estimator per level is shared by both directions, with inputs
    ``[cv_fw, cv_bw, x1, flow_fw, -flow_bw]`` (backward: swapped); the context
    network input is ``[conv5_fw, conv5_bw, flow_fw, -flow_bw]`` and its output
    is *not* residual.
    """

    _estimator_extra = 2 * CV_CHANNELS + 4
    _context_in = 2 * 32 + 4
    _correlation_normalizes = True  # SelFlow normalises inside compute_cost_volume

    def __init__(self, correlation: str = "auto", normalize_images: bool = False,
                 name: str = "selflow", recompute: str = "none", **kwargs):
        super().__init__(correlation, normalize_images, name=name, recompute=recompute, **kwargs)

    def estimate(self, features_0, features_1, features_2, image_size):
        """Both flows of the centre frame; mirrors ``pyramid_processing_three_frame``."""
        fw_out: Dict[str, tf.Tensor] = {}
        bw_out: Dict[str, tf.Tensor] = {}
        flow_fw = flow_bw = None
        net_fw = net_bw = None
        recompute = self.recompute != "none"  # estimators + context ("all": + pyramid levels)
        for level, estimator in zip(LEVELS, self.estimators):
            estimate_flow = _flow_first(estimator, recompute)
            x0, x1, x2 = features_0[level], features_1[level], features_2[level]
            if flow_fw is None:
                flow_fw = tf.zeros_like(x1[..., :2], dtype=tf.float32)
                flow_bw = tf.zeros_like(x1[..., :2], dtype=tf.float32)
            else:
                size = tf.shape(x1)[1:3]
                flow_fw = flow_resize(flow_fw, size)
                flow_bw = flow_resize(flow_bw, size)
            compute = x1.dtype
            cv_fw = tf.cast(self.correlation(list(self._cost_volume_inputs(
                x1, self._warp_features(x2, flow_fw)))), compute)
            cv_bw = tf.cast(self.correlation(list(self._cost_volume_inputs(
                x1, self._warp_features(x0, flow_bw)))), compute)
            fw, bw = tf.cast(flow_fw, x1.dtype), tf.cast(flow_bw, x1.dtype)
            new_fw, net_fw = estimate_flow(tf.concat([cv_fw, cv_bw, x1, fw, -bw], axis=3))
            new_bw, net_bw = estimate_flow(tf.concat([cv_bw, cv_fw, x1, bw, -fw], axis=3))
            flow_fw, flow_bw = tf.cast(new_fw, tf.float32), tf.cast(new_bw, tf.float32)
            fw_out[f"level_{level}"] = flow_fw
            bw_out[f"level_{level}"] = flow_bw
        fw, bw = tf.cast(flow_fw, net_fw.dtype), tf.cast(flow_bw, net_fw.dtype)
        context = checkpointed(self.context_network, recompute)
        refined_fw = tf.cast(context(tf.concat([net_fw, net_bw, fw, -bw], axis=3)), tf.float32)
        refined_bw = tf.cast(context(tf.concat([net_bw, net_fw, bw, -fw], axis=3)), tf.float32)
        fw_out["refined"], bw_out["refined"] = refined_fw, refined_bw
        fw_out["full_res"] = flow_resize(refined_fw, image_size)
        bw_out["full_res"] = flow_resize(refined_bw, image_size)
        return {"forward": _float32(fw_out), "backward": _float32(bw_out)}

    def call(self, inputs, training=False):
        image0, image1, image2 = _check_images(inputs, 3)
        batch = tf.shape(image1)[0]
        feats = self.pyramid(tf.concat([image0, image1, image2], axis=0))
        split = [{k: v[i * batch:(i + 1) * batch] for k, v in feats.items()} for i in range(3)]
        return self.estimate(split[0], split[1], split[2], tf.shape(image1)[1:3])
