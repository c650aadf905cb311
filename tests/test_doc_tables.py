"""The marked blocks of README.md and docs/*.md are what their records give, and the block
machinery and renderers do what they say (hand-written expectations)."""
import json
import os
import re
import shutil

import pytest

from flow2stereo_tf.errors import DataError
from tools.lab import doc_tables as dt

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def fill_tool():
    from tools.dev import fill_experiment_tables
    return fill_experiment_tables


def test_every_marked_block_matches_its_record(fill_tool):
    assert dt.stale_blocks(ROOT, fill_tool.BLOCKS) == []


def test_every_marker_in_the_docs_is_written_by_a_record(fill_tool):
    assert dt.unregistered_markers(ROOT, fill_tool.BLOCKS, fill_tool.PROSE_BLOCKS) == []


def test_check_mode_fails_on_an_edited_number(fill_tool, tmp_path):
    """Copy the docs, change one digit inside a marked table: --check's logic must name it."""
    for sub in ("docs", "tools"):
        shutil.copytree(os.path.join(ROOT, sub), tmp_path / sub)
    shutil.copy(os.path.join(ROOT, "README.md"), tmp_path / "README.md")
    readme = (tmp_path / "README.md").read_text()
    block = dt.block_text(readme, "demo-table")
    number = re.search(r"\b\d+\.\d\d\b", block).group(0)  # the first metric of the table
    edited = f"{float(number) + 0.01:.2f}"
    (tmp_path / "README.md").write_text(readme.replace(block, block.replace(number, edited, 1)))
    stale = dt.stale_blocks(str(tmp_path), fill_tool.BLOCKS)
    assert stale == ["README.md: <!-- demo-table --> differs from demo_summary.json"]
    dt.fill(str(tmp_path), fill_tool.BLOCKS)
    assert dt.stale_blocks(str(tmp_path), fill_tool.BLOCKS) == []
    assert (tmp_path / "README.md").read_text() == readme


def test_check_mode_fails_on_a_changed_record(fill_tool, tmp_path):
    shutil.copytree(os.path.join(ROOT, "docs"), tmp_path / "docs")
    shutil.copy(os.path.join(ROOT, "README.md"), tmp_path / "README.md")
    path = tmp_path / "docs" / "runs" / "demo_summary_zen5.json"
    record = json.loads(path.read_text())
    record["seconds"] = 1200.0
    path.write_text(json.dumps(record))
    stale = dt.stale_blocks(str(tmp_path), fill_tool.BLOCKS)
    assert "README.md: <!-- demo-time-zen5 --> differs from demo_summary_zen5.json" in stale
    assert any(s.startswith("docs/performance.md: <!-- measured-on -->") for s in stale)


def test_replace_block_keeps_lines_and_inline_cells():
    text = "a\n<!-- t -->\nold\n<!-- end t -->\nb <!-- c -->1 s<!-- end c --> c\n"
    text = dt.replace_block(text, "t", "| x |\n")
    text = dt.replace_block(text, "c", "2 s")
    assert text == "a\n<!-- t -->\n| x |\n<!-- end t -->\nb <!-- c -->2 s<!-- end c --> c\n"


def test_markers_need_their_end():
    assert dt.markers_in("<!-- a -->x<!-- end a --> <!-- b -->\ny\n<!-- end b -->") == ["a", "b"]
    with pytest.raises(DataError):
        dt.markers_in("<!-- a -->\nx\n")
    with pytest.raises(DataError):
        dt.block_text("no markers here", "a")


def test_minutes():
    assert dt.minutes(668.0) == "11.1 min (668 s)"
    assert dt.minutes(90) == "1.5 min (90 s)"


@pytest.mark.parametrize("cpu, kind", [
    ("Intel(R) Xeon(R) Processor [amx_bf16 amx_tile avx512f avx2 fma]", "amx"),
    ("Intel Xeon [avx512f avx512_vnni avx2 fma]", "avx512"),
    ("AMD EPYC, 2 cores [avx2 fma] (no AVX-512, no AMX)", "avx2"),
    ("Some CPU [sse4_2]", "other"),
    ({"model": "AMD EPYC", "flags": ["avx2", "fma"]}, "avx2"),
    ("not recorded", "unknown"),
])
def test_cpu_kind_from_flags(cpu, kind):
    assert dt.cpu_kind({"provenance": {"cpu": cpu}}) == kind


def test_cpu_kind_falls_back_to_what_the_docs_state():
    rec = {"provenance": {"cpu": "not recorded", "cpu_stated_in_docs": "the 2-core AMX Xeon"}}
    assert dt.cpu_kind(rec) == "amx"
    assert dt.cpu_kind({"provenance": {"cpu": "not recorded"}}) == "unknown"
