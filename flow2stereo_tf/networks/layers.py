"""Keras layers of the DDFlow/SelFlow PWC-Net (``network.py`` of both repos).

Every conv is 3x3, SAME padding, with bias, no batch norm, followed by
``lrelu(x) = max(x, 0.2 x)`` except the flow-output convs.  Initialisers are
Glorot-uniform / zeros, the TF-slim defaults the original relied on.

Layer and sub-layer names follow the TF1 scopes (``feature_extractor/conv1_1``,
``estimator_level_6/conv1``, ``context_network/dilated_conv1``) so that the TF1
checkpoint import is a plain name table.
"""
from __future__ import annotations

from typing import Dict, Optional

import keras
import tensorflow as tf

from flow2stereo_tf.hardware import native_dilation_supported
from flow2stereo_tf.ops.correlation import IMPLEMENTATIONS, cost_volume
from flow2stereo_tf.ops.recompute import checkpointed

LEVELS = (6, 5, 4, 3, 2)
PYRAMID_CHANNELS = {1: 16, 2: 32, 3: 64, 4: 96, 5: 128, 6: 192}
ESTIMATOR_CHANNELS = (128, 128, 96, 64, 32, 2)
CONTEXT_CHANNELS = (128, 128, 128, 96, 64, 32, 2)
CONTEXT_DILATIONS = (1, 2, 4, 8, 16, 1, 1)


LRELU_SLOPE = 0.2
# How a dilated conv is computed (same numbers): "native" = one dilated Conv2D (oneDNN /
# cuDNN), "space_to_batch" = SpaceToBatch + Conv2D + BatchToSpace (tf.nn.convolution's
# form, which every backend and ONNX Runtime run), "auto" = native where it runs.
DILATION_FORMS = ("auto", "native", "space_to_batch")


@tf.custom_gradient
def lrelu(x: tf.Tensor):
    """``max(x, 0.2 x)``: the original's ``utils.lrelu`` (slope 0.2, not PWC-Net's 0.1).

    Written as ``tf.nn.leaky_relu`` (the same function for a slope below 1) so
    that Grappler fuses it into the conv before it.  The gradient is computed
    from the *output* (y > 0 exactly where x > 0): TF's own LeakyRelu gradient
    reads the input, i.e. the BiasAdd that the fusion removes, and Grappler's
    remapper then gives up on the whole training graph.
    """
    y = tf.nn.leaky_relu(x, LRELU_SLOPE)

    def grad(dy):
        return tf.raw_ops.LeakyReluGrad(gradients=dy, features=y, alpha=LRELU_SLOPE)

    return y, grad


_SIXTEEN_BIT = (tf.bfloat16, tf.float16)


@tf.custom_gradient
def _lrelu_summing_bias_gradient(x: tf.Tensor, bias: tf.Tensor):
    """:func:`lrelu` whose gradient also returns the bias gradient of the BiasAdd before it,
    summed in float32: ``sum over batch, rows, columns of dL/dx``.

    For 16-bit convs: TensorFlow's CPU ``BiasAddGrad`` accumulates in the tensor's own type
    (a bfloat16 sum of 9,216 values was 10 % off; docs/fidelity.md, "Mixed precision").  The
    BiasAdd gets a stopped bias, so its own bias gradient is not used; its forward and the
    Conv2D + BiasAdd + LeakyRelu fusion are unchanged.
    """
    y = tf.nn.leaky_relu(x, LRELU_SLOPE)

    def grad(dy):
        dx = tf.raw_ops.LeakyReluGrad(gradients=dy, features=y, alpha=LRELU_SLOPE)
        dbias = tf.reduce_sum(tf.cast(dx, tf.float32), axis=[0, 1, 2])
        return dx, tf.cast(dbias, bias.dtype)

    return y, grad


