"""tools/reproduce_ablation.py trains each Table 3 row from the teacher the paper's row names.

The reference is Table 3 itself, its checkmarks copied here row by row; the script's configs
are inspected as it builds them (training, targets and evaluation replaced by recorders).
"""
import importlib
import os
import sys

import pytest

from tools.lab.claims import table3_claims

# Table 3 of the paper: (L_q, L_t, self-supervision variant) of rows 1-9 (L_p is in every row).
# A stage-2 row's L_q / L_t checkmarks are those of the teacher it was trained from.
PAPER_TABLE3 = {1: (False, False, None), 2: (True, False, None), 3: (False, True, None),
                4: (True, True, None), 5: (False, False, "v1"), 6: (False, False, "v2"),
                7: (False, False, "v3"), 8: (True, True, "v3"), 9: (True, True, "v4")}


@pytest.fixture(scope="module")
def tool():
    return importlib.import_module("tools.reproduce_ablation")


def _losses(cfg):
    """(L_q on, L_t on) of a teacher config."""
    return cfg.loss.weight_quadrilateral > 0, cfg.loss.weight_triangle > 0


def test_plan_is_the_papers_rows(tool):
    assert [p[0] for p in tool.PLAN] == sorted(PAPER_TABLE3)
    for row, _, stage, cfg_name, teacher in tool.PLAN:
        wq, wt, variant = PAPER_TABLE3[row]
        assert stage == (1 if variant is None else 2), row
        if variant is None:
            assert teacher is None and cfg_name.startswith("stage1_"), row
        else:
            assert cfg_name == f"stage2_{variant}", row
            assert PAPER_TABLE3[teacher] == (wq, wt, None), (row, teacher)
            assert teacher < row  # trained before its students


@pytest.mark.parametrize("scale_name", ["tiny", "paper"])
def test_built_configs_train_each_student_from_its_rows_teacher(tool, tmp_path, scale_name):
    from flow2stereo_tf.training.recipes import get_scale
    scale = None if scale_name == "paper" else get_scale(scale_name)
    out = str(tmp_path)
    configs = {r: tool.row_config(r, scale, "/data/world", out, 0) for r in PAPER_TABLE3}
    teacher_of_run = {tool.run_dir(out, r): r for r in PAPER_TABLE3 if PAPER_TABLE3[r][2] is None}
    assert len(set(map(tool.run_dir, [out] * 9, PAPER_TABLE3))) == 9  # one folder per row
    for row, (wq, wt, variant) in PAPER_TABLE3.items():
        cfg = configs[row]
        if variant is None:
            assert cfg.train.stage == 1 and _losses(cfg) == (wq, wt), row
            continue
        ss = cfg.self_supervision
        assert cfg.train.stage == 2 and ss.init_from_teacher, row
        teacher = teacher_of_run[ss.teacher_checkpoint]
        assert _losses(configs[teacher]) == (wq, wt), (row, teacher)
        assert ss.targets_dir == os.path.join(out, "targets_" + os.path.basename(ss.teacher_checkpoint))
        if scale is not None:
            assert cfg.train.init_checkpoint == ss.teacher_checkpoint
        # The variant's defining keys (configs/stage2_v*.ini).
        assert ss.distinguish_occlusion == (variant == "v1"), row
        assert (ss.scale_probability > 0) == (variant in ("v3", "v4")), row
        assert ss.geometric_constraints == (variant == "v4"), row
    steps = {c.train.steps for c in configs.values()}
    assert steps == ({400000, 300000} if scale is None else {scale.teacher_steps, scale.student_steps})


def _metrics(epe):
    return {"flow": {"EPE-all": epe, "EPE-noc": epe / 2, "EPE-occ": epe * 3},
            "stereo": {"D1-all": epe * 10}}


