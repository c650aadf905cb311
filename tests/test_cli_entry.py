"""The ``flow2stereo`` entry points themselves: the warning about two TensorFlow wheels."""
import importlib.metadata

import pytest

import flow2stereo_tf.cli as cli


def _fake_installed(monkeypatch, names):
    """Make the distribution lookup the CLI uses see exactly ``names`` installed."""
    def distribution(name):
        if name in names:
            return object()
        raise importlib.metadata.PackageNotFoundError(name)
    monkeypatch.setattr(cli.metadata, "distribution", distribution)
    monkeypatch.setattr(cli, "_warned_two_wheels", False)


def _run_twice(tmp_path, capsys):
    errs = []
    for _ in range(2):
        assert cli.main(["train", "--out", str(tmp_path / "nothing")]) == 2  # fails fast: no config
        errs.append(capsys.readouterr().err)
    return errs


def test_both_tensorflow_wheels_installed_warns_once(tmp_path, capsys, monkeypatch):
    _fake_installed(monkeypatch, {"tensorflow-cpu", "tensorflow", "keras"})
    first, second = _run_twice(tmp_path, capsys)
    warned = [line for line in first.splitlines() if "warning" in line]
    assert len(warned) == 1 and "tensorflow-cpu" in warned[0] and ".[gpu]" in warned[0], first
    assert "warning" not in second, second


@pytest.mark.parametrize("names", [{"tensorflow-cpu"}, {"tensorflow"}])
def test_one_tensorflow_wheel_gives_no_warning(tmp_path, capsys, monkeypatch, names):
    _fake_installed(monkeypatch, names)
    for err in _run_twice(tmp_path, capsys):
        assert "warning" not in err, err


def test_python_dash_m_flow2stereo_tf_is_the_command():
    import subprocess
    import sys
    out = subprocess.run([sys.executable, "-m", "flow2stereo_tf", "--help"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.startswith("usage: flow2stereo"), out.stdout + out.stderr
    assert "convert-tf1" in out.stdout