class FusedConv2D(keras.layers.Conv2D):
    """A Keras Conv2D (same ``kernel``/``bias`` variables and config) whose call is
    ``conv2d -> bias_add [-> lrelu]`` with TensorFlow ops.

    Keras 3 adds the bias as a broadcast ``Add`` of a reshaped vector and the
    activation as a separate op; Grappler's remapper only fuses the
    ``Conv2D + BiasAdd + LeakyRelu`` pattern into one oneDNN kernel, which saves
    two memory-bound passes over every activation (measured in tools/bench.py).
    """

    def __init__(self, *args, lrelu: bool = False, dilation_form: str = "auto",
                 float32_bias_gradient: bool = True, **kwargs):
        super().__init__(*args, **kwargs)
        self.lrelu = lrelu
        self.dilation_form = dilation_form
        # Under 16-bit compute: the bias gradient summed in float32 (no effect under float32).
        self.float32_bias_gradient = bool(float32_bias_gradient)

    @property
    def dilation_form(self) -> str:
        return self._dilation_form

    @dilation_form.setter
    def dilation_form(self, form: str) -> None:
        if form not in DILATION_FORMS:
            raise ValueError(f"dilation_form must be one of {DILATION_FORMS}, got {form!r}")
        self._dilation_form = form

    def _native_dilation(self) -> bool:
        if tuple(self.dilation_rate) == (1, 1) or self.dilation_form == "space_to_batch":
            return False
        if self.dilation_form == "native":
            return True
        return native_dilation_supported(self.compute_dtype)  # a mixed policy computes in bf16 / fp16

    def call(self, inputs):
        if self._native_dilation():
            # One oneDNN kernel: 1.3x (teacher, 12 x 16x48) to 1.6x (student, 48 x 12x40)
            # faster than SpaceToBatch for the context network's forward + backward, whose
            # batch of tiny dilated grids otherwise pays per-op overhead (tools/bench.py).
            y = tf.nn.conv2d(inputs, self.kernel, strides=self.strides, padding="SAME",
                             dilations=self.dilation_rate)
        else:
            # tf.nn.convolution, like Keras: SpaceToBatch + Conv2D, which ONNX Runtime runs
            # (its Conv refuses dilation with SAME auto-padding) and TF's plain CPU kernels
            # can differentiate.
            y = tf.nn.convolution(inputs, self.kernel, strides=self.strides, padding="SAME",
                                  dilations=self.dilation_rate)
        if self.lrelu and self.float32_bias_gradient and y.dtype in _SIXTEEN_BIT:
            bias = tf.cast(self.bias, y.dtype)
            return _lrelu_summing_bias_gradient(tf.nn.bias_add(y, tf.stop_gradient(bias)), bias)
        y = tf.nn.bias_add(y, self.bias)
        return lrelu(y) if self.lrelu else y

    def get_config(self):
        return {**super().get_config(), "lrelu": self.lrelu, "dilation_form": self.dilation_form,
                "float32_bias_gradient": self.float32_bias_gradient}


def _conv(filters: int, name: str, strides: int = 1, dilation: int = 1,
          activation: bool = True, float32: bool = False) -> FusedConv2D:
    # float32: this conv computes in float32 under a mixed-precision policy (its input is cast
    # by Keras); under float32 it is the same layer.
    extra = {"dtype": "float32"} if float32 else {}
    return FusedConv2D(filters, 3, strides=strides, padding="same", dilation_rate=dilation,
                       use_bias=True, kernel_initializer="glorot_uniform",
                       bias_initializer="zeros", name=name, lrelu=activation, **extra)


class Correlation(keras.layers.Layer):
    """The 81-channel cost volume as a Keras layer (no weights).

    Inputs ``[x1, x2]``, each [B, H, W, C]; output [B, H, W, (2d+1)^2] with
    channel ``(dy + d) * (2d + 1) + (dx + d)``.  See ``ops.correlation.cost_volume``.

    Args:
      max_displacement: d (4 in the original: a 9x9 window).
      normalize: L2-normalise both inputs over channels first.
      implementation: "extract_patches" (the original op), "shifted" or "matmul"
        (tiled GEMMs, the fastest on CPU); all give the same numbers (tested
        against a numpy brute force).
    """

    def __init__(self, max_displacement: int = 4, normalize: bool = True,
                 implementation: str = "matmul", **kwargs):
        super().__init__(**kwargs)
        if implementation not in IMPLEMENTATIONS:
            raise ValueError(f"unknown correlation implementation {implementation!r}")
        self.max_displacement = max_displacement
        self.normalize = normalize
        self.implementation = implementation

    def call(self, inputs):
        x1, x2 = inputs
        return cost_volume(x1, x2, self.max_displacement, self.normalize, self.implementation)

    def compute_output_shape(self, input_shape):
        s = input_shape[0]
        return (s[0], s[1], s[2], (2 * self.max_displacement + 1) ** 2)

    def get_config(self):
        return {**super().get_config(), "max_displacement": self.max_displacement,
                "normalize": self.normalize, "implementation": self.implementation}


class _ConvStack:
    """Convs are kept as named attributes (not a list) so that both Keras and
    tf.train.Checkpoint track them; ``convs`` gives them in order."""

    in_channels = 3

    @property
    def convs(self):
        return [getattr(self, n) for n in self._conv_names]

    def build(self, input_shape=None):
        # Input widths are known in advance, so every weight exists before the first call.
        channels = self.in_channels
        for conv in self.convs:
            conv.build((None, None, None, channels))
            channels = conv.filters
        self.built = True


