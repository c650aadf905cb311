"""Every fenced shell command of README.md and docs/cli.md is checked here, or listed below as not
runnable here with the reason, so that a command the code no longer accepts fails the suite.

A ``flow2stereo`` or ``python -m tools.*`` command is run in-process from an empty folder (the
configs copied in), where the data, runs and checkpoints it names do not exist: a right command
gets past its parser, its config and every ``--set`` key and stops with one line naming the
first missing input, as it would for a user who has not downloaded KITTI yet. A long one (the
demo) shows its ``--help`` instead. A command is never run where an input it names exists (a
machine with KITTI): there only its parser and config are checked.
"""
import importlib
import os
import re
import shutil
import sys

import pytest
from doc_commands import ROOT, doc_commands

from flow2stereo_tf.cli import build_parser, main
from flow2stereo_tf.config import Config, parse_overrides

DOCS = ("README.md", "docs/cli.md")

# Commands this test does not run, with the reason (the whole command as the document shows it).
NOT_RUN = {
    "git clone <this repository>": "network; the checkout is here already",
    "cd flow2stereo-tf": "the checkout's folder; the test runs from it",
    "pip install -e .[cpu]": "installs packages; the test environment is this install",
    "pip install -e .[gpu]": "GPU: the GPU wheels",
    "pip install -e .[cpu,test]": "installs packages; the test environment is this install",
    "pip install -e .[gpu,test]": "GPU: the GPU wheels",
    "pip install -e .[onnx]": "installs packages (tf2onnx); the ONNX export has its own tests",
    "python -c import tensorflow as tf; print(tf.config.list_physical_devices('GPU'))":
        "GPU: lists the GPUs, [] here",
    "python -m pytest": "the suite this test is part of",
    "saved_model_cli show --dir exported/flow2stereo/1 --all":
        "needs the SavedModel of a trained run (export's tests check its signatures)",
}
# Long commands shown by their --help (a run takes minutes).
HELP_ONLY = {"flow2stereo demo": "the whole pipeline: minutes", "flow2stereo demo --quick": "a few minutes"}
ASSIGNMENT = re.compile(r"^([A-Z_][A-Z0-9_]*)=(.*)$")


def documented_commands():
    """``[(doc, line, argv)]`` of every command of DOCS, shell variables set by an earlier
    ``NAME=value`` line of the same document substituted (the assignments themselves left out)."""
    out = []
    for doc in DOCS:
        env = {}
        for line, argv in doc_commands(doc):
            if len(argv) == 1 and ASSIGNMENT.match(argv[0]):
                name, value = ASSIGNMENT.match(argv[0]).groups()
                env[name] = value
                continue
            argv = [re.sub(r"\$([A-Z_][A-Z0-9_]*)", lambda m: env[m.group(1)], a) for a in argv]
            out.append((doc, line, argv))
    return out


COMMANDS = documented_commands()


def _kind(argv):
    command = " ".join(argv)
    if command in NOT_RUN:
        return "listed"
    if command in HELP_ONLY:
        return "help"
    if argv[0] == "flow2stereo" or argv[:2] == ["python", "-m"] and argv[2].startswith("tools."):
        return "run"
    return "unknown"


def test_every_documented_command_is_checked_or_listed_with_its_reason():
    unknown = [f"{doc}:{line}: {' '.join(argv)}" for doc, line, argv in COMMANDS if _kind(argv) == "unknown"]
    assert not unknown, "commands neither run here nor listed in NOT_RUN with a reason: " + "; ".join(unknown)
    shown = {" ".join(argv) for _, _, argv in COMMANDS}
    assert not set(NOT_RUN) - shown and not set(HELP_ONLY) - shown, "listed commands no document shows"
    assert sum(_kind(argv) == "run" for _, _, argv in COMMANDS) >= 15


# options whose value is a word, not a path
_WORD_OPTIONS = ("--dataset", "--scale", "--format", "--precision", "--steps", "--seed")


def _inputs(argv):
    """The paths a command names: its arguments and option values (``--set`` values, comma
    lists split), less the program, the subcommand and the options whose value is a word."""
    start = 3 if argv[0] == "python" else 2
    paths = []
    for i, token in enumerate(argv[start:], start):
        if token.startswith("-") or argv[i - 1] in _WORD_OPTIONS:
            continue
        value = token.split("=", 1)[1] if argv[i - 1] == "--set" else token
        paths += [v for v in value.split(",") if v and not re.fullmatch(r"[\d.e+-]+|true|false", v)]
    return paths


