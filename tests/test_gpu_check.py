"""tools/gpu_check.py: the one-line refusal without a GPU, and its row builders run on the CPU
at tiny sizes (what they measure there means nothing; that they run and say what they ran does)."""
import importlib
import math

import pytest
import tensorflow as tf

PROVENANCE_KEYS = {"cpu", "date", "commit", "dirty", "command", "versions"}


@pytest.fixture(scope="module")
def tool():
    return importlib.import_module("tools.gpu_check")


def _check(r, row_id):
    assert r["id"] == row_id
    assert set(r["provenance"]) == PROVENANCE_KEYS
    if "ms" in r:
        assert math.isfinite(r["ms"]) and r["ms"] > 0 and r["gflops"] > 0


def test_without_a_gpu_it_says_so_in_one_line_and_exits_2(tool, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(tf.config, "list_physical_devices", lambda kind=None: [])
    out = tmp_path / "gpu.json"
    assert tool.main(["--json", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err == tool.NO_GPU + "\n"
    assert not out.exists()


@pytest.mark.parametrize("memory, expected", [({"peak": 3 * 2 ** 20, "current": 0}, 3.0),
                                              ({"peak": 0, "current": 0}, None), (ValueError("no stats"), None)])
def test_the_step_peak_is_the_allocators_peak_in_mb_or_none_where_it_keeps_none(tool, monkeypatch,
                                                                                  memory, expected):
    calls = []

    def get_memory_info(name):
        calls.append(("info", name))
        if isinstance(memory, Exception):
            raise memory
        return memory

    monkeypatch.setattr(tf.config.experimental, "reset_memory_stats", lambda name: calls.append(("reset", name)))
    monkeypatch.setattr(tf.config.experimental, "get_memory_info", get_memory_info)
    step = lambda: (calls.append(("step", None)), tf.constant(1.0))[1]  # noqa: E731
    assert tool.step_peak_mb(step, "/GPU:0") == expected
    assert calls == [("reset", "GPU:0"), ("step", None), ("info", "GPU:0")]  # reset before the measured step


@pytest.mark.slow  # 49 s alone on a 2-core Zen 5 (a teacher trained in mixed_float16, a mirrored step)
def test_row_builders_run_on_the_cpu_at_tiny_sizes(tool, tmp_path):
    rows = tool.forward_rows("/CPU:0", (32, 64), repeats=1, variants=("fp32_no_tf32", "xla"))
    for r, name in zip(rows, ("fp32_no_tf32", "xla")):
        _check(r, f"forward_{name}_32x64")
    assert [r["tf32"] for r in rows] == [False, True] and [r["jit_compile"] for r in rows] == [False, True]
    assert tf.config.experimental.tensor_float_32_execution_enabled()  # restored

    step = tool.stage1_row("/CPU:0", (32, 64), repeats=1)
    _check(step, "stage1_step_fp32_32x64")
    try:  # whether this TensorFlow's CPU allocator keeps a peak (2.21 does; older builds refuse)
        tf.config.experimental.get_memory_info("CPU:0")
        keeps_peak = True
    except ValueError:
        keeps_peak = False
    assert (step["peak_mb"] > 0) if keeps_peak else (step["peak_mb"] is None), step["peak_mb"]

    mirrored = tool.mirrored_row(["/CPU:0"], (32, 64), repeats=1)
    _check(mirrored, "mirrored_step_fp32_32x64")
    assert mirrored["replicas"] == 1

    teacher = tool.teacher_row("/CPU:0", "mixed_float16", str(tmp_path / "world"), str(tmp_path),
                               steps=2, scenes=1, size=(32, 64))
    _check(teacher, "teacher_mixed_float16")
    assert teacher["steps"] == 2 and (tmp_path / "mixed_float16").is_dir()
    assert math.isfinite(teacher["flow_epe_all"]) and math.isfinite(teacher["stereo_epe_all"])
    import keras
    assert keras.mixed_precision.global_policy().name == "float32"  # restored after training
