"""Command-line value types the research tools share (sizes, comma-separated lists, NAME=PATH)."""
from __future__ import annotations

import argparse
import os

from flow2stereo_tf.config import parse_size, parse_sizes
from flow2stereo_tf.errors import ConfigError


def sizes_arg(what, single=False):
    def parse(text):
        try:
            return parse_size(text, what) if single else parse_sizes(text, what)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return parse


def list_arg(cast=str, choices=None):
    def parse(text):
        items = [cast(x.strip()) for x in text.split(",") if x.strip()]
        bad = [x for x in items if choices is not None and x not in choices]
        if bad:
            raise argparse.ArgumentTypeError(f"{bad} not in {list(choices)}")
        return items
    return parse


def named_path(text):
    """``NAME=PATH`` of a repeatable option (a teacher, a model, a targets folder) -> (name, absolute path).

    Absolute, so that a record names the folder wherever the tool ran from."""
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"must be NAME=PATH, got {text!r}")
    return name, os.path.abspath(path)
