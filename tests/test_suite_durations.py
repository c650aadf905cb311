"""tools/dev/suite_durations.py reads a .ci/run log: the numbers it records are the ones in the log."""
import json

import pytest

from tools.dev import suite_durations

LOG = """\
============================= test session starts ==============================
collected 1077 items / 29 deselected / 1048 selected
tests/test_a.py ....                                                     [ 10%]
============================= slowest 60 durations =============================
29.58s call     tests/test_stage2.py::test_student_starts_from_the_teacher_and_trains_two_steps
26.79s setup    tests/test_export.py::test_fresh_process_flow_equals_keras[0]
0.50s teardown tests/test_x.py::test_y[a-b]
= 1 failed, 1008 passed, 40 skipped, 29 deselected, 2 warnings, 1 error in 600.40s (0:10:00) =
============================= test session starts ==============================
============================= slowest 10 durations =============================
187.35s call     tests/test_multi_worker.py::test_two_workers_on_loopback
=============== 29 passed, 1048 deselected in 787.58s (0:13:07) ================
wheel check: passed in 121 s
"""


def test_the_steps_counts_and_slowest_tests_are_the_logs():
    got = suite_durations.parse_log(LOG)
    assert got["default"] == {
        "seconds": 600.40, "passed": 1008, "failed": 2, "skipped": 40,  # 1 failed + 1 error
        "slowest": [
            {"seconds": 29.58, "phase": "call",
             "test": "tests/test_stage2.py::test_student_starts_from_the_teacher_and_trains_two_steps"},
            {"seconds": 26.79, "phase": "setup", "test": "tests/test_export.py::test_fresh_process_flow_equals_keras[0]"},
            {"seconds": 0.50, "phase": "teardown", "test": "tests/test_x.py::test_y[a-b]"}]}
    assert got["slow"] == {"seconds": 787.58, "passed": 29, "failed": 0, "skipped": 0,
                           "slowest": [{"seconds": 187.35, "phase": "call",
                                        "test": "tests/test_multi_worker.py::test_two_workers_on_loopback"}]}
    assert got["wheel_check_seconds"] == 121.0


def test_a_log_that_stops_after_the_default_run_has_no_slow_step_and_no_wheel():
    head = LOG.split("============================= test session starts", 2)
    got = suite_durations.parse_log("============================= test session starts" + head[1])
    assert got["default"]["passed"] == 1008 and got["slow"] is None and got["wheel_check_seconds"] is None


def test_a_log_with_no_pytest_summary_is_refused():
    with pytest.raises(ValueError, match="not a log of .ci/run"):
        suite_durations.parse_log("pip install ...\nERROR: could not install\n")


def test_the_record_holds_the_parsed_steps_and_fails_the_exit_code_on_a_failure(tmp_path):
    log = tmp_path / "ci.log"
    log.write_text(LOG)
    out = tmp_path / "record.json"
    assert suite_durations.main(["--parse", str(log), "--json", str(out)]) == 1  # 1 failed, 1 error
    record = json.loads(out.read_text())
    assert record["default"]["seconds"] == 600.40 and record["slow"]["passed"] == 29
    assert record["provenance"]["measured"] == "CI=true bash .ci/run"
    assert record["provenance"]["log"] == str(log)
    assert {"cpu", "date", "commit", "command", "versions"} <= set(record["provenance"])
    log.write_text(LOG.replace("1 failed, ", "").replace(", 1 error", ""))
    assert suite_durations.main(["--parse", str(log), "--json", str(out)]) == 0
