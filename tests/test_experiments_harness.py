"""flow2stereo_tf.demo (and tools/lab/runs): cached runs, atomic JSON files, provenance of records, the world.

Provenance is checked against facts obtained independently here: ``git`` run by the test,
/proc/cpuinfo read by the test, the imported modules' versions, the clock.
"""
import datetime
import errno
import json
import os
import platform
import subprocess
import sys
import time

import pytest

from flow2stereo_tf import atomic
from flow2stereo_tf.demo import cache, provenance, records, world
from flow2stereo_tf.errors import OutputError
from flow2stereo_tf.training import recipes
from tools.lab.runs import gather

TOOLS = os.path.join(provenance.REPO, "tools")


def _git(repo, *args):
    return subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True,
                          text=True).stdout


def _head():
    """This checkout's commit by git itself, or None where the tree is not a git checkout (CI
    runs a copy of the files), where provenance must say None too."""
    try:
        return _git(provenance.REPO, "rev-parse", "HEAD").strip()
    except subprocess.CalledProcessError:
        return None


# --------------------------------------------------------------------------------------
# cached runs
# --------------------------------------------------------------------------------------

def test_cached_computes_once_and_a_rerun_reads_the_done_file(tmp_path):
    calls = []

    def compute():
        calls.append(1)
        return {"flow": {"EPE-noc": 1.25}, "steps": 10}

    path = str(tmp_path / "run" / "done.json")
    assert cache.cached(path, compute) == {"flow": {"EPE-noc": 1.25}, "steps": 10}
    with open(path, encoding="utf-8") as f:
        assert json.load(f) == {"flow": {"EPE-noc": 1.25}, "steps": 10}
    assert cache.cached(path, compute) == {"flow": {"EPE-noc": 1.25}, "steps": 10}
    assert len(calls) == 1  # the re-run skipped the work


def test_interrupted_work_leaves_no_done_file_and_is_redone(tmp_path):
    path = str(tmp_path / "done.json")

    def interrupted():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cache.cached(path, interrupted)
    assert os.listdir(tmp_path) == []  # neither a done file nor a temporary one
    assert cache.cached(path, lambda: [1, 2]) == [1, 2]
    assert cache.cached(path, interrupted) == [1, 2]


def test_gather_reads_every_done_file_in_path_order(tmp_path):
    for name, value in (("b", 2), ("a", 1), ("c", 3)):
        atomic.write_json(str(tmp_path / name / "done.json"), {"v": value})
    (tmp_path / "d").mkdir()  # a run without a done file (interrupted): not a row
    assert gather(str(tmp_path / "*" / "done.json")) == [{"v": 1}, {"v": 2}, {"v": 3}]


# --------------------------------------------------------------------------------------
# atomic writes
# --------------------------------------------------------------------------------------

def test_a_failed_write_keeps_the_old_file_whole(tmp_path, monkeypatch):
    path = str(tmp_path / "record.json")
    atomic.write_json(path, {"old": True})
    with pytest.raises(ValueError):  # NaN is not JSON: refused half-way through the dump
        atomic.write_json(path, {"a": 1, "b": float("nan")})

    real_write = os.write

    def disk_fills(fd, data):  # the first bytes go out, then the disk is full
        real_write(fd, bytes(data[:8]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "write", disk_fills)
    with pytest.raises(OutputError, match="disk full"):
        atomic.write_json(path, {"new": True})
    monkeypatch.undo()
    with open(path, encoding="utf-8") as f:
        assert json.load(f) == {"old": True}
    assert os.listdir(tmp_path) == ["record.json"]


def test_read_json_default_only_for_a_missing_file(tmp_path):
    assert atomic.read_json(str(tmp_path / "none.json"), {"curve": []}) == {"curve": []}
    with pytest.raises(FileNotFoundError):
        atomic.read_json(str(tmp_path / "none.json"))


# --------------------------------------------------------------------------------------
# provenance
# --------------------------------------------------------------------------------------

def _cpuinfo(field):
    with open("/proc/cpuinfo", encoding="utf-8") as f:
        for line in f:
            if line.startswith(field):
                return line.split(":", 1)[1].strip()
    return None


def test_provenance_names_this_checkout_cpu_clock_and_versions():
    import cv2
    import keras
    import numpy
    import tensorflow

    before = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0)
    p = provenance.provenance(["tools/warm_teacher.py", "--steps", "10"])
    after = datetime.datetime.now(datetime.timezone.utc)
    assert set(p) == {"cpu", "date", "commit", "dirty", "command", "versions"}
    assert p["commit"] == _head()
    if p["commit"] is not None:
        assert len(p["commit"]) == 40 and isinstance(p["dirty"], bool)
    date = datetime.datetime.fromisoformat(p["date"])
    assert date.utcoffset() == datetime.timedelta(0) and before <= date <= after
    assert p["command"] == "python tools/warm_teacher.py --steps 10"
    assert p["versions"] == {"python": platform.python_version(), "tensorflow": tensorflow.__version__,
                             "keras": keras.__version__, "numpy": numpy.__version__,
                             "opencv": cv2.__version__}
    if os.path.isfile("/proc/cpuinfo"):
        assert p["cpu"]["model"] == _cpuinfo("model name")
        have = set(_cpuinfo("flags").split())
        assert p["cpu"]["flags"] == [f for f in ("amx_bf16", "amx_tile", "amx_int8", "avx512f",
                                                 "avx512_bf16", "avx512_vnni", "avx2", "fma")
                                     if f in have]
    assert p["cpu"]["cores"] == os.cpu_count()