@pytest.mark.parametrize("flags", [("amx_bf16", "amx_tile", "avx512f", "avx2"), ("amx_tile", "avx512f"),
                                   ("avx512f", "avx2"), ("avx2", "fma"), ()])
def test_a_records_kind_is_the_one_hardware_gives_those_flags(flags, monkeypatch):
    from flow2stereo_tf import hardware
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset(flags))
    record = {"provenance": {"cpu": {"model": "x", "flags": list(flags)}}}
    assert dt.cpu_kind(record) == hardware.machine_kind(gpu=False)
    assert {k for k, _ in dt.CPU_KINDS} <= set(hardware.KINDS)


def _bench(cpu, rows):
    return {"provenance": {"cpu": cpu}, "rows": [{"id": i, "ms": ms} for i, ms in rows]}


def test_measured_on_table_by_hand():
    names = ("demo.json", "x1.json", "x2.json", "zen5.json", "epyc.json")
    records = [{"seconds": 600.0, "preset": "default",
                "provenance": {"cpu": {"model": "Xeon", "flags": ["amx_bf16", "avx512f"]}}},
               _bench("Xeon [amx_bf16 amx_tile avx512f]", [("stage1_step_fp32_64x192", 440.4)]),
               _bench("Xeon [amx_bf16 amx_tile avx512f]", [("stage1_step_fp32_64x192", 450.6)]),
               {"seconds": 297.0, "preset": "default", "shared_cpu": False,
                "provenance": {"cpu": {"model": "EPYC", "flags": ["avx512f", "avx512_bf16", "avx2"]}}},
               _bench("EPYC [avx2 fma]", [("forward_fp32_384x1280", 667.6),
                                          ("stage1_step_fp32_64x192", 1040.5)])]
    lines = dt.measured_on_table(names, "runs/")(records).splitlines()
    assert len(lines) == 6
    amx, bf16, avx512, avx2 = lines[2:]
    assert amx == ("| Intel Xeon with AMX (and AVX-512) | 10.0 min (600 s) ([demo.json](runs/demo.json)) "
                   "| not measured | 440-451 ms ([x1.json](runs/x1.json), [x2.json](runs/x2.json)) |")
    assert bf16 == ("| AVX-512 with AVX512_BF16, without AMX, e.g. AMD EPYC (Zen 5) | 5.0 min (297 s) "
                    "([zen5.json](runs/zen5.json)) | not measured | not measured |")
    assert avx512 == "| Intel Xeon with AVX-512, without AMX | not measured | not measured | not measured |"
    assert avx2 == ("| AVX2-only CPU, e.g. AMD EPYC (Zen 3) | not measured | 668 ms ([epyc.json](runs/epyc.json)) "
                    "| 1040 ms ([epyc.json](runs/epyc.json)) |")


def test_bench_table_by_hand():
    record = {"provenance": {"cpu": "C [avx2]", "date": "D", "command": "python tools/bench.py"},
              "rows": [{"id": "a", "label": "  step", "ms": 1234.56, "gflops": 78.9, "ceiling_ratio": 0.513,
                        "peak_mb": 900.4, "value": None, "unit": None, "note": "n"},
                       {"id": "b", "label": "speed-up", "ms": None, "gflops": None, "ceiling_ratio": None,
                        "peak_mb": None, "value": 1.0756, "unit": "x", "note": ""}]}
    lines = dt.bench_table([record]).splitlines()
    assert lines[2] == "| step | 1235 | 79 | 51% | 900 |  | n |"
    assert lines[3] == "| speed-up |  |  |  |  | 1.08x |  |"
    assert lines[-1] == "C [avx2]; D; recorded command: `python tools/bench.py`"


def test_missing_record_is_one_clear_error(tmp_path):
    (tmp_path / "docs" / "runs").mkdir(parents=True)
    with pytest.raises(DataError, match="record not found"):
        dt.load_records(str(tmp_path), ["absent.json"])


def test_stage1_step_table_by_hand():
    rows = [{"id": "stage1_ceiling_fp32_64x192", "ms": None, "gflops": 280.4},
            {"id": "stage1_step_fp32_64x192", "ms": 477.9, "gflops": 146.5, "ceiling_ratio": 0.5223},
            {"id": "stage1_step_bf16_64x192", "ms": 286.2, "gflops": 244.6},
            {"id": "stage1_bf16_speedup_64x192", "value": 1.6696},
            {"id": "stage1_step_fp32_128x384", "ms": 1566.0, "gflops": 178.8, "ceiling_ratio": 0.6198}]
    lines = dt.stage1_step_table([{"rows": rows}]).splitlines()
    assert lines[0] == ("| stage-1 step | fp32 ms | fp32 GFLOP/s | conv ceiling GFLOP/s | fp32 of the ceiling "
                        "| bf16 ms | bf16 speed-up |")
    assert lines[2] == "| 64x192 | 478 | 146 | 280 | 52% | 286 | 1.67x |"
    assert lines[3] == "| 128x384 | 1566 | 179 |  | 62% |  |  |"


