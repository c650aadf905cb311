"""The one source of truth for hyper-parameters: a typed config kept in INI files.

The original TF1 code used INI files read by ``configparser``; we keep the
format (readable, diff-able, standard library only) but give every key a type
and a default, reject unknown sections and keys, and save the full resolved
config next to every checkpoint and SavedModel (``config.ini``).

Library code never reads global flags: functions take a :class:`Config` (or
one of its sections) as an argument.

Example::

    cfg = Config.from_ini("configs/stage1_lp_lq_lt.ini")
    cfg = cfg.override({"train.steps": 200, "data.root": "/data/kitti"})
    cfg.to_ini("runs/x/config.ini")
"""
from __future__ import annotations

import configparser
import dataclasses
import io
import math
import os
import re
import warnings
from dataclasses import dataclass, field, fields
from typing import Any, Dict, List, Mapping, Tuple

from flow2stereo_tf.atomic import make_folder, write_text
from flow2stereo_tf.config.sections import (  # noqa: E402  (the sections are part of this API)
    DataConfig,
    EvalConfig,
    LossConfig,
    ModelConfig,
    SelfSupervisionConfig,
    TrainConfig,
)
from flow2stereo_tf.errors import ConfigError

__all__ = ["Config", "ModelConfig", "DataConfig", "LossConfig", "TrainConfig",
           "SelfSupervisionConfig", "EvalConfig", "CONFIG_FILENAME", "load_config", "parse_ini",
           "read_ini", "parse_size", "parse_sizes", "parse_overrides", "choices", "ini_parser"]

_SECTIONS = {
    "model": ModelConfig,
    "data": DataConfig,
    "loss": LossConfig,
    "train": TrainConfig,
    "self_supervision": SelfSupervisionConfig,
    "eval": EvalConfig,
}

# The allowed values of each enumerated key, in the order the docs list them.  The library
# functions that take the same names (losses, stage-2 tasks) validate against ``choices``;
# networks and ops keep their own tuples, tied to this table by tests/test_config_choices.py.
# ``[data] dataset`` is not here: it names an entry of the registry of datasets
# (data/datasets.py, a higher layer), which checks it when the samples are found.
_CHOICES = {
    ("model", "architecture"): ("ddflow", "selflow"),
    ("model", "correlation"): ("auto", "extract_patches", "shifted", "matmul"),
    ("model", "recompute"): ("none", "estimators", "all"),
    ("loss", "photometric"): ("census", "abs_robust"),
    ("loss", "recompute"): ("none", "photometric"),
    ("loss", "census_kernel"): ("auto", "tf", "xla"),
    ("loss", "geometric_reduction"): ("sum", "mean"),
    ("loss", "geometric_masks"): ("confident", "in_frame"),
    ("train", "stage"): (1, 2),
    ("train", "strategy"): ("default", "mirrored", "multi_worker"),
    ("train", "precision"): ("auto", "float32", "mixed_bfloat16", "mixed_float16"),
    ("train", "jit_compile"): ("auto", "true", "false"),
    ("self_supervision", "targets_mode"): ("offline", "online"),
    ("self_supervision", "noise_type"): ("superpixel", "gaussian", "none"),
    ("eval", "resize_method"): ("bilinear", "nearest"),
    ("eval", "aggregation"): ("pooled", "per_image"),
    ("eval", "outlier_rule"): ("paper", "absolute"),
}


def choices(section: str, key: str) -> Tuple[Any, ...]:
    """The allowed values of ``[section] key``; KeyError for a key that is not enumerated."""
    return _CHOICES[(section, key)]


# The allowed interval of each numeric key (others: any finite number); floats must be finite.
_RANGE_GROUPS = (
    ("[1, inf)", "data: crop_height crop_width; loss: census_max_distance; train: batch_size decay_steps "
     "keep_checkpoints; self_supervision: patch_height patch_width noise_cells"),
    ("[0, inf)", "data: shuffle_buffer brightness_std noise_std_max; loss: weight_photometric weight_quadrilateral weight_triangle "
     "occ_alpha1 occ_alpha2 weight_self_supervision; train: steps no_occlusion_steps geometric_start_step "
     "checkpoint_every log_every image_summary_every micro_batch_size; self_supervision: noise_regions noise_std "
     "weight_photometric; eval: height width"),
    ("(0, inf)", "data: contrast_min contrast_max colour_min colour_max gamma_min gamma_max; "
     "loss: robust_epsilon robust_q; train: learning_rate epsilon decay_rate"),
    ("[0, 1]", "data: flip_horizontal flip_vertical; "
     "self_supervision: crop_probability noise_probability scale_probability"),
    ("[0, 1)", "train: beta1 beta2"),
    ("(0, 1]", "self_supervision: scale_min scale_max"),  # a down-scaling
    ("[-1, inf)", "data: parallel_calls"),  # -1 (or 0) = AUTOTUNE
    ("[0, 4294967295]", "train: seed"),  # numpy's seed range (keras.utils.set_random_seed)
)
_RANGES = {(section.strip(), key): rng for rng, groups in _RANGE_GROUPS for group in groups.split(";")
           for section, keys in [group.split(":")] for key in keys.split()}


