"""The options several commands share, each defined once: ``--checkpoint``, ``--config``,
``--set`` (parsed by ``config.parse_overrides``), ``--dataset`` / ``--root`` and ``--no-progress``."""
from __future__ import annotations

import argparse
from typing import Optional

CHECKPOINT_HELP = ("model folder, training run, exported SavedModel, TF2 checkpoint prefix "
                   "or TF1 prefix")


def add_checkpoint(parser: argparse.ArgumentParser, help: str = CHECKPOINT_HELP,
                   metavar: Optional[str] = None) -> None:
    parser.add_argument("--checkpoint", required=True, metavar=metavar, help=help)


def add_config(parser: argparse.ArgumentParser, help: str, required: bool = False) -> None:
    parser.add_argument("--config", required=required, default=None, metavar="CONFIG.ini", help=help)


def add_overrides(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="override one config value (repeatable), e.g. --set data.root=/data/kitti")


class DatasetChoices:
    """The ``--dataset`` choices: the registry's names (``data.datasets.dataset_names`` with
    these filters), read when argparse first checks or lists them.  The registry finds
    samples with the data modules, which import TensorFlow; reading it only then keeps
    ``flow2stereo --help`` from importing TensorFlow."""

    def __init__(self, **filters):
        self.filters = filters

    def _names(self):
        from flow2stereo_tf.data.datasets import dataset_names
        return dataset_names(**self.filters)

    def __contains__(self, name) -> bool:
        return name in self._names()

    def __iter__(self):
        return iter(self._names())


def add_dataset(parser: argparse.ArgumentParser, help: str, **filters) -> None:
    """``--dataset`` (a name of the registry of datasets, see :class:`DatasetChoices`) and its
    ``--root``; ``help`` may name the choices as ``%(choices)s``."""
    parser.add_argument("--dataset", required=True, metavar="NAME", choices=DatasetChoices(**filters),
                        help=help)
    parser.add_argument("--root", required=True,
                        help="dataset root (the folder holding data_scene_flow/ or training/)")


def add_no_progress(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
