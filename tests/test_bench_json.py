"""python -m tools.bench --json and python -m tools.experiments.step_breakdown --json: the schema of tiny smoke runs
(no timing assertions)."""
import json
import math
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
ROW_KEYS = {"id", "label", "ms", "gflops", "ceiling_ratio", "peak_mb", "value", "unit", "note"}
KNOWN_FLAGS = {"amx_bf16", "amx_tile", "amx_int8", "avx512f", "avx512_bf16", "avx512_vnni", "avx2", "fma"}


def _reject_nan(name):
    raise AssertionError(f"non-JSON number {name} in the bench output")


def _positive(x):
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_bench_json_schema(tmp_path):
    out = tmp_path / "bench.json"
    res = subprocess.run([sys.executable, "-m", "tools.bench",
                          "--only", "conv_ceiling,forward_fp32", "--size", "64x128",
                          "--repeats", "1", "--json", str(out)],
                         capture_output=True, text=True, timeout=300, env=_env(), cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text(), parse_constant=_reject_nan)
    _check_meta(data)
    assert "peak_mb_method" in data  # null here: no stage-1 row ran
    rows = {r["id"]: r for r in data["rows"]}
    assert len(rows) == len(data["rows"])
    assert set(rows) == {"conv_ceiling_fp32", "forward_fp32_64x128"}  # --only, and the size run
    _check_rows(data["rows"], res.stdout, ("ms", "gflops", "ceiling_ratio", "peak_mb", "value"))

    ceiling, fwd = rows["conv_ceiling_fp32"], rows["forward_fp32_64x128"]
    assert _positive(ceiling["gflops"]) and _positive(ceiling["ms"])
    assert _positive(fwd["ms"]) and _positive(fwd["gflops"]) and _positive(fwd["ceiling_ratio"])
    assert fwd["ceiling_ratio"] == pytest.approx(fwd["gflops"] / ceiling["gflops"], rel=1e-3, abs=1e-4)


def _env():
    # The tools import the package from the checkout, installed or not.
    path = os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH", "")]))
    return dict(os.environ, TF_CPP_MIN_LOG_LEVEL="2", PYTHONPATH=path)


def _check_meta(data):
    assert isinstance(data["device"], str) and data["device"]
    assert isinstance(data["tf_version"], str) and data["tf_version"]
    assert isinstance(data["cpu_flags"], list) and set(data["cpu_flags"]) <= KNOWN_FLAGS


def _check_rows(rows, stdout, positive):
    for r in rows:
        assert set(r) == ROW_KEYS
        for key in positive:
            assert r[key] is None or _positive(r[key]), (r["id"], key, r[key])
        assert r["id"] in stdout  # every JSON row is a printed row


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_step_breakdown_json_schema(tmp_path):
    out = tmp_path / "breakdown.json"
    res = subprocess.run([sys.executable, "-m", "tools.experiments.step_breakdown",
                          "--sizes", "64x128", "--repeats", "1", "--freeze", "context_network",
                          "--json", str(out)],
                         capture_output=True, text=True, timeout=600, env=_env(), cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text(), parse_constant=_reject_nan)
    _check_meta(data)
    rows = {r["id"]: r for r in data["rows"]}
    parts = ("forward", "backward", "adam", "loss")
    losses = ("loss_photometric", "loss_photometric_census_tf", "loss_photometric_rgb_warp",
              "loss_geometric", "loss_masks")
    assert set(rows) == {f"breakdown_{k}_64x128" for k in
                         ("ceiling_fp32", "step", "step_tf1_order", "step_census_tf",
                          "frozen_context_network", "adam_keras", *parts, *losses)}
    # Parts by subtraction may come out negative on a noisy machine; the whole may not.
    _check_rows(data["rows"], res.stdout, ("gflops", "ceiling_ratio", "peak_mb"))
    step = rows["breakdown_step_64x128"]
    assert _positive(step["ms"]) and _positive(step["ceiling_ratio"])
    assert step["ceiling_ratio"] == pytest.approx(
        step["gflops"] / rows["breakdown_ceiling_fp32_64x128"]["gflops"], rel=1e-3, abs=1e-4)
    # The four parts are the step, split (each share is its ms over the step's).
    total = sum(rows[f"breakdown_{k}_64x128"]["ms"] for k in parts)
    assert total == pytest.approx(step["ms"], rel=1e-3)
    for k in (*parts, *losses):
        r = rows[f"breakdown_{k}_64x128"]
        assert r["value"] == pytest.approx(r["ms"] / step["ms"], abs=1e-3)
    for k in ("forward", "step_tf1_order", "step_census_tf", *losses):  # timed, not by subtraction
        assert _positive(rows[f"breakdown_{k}_64x128"]["ms"])
    assert _positive(rows["breakdown_frozen_context_network_64x128"]["ms"])
    # The model's layer names are checked before anything is timed.
    bad = subprocess.run([sys.executable, "-m", "tools.experiments.step_breakdown",
                          "--sizes", "64x128", "--freeze", "no_such_layer"],
                         capture_output=True, text=True, timeout=300, env=_env(), cwd=ROOT)
    assert bad.returncode != 0 and "no layer 'no_such_layer'" in bad.stderr


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_bench_times_the_training_loss():
    """The bench's stage1_step assembles the stage-1 loss itself; it must be the loss the training
    loop optimises (TeacherTask, default config: L_p + L_q + L_t with masks), or its timings
    describe another computation.  Same weights and images, one step's loss."""
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.training.tasks.teacher import TeacherTask
    from flow2stereo_tf.views import IMAGE_KEYS
    from tools.lab.bench import steps as bench

    model, images = bench.stage1_setup(None, (64, 128))
    task = TeacherTask(Config())
    phase = task.phase(10 ** 6)  # after every warm-up phase: masks and L_q / L_t on
    batch = dict(zip(IMAGE_KEYS, images))
    want = float(task.per_example_losses(model, batch, phase, 1)["total"][0])
    got = float(bench.stage1_step(model, images, True, bench.training_optimizer())())
    assert want > 0
    assert got == pytest.approx(want, rel=1e-5)