def _check_value(section: str, key: str, typ: type, value: Any, source: str) -> None:
    """ConfigError unless ``value`` has the key's type, is one of its choices and in its range."""
    if not (isinstance(value, typ) or typ is float and isinstance(value, int)) or (
            typ is not bool and isinstance(value, bool)):
        raise ConfigError(f"{source}: [{section}] {key} must be {typ.__name__}, got {value!r}")
    if typ is str and re.search(r"\s[;#]", value):  # config.ini would read it back cut there
        raise ConfigError(f"{source}: [{section}] {key} = {value!r}: a ';' or '#' after a space "
                          "starts a comment in an INI file; rename the path or value")
    choices = _CHOICES.get((section, key))
    if choices is not None and value not in choices:
        raise ConfigError(f"{source}: [{section}] {key} = {value!r} is not one of "
                          f"{sorted(map(str, choices))}")
    if typ in (int, float):
        rng = _RANGES.get((section, key), "(-inf, inf)")
        low, high = (float(x) for x in rng[1:-1].split(","))
        if not (math.isfinite(value) and (low < value or (low == value and rng[0] == "["))
                and (value < high or (value == high and rng[-1] == "]"))):
            raise ConfigError(f"{source}: {section}.{key} = {value!r} is out of range; allowed: "
                              f"{'an integer' if typ is int else 'a finite number'} in {rng}")


def ini_parser() -> configparser.ConfigParser:
    """The INI reader of every config file: no interpolation, case-sensitive keys, and ``;`` or
    ``#`` after whitespace starts a comment inside a line too (``strategy = mirrored  ; all GPUs``),
    as the TF1 INI files and the docs write them."""
    # configparser's [DEFAULT] would be no section of ours, its keys silently copied into
    # every section: with no default section it is an unknown section like any other.
    parser = configparser.ConfigParser(interpolation=None, inline_comment_prefixes=(";", "#"),
                                       default_section="\0")
    parser.optionxform = str  # keys are case-sensitive identifiers
    return parser


def _parse_error(error: configparser.Error, source: str) -> str:
    """configparser's message (several lines, with the line's repr) as one line."""
    if isinstance(error, configparser.MissingSectionHeaderError):
        return (f"{source}, line {error.lineno}: {error.line.strip()!r} comes before any "
                "[section] header")
    if isinstance(error, configparser.ParsingError):
        bad = "; ".join(f"line {n}: {line.replace(chr(92) + 'n', '').strip()}"  # line: a repr
                        for n, line in error.errors[:3])
        more = f" (and {len(error.errors) - 3} more)" if len(error.errors) > 3 else ""
        return f"{source}: not a key = value line: {bad}{more}"
    text = " ".join(str(error).split())  # e.g. DuplicateOptionError: "While reading from ..."
    return f"{source}, " + re.sub(r"^While reading from .*? \[line (\d+)\]: ", r"line \1: ", text)


def _parse_value(section: str, key: str, typ: type, text: str, source: str) -> Any:
    text = text.strip()
    try:
        if typ is bool:
            if text.lower() in _TRUE + _FALSE:
                return text.lower() in _TRUE
            raise ValueError(text)
        if typ is int:
            value = float(text)  # accept "8e4" like the TF1 INI files
            if not math.isfinite(value) or value != int(value):  # int(inf): OverflowError
                raise ValueError(text)
            return int(value)
        if typ is float:
            return float(text)
        return text
    except ValueError:
        raise ConfigError(
            f"{source}: [{section}] {key} = {text!r} is not a valid {typ.__name__}") from None