@pytest.fixture
def standin(tmp_path, monkeypatch):
    """An empty working folder with the repository's configs (what the documents' commands read)."""
    shutil.copytree(os.path.join(ROOT, "configs"), tmp_path / "configs")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(ROOT)  # python -m tools.* from the checkout
    return tmp_path


def _run(argv, monkeypatch):
    """(status, stderr lines) of the command in-process."""
    if argv[0] == "flow2stereo":
        return main(argv[1:])
    module = importlib.import_module(argv[2])
    monkeypatch.setattr(sys, "argv", [argv[2]] + argv[3:])
    return module.main()


def _config_of(argv):
    """The config a command's --config and --set give (Config's checks of every key)."""
    args = list(argv)
    config = Config()
    if "--config" in args:
        config = Config.from_ini(args[args.index("--config") + 1])
    sets = [args[i + 1] for i, a in enumerate(args) if a == "--set"]
    return config.override(parse_overrides(sets), source="--set")


@pytest.mark.parametrize("doc,line,argv", [c for c in COMMANDS if _kind(c[2]) != "listed"],
                         ids=[f"{d}:{n}" for d, n, a in COMMANDS if _kind(a) != "listed"])
def test_a_documented_command_runs_until_its_first_missing_input(doc, line, argv, standin, capsys,
                                                                 monkeypatch):
    if argv[0] == "flow2stereo":  # the parser accepts it (argparse exits 2 with usage otherwise)
        build_parser().parse_args(argv[1:])
    if "--config" in argv or "--set" in argv:
        _config_of(argv)
    command = " ".join(argv)
    if command in HELP_ONLY:
        with pytest.raises(SystemExit) as exit_:
            _run(argv + ["--help"], monkeypatch)
        assert exit_.value.code == 0 and "usage:" in capsys.readouterr().out
        return
    inputs = _inputs(argv)
    if any(os.path.exists(p) for p in inputs if p.startswith("/")):
        return  # this machine has the data: running would start the real work
    status = _run(argv, monkeypatch)
    stderr = capsys.readouterr().err
    err = [e for e in stderr.splitlines() if ": error: " in e]  # the one line a user reads
    assert status == 2 and len(err) == 1 and "Traceback" not in stderr, (status, stderr[-2000:])
    assert "usage:" not in stderr and "unrecognized" not in err[0]
    message = err[0].split("error: ", 1)[-1]
    named = [p for p in inputs if p.rstrip("/") in message and not os.path.exists(p)]
    assert named, f"{doc}:{line}: stopped for another reason than a missing input: {err[0]}"


def test_the_readme_snippet_reads_back_flow_and_disparity_as_predict_writes_them(tmp_path, monkeypatch):
    """README's NumPy + OpenCV lines, run on the files predict's writers make at the paths of a
    sequence's frame: the flow exactly, the disparity within the PNG's 1/256 px step, clipped at
    255.996 px, with the invalid pixels marked."""
    import numpy as np
    from doc_commands import fenced_blocks

    from flow2stereo_tf.serving.predict_files import (
        DISPARITY_KINDS,
        FLOW_KINDS,
        frame_output_paths,
        write_disparity_files,
        write_flow_files,
    )
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as f:
        (snippet,) = ["\n".join(lines) for language, _, lines in fenced_blocks(f.read())
                      if language == "python" and "disparity/" in "\n".join(lines)]
    rng = np.random.default_rng(0)
    flow = rng.uniform(-300, 300, (5, 7, 2)).astype(np.float32)
    disparity = rng.uniform(0.01, 250, (5, 7)).astype(np.float32)
    disparity[0, 0], disparity[1, 1] = np.nan, 300.0  # an invalid pixel, one beyond the PNG's range
    monkeypatch.chdir(tmp_path)
    paths = frame_output_paths(os.path.join("pred", "drive_1"), "000000", FLOW_KINDS + DISPARITY_KINDS)
    for path in paths.values():  # predict makes the kind folders first
        os.makedirs(os.path.dirname(path), exist_ok=True)
    write_flow_files(paths, flow)
    write_disparity_files(paths, disparity)
    names = {}
    exec(snippet, names)
    np.testing.assert_array_equal(names["flow"], flow)
    valid = np.isfinite(disparity)
    np.testing.assert_array_equal(names["valid"], valid)
    expected = np.minimum(disparity, 65535 / 256)
    assert np.abs(names["disparity"] - expected)[valid].max() <= 1 / 512 + 1e-6
    assert names["disparity"][1, 1] == 65535 / 256 and names["disparity"][0, 0] == 0