def test_tiny_run_trains_students_after_their_teacher_and_records_it(tool, tmp_path, monkeypatch):
    calls = []

    def train_run(cfg, run, **_):
        calls.append(("train", run, cfg))
        os.makedirs(run, exist_ok=True)

    def teacher_targets(teacher, root, out_dir, splits, **_):
        calls.append(("targets", teacher, out_dir))

    monkeypatch.setattr(tool, "train_run", train_run)
    monkeypatch.setattr(tool, "teacher_targets", teacher_targets)
    monkeypatch.setattr(tool, "evaluate", lambda run, samples, cfg, name, dataset: _metrics(
        1.0 + len(calls) / 10))
    monkeypatch.setattr(tool, "ensure_world", lambda *a, **k: "/data/world")
    monkeypatch.setattr(tool, "eval_samples", lambda *a: [])
    monkeypatch.setattr(tool, "cached_baselines", lambda *a: {"zero_flow": _metrics(5.0),
                                                              "opencv": _metrics(2.0)})
    tables = []
    monkeypatch.setattr(tool, "write_all", lambda out, name, rows, title: tables.append(rows))
    monkeypatch.setattr(tool, "format_table", lambda rows, title: title)
    monkeypatch.setattr(sys, "argv", ["reproduce_ablation.py", "--scale", "tiny", "--out", str(tmp_path)])
    tool.main()

    trained = [(run, cfg) for kind, run, cfg in calls if kind == "train"]
    assert len(trained) == 9
    losses_of = {run: _losses(cfg) for run, cfg in trained if cfg.train.stage == 1}
    for i, (run, cfg) in enumerate(trained):
        if cfg.train.stage == 1:
            continue
        ss = cfg.self_supervision
        wq, wt, variant = PAPER_TABLE3[i + 1]
        assert losses_of[ss.teacher_checkpoint] == (wq, wt), run
        # the teacher's targets were written before this student trained, into its targets_dir
        assert calls.index(("targets", ss.teacher_checkpoint, ss.targets_dir)) < calls.index(
            ("train", run, cfg))
    assert sum(kind == "targets" for kind, *_ in calls) == 2  # once per teacher of students

    from flow2stereo_tf.atomic import read_json
    record = read_json(os.path.join(tmp_path, "ablation.json"))
    teachers = {p["row"]: p["teacher"] for p in record["plan"]}
    assert teachers == {1: None, 2: None, 3: None, 4: None, 5: "L_p", 6: "L_p", 7: "L_p",
                        8: "L_p+L_q+L_t", 9: "L_p+L_q+L_t"}
    labels = [label for label, _ in tables[0]]
    assert "row 7: stage 2 v3 from L_p (teacher row 1)" in labels
    assert "row 8: stage 2 v3 from L_p+L_q+L_t (teacher row 4)" in labels


def test_table3_claims_compare_the_rows_the_paper_compares():
    epe = {"L_p": 5.0, "L_p+L_q": 4.0, "L_p+L_t": 6.0, "L_p+L_q+L_t": 4.5,
           "v1 from L_p": 3.0, "v2 from L_p": 3.1, "v3 from L_p": 2.9,
           # the final model is worse than v1 / v2 of the L_p teacher: row 7 vs 5, 6 still holds
           "v3 from L_p+L_q+L_t": 3.5, "v4 from L_p+L_q+L_t": 3.4}
    holds = [c["holds"] for c in table3_claims({k: _metrics(v) for k, v in epe.items()})]
    # rows 2-4 vs 1 (EPE-noc); row 8 vs 4 (-22 %); 7 vs 5, 6; 9 vs 8; 8 vs 7; D1 4 vs 1; D1 8 vs 1
    assert holds == [True, False, True, True, True, False, False, True, True]


def _readme_ablation_argv():
    """The arguments of README's ``python -m tools.reproduce_ablation`` line, its $K expanded."""
    import shlex
    readme = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")
    with open(readme, encoding="utf-8") as f:
        lines = f.read().splitlines()
    k = [line.split("=", 1)[1] for line in lines if line.startswith("K=")]
    runs = [line for line in lines if line.startswith("python -m tools.reproduce_ablation ")]
    assert len(k) == 1 and len(runs) == 1, (k, runs)
    return shlex.split(runs[0].split("#")[0].replace("$K", k[0]))[3:]


