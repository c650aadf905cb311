"""tools/bench.py --json: the schema of a tiny smoke run (no timing assertions)."""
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


def test_bench_json_schema(tmp_path):
    out = tmp_path / "bench.json"
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="2")
    res = subprocess.run([sys.executable, os.path.join(ROOT, "tools", "bench.py"),
                          "--only", "conv_ceiling,forward_fp32", "--size", "64x128",
                          "--repeats", "1", "--json", str(out)],
                         capture_output=True, text=True, timeout=300, env=env, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-3000:]
    data = json.loads(out.read_text(), parse_constant=_reject_nan)

    assert isinstance(data["device"], str) and data["device"]
    assert isinstance(data["tf_version"], str) and data["tf_version"]
    assert isinstance(data["cpu_flags"], list) and set(data["cpu_flags"]) <= KNOWN_FLAGS
    assert "peak_mb_method" in data  # null here: no stage-1 row ran
    rows = {r["id"]: r for r in data["rows"]}
    assert len(rows) == len(data["rows"])
    assert set(rows) == {"conv_ceiling_fp32", "forward_fp32_64x128"}  # --only, and the size run
    for r in data["rows"]:
        assert set(r) == ROW_KEYS
        for key in ("ms", "gflops", "ceiling_ratio", "peak_mb", "value"):
            assert r[key] is None or _positive(r[key]), (r["id"], key, r[key])
        assert r["id"] in res.stdout  # every JSON row is a printed row

    ceiling, fwd = rows["conv_ceiling_fp32"], rows["forward_fp32_64x128"]
    assert _positive(ceiling["gflops"]) and _positive(ceiling["ms"])
    assert _positive(fwd["ms"]) and _positive(fwd["gflops"]) and _positive(fwd["ceiling_ratio"])
    assert fwd["ceiling_ratio"] == pytest.approx(fwd["gflops"] / ceiling["gflops"], rel=1e-3, abs=1e-4)