class FeaturePyramid(_ConvStack, keras.layers.Layer):
    """Six levels of two convs (the first with stride 2): 16-32-64-96-128-192 channels.

    Input [B, H, W, 3]; output ``{level: [B, ceil(H/2^l), ceil(W/2^l), C_l]}`` for
    levels 2..6 (level 1 only feeds level 2).  Mirrors ``network.feature_extractor``.
    """

    def __init__(self, name: str = "feature_extractor", **kwargs):
        super().__init__(name=name, **kwargs)
        names = []
        for level in range(1, 7):
            ch = PYRAMID_CHANNELS[level]
            for j, stride in ((1, 2), (2, 1)):
                setattr(self, f"conv{level}_{j}", _conv(ch, f"conv{level}_{j}", strides=stride))
                names.append(f"conv{level}_{j}")
        self._conv_names = tuple(names)
        # True: each level's two convs run under tf.recompute_grad (PWCFlow recompute = "all").
        self.recompute_levels = False

    def call(self, images):
        features: Dict[int, tf.Tensor] = {}
        x = images
        for level in range(1, 7):
            convs = self.convs[2 * level - 2:2 * level]

            def run(x, convs=convs):
                for conv in convs:
                    x = conv(x)
                return x
            x = checkpointed(run, self.recompute_levels)(x)
            if level >= 2:
                features[level] = x
        return features


class FlowEstimator(_ConvStack, keras.layers.Layer):
    """Per-level estimator: convs 128-128-96-64-32-2, no dense or residual links.

    Input [B, h, w, in_channels] (the concatenation built by the network);
    returns ``(conv5 features [B,h,w,32], flow [B,h,w,2])``.  The flow is the
    *absolute* flow at this level, not a residual.  Mirrors ``network.estimator``'s
    conv stack (scope ``estimator_level_{l}``).  ``float32_flow``: the flow conv computes
    in float32 under a mixed-precision policy (``networks.precision``).
    """

    def __init__(self, level: int, in_channels: int, float32_flow: bool = True, **kwargs):
        super().__init__(name=f"estimator_level_{level}", **kwargs)
        self.level = level
        self.in_channels = in_channels
        for i, c in enumerate(ESTIMATOR_CHANNELS):
            last = i == len(ESTIMATOR_CHANNELS) - 1  # the flow conv has no activation
            setattr(self, f"conv{i + 1}", _conv(c, f"conv{i + 1}", activation=not last,
                                                float32=last and float32_flow))
        self._conv_names = tuple(f"conv{i + 1}" for i in range(len(ESTIMATOR_CHANNELS)))

    def call(self, x):
        for conv in self.convs[:-1]:
            x = conv(x)
        return x, self.convs[-1](x)


class ContextNetwork(_ConvStack, keras.layers.Layer):
    """Dilated convs 1-2-4-8-16-1-1 with 128-128-128-96-64-32-2 channels.

    Input [B, h, w, in_channels]; returns the last conv's 2-channel output
    (the caller adds the residual for DDFlow; SelFlow uses it as is).
    Mirrors ``network.context_network``.  ``float32_flow``: the last conv computes in float32
    under a mixed-precision policy (``networks.precision``).
    """

    def __init__(self, in_channels: int, float32_flow: bool = True, **kwargs):
        super().__init__(name="context_network", **kwargs)
        self.in_channels = in_channels
        for i, (c, d) in enumerate(zip(CONTEXT_CHANNELS, CONTEXT_DILATIONS)):
            last = i == len(CONTEXT_CHANNELS) - 1
            setattr(self, f"dilated_conv{i + 1}",
                    _conv(c, f"dilated_conv{i + 1}", dilation=d, activation=not last,
                          float32=last and float32_flow))
        self._conv_names = tuple(f"dilated_conv{i + 1}" for i in range(len(CONTEXT_CHANNELS)))

    def set_dilation_form(self, form: str) -> None:
        """How the dilated convs compute (``DILATION_FORMS``); numbers and weights unchanged."""
        for conv in self.convs:
            conv.dilation_form = form

    def call(self, x):
        for conv in self.convs[:-1]:
            x = conv(x)
        return self.convs[-1](x)


def resolve_correlation(implementation: Optional[str]) -> str:
    """Map the config value "auto" to the implementation measured fastest (tools/bench.py).

    "matmul" (tiled GEMMs) was the fastest for inference and training, fp32 and
    bf16, on the 2-core AMX CPU (docs/performance.md); ONNX export still swaps in
    "shifted" (export_onnx).
    """
    if implementation in (None, "auto"):
        return "matmul"
    return implementation
