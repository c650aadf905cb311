"""``auto`` precision and XLA resolve by the measured table in flow2stereo_tf/hardware.py."""
import os

import pytest

from flow2stereo_tf import hardware
from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import ConfigError


@pytest.fixture
def flags(monkeypatch):
    def set_flags(*names):
        monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset(names))
    return set_flags


@pytest.mark.parametrize("cpu, gpu, inference", [
    (("avx512f", "amx_bf16", "amx_tile"), False, "mixed_bfloat16"),  # AMX Xeon
    (("avx512f", "avx2", "fma"), False, "float32"),                   # AVX-512, no AMX
    (("avx2",), False, "float32"),
    (("avx512f", "amx_bf16"), True, "float32"),                       # a GPU machine
])
def test_auto_follows_the_measured_table(flags, cpu, gpu, inference):
    flags(*cpu)
    assert hardware.resolve_precision("auto", gpu=gpu, purpose="inference") == inference
    # training is float32 everywhere: a bf16 teacher was measured not to learn
    assert hardware.resolve_precision("auto", gpu=gpu, purpose="training") == "float32"
    assert hardware.resolve_precision("auto", gpu=gpu) == "float32"
    # XLA: off under auto everywhere (the plain graph's training step measured faster on the
    # AMX CPU once the cost volume's gradient was written out; not measured elsewhere)
    for precision in ("float32", "mixed_bfloat16"):
        for steps in (50, 5000):
            assert hardware.resolve_jit("auto", precision, gpu=gpu, steps=steps) is False


def test_explicit_settings_are_never_changed(flags):
    flags("amx_bf16")
    assert hardware.resolve_precision("float32", gpu=False) == "float32"
    assert hardware.resolve_precision("mixed_float16", gpu=False) == "mixed_float16"
    assert hardware.resolve_jit("false", "float32", gpu=False) is False
    assert hardware.resolve_jit("true", "mixed_bfloat16", gpu=False) is True


def test_bf16_is_never_picked_without_amx(flags):
    flags("avx512f", "avx512_bf16", "avx512_vnni")  # bf16 instructions, but no AMX tiles
    assert hardware.resolve_precision("auto", gpu=False, purpose="inference") == "float32"
    with pytest.raises(ValueError, match="purpose"):
        hardware.resolve_precision("auto", purpose="serving")


def test_config_defaults_are_auto_and_jit_accepts_booleans():
    assert Config().train.precision == "auto" and Config().train.jit_compile == "auto"
    assert Config().override({"train.jit_compile": True}).train.jit_compile == "true"
    assert Config().override({"train.jit_compile": "Off"}).train.jit_compile == "false"
    assert Config.from_string("[train]\njit_compile = no\n").train.jit_compile == "false"
    with pytest.raises(ConfigError, match="jit_compile"):
        Config().override({"train.jit_compile": "sometimes"})
    with pytest.raises(ConfigError, match="precision"):
        Config().override({"train.precision": "bfloat16"})


# ------------------------------------------------------------------ inference
@pytest.fixture(scope="module")
def model_folder(tmp_path_factory):
    import keras

    from flow2stereo_tf.networks.model_io import build_model, save_model
    keras.utils.set_random_seed(1)
    folder = tmp_path_factory.mktemp("model")
    save_model(build_model(), None, str(folder))
    return str(folder)


@pytest.mark.parametrize("cpu, expected", [(("avx512f", "amx_bf16"), "bfloat16"),
                                           (("avx512f", "avx2"), "float32")])
def test_load_model_auto_picks_the_inference_precision_of_the_machine(flags, monkeypatch,
                                                                      model_folder, cpu, expected):
    import keras

    from flow2stereo_tf.networks.model_io import load_model
    flags(*cpu)
    monkeypatch.setattr(hardware, "has_gpu", lambda: False)
    model = load_model(model_folder, precision="auto")
    assert model.feature_extractor.conv1_1.compute_dtype == expected
    assert all(w.dtype == "float32" for w in model.weights)
    assert keras.mixed_precision.global_policy().name == "float32"  # restored after loading


