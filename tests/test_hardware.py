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


@pytest.mark.parametrize("cpu, gpu", [
    (("avx512f", "avx2", "fma"), False),              # AVX-512 without native bf16
    (("avx2",), False),                               # bf16 emulated
    (("avx512f", "amx_bf16"), True),                  # a GPU machine
])
def test_auto_is_float32_without_xla_where_bf16_is_not_native(flags, cpu, gpu):
    """bf16 emulated (AVX2, AVX-512 without AVX512_BF16): slower than float32; a GPU: nothing
    measured.  XLA: measured slower for the AMX training step, not measured elsewhere."""
    flags(*cpu)
    for purpose in ("training", "inference"):
        assert hardware.resolve_precision("auto", purpose, gpu) == "float32"
        assert hardware.resolve("auto", "auto", purpose, gpu).jit_compile is False
    assert hardware.resolve_precision("auto", gpu=gpu) == "float32"


@pytest.mark.parametrize("cpu, kind", [(("avx512f", "amx_bf16", "amx_tile"), "amx"),
                                       (("avx512f", "avx512_bf16", "avx512_vnni"), "avx512_bf16")])
def test_auto_is_bf16_for_inference_where_bf16_is_native(flags, cpu, kind):
    """AMX and AVX512_BF16: bf16's forward ran >= 1.2x faster and its EPE change is recorded, so
    inference is mixed_bfloat16; training stays float32 (the A/B's seeds spread wider than the 5 %
    it must resolve); each row cites the A/B and a bench record of this kind."""
    flags(*cpu)
    assert hardware.machine_kind(gpu=False) == kind
    for purpose, precision in (("training", "float32"), ("inference", "mixed_bfloat16")):
        row = hardware.auto_choice(purpose, gpu=False)
        assert hardware.resolve_precision("auto", purpose, gpu=False) == precision
        assert "bf16_training_ab.json" in row.records
        assert any(r.startswith("bench_") for r in row.records)
        assert hardware.resolve("auto", "auto", purpose, gpu=False).jit_compile is False
    assert "bf16_inference_goldens.json" in hardware.auto_choice("inference", gpu=False).records


def test_explicit_settings_are_never_changed(flags):
    flags("amx_bf16")
    assert hardware.resolve_precision("mixed_float16", gpu=False) == "mixed_float16"
    for jit, expected in (("false", False), ("true", True), (True, True), (False, False)):
        choice = hardware.resolve("mixed_bfloat16", jit, "inference", gpu=False)
        assert (choice.precision, choice.jit_compile) == ("mixed_bfloat16", expected)
    with pytest.raises(ValueError, match="jit_compile"):
        hardware.resolve("auto", "sometimes", gpu=False)
    with pytest.raises(ValueError, match="purpose"):
        hardware.resolve_precision("auto", purpose="serving")


@pytest.mark.parametrize("cpu", [("avx512f", "amx_bf16", "amx_tile"), ("avx512f", "avx2", "fma"),
                                 ("avx2", "fma")])
def test_resolve_gives_each_purpose_its_own_row(flags, monkeypatch, cpu):
    """On the CPU kinds the training row fuses L_p's census with XLA and the inference row has
    no loss at all: resolve() must read the row of the purpose it is given."""
    flags(*cpu)
    monkeypatch.setattr(hardware, "has_gpu", lambda: False)
    training = hardware.resolve("auto", "auto", purpose="training")
    inference = hardware.resolve("auto", "auto", purpose="inference")
    assert (training.census_kernel, inference.census_kernel) == ("xla", None)
    assert hardware.resolve("auto", "auto").census_kernel == "xla"  # training by default
    given = hardware.resolve("float32", "true", purpose="inference")
    assert (given.precision, given.jit_compile, given.census_kernel) == ("float32", True, None)
    with pytest.raises(ValueError, match="purpose"):
        hardware.resolve("auto", "auto", purpose="serving")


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


def test_load_model_auto_takes_the_inference_row_of_the_machine(flags, monkeypatch, model_folder):
    import dataclasses

    import keras

    from flow2stereo_tf.networks.model_io import load_model
    flags("avx2", "fma")
    monkeypatch.setattr(hardware, "has_gpu", lambda: False)
    assert load_model(model_folder, precision="auto").feature_extractor.conv1_1.compute_dtype == "float32"
    row = hardware.AUTO[("avx2", "inference")]  # a row that said bf16 would be followed
    monkeypatch.setitem(hardware.AUTO, ("avx2", "inference"),
                        dataclasses.replace(row, precision="mixed_bfloat16"))
    model = load_model(model_folder, precision="auto")
    assert model.feature_extractor.conv1_1.compute_dtype == "bfloat16"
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