def _field_types(cls) -> Dict[str, type]:
    names = {"int": int, "float": float, "bool": bool, "str": str}
    return {f.name: names[f.type] if isinstance(f.type, str) else f.type for f in fields(cls)}


def _read_ini_text(path: str) -> str:
    if not os.path.isfile(path):
        raise ConfigError(f"config file not found: {path}")
    try:
        with open(path, "r", encoding="utf-8-sig") as f:  # Windows editors start a file with a BOM
            return f.read()
    except UnicodeDecodeError:
        raise ConfigError(f"{path} is not a text INI file (not UTF-8)") from None
    except OSError as e:
        raise ConfigError(f"cannot read config {path}: {e.strerror}") from None


def parse_ini(text: str, source: str = "<string>") -> configparser.ConfigParser:
    """The INI ``text`` parsed as every reader of the package's configs parses it
    (:func:`ini_parser`: keys case-sensitive, no interpolation, inline comments, ``[DEFAULT]`` an
    ordinary, hence unknown, section), a leading BOM dropped; ConfigError (one line naming ``source``) for text that does not parse."""
    parser = ini_parser()
    try:
        parser.read_string(text.removeprefix("\ufeff"), source=source)
    except configparser.Error as e:
        raise ConfigError(f"cannot parse config {_parse_error(e, source)}") from None
    return parser


def read_ini(path: str) -> configparser.ConfigParser:
    """The INI file at ``path`` parsed by :func:`parse_ini` (ConfigError when it cannot be read)."""
    return parse_ini(_read_ini_text(path), path)


@dataclass
class Config:
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    self_supervision: SelfSupervisionConfig = field(default_factory=SelfSupervisionConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)

    # ------------------------------------------------------------------ I/O
    @classmethod
    def from_ini(cls, path: str) -> "Config":
        """Read an INI file; missing keys keep their defaults, unknown ones are errors."""
        return cls.from_string(_read_ini_text(path), source=path)

    @classmethod
    def from_string(cls, text: str, source: str = "<string>") -> "Config":
        parser = parse_ini(text, source)
        values: Dict[str, Any] = {}
        for section in parser.sections():
            if section not in _SECTIONS:
                raise ConfigError(
                    f"{source}: unknown section [{section}] (known: {', '.join(_SECTIONS)})")
            for key, raw in parser.items(section):
                values[f"{section}.{key}"] = raw
        return cls().override(values, source=source)

    def to_string(self) -> str:
        parser = ini_parser()
        for name in _SECTIONS:
            section = getattr(self, name)
            parser[name] = {k: _format(v) for k, v in dataclasses.asdict(section).items()}
        buf = io.StringIO()
        buf.write("# flow2stereo-tf config (all keys; each is documented in flow2stereo_tf/config/sections.py)\n")
        parser.write(buf)
        return buf.getvalue()

    def to_ini(self, path: str) -> None:
        """Write the full config atomically (a crash or a full disk never leaves half a file)."""
        make_folder(os.path.dirname(os.path.abspath(path)))
        write_text(path, self.to_string(), "config")

    # ------------------------------------------------------------ overrides
    def override(self, values: Mapping[str, Any], source: str = "override") -> "Config":
        """Return a copy with ``{"section.key": value}`` applied (strings are parsed)."""
        new = dataclasses.replace(
            self, **{n: dataclasses.replace(getattr(self, n)) for n in _SECTIONS})
        for dotted, value in values.items():
            if "." not in dotted:
                raise ConfigError(f"{source}: override {dotted!r} must look like section.key")
            section, key = dotted.split(".", 1)
            if section not in _SECTIONS:
                raise ConfigError(f"{source}: unknown section [{section}]")
            key = _current_name(section, key, values, source)
            types = _field_types(_SECTIONS[section])
            if key not in types:
                raise ConfigError(
                    f"{source}: unknown key {key!r} in [{section}] "
                    f"(known: {', '.join(sorted(types))})")
            typ = types[key]
            if (section, key) in _TRISTATE:
                value = _tristate(value)
            if (section, key) in _FORMER_BOOLEANS:
                value = _former_boolean(section, key, value)
            if isinstance(value, str):
                value = _parse_value(section, key, typ, value, source)
            elif typ is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            setattr(getattr(new, section), key, value)
        return new.validate(source)  # every key's type, choices and range

    def validate(self, source: str = "config") -> "Config":
        """Check every key (type, choices, range), e.g. after attribute assignment; return self."""
        for name in _SECTIONS:
            for key, typ in _field_types(_SECTIONS[name]).items():
                _check_value(name, key, typ, getattr(getattr(self, name), key), source)
        for section, lo, hi in (("self_supervision", "scale_min", "scale_max"),
                                ("data", "contrast_min", "contrast_max"),
                                ("data", "colour_min", "colour_max"), ("data", "gamma_min", "gamma_max")):
            low, high = getattr(getattr(self, section), lo), getattr(getattr(self, section), hi)
            if low > high:
                raise ConfigError(f"{source}: {section}.{lo} = {low} > {hi} = {high}; "
                                  f"allowed: {lo} <= {hi}")
        micro, batch = self.train.micro_batch_size, self.train.batch_size
        if micro and batch % micro:
            raise ConfigError(f"{source}: train.micro_batch_size = {micro} must divide "
                              f"train.batch_size = {batch} (or be 0 = the whole batch)")
        return self

    def as_dict(self) -> Dict[str, Dict[str, Any]]:
        return {n: dataclasses.asdict(getattr(self, n)) for n in _SECTIONS}


