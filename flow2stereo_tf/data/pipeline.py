"""tf.data pipelines: the 4-view training stream and the full-size evaluation examples.

Training (TF1 ``DD:datasets.py`` order map -> shuffle -> batch -> repeat, reworked for
determinism)::

    per-epoch stateless permutation of the sample table  (shuffle, re-drawn every epoch)
    -> repeat forever -> enumerate (global element index i)
    -> map: decode PNGs (tf.io), augment with the stateless seed fold_in(seed, i)
    -> batch(drop_remainder) -> prefetch(AUTOTUNE)

Every random choice is a stateless function of (seed, epoch) or (seed, i) and the
dataset runs with ``deterministic=True``, so a seed gives the same batches on every run,
whatever the number of parallel map calls or a global ``tf.random.set_seed``.

Stage 2 reuses the pieces: :func:`epoch_shuffled` over a table with more path columns,
a loader that also reads the teacher's targets (``training.stage2.targets.tf_read_targets``, the
KITTI flow PNGs decoded by ``data.io``) into the ``flows`` / ``masks`` groups, :func:`flow2stereo_tf.data.augment.augment_example`, then
:func:`batch_and_prefetch`.
"""
from __future__ import annotations

import os
from typing import Callable, Dict, Iterator, Mapping, Optional, Sequence, Tuple

import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.data import augment
from flow2stereo_tf.data.image_files import check_frame, image_header
from flow2stereo_tf.data.kitti import EvalSample, FourViewSample
from flow2stereo_tf.errors import DataError, tf_error_text
from flow2stereo_tf.views import IMAGE_KEYS

# --------------------------------------------------------------------------- checks before the graph
# What check_training_images reads of each image, and why:
# * always the PNG / JPEG header (size, bit depth) and the end of the file, which must hold the
#   PNG IEND chunk or the JPEG EOI marker: a truncated file (an interrupted copy or download)
#   fails this, at two small reads a file (data/image_files.py);
# * a full decode only for a set of at most FULL_DECODE_MAX_FILES files: cheap there, but
#   minutes for KITTI's multi-view sets (thousands of frames), where damage inside a complete
#   file (a flipped bit, a bad CRC) is rare.  For those the training loop catches the decode
#   error, saves a checkpoint of the steps done, and names the file (find_unreadable_image).
FULL_DECODE_MAX_FILES = 500
_DECODED = set()  # (path, size, mtime) of images already fully decoded by this process


def decode_error(path: str) -> Optional[str]:
    """Decode ``path`` as training does: None if it decodes, else TF's reason (cached per file version)."""
    key = (path, os.path.getsize(path), os.path.getmtime(path))
    if key in _DECODED:
        return None
    try:
        decode_image(tf.constant(path))
    except tf.errors.OpError as e:
        return tf_error_text(e)
    _DECODED.add(key)  # the training stream re-checks every data block
    return None


def find_unreadable_image(samples: Sequence[FourViewSample]) -> Optional[str]:
    """Decode every distinct image as training does; a message naming the first bad one, or None."""
    for p in dict.fromkeys(p for s in samples for p in s.paths):
        try:
            check_frame(p)
            error = decode_error(p)
        except DataError as e:
            return str(e)
        if error:
            return f"training image cannot be decoded ({error}): {p}"
    return None


def check_training_images(samples: Sequence[FourViewSample], crop_height: int, crop_width: int) -> None:
    """Raise DataError (naming the file) unless every image is a complete 8-bit PNG or JPEG at
    least as large as the crop and the 4 images of each sample share one size.

    Done in Python before building the graph, because an error inside ``Dataset.map``
    surfaces later as an InvalidArgumentError that names no file.  See FULL_DECODE_MAX_FILES.
    """
    seen: Dict[str, Tuple[int, int]] = {}  # each frame belongs to up to 2 samples
    for s in samples:
        sizes = []
        for p in s.paths:
            if p not in seen:
                header = image_header(p)  # and the PNG IEND / JPEG EOI trailer
                if header.bit_depth != 8:
                    raise DataError(f"training image must be an 8-bit PNG or JPEG, "
                                    f"got {header.bit_depth}-bit: {p}")
                h, w = header.height, header.width
                if h < crop_height or w < crop_width:
                    raise DataError(f"image {w}x{h} is smaller than the {crop_width}x{crop_height} "
                                    f"crop (data.crop_width x data.crop_height): {p}")
                seen[p] = (h, w)
            sizes.append(seen[p])
        if len(set(sizes)) != 1:
            raise DataError(f"the 4 images of sample {s.name} differ in size {sizes}: {s.paths}")
    bad = find_unreadable_image(samples) if len(seen) <= FULL_DECODE_MAX_FILES else None
    if bad:
        raise DataError(bad)