def test_git_state_sees_tracked_changes_not_untracked_outputs(tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    _git(repo, "init", "-q")
    (repo / "code.py").write_text("x = 1\n")
    _git(repo, "add", "code.py")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    head = _git(repo, "rev-parse", "HEAD").strip()
    assert provenance.git_state(str(repo)) == {"commit": head, "dirty": False}
    (repo / "runs").mkdir()
    (repo / "runs" / "out.json").write_text("{}")  # an experiment's output
    assert provenance.git_state(str(repo)) == {"commit": head, "dirty": False}
    (repo / "code.py").write_text("x = 2\n")
    assert provenance.git_state(str(repo)) == {"commit": head, "dirty": True}
    assert provenance.git_state(str(tmp_path)) == {"commit": None, "dirty": None}


def test_command_line_quotes_and_names_scripts_relative_to_the_checkout():
    script = os.path.join(provenance.REPO, "tools", "bench.py")  # python -m tools.bench
    assert provenance.command_line([script, "--only", "a b"]) == "python -m tools.bench --only 'a b'"
    lab = os.path.join(provenance.REPO, "tools", "lab", "bench", "memory.py")
    assert provenance.command_line([lab, "x"]) == "python -m tools.lab.bench.memory x"
    loose = os.path.join(provenance.REPO, "setup.py")  # not in a package: a path
    assert provenance.command_line([loose, "sdist"]) == "python setup.py sdist"
    assert provenance.command_line(["/elsewhere/x.py"]) == "python /elsewhere/x.py"
    assert provenance.command_line([script], repo=None) == f"python {script}"
    main = os.path.join(provenance.REPO, "flow2stereo_tf", "cli", "__main__.py")
    assert provenance.command_line([main, "demo", "--quick"]) == "python -m flow2stereo_tf.cli demo --quick"
    assert provenance.command_line(["/usr/bin/flow2stereo", "demo"]) == "flow2stereo demo"


def test_write_record_stamps_every_copy(tmp_path, monkeypatch):
    monkeypatch.setattr(sys, "argv", [os.path.join(TOOLS, "x.py"), "--from-the-shell"])
    a, b = str(tmp_path / "a.json"), str(tmp_path / "docs" / "b.json")
    records.write_record([a, "", b], {"rows": [1]})
    with open(a, encoding="utf-8") as f:
        assert json.load(f)["provenance"]["command"] == "python -m tools.x --from-the-shell"
    # A tool's main(argv) called with its own arguments: the program stays sys.argv[0].
    records.write_record([a, "", b], {"rows": [1]}, ["--steps", "8"])
    for path in (a, b):
        with open(path, encoding="utf-8") as f:
            r = json.load(f)
        assert r["rows"] == [1] and r["provenance"]["command"] == "python -m tools.x --steps 8"
        assert r["provenance"]["commit"] == _head()


def test_a_tool_record_carries_provenance(tmp_path):
    """tools/experiments/branch_curves.py on a run without checkpoints: an empty curve, with provenance."""
    run, out = tmp_path / "L_p_sum_seed0", tmp_path / "curves.json"
    run.mkdir()
    env = dict(os.environ, PYTHONPATH=provenance.REPO)
    subprocess.run([sys.executable, "-m", "tools.experiments.branch_curves", str(run), "--out", str(out)],
                   check=True, capture_output=True, env=env, cwd=str(tmp_path))
    with open(out, encoding="utf-8") as f:
        r = json.load(f)
    assert r["runs"] == [{"run": "L_p_sum_seed0", "points": []}]
    assert r["provenance"]["command"] == f"python -m tools.experiments.branch_curves {run} --out {out}"
    assert r["provenance"]["commit"] == _head()
    assert abs(datetime.datetime.fromisoformat(r["provenance"]["date"]).timestamp() - time.time()) < 600


def test_an_installed_copy_runs_no_git_and_records_without_tensorflow(tmp_path):
    """A copy of the package outside any source tree (as pip installs it) names no commit and
    never runs git (a ``git`` first on PATH would leave a mark), and a record is written
    without importing TensorFlow or Keras."""
    import shutil
    site, bin_dir = tmp_path / "site", tmp_path / "bin"
    shutil.copytree(os.path.dirname(provenance.__file__).rsplit(os.sep, 1)[0],
                    site / "flow2stereo_tf", ignore=shutil.ignore_patterns("__pycache__"))
    bin_dir.mkdir()
    (bin_dir / "git").write_text(f"#!/bin/sh\ntouch {tmp_path / 'git_ran'}\nexit 1\n")
    (bin_dir / "git").chmod(0o755)
    code = ("import json, sys; from flow2stereo_tf.demo import provenance, records; "
            "r = records.write_record(sys.argv[1], {'x': 1}); "
            "print(json.dumps([provenance.REPO, r['provenance']['commit'], "
            "sorted(m for m in ('tensorflow', 'keras') if m in sys.modules)]))")
    env = dict(os.environ, PYTHONPATH=str(site), PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "r.json")], check=True,
                         capture_output=True, text=True, env=env, cwd=str(tmp_path)).stdout
    assert json.loads(out) == [None, None, []]
    assert not (tmp_path / "git_ran").exists()
    with open(tmp_path / "r.json", encoding="utf-8") as f:
        versions = json.load(f)["provenance"]["versions"]
    import keras
    import tensorflow
    assert versions["tensorflow"] == tensorflow.__version__ and versions["keras"] == keras.__version__