def test_demo_time_names_the_kind_of_cpu():
    amx = {"seconds": 668.0, "provenance": {"cpu": "X [amx_bf16 amx_tile avx512f]"}}
    epyc = {"seconds": 1397.0, "provenance": {"cpu": "AMD EPYC [avx2 fma]"}}
    blank = {"seconds": 60.0, "provenance": {"cpu": "not recorded"}}
    assert dt.demo_time([amx]) == "11.1 min (668 s) on an Intel Xeon with AMX"
    assert dt.demo_time([epyc]) == "23.3 min (1397 s) on an AVX2-only CPU"
    assert dt.demo_time([blank]) == "1.0 min (60 s) on a CPU its record does not name"
    shared = {"seconds": 873.0, "shared_cpu": True,
              "provenance": {"cpu": {"model": "X", "flags": ["amx_bf16", "amx_tile"], "cores": 2}}}
    assert dt.demo_time([shared]) == ("14.6 min (873 s) on an Intel Xeon with AMX (2 cores) "
                                      "(at most: its cores were shared with other jobs)")


def test_docs_quote_a_recorded_command_without_the_scratch_path():
    """The record keeps its command as run; the table under it names the folder under runs/."""
    record = {"provenance": {"cpu": "C [avx2]", "date": "D",
                             "command": "python tools/bench.py --json /work/runs/s3/idle.json --out /tmp/x"},
              "rows": [{"id": "a", "label": "forward of the step", "ms": 109.0, "value": 0.2412,
                        "unit": "of step"}]}
    lines = dt.bench_table([record]).splitlines()
    assert lines[2] == "| forward of the step | 109 |  |  |  | 0.24 of step |  |"
    assert lines[-1] == "C [avx2]; D; recorded command: `python tools/bench.py --json runs/s3/idle.json --out runs/x`"
    assert dt.doc_command("x --record docs/runs/a.json --warm runs/w") == "x --record docs/runs/a.json --warm runs/w"


def _metrics(epe_all, epe_noc, epe_occ, fl_noc, s_noc, d1):
    return {"flow": {"EPE-all": epe_all, "EPE-noc": epe_noc, "EPE-occ": epe_occ, "Fl-noc": fl_noc},
            "stereo": {"EPE-noc": s_noc, "D1-all": d1}}


def test_warm_teacher_table_sums_the_training_minutes():
    record = {"baselines": {"zero_flow": _metrics(5.0, 4.0, 10.0, 40.0, 5.0, 60.0),
                            "opencv": _metrics(2.5, 1.25, 7.0, 9.0, 1.1, 13.0)},
              "curve": [{"steps": 500, "train_seconds": 570.0, "masks": False, **_metrics(3.8, 2.4, 9.3, 20.3, 1.5, 16.5)},
                        {"steps": 1000, "train_seconds": 960.0, "masks": True, **_metrics(3.0, 1.8, 7.6, 13.1, 1.2, 11.6)}]}
    lines = dt.warm_teacher_table([record]).splitlines()
    assert lines[2] == "| zero flow | | | 5.00 | 4.00 | 10.00 | 40.0 % | 5.00 | 60.0 % |"
    assert lines[4] == "| step 500 | off | 10 | 3.80 | 2.40 | 9.30 | 20.3 % | 1.50 | 16.5 % |"
    assert lines[5].startswith("| step 1000 | on | 26 |")  # (570 + 960) / 60 = 25.5 min


def test_occlusion_breakdown_groups_students_under_their_teacher():
    def model(path, noc, inside, outside):
        return {"model": path, "regions": {"noc": {"EPE": noc, "share": 0.8}, "occ-in-frame": {"EPE": inside, "share": 0.05},
                                           "occ-out-of-frame": {"EPE": outside, "share": 0.15}}}
    record = {"models": [model("runs/constraints/L_p_sum_seed0", 1.0, 5.0, 8.0),
                         model("runs/stage2/L_p_v3_seed0_1000steps", 1.0, 4.0, 6.0),
                         model("runs/stage2/L_p_v1_seed0_300steps", 1.1, 5.5, 7.2)]}
    lines = dt.occlusion_breakdown_table([record]).splitlines()
    assert lines[0] == ("| model | noc (80.0 %) | occluded in frame (5.0 %) | occluded out of frame (15.0 %) |")
    assert lines[2:] == ["| teacher L_p (branch seed 0) | 1.000 | 5.000 | 8.000 |",
                         "| v1 | 1.100 | 5.500 (+10 %) | 7.200 (-10.0 %) |",
                         "| v3, 1000 steps | 1.000 | 4.000 (-20 %) | 6.000 (-25.0 %) |"]


