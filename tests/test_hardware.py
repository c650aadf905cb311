"""``auto`` precision and XLA resolve by the measured table in flow2stereo_tf/hardware.py."""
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
    # XLA: float32 on a CPU for long runs only; never for bf16 or on a GPU (not measured)
    assert hardware.resolve_jit("auto", "float32", gpu=gpu, steps=5000) is (not gpu)
    assert hardware.resolve_jit("auto", "float32", gpu=gpu, steps=50) is False
    assert hardware.resolve_jit("auto", "mixed_bfloat16", gpu=gpu, steps=5000) is False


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