# --------------------------------------------------------------------------- TF decoding
def decode_image(path: tf.Tensor) -> tf.Tensor:
    """PNG or JPEG file -> uint8 [H, W, 3] RGB (for a PNG, TF1's ``decode_png(channels=3)``).

    JPEG uses the accurate integer IDCT, as OpenCV (``data.io.read_image``, the teacher targets,
    ``predict``) does; TF's default fast IDCT differs from it by several grey levels.
    """
    contents = tf.io.read_file(path)
    image = tf.cond(tf.io.is_jpeg(contents),
                    lambda: tf.io.decode_jpeg(contents, channels=3, dct_method="INTEGER_ACCURATE"),
                    lambda: tf.io.decode_png(contents, channels=3))
    return tf.ensure_shape(image, [None, None, 3])


def to_float(image: tf.Tensor) -> tf.Tensor:
    """uint8 -> float32 in [0, 1] (TF1: cast, then / 255; no mean subtraction)."""
    return tf.cast(image, tf.float32) / 255.0


# --------------------------------------------------------------------------- generic stages
def _keys(seed: int) -> Tuple[tf.Tensor, tf.Tensor]:
    """Independent stateless keys for shuffling and for augmentation, from one integer seed."""
    base = tf.constant([seed, 0], tf.int64)
    shuffle_key, augment_key = tf.unstack(tf.random.experimental.stateless_split(base, 2))
    return shuffle_key, augment_key


def epoch_shuffled(columns: Mapping[str, Sequence[str]], seed: int, shuffle: bool = True) -> tf.data.Dataset:
    """Infinite stream of (element_index int64, {column: string}) rows of a table.

    Each epoch visits every row once, in an order drawn with the stateless seed
    (seed, epoch) - a perfect shuffle, re-drawn per epoch as TF1's shuffle-then-repeat.
    """
    table = {k: tf.constant(list(v), tf.string) for k, v in columns.items()}
    n = len(next(iter(columns.values())))
    if n == 0:
        raise DataError("no training samples")
    shuffle_key, _ = _keys(seed)

    def one_epoch(epoch):
        order = tf.range(n, dtype=tf.int64)
        if shuffle:
            order = tf.random.experimental.stateless_shuffle(
                order, seed=tf.random.experimental.stateless_fold_in(shuffle_key, epoch))
        return tf.data.Dataset.from_tensor_slices({k: tf.gather(v, order) for k, v in table.items()})

    return tf.data.Dataset.counter().flat_map(one_epoch).enumerate()


def element_seed(seed: int, index: tf.Tensor) -> tf.Tensor:
    """[2] int64 stateless seed of element ``index`` of the stream with run seed ``seed``."""
    return tf.random.experimental.stateless_fold_in(_keys(seed)[1], index)


def batch_and_prefetch(ds: tf.data.Dataset, batch_size: int) -> tf.data.Dataset:
    """batch (dropping a remainder, so shapes are static) -> prefetch(AUTOTUNE), deterministic."""
    options = tf.data.Options()
    options.deterministic = True
    return ds.batch(batch_size, drop_remainder=True).prefetch(tf.data.AUTOTUNE).with_options(options)


