"""The ``flow2stereo`` command line tool.

Each sub-command lives next to the code it drives: a module listed in
``_COMMANDS`` exposes ``add_arguments(parser)`` and ``run(args) -> int``.
This file only wires them together and turns user mistakes
(:class:`~flow2stereo_tf.errors.Flow2StereoError`) into a one-line message
and exit status 2, without a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
import threading
import warnings
from importlib import metadata
from typing import List, Optional

from flow2stereo_tf import __version__
from flow2stereo_tf.errors import Flow2StereoError

__all__ = ["main", "build_parser"]

# (command, module that implements it, one-line help)
_COMMANDS = [
    ("make-synthetic", "flow2stereo_tf.cli.make_synthetic",
     "render the synthetic stereo-video world (KITTI 2015 layout, or left/ and right/ folders)"),
    ("train", "flow2stereo_tf.cli.train",
     "train the teacher (stage 1) or the student (stage 2) from an INI config"),
    ("generate-targets", "flow2stereo_tf.cli.generate_targets",
     "run a trained teacher and write its 12 flows and confidence maps per sample"),
    ("eval", "flow2stereo_tf.cli.evaluate",
     "evaluate a checkpoint on KITTI 2012/2015 or the synthetic world and write tables"),
    ("submit", "flow2stereo_tf.cli.submit",
     "write the KITTI test-set submission folders and zips of a checkpoint"),
    ("predict", "flow2stereo_tf.cli.predict",
     "estimate flow (and disparity) for two images or for every frame of stereo sequences"),
    ("export", "flow2stereo_tf.cli.export",
     "export a checkpoint as a TF SavedModel (or ONNX)"),
    ("convert-tf1", "flow2stereo_tf.cli.convert_tf1",
     "convert an original DDFlow/SelFlow TF1 checkpoint into our format"),
    ("demo", "flow2stereo_tf.cli.demo",
     "the whole pipeline on the synthetic world: data, teacher, student, tables, export"),
]

# Commands renamed to the vocabulary of docs/architecture.md: {old: new}.  The old spelling
# still runs, with one warning line, so that scripts written for it keep working.
_RENAMED_COMMANDS = {"generate-proxies": "generate-targets"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flow2stereo",
        description="Flow2Stereo (CVPR 2020) in TensorFlow 2: self-supervised optical flow "
                    "and stereo matching with one PWC-Net.")
    parser.add_argument("--version", action="version", version=f"flow2stereo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name, help_text in _COMMANDS:
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module_name)
        importlib.import_module(module_name).add_arguments(p)
    return parser


def _warning_line(message, category, filename, lineno, line=None) -> str:
    # A user reads what to fix, not the library's file, line number and source line.
    return f"warning: {message}\n"


# tensorflow-cpu and tensorflow ship the same ``tensorflow`` package: with both installed the
# one pip installed last silently wins, e.g. a CPU-only TensorFlow on a GPU machine.
_TF_WHEELS = ("tensorflow-cpu", "tensorflow")
_warned_two_wheels = False


def _installed(name: str) -> bool:
    try:
        metadata.distribution(name)
    except metadata.PackageNotFoundError:
        return False
    return True


def warn_if_two_tensorflow_wheels() -> None:
    """One warning line (once per process) when both TensorFlow wheels are installed."""
    global _warned_two_wheels
    if _warned_two_wheels or not all(_installed(name) for name in _TF_WHEELS):
        return
    _warned_two_wheels = True
    print("flow2stereo: warning: both tensorflow-cpu and tensorflow are installed and overwrite each "
          "other's files; keep one: on a GPU machine pip uninstall -y tensorflow-cpu tensorflow, then "
          'pip install -e ".[gpu]" (on a CPU machine the same with ".[cpu]")', file=sys.stderr)


class _Terminated(BaseException):
    """SIGTERM, raised where the process is, so that its ``finally`` blocks run (a staged
    export or a temporary file is removed) as they do for Ctrl-C."""


def _raise_terminated(signum, frame):
    raise _Terminated()


def main(argv: Optional[List[str]] = None) -> int:
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in _RENAMED_COMMANDS:
        print(f"warning: flow2stereo {argv[0]} is deprecated, use flow2stereo "
              f"{_RENAMED_COMMANDS[argv[0]]}", file=sys.stderr)
        argv[0] = _RENAMED_COMMANDS[argv[0]]
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    warn_if_two_tensorflow_wheels()
    module = importlib.import_module(args._module)
    shown_as, warnings.formatwarning = warnings.formatwarning, _warning_line
    # Training installs its own handlers while it trains (training/interrupt.py: it saves first).
    on_term = (signal.signal(signal.SIGTERM, _raise_terminated)
               if threading.current_thread() is threading.main_thread()
               and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL else None)  # not over nohup's SIG_IGN
    try:
        return int(module.run(args) or 0)
    except Flow2StereoError as e:
        print(f"flow2stereo {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"flow2stereo {args.command}: interrupted", file=sys.stderr)
        return 130
    except _Terminated:
        print(f"flow2stereo {args.command}: terminated (SIGTERM); what was being written was removed",
              file=sys.stderr)
        return 128 + signal.SIGTERM
    finally:
        warnings.formatwarning = shown_as  # for callers of main() in-process
        if on_term is not None:
            signal.signal(signal.SIGTERM, on_term)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
