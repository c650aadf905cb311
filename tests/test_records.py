"""Every record in docs/runs names where it comes from: CPU (model and flags), date, commit,
command and package versions - each one present, or marked "not recorded" with a note."""
import glob
import json
import os
import re
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RECORDS = sorted(glob.glob(os.path.join(ROOT, "docs", "runs", "*.json")))
FIELDS = ("cpu", "date", "commit", "command", "versions")
NOT_RECORDED = "not recorded"


def provenance_problems(record: dict) -> list:
    """What is missing or unmarked in ``record["provenance"]`` (empty when it is complete)."""
    prov = record.get("provenance")
    if not isinstance(prov, dict):
        return ["no provenance object"]
    problems = []
    unmarked_gaps = False
    for field in FIELDS:
        value = prov.get(field)
        if value == NOT_RECORDED:
            unmarked_gaps = True
        elif value in (None, "", {}, []):
            problems.append(f"{field} is missing (give it, or mark it {NOT_RECORDED!r})")
    cpu = prov.get("cpu")
    if isinstance(cpu, str) and cpu != NOT_RECORDED and not re.search(r"\[[a-z0-9_ ]+\]", cpu):
        problems.append(f"cpu {cpu!r} names no instruction-set flags ([...])")
    if isinstance(cpu, dict) and not (cpu.get("model") and isinstance(cpu.get("flags"), list)):
        problems.append(f"cpu {cpu!r} names no model and flags list")
    commit = prov.get("commit")
    if isinstance(commit, str) and commit != NOT_RECORDED and not re.fullmatch(r"[0-9a-f]{40}", commit):
        problems.append(f"commit {commit!r} is not a full git hash")
    versions = prov.get("versions")
    if isinstance(versions, dict):
        if "tensorflow" not in versions:
            problems.append("versions names no tensorflow version")
        unmarked_gaps |= NOT_RECORDED in versions.values()
    if unmarked_gaps and NOT_RECORDED not in str(record.get("provenance_note", "")).lower():
        problems.append("fields marked 'not recorded' but no provenance_note says what was recovered")
    return problems


def test_there_are_records():
    assert len(RECORDS) >= 10


@pytest.mark.parametrize("path", RECORDS, ids=os.path.basename)
def test_record_has_provenance(path):
    with open(path, encoding="utf-8") as f:
        record = json.load(f)
    assert provenance_problems(record) == []


@pytest.mark.parametrize("path", RECORDS, ids=os.path.basename)
def test_record_commit_is_in_history(path):
    with open(path, encoding="utf-8") as f:
        commit = json.load(f)["provenance"]["commit"]
    if commit == NOT_RECORDED:
        return
    res = subprocess.run(["git", "-C", ROOT, "cat-file", "-e", f"{commit}^{{commit}}"],
                         capture_output=True)
    if res.returncode != 0 and not os.path.isdir(os.path.join(ROOT, ".git")) \
            and not os.path.isfile(os.path.join(ROOT, ".git")):
        pytest.skip("not a git checkout")
    assert res.returncode == 0, f"{commit} is not a commit of this repository"


def _complete():
    return {"provenance": {"cpu": "Some CPU [avx2 fma]", "date": "2026-01-01", "commit": "a" * 40,
                           "command": "python tools/x.py", "versions": {"tensorflow": "2.21.0"}}}


def test_checker_accepts_a_complete_record():
    assert provenance_problems(_complete()) == []


@pytest.mark.parametrize("breakage", ["drop_cpu", "empty_command", "no_flags", "short_commit",
                                      "marked_without_note", "no_tf_version", "no_provenance"])
def test_checker_rejects_incomplete_records(breakage):
    record = _complete()
    prov = record["provenance"]
    if breakage == "drop_cpu":
        del prov["cpu"]
    elif breakage == "empty_command":
        prov["command"] = ""
    elif breakage == "no_flags":
        prov["cpu"] = "Some CPU"
    elif breakage == "short_commit":
        prov["commit"] = "abc123"
    elif breakage == "marked_without_note":
        prov["cpu"] = NOT_RECORDED
    elif breakage == "no_tf_version":
        prov["versions"] = {"numpy": "2.0"}
    else:
        del record["provenance"]
    assert provenance_problems(record) != []
    if breakage == "marked_without_note":
        record["provenance_note"] = "cpu not recorded: it predates provenance"
        assert provenance_problems(record) == []
