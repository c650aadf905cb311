"""Checkpoints of the experiments' run folders: their steps, their configs, loading old ones.

The run-folder layout (folder and file names, checkpoint numbers) belongs to
``flow2stereo_tf.storage``; this module only reads it.
"""
from __future__ import annotations

import glob
import io
import os
from typing import Dict, List, Optional, Tuple

from flow2stereo_tf.config import CONFIG_FILENAME, Config, ini_parser
from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.networks import load_model
from flow2stereo_tf.storage import (
    WEIGHTS_FILENAME,
    checkpoint_dir,
    checkpoint_number,
    checkpoint_prefixes,
    config_file_near,
    find_checkpoint_prefix,
)
from flow2stereo_tf.storage import checkpoint_prefix as stored_prefix


def prefix_step(prefix: Optional[str]) -> Optional[int]:
    """The training step of a checkpoint prefix ``.../ckpt-N`` (None for another name)."""
    return checkpoint_number(prefix) if prefix else None


def checkpoint_steps(run: str) -> List[int]:
    """The steps of every checkpoint saved in the run folder ``run``, ascending (none: [])."""
    folder = checkpoint_dir(run)
    if not os.path.isdir(folder):
        return []
    return sorted(s for s in map(prefix_step, checkpoint_prefixes(folder)) if s is not None)


def checkpoint_prefix(run: str, step: int) -> str:
    """The prefix of ``run``'s checkpoint of ``step`` (as :func:`checkpoint_steps` lists it)."""
    return stored_prefix(checkpoint_dir(run), step)


def _known_keys() -> Dict[str, set]:
    parser = ini_parser()
    parser.read_string(Config().to_string())
    return {section: set(parser[section]) for section in parser.sections()}


def lenient_config(ini: str) -> Tuple[Config, List[str]]:
    """Config.from_ini(ini), or, for a config written by a newer checkout, the config of the keys
    this checkout knows (the unknown ``section.key`` names are returned)."""
    try:
        return Config.from_ini(ini), []
    except ConfigError:
        parser = ini_parser()
        parser.read(ini, encoding="utf-8")
        known, dropped = _known_keys(), []
        for section in parser.sections():
            for key in list(parser[section]):
                if key not in known.get(section, ()):
                    dropped.append(f"{section}.{key}")
                    parser.remove_option(section, key)
            if section not in known:
                parser.remove_section(section)
        buffer = io.StringIO()
        parser.write(buffer)
        return Config.from_string(buffer.getvalue(), source=ini), dropped


def checkpoint_config(path: str) -> Tuple[Config, List[str]]:
    """The checkpoint's config (the one ``flow2stereo_tf.storage.config_file_near`` finds, read leniently),
    else the defaults."""
    ini = config_file_near(path)
    return lenient_config(ini) if ini else (Config(), [])


def load_teacher(path: str, cfg: Config, dropped: List[str], scratch: str):
    """load_model(path); a config with keys unknown here is replaced, for loading only,
    by the filtered one in a scratch run folder that links the checkpoint's files."""
    if not dropped:
        return load_model(path)
    prefix = path if os.path.isfile(path + ".index") else find_checkpoint_prefix(path)
    if prefix is None:
        return load_model(path)  # a model folder: load_model says what is wrong
    folder = checkpoint_dir(scratch)
    os.makedirs(folder)
    for name in glob.glob(prefix + ".*"):
        os.symlink(os.path.abspath(name), os.path.join(folder, os.path.basename(name)))
    cfg.to_ini(os.path.join(scratch, CONFIG_FILENAME))
    return load_model(scratch)


def checkpoint_step(path: str) -> Optional[int]:
    """The training step of the checkpoint load_model picks in ``path`` (None for a model folder)."""
    prefix = path
    if os.path.isdir(path):
        if os.path.isfile(os.path.join(path, WEIGHTS_FILENAME)):
            return None
        prefix = find_checkpoint_prefix(path)
    return prefix_step(prefix)