# Keys renamed to the vocabulary of docs/architecture.md ("targets" are the teacher's
# predictions): configs saved and scripts written with the old names keep working, with one
# warning line per old key (FutureWarning: Python shows it to users by default).
_RENAMED_KEYS = {("self_supervision", "proxy_dir"): "targets_dir",
                 ("self_supervision", "proxy_mode"): "targets_mode"}


def _current_name(section: str, key: str, values: Mapping[str, Any], source: str) -> str:
    new = _RENAMED_KEYS.get((section, key))
    if new is None:
        return key
    if f"{section}.{new}" in values:
        raise ConfigError(f"{source}: [{section}] {key} is the old name of {new}; set only {new}")
    warnings.warn(f"{source}: [{section}] {key} is deprecated, use {new}", FutureWarning, stacklevel=3)
    return new


# Keys that are "auto" or a boolean; booleans are kept as "true" / "false".
_TRISTATE = {("train", "jit_compile")}
_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _tristate(value: Any) -> Any:
    if isinstance(value, bool):
        return _format(value)
    low = value.strip().lower() if isinstance(value, str) else value
    return "true" if low in _TRUE else "false" if low in _FALSE else low


# Keys that were booleans and now name what they switch on; the old values still read
# (true -> the one thing they switched on, false -> "none"), so saved configs keep working.
_FORMER_BOOLEANS = {("loss", "recompute"): "photometric"}


def _former_boolean(section: str, key: str, value: Any) -> Any:
    low = value.strip().lower() if isinstance(value, str) else value
    if low is True or low in _TRUE:
        return _FORMER_BOOLEANS[(section, key)]
    if low is False or low in _FALSE:
        return "none"
    return value


def _format(value: Any) -> str:
    return ("true" if value else "false") if isinstance(value, bool) else str(value)


CONFIG_FILENAME = "config.ini"


def parse_overrides(items: List[str]) -> Dict[str, str]:
    """``["train.seed=3", ...]`` (``--set`` options) -> ``{"train.seed": "3"}`` for
    :meth:`Config.override`, which checks the keys and values."""
    values: Dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE, e.g. train.steps=1000")
        values[key.strip()] = value.strip()
    return values


def parse_size(text: str, what: str = "size") -> Tuple[int, int]:
    """``"HxW"`` (e.g. ``"128x384"``) -> (H, W), both positive; ConfigError naming ``what`` otherwise."""
    parts = str(text).strip().lower().split("x",)
    try:
        h, w = (int(p) for p in parts)
    except ValueError:
        raise ConfigError(f"{what} must be HxW, e.g. 128x384, got {text!r}") from None
    if h <= 0 or w <= 0:
        raise ConfigError(f"{what} must be positive, got {text!r}")
    return h, w


def parse_sizes(text: str, what: str = "sizes") -> List[Tuple[int, int]]:
    """``"HxW,HxW"`` -> [(H, W), ...]; empty items are skipped."""
    return [parse_size(item, what) for item in str(text).split(",") if item.strip()]


def load_config(path: str) -> Config:
    """Read a config from an INI file, or from the ``config.ini`` inside a run/model folder."""
    if os.path.isdir(path):
        path = os.path.join(path, CONFIG_FILENAME)
    return Config.from_ini(path)