def test_synthetic_presets_table_in_preset_order():
    def world(difficulty, mean):
        return {"root": difficulty, "world": {"difficulty": difficulty, "scenes": 10},
                "statistics": {"flow_magnitude": {"mean": mean, "p90": 2 * mean, "p99": 3 * mean, "max": 4 * mean},
                               "disparity": {"mean": 8.0, "max": 30.25}, "flow_occluded_fraction": 0.192,
                               "flow_outside_fraction": 0.159, "disp_occluded_fraction": 0.065,
                               "moving_object_fraction": 0.193, "textureless_fraction_image": 0.384}}
    lines = dt.synthetic_presets_table([{"worlds": [world("hard", 30.0), world("easy", 4.0)]}]).splitlines()
    assert lines[2] == "| easy | 10 | 4.0 / 8.0 / 12.0 / 16 | 8.0 / 30.2 | 19.2 % | 15.9 % | 6.5 % | 19.3 % | - / 38.4 % |"
    assert lines[3].startswith("| hard | 10 | 30.0 / 60.0 / 90.0 / 120 |")


def _stage2_row(variant, teacher, seed, occ, bins=None, **extra):
    flow = {"EPE-noc": 1.0, "EPE-occ": occ, "EPE-all": 2.0, "Fl-noc": 10.0}
    row = {"variant": variant, "teacher": teacher, "seed": seed, "steps": 300, "batch": 4,
           "lever": "", "flow": flow, "stereo": {"EPE-noc": 0.5, "D1-all": 5.0}, **extra}
    if bins:
        row["occlusion_split"] = {"out-of-frame bins": {
            name: {"EPE": e, "share": s} for name, (e, s) in bins.items()}}
    return row


def test_stage2_control_table_changes_against_the_control_of_the_same_length():
    from tools.lab.result_tables import stage2_control_table
    teacher = {"loss": "L_p", "checkpoint": "/t", "flow": {"EPE-noc": 1.0, "EPE-occ": 12.0,
               "EPE-all": 2.0, "Fl-noc": 10.0}, "stereo": {"EPE-noc": 0.5, "D1-all": 5.0}}
    record = {"teachers": [teacher], "fills": [], "students": [
        _stage2_row("control", "L_p", 0, 10.0), _stage2_row("control", "L_p", 1, 10.0),
        _stage2_row("v3", "L_p", 0, 6.0), _stage2_row("v3", "L_p", 1, 8.0),
        _stage2_row("v3", "oracle", 0, 5.0, init="/t"),
        _stage2_row("v3", "oracle", 0, 1.0, init="/another")]}   # not this teacher's
    lines = stage2_control_table(record).splitlines()
    assert len(lines) == 6
    assert lines[3].startswith("|   control: stage 1 continued (300 steps, batch 4) | 2 | 1.000 ± 0.000 | 10.000 ± 0.000 |")
    # v3: mean 7, half the range 1, -30 % against the control's 10 (not the teacher's 12)
    assert lines[4].startswith("|   v3 (300 steps, batch 4) | 2 | 1.000 ± 0.000 (+0.0%) | 7.000 ± 1.000 (-30.0%) |")
    assert lines[5].startswith("|   oracle v3 (300 steps, batch 4) | 1 | 1.000 (+0.0%) | 5.000 (-50.0%) |")


def test_out_of_frame_bins_table_sets_the_evaluated_shares_beside_the_posed_ones():
    from tools.lab.result_tables import out_of_frame_bins_table
    bins = {"0-2": (4.0, 0.5), ">=10": (30.0, 0.5)}
    teacher = {"loss": "L_p", "checkpoint": "/t",
               **{k: v for k, v in _stage2_row("x", "L_p", 0, 1.0, bins).items()
                  if k == "occlusion_split"}}
    record = {"teachers": [teacher], "students": [
        _stage2_row("v3", "L_p", 0, 1.0, {"0-2": (3.0, 0.5), ">=10": (20.0, 0.5)}),
        _stage2_row("v3", "L_p", 1, 1.0, {"0-2": (5.0, 0.5), ">=10": (24.0, 0.5)})],
        "patch_bins": [{"targets": "L_p", "patch": [45, 136], "crop": [64, 192],
                        "bins": {"0-2": {"share": 0.9}, ">=10": {"share": 0.1}}}]}
    lines = out_of_frame_bins_table(record).splitlines()
    assert lines[2] == "| teacher L_p | - | 4.000 | 30.000 |"
    assert lines[3] == "|   v3 (300 steps, batch 4) | 2 | 4.000 ± 1.000 | 22.000 ± 2.000 |"
    assert lines[4] == "| share of the out-of-frame pixels (evaluation) | | 50.0 % | 50.0 % |"
    assert lines[5] == ("| share of the patch's hallucinated pixels (L_p targets, patch 45x136 of "
                        "crop 64x192) | | 90.0 % | 10.0 % |")