def _mock_paper_pieces(tool, monkeypatch, calls):
    """Training, targets and scoring replaced by recorders; the score depends on the dataset."""
    def train_run(cfg, run, **_):
        calls.append(("train", run, cfg))
        os.makedirs(run, exist_ok=True)

    monkeypatch.setattr(tool, "train_run", train_run)
    monkeypatch.setattr(tool, "teacher_targets", lambda *a, **k: None)
    monkeypatch.setattr(tool, "eval_samples", lambda root, dataset: [(root, dataset)])
    epe = {"kitti2015": 2.0, "kitti2012": 1.0}
    monkeypatch.setattr(tool, "evaluate", lambda run, samples, cfg, name, dataset: _metrics(
        epe[samples[0][1]]))
    monkeypatch.setattr(tool, "cached_baselines", lambda path, samples, *a: {
        "zero_flow": _metrics(5.0), "opencv": _metrics(3.0)})
    monkeypatch.setattr(tool, "write_all", lambda *a, **k: None)
    monkeypatch.setattr(tool, "format_table", lambda rows, title: title)


def test_the_readmes_table3_command_runs_every_row(tool, tmp_path, monkeypatch, capsys):
    calls = []
    _mock_paper_pieces(tool, monkeypatch, calls)
    argv = _readme_ablation_argv()
    argv[argv.index("--out") + 1] = str(tmp_path / "ablation")
    monkeypatch.setattr(sys, "argv", ["reproduce_ablation.py", *argv, "--set", "train.strategy=mirrored"])
    assert tool.main() in (0, None)
    trained = [cfg for kind, _, cfg in calls if kind == "train"]
    assert len(trained) == 9 and {c.train.strategy for c in trained} == {"mirrored"}
    assert {c.data.root for c in trained} == {"/data/kitti2012,/data/kitti2015"}


@pytest.mark.parametrize("argv, named", [
    (["--scale", "paper"], "--root"),
    (["--scale", "paper", "--root", "/data/kitti2012,/data/kitti2015"], "--eval-root"),
    (["--scale", "tiny", "--set", "train.nope=1"], "nope"),
    (["--scale", "tiny", "--set", "train.steps"], "SECTION.KEY=VALUE"),
])
def test_a_bad_combination_is_one_line(tool, tmp_path, monkeypatch, capsys, argv, named):
    calls = []
    _mock_paper_pieces(tool, monkeypatch, calls)
    monkeypatch.setattr(tool, "ensure_world", lambda *a, **k: "/data/world")
    monkeypatch.setattr(sys, "argv", ["reproduce_ablation.py", *argv, "--out", str(tmp_path / "out")])
    assert tool.main() == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and named in err, err
    assert not calls
    if argv[1] == "paper":
        assert not os.path.exists(tmp_path / "out")  # refused before anything is written


def test_the_evaluation_cache_is_kept_per_evaluated_dataset(tool, tmp_path, monkeypatch):
    calls = []
    _mock_paper_pieces(tool, monkeypatch, calls)
    common = ["--scale", "paper", "--root", "/k", "--out", str(tmp_path)]
    from flow2stereo_tf.atomic import read_json
    epe = {}
    for dataset, root in (("kitti2015", "/k15"), ("kitti2012", "/k12")):
        monkeypatch.setattr(sys, "argv", ["reproduce_ablation.py", *common, "--eval-root", root,
                                          "--eval-dataset", dataset])
        assert tool.main() in (0, None)
        record = read_json(os.path.join(tmp_path, "ablation.json"))
        epe[dataset] = record["results"]["v3 from L_p+L_q+L_t"]["flow"]["EPE-all"]
    assert epe == {"kitti2015": 2.0, "kitti2012": 1.0}  # each dataset's own score, not a cached one


def test_ctrl_c_is_one_line_and_the_shells_status(tool, tmp_path, monkeypatch, capsys):
    import signal

    from flow2stereo_tf.errors import TrainingInterrupted
    calls = []
    _mock_paper_pieces(tool, monkeypatch, calls)

    def interrupted(cfg, run, **_):
        raise TrainingInterrupted(f"interrupted by SIGINT at step 3; saved {run}/checkpoints/ckpt-3",
                                  signal.SIGINT, 3, "ckpt-3")
    monkeypatch.setattr(tool, "train_run", interrupted)
    monkeypatch.setattr(sys, "argv", ["reproduce_ablation.py", "--scale", "paper", "--root", "/k",
                                      "--eval-root", "/k15", "--out", str(tmp_path)])
    assert tool.main() == 130
    err = capsys.readouterr().err.strip()
    mine = [line for line in err.splitlines() if not line.startswith("[ablation]")]  # not the log
    assert len(mine) == 1 and "step 3" in mine[0] and "Traceback" not in err, err
