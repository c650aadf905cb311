"""tools/compare_ddflow.py's TF-slim shim builds the conv that TF-slim builds (the authors'
repository itself is not part of the project, so the tool's run is not tested here)."""
import importlib

import numpy as np
import pytest
import tensorflow as tf

from numpy_reference import conv2d_same_np, lrelu_np


@pytest.mark.parametrize("stride,rate", [(2, 1), (1, 2)])
def test_slim_shim_conv2d_is_slims_conv(stride, rate):
    tool = importlib.import_module("tools.compare_ddflow")
    slim = tool.slim_shim()
    tf1 = tf.compat.v1
    rng = np.random.default_rng(0)
    x = rng.normal(size=(1, 9, 10, 3)).astype(np.float32)
    graph = tf.Graph()
    with graph.as_default():
        tf1.set_random_seed(0)  # an earlier test may have enabled op determinism, which needs it
        inp = tf1.placeholder(tf.float32, x.shape)
        with tf1.variable_scope("net"):
            with slim.arg_scope([slim.conv2d], activation_fn=lambda v: tf.maximum(v, 0.2 * v),
                                kernel_size=3, padding="SAME"):
                out = slim.conv2d(inp, 4, stride=stride, rate=rate, scope="conv1")
                linear = slim.conv2d(out, 2, activation_fn=None, scope="conv2")
        names = {v.op.name: v for v in tf1.global_variables()}
        assert set(names) == {"net/conv1/weights", "net/conv1/biases", "net/conv2/weights", "net/conv2/biases"}
        assert {v.op.type for v in names.values()} == {"VariableV2"}  # TF1's variables, not resource ones
        ops = {op.type for op in graph.get_operations()}
        assert ("SpaceToBatchND" in ops) == (rate > 1) and {"Conv2D", "BiasAdd"} <= ops
        with tf1.Session(graph=graph) as sess:
            sess.run(tf1.global_variables_initializer())
            got, got_linear, w1, b1, w2, b2 = sess.run(
                [out, linear] + [names[f"net/conv{i}/{k}"] for i in (1, 2) for k in ("weights", "biases")],
                {inp: x})
    want = lrelu_np(conv2d_same_np(x, w1, b1, stride=stride, dilation=rate))
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(got_linear, conv2d_same_np(want, w2, b2), rtol=1e-4, atol=1e-5)
    assert np.abs(w1).max() <= np.sqrt(6 / (9 * 3 + 9 * 4)) and not b1.any()  # Glorot uniform, zeros