# --------------------------------------------------------------------------- stage 1 training
def load_and_augment_four_views(row: Mapping[str, tf.Tensor], seed: tf.Tensor, config: Config,
                                load_targets: Optional[Callable] = None) -> Dict[str, tf.Tensor]:
    """{"image_1".."image_4": path, ...} -> {"image_1".."image_4": float32 [h, w, 3], ...} augmented.

    ``load_targets(row, image_shape) -> {"flows": {...}, "masks": {...}}`` (stage 2's teacher
    targets) is read before the augmentation, so the crop and flips transform it exactly as
    the images (flips negate u / v and swap the stereo views: ``data.augment``).
    """
    d = config.data
    example = {"images": {k: decode_image(row[k]) for k in IMAGE_KEYS}}
    shape = tf.shape(example["images"]["image_1"])
    if load_targets is not None:
        example.update(load_targets(row, shape))
    params = augment.draw_augment_params(
        seed, shape[0], shape[1], d.crop_height, d.crop_width,
        d.flip_horizontal, d.flip_vertical, d.channel_permutation)
    out = augment.augment_example(example, params)
    item = {k: to_float(out["images"][k]) for k in IMAGE_KEYS}
    if d.photometric_augment:
        # Its own seed, so the crop / flip / permutation stream is the same with it on or off.
        jitter_seed = tf.random.experimental.stateless_fold_in(seed, 1)
        item = augment.photometric_jitter(item, augment.photometric_params_from_config(jitter_seed, d))
    item.update(out.get("flows", {}))
    item.update(out.get("masks", {}))
    return item


def train_dataset(samples: Sequence[FourViewSample], config: Config, seed: int,
                  batch_size: Optional[int] = None, extra_columns: Optional[Mapping] = None,
                  load_targets: Optional[Callable] = None,
                  finish: Optional[Callable] = None) -> tf.data.Dataset:
    """The training stream of both stages: an infinite, deterministic tf.data.Dataset.

    Args:
      samples: from :func:`flow2stereo_tf.data.kitti.find_multiview_samples`.
      config: uses data.crop_height/crop_width, flip_horizontal/flip_vertical (probabilities),
        channel_permutation, shuffle_buffer (<= 1 disables shuffling; otherwise a full
        per-epoch permutation) and parallel_calls (-1 = AUTOTUNE).
      seed: run seed; the same seed gives the same batches.
      batch_size: default config.train.batch_size.
      extra_columns: ``{name: [one value per sample]}`` carried next to the image paths
        (stage 2: the targets file of each sample).
      load_targets: see :func:`load_and_augment_four_views` (stage 2: the teacher targets).
      finish: ``fn(item, element_seed) -> item`` after the augmentation (stage 2 adds its
        per-example seed).
    Yields:
      {"image_1".."image_4": float32 [B, crop_height, crop_width, 3] in [0, 1]}, where
      I1/I2 = left/right at t and I3/I4 = left/right at t+1 (also after a horizontal flip).
    """
    d = config.data
    batch_size = config.train.batch_size if batch_size is None else batch_size
    if batch_size < 1:
        raise DataError(f"batch_size must be >= 1, got {batch_size}")
    samples = list(samples)
    if not samples:
        raise DataError("train_dataset: no training samples")
    check_training_images(samples, d.crop_height, d.crop_width)
    columns = {k: [s.paths[i] for s in samples] for i, k in enumerate(IMAGE_KEYS)}
    columns.update(extra_columns or {})

    def load(index, row):
        key = element_seed(seed, index)
        item = load_and_augment_four_views(row, key, config, load_targets)
        return finish(item, key) if finish is not None else item

    ds = epoch_shuffled(columns, seed, shuffle=d.shuffle_buffer > 1)
    calls = tf.data.AUTOTUNE if d.parallel_calls < 1 else d.parallel_calls
    ds = ds.map(load, num_parallel_calls=calls, deterministic=True)
    return batch_and_prefetch(ds, batch_size)


# --------------------------------------------------------------------------- evaluation
def eval_dataset(samples: Sequence[EvalSample]) -> Iterator[Dict[str, object]]:
    """Yield ``{"name", "dataset", **sample.load()}`` per scene: full-size images, GT and masks.

    A plain generator rather than tf.data: sizes differ between scenes (KITTI: 370-376 x
    1224-1242) and absent keys are None.
    """
    for s in samples:
        example: Dict[str, object] = {"name": s.name, "dataset": s.dataset}
        example.update(s.load())
        yield example