# --------------------------------------------------------------------------------------
# the world
# --------------------------------------------------------------------------------------

def test_the_world_is_rendered_once(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(world, "render_world", lambda out, **kw: calls.append((out, kw)))
    scale = recipes.get_scale("tiny")
    target = str(tmp_path / "world")
    assert world.ensure_world(target, scale, seed=7, correspondences="none", workers=2) == target
    (out, kw), = calls
    assert out == target and kw["scenes"] == 3 and kw["size"] == (64, 192) and kw["seed"] == 7
    assert kw["correspondences"] == "none" and kw["workers"] == 2
    os.makedirs(target)
    with open(os.path.join(target, "world.json"), "w", encoding="utf-8") as f:
        f.write("{}")
    world.ensure_world(target, scale, seed=7)
    assert len(calls) == 1


@pytest.mark.parametrize("tool", ["tools.stage2_variants", "tools.stage2_references",
                                  "tools.experiments.stereo_bias", "tools.experiments.patch_geometry"])
def test_every_name_equals_path_option_takes_a_name_and_gives_an_absolute_path(tool, tmp_path, capsys,
                                                                             monkeypatch):
    """The tools' NAME=PATH options share one parser: a missing name, '=' or path is an argparse error
    (exit 2, naming the text), and a relative path becomes absolute against the working directory."""
    import argparse
    import importlib

    from tools.lab.options import named_path

    monkeypatch.chdir(tmp_path)
    assert named_path("L_p=runs/x") == ("L_p", os.path.join(str(tmp_path), "runs", "x"))
    assert named_path("a=b=c") == ("a", os.path.join(str(tmp_path), "b=c"))  # the first '=' splits
    for bad in ("runs/x", "=runs/x", "L_p="):
        with pytest.raises(argparse.ArgumentTypeError, match="NAME=PATH"):
            named_path(bad)
    option = {"tools.stage2_variants": ["--out", ".", "--teacher"],
              "tools.stage2_references": ["--out", ".", "--teacher"],
              "tools.experiments.stereo_bias": ["--model"],
              "tools.experiments.patch_geometry": ["--targets"]}[tool]
    with pytest.raises(SystemExit) as e:
        importlib.import_module(tool).main(["--world", ".", *option, "no_equals_sign"])
    assert e.value.code == 2
    assert "no_equals_sign" in capsys.readouterr().err
