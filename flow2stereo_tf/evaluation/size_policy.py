"""The inference size (and the rest of ``[eval]``) an evaluation of a dataset runs with.

In order: an explicit size (the command line's ``--height``/``--width``), else the
``[eval] height``/``width`` that the config file itself names, else the dataset's
``eval_size`` (``data/datasets.py``: KITTI at the paper's 384x1280, the synthetic world at
its own size rounded up to a multiple of 64).  A config file that does not name the size
does not impose the defaults of ``EvalConfig`` on a dataset with a size of its own.
"""
from __future__ import annotations

from typing import Any, Mapping, Optional, Tuple

from flow2stereo_tf.config import Config, EvalConfig, read_ini
from flow2stereo_tf.data.datasets import get_dataset
from flow2stereo_tf.serving.predict import check_inference_size


def ini_sets_eval_size(path: str) -> bool:
    """Whether the INI file itself names ``[eval] height`` or ``width`` (not just the defaults)."""
    parser = read_ini(path)  # as Config.from_ini read it (a BOM, no [DEFAULT])
    return parser.has_option("eval", "height") or parser.has_option("eval", "width")


def evaluation_size(dataset: str, config: Config, config_path: Optional[str] = None,
                    size: Optional[Tuple[int, int]] = None) -> Tuple[int, int]:
    """The (H, W) to evaluate ``dataset`` at; (0, 0) = each image's size rounded up to 64.

    ``config`` was read from ``config_path`` (None: no file); ``size`` is an explicit
    choice.  ShapeError for a size that is not a multiple of 64 (naming its source).
    """
    if size is not None:
        (height, width), what = size, "--height/--width"
    elif config_path and ini_sets_eval_size(config_path):
        height, width, what = config.eval.height, config.eval.width, f"[eval] size of {config_path}"
    else:
        (height, width), what = get_dataset(dataset).eval_size, "inference size"
    return check_inference_size(height, width, what) or (0, 0)


def evaluation_config(dataset: str, config_path: Optional[str] = None,
                      size: Optional[Tuple[int, int]] = None,
                      overrides: Optional[Mapping[str, Any]] = None) -> EvalConfig:
    """``[eval]`` of ``config_path`` (None: the defaults) at :func:`evaluation_size`, with
    ``overrides`` (``{"aggregation": ..., "outlier_rule": ..., "resize_method": ...}``;
    None values are left out) applied."""
    config = Config.from_ini(config_path) if config_path else Config()
    height, width = evaluation_size(dataset, config, config_path, size)
    values = {f"eval.{k}": v for k, v in (overrides or {}).items() if v is not None}
    values.update({"eval.height": height, "eval.width": width})
    return config.override(values).eval