@pytest.mark.parametrize("precision, dtype", [("mixed_bfloat16", "bfloat16"), ("float32", "float32")])
def test_the_pair_commands_model_computes_in_the_precision_asked(precision, dtype, model_folder):
    """predict, eval, generate-targets and submit load their model with load_two_frame_model."""
    from flow2stereo_tf.networks.model_io import load_two_frame_model
    model = load_two_frame_model(model_folder, "predict", precision=precision)
    assert model.feature_extractor.conv1_1.compute_dtype == dtype
    assert all(w.dtype == "float32" for w in model.weights)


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


@pytest.mark.parametrize("policy", ["float32", "mixed_bfloat16", "mixed_float16"])
def test_the_dilated_context_network_trains_in_every_precision(policy):
    """``auto`` asks the probe about the dtype the layer computes in: oneDNN runs a dilated conv's
    gradient in float16 only on CPUs with AVX512-FP16 (not on an AMD Zen 5) and in float32
    elsewhere, so a float32 answer would send float16 to kernels that refuse it."""
    import keras
    import numpy as np
    import tensorflow as tf

    from flow2stereo_tf.networks.layers import ContextNetwork
    from flow2stereo_tf.networks.precision import precision_policy
    with precision_policy(policy):
        net = ContextNetwork(34)
        net.build((None, None, None, 34))
    assert net.dilated_conv5.compute_dtype == keras.mixed_precision.Policy(policy).compute_dtype

    @tf.function
    def grads_of(x):
        with tf.GradientTape() as tape:
            y = tf.cast(net(x), tf.float32)
            loss = tf.reduce_sum(y * y)
        return tape.gradient(loss, net.trainable_variables)

    grads = grads_of(tf.random.stateless_normal([1, 16, 24, 34], [3, 4]))
    assert len(grads) == 14 and all(np.isfinite(g.numpy()).all() for g in grads)
    assert any(float(tf.reduce_max(tf.abs(g))) > 0 for g in grads)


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


@pytest.mark.parametrize("flags,kind", [({"avx2"}, "avx2"),                  # AVX2 without FMA: still avx2
                                        ({"fma", "avx", "sse4_2"}, "other"),  # FMA3 without AVX2 (AMD Piledriver)
                                        ({"avx", "sse4_2"}, "other")])
def test_the_avx2_kind_is_told_by_the_avx2_flag_alone(flags, kind):
    assert hardware.cpu_kind(flags) == kind


@pytest.mark.parametrize("flags,kind", [({"amx_bf16", "avx512f", "avx2"}, "amx"),
                                        ({"avx512_bf16", "avx512f", "avx2"}, "avx512_bf16"),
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
        # a row that cites records cites ones that exist, each named in its line
        for record in choice.records:
            assert os.path.isfile(os.path.join(os.path.dirname(os.path.dirname(
                os.path.abspath(__file__))), "docs", "runs", record)), record
            assert f"docs/runs/{record}" in line
    # a reason on every row; the loss's census kernel on the training row only
    assert all(hardware.auto_choice(p, gpu=False).why for p in hardware.PURPOSES)
    assert hardware.auto_choice("training", gpu=False).census_kernel in ("tf", "xla")
    assert hardware.auto_choice("inference", gpu=False).census_kernel is None


@pytest.mark.parametrize("flags,gpu,kernel", [({"avx2", "fma"}, False, "xla"),
                                              ({"amx_bf16", "avx512f", "avx2"}, False, "xla"),
                                              ({"avx2"}, True, "tf"), (set(), False, "tf")])
def test_census_kernel_auto_is_the_tables_training_row(flags, gpu, kernel, monkeypatch):
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset(flags))
    assert hardware.resolve_census_kernel("auto", gpu=gpu) == kernel
    assert hardware.resolve_census_kernel("tf", gpu=gpu) == "tf"
    assert f"census kernel {kernel}" in hardware.explain("training", gpu=gpu)
    assert "census kernel" not in hardware.explain("inference", gpu=gpu)