def test_bf16_model_gives_the_float32_flow_up_to_bf16_rounding(model_folder, draw, gap):
    import numpy as np
    import tensorflow as tf

    from flow2stereo_tf.networks.model_io import load_model
    from flow2stereo_tf.serving.saved_model import with_implementations
    rng = np.random.default_rng(draw)
    a, b = (tf.constant(rng.random((1, 64, 128, 3), dtype=np.float32)) for _ in range(2))
    ref = load_model(model_folder)([a, b])["full_res"].numpy()
    bf16 = load_model(model_folder, precision="mixed_bfloat16")
    flow = bf16([a, b])["full_res"]
    assert flow.dtype == tf.float32
    scale = np.abs(ref).mean()
    assert scale > 0
    gap.check("full_res, mean |bf16 - float32| / mean |float32|", np.abs(flow.numpy() - ref).mean() / scale,
              0.05, "the warp's border rule flips where bf16 moves the flows (8-bit mantissa)")
    assert np.abs(flow.numpy() - ref).max() > 0  # it did compute in bf16
    clone = with_implementations(bf16, "shifted")  # the export's copy keeps the policy
    assert clone.feature_extractor.conv1_1.compute_dtype == "bfloat16"


def test_load_model_rejects_an_unknown_precision(model_folder):
    from flow2stereo_tf.networks.model_io import load_model
    with pytest.raises(ValueError, match="precision"):
        load_model(model_folder, precision="float16")


PLAIN_KERNELS_SCRIPT = """
import numpy as np, tensorflow as tf
from flow2stereo_tf import hardware
from flow2stereo_tf.networks.layers import ContextNetwork
net = ContextNetwork(34)
net.build((None, None, None, 34))
x = tf.random.normal([2, 16, 24, 34], seed=3)

@tf.function  # as the train step
def grads_of(x):
    with tf.GradientTape() as tape:
        y = net(x)
        loss = tf.reduce_sum(y * y)
    return tape.gradient(loss, net.trainable_variables)

# The probe's first call happens while grads_of is traced: it must still really run.
grads = grads_of(x)
print("native", hardware.native_dilation_supported())
print("finite", all(bool(np.isfinite(g.numpy()).all()) for g in grads))
"""


def test_auto_dilation_trains_on_plain_tf_kernels(tmp_path):
    """With oneDNN off (as on most non-x86 builds) TF cannot differentiate a native dilated
    conv; the probe says so and ``auto`` falls back to SpaceToBatch instead of failing."""
    import os
    import subprocess
    import sys
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env = dict(os.environ, TF_ENABLE_ONEDNN_OPTS="0", CUDA_VISIBLE_DEVICES="",
               PYTHONPATH=os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")])))
    script = tmp_path / "plain.py"
    script.write_text(PLAIN_KERNELS_SCRIPT)
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "native False" in out.stdout and "finite True" in out.stdout


def test_dilation_probe_stays_out_of_the_graph_that_triggers_it():
    """A layer traced into a tf.function is often the probe's first caller: the probe runs
    eagerly and its conv is not added to that graph (7 convs for the context network's 7)."""
    import tensorflow as tf

    from flow2stereo_tf.networks.layers import ContextNetwork
    net = ContextNetwork(34)
    net.build((None, None, None, 34))
    hardware.native_dilation_supported.cache_clear()
    traced = tf.function(net).get_concrete_function(tf.TensorSpec([1, 16, 24, 34]))
    convs = [op.name for op in traced.graph.get_operations() if op.type == "Conv2D"]
    assert len(convs) == 7, convs
    assert hardware.native_dilation_supported.cache_info().currsize == 1


@pytest.mark.parametrize("flags,kind", [({"amx_bf16", "avx512f", "avx2"}, "amx"),
                                        ({"avx512f", "avx2"}, "avx512"), ({"avx2", "fma"}, "avx2"),
                                        (set(), "other")])
def test_every_kind_has_a_row_for_each_purpose_and_explains_it(flags, kind, monkeypatch):
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset(flags))
    assert hardware.machine_kind(gpu=False) == kind
    assert hardware.machine_kind(gpu=True) == "gpu"
    for purpose in hardware.PURPOSES:
        choice = hardware.auto_choice(purpose, gpu=False)
        assert hardware.resolve_precision("auto", gpu=False, purpose=purpose) == choice.precision
        line = hardware.explain(purpose, gpu=False)
        assert f"on this {kind} machine" in line and choice.precision in line
        # a row that cites a record cites one that exists
        if choice.record:
            assert os.path.isfile(os.path.join(os.path.dirname(os.path.dirname(
                os.path.abspath(__file__))), "docs", "runs", choice.record)), choice.record
    # bf16 only where it is native and only for inference
    assert (hardware.auto_choice("inference", gpu=False).precision == "mixed_bfloat16") == (kind == "amx")
    assert hardware.auto_choice("training", gpu=False).precision == "float32"