def test_emulated_bf16_rows_are_left_out_unless_asked_for():
    from tools.lab.bench.rows import Selection

    ids = ["lone_conv_fp32", "lone_conv_bf16", "forward_bf16_384x1280", "forward_fp32_384x1280",
           "stage1_bf16_speedup_64x192", "speedup_xla_384x1280"]
    plain = Selection("", "", with_emulated=False)
    assert [i for i in ids if plain(i)] == ["lone_conv_fp32", "forward_fp32_384x1280",
                                            "speedup_xla_384x1280"]
    assert [i for i in ids if Selection("", "", with_emulated=True)(i)] == ids
    # --only still narrows, and cannot bring an emulated row back
    only = Selection("forward", "", with_emulated=False)
    assert [i for i in ids if only(i)] == ["forward_fp32_384x1280"]
    assert not plain.group("bf16_epe", ["bf16_flow_change", "bf16_epe_change"])


def test_native_bf16_is_amx_or_avx512_bf16(monkeypatch):
    from flow2stereo_tf import hardware

    for flags, native in (({"avx2", "fma"}, False), ({"avx512f", "avx512_bf16"}, True),
                          ({"amx_bf16", "amx_tile"}, True), (set(), False)):
        monkeypatch.setattr(hardware, "cpu_flags", lambda flags=flags: frozenset(flags))
        assert hardware.has_native_bf16() is native, flags


def _bench_args(**overrides):
    import types
    args = dict(repeats=5, size=[(384, 1280)], train_size=(320, 896), train_rounds=2, peak_sizes="all",
                small_train_size=[(128, 384), (64, 192)], stage2_size=[(128, 384), (320, 896)],
                correlations=["shifted", "extract_patches"], data_batches=[1], data_parallel=[-1])
    args.update(overrides)
    return types.SimpleNamespace(**args)


def test_duration_estimate_reproduces_the_recorded_avx2_run():
    """The model prices the recorded command (as its code ran then: 5 repeats, 2 rounds at
    every size, every peak in a subprocess after the timing) at the recorded duration."""
    from tools.lab.bench.estimate import estimate_s, reference_rows
    from tools.lab.bench.rows import Selection
    with open(os.path.join(ROOT, "docs", "runs", "bench_amd_epyc_avx2_idle.json"), encoding="utf-8") as f:
        record = json.load(f)
    assert record["argv"][-1] == "bf16_epe,stage2,data,opencv"
    want = Selection("", record["argv"][-1] + ",users", with_emulated=False)  # no users group then
    args = _bench_args(skip_set=want.skip)
    got = estimate_s(args, want, rows=reference_rows(), sequential_children=True)
    assert got["unpriced"] == []
    assert got["total"] == pytest.approx(record["duration_s"], rel=0.01)
    # 1 round at 320x896 and the peak subprocesses beside the warm-ups cost less
    fewer = estimate_s(_bench_args(skip_set=want.skip, train_rounds=1, repeats=3, peak_sizes=None),
                       want, rows=reference_rows())
    assert fewer["total"] < got["total"] - 8 * 60
    assert set(fewer["groups"]) == {"start", "ceilings", "forward", "stage1 320x896",
                                    "stage1 128x384", "stage1 64x192"}


def test_peak_children_run_in_order_and_never_while_paused(monkeypatch):
    import threading
    import time as clock

    from tools.lab.bench import memory
    log, lock = [], threading.Lock()

    def fake_child(spec):
        with lock:
            log.append(("start", spec, paused[0]))
        clock.sleep(0.05)
        return float(len(spec))

    paused = [False]
    monkeypatch.setattr(memory, "run_peak_child", fake_child)
    children = memory.PeakChildren(["a:1", "bb:1", "ccc:2"])
    assert children.result("bb:1") == 4.0
    children.pause()
    paused[0] = True
    clock.sleep(0.2)  # the queue holds while paused
    started = len(log)
    paused[0] = False
    assert children.result("ccc:2") == 5.0  # result() resumes the queue
    assert [s for _, s, _ in log] == ["a:1", "bb:1", "ccc:2"] and started <= 3
    assert not any(was_paused for _, _, was_paused in log)
    with pytest.raises(KeyError):
        children.result("no:1")
