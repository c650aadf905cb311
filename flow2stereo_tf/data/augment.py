"""The TF1 training augmentations (random crop, flips, channel permutation) for 4-view examples,
and an optional FlowNet-style photometric jitter (off by default; TF1 had none).

An *example* is a nested dict of per-example (unbatched) tensors::

    {"images": {"image_1": [H, W, 3], ..., "image_4": [H, W, 3]},
     "flows":  {"flow_1_2": [H, W, 2], ...},      # optional (stage 2: teacher flows)
     "masks":  {"conf_1_2": [H, W] or [H, W, C], ...}}  # optional (confidence/valid maps)

Keys end in the view indices they refer to (``image_K``, ``<name>_I_J``), so that the
horizontal-flip view swap below can rename them.  Images, flows and masks get the same
crop and flips; flips negate u (horizontal) or v (vertical) of flows; the channel
permutation touches images only.

**Horizontal flip of a stereo quad.**  Mirroring a left image gives an image that looks
like a *right* image (objects now appear shifted the other way, disparity would be
negative).  So after mirroring all four images we also swap the views
I1 <-> I2 and I3 <-> I4; then I1/I2 are again left/right with d >= 0 (left -> right flow
u = -d <= 0).  Flows are renamed with the same swap: the new ``flow_1_2`` is the mirrored
old ``flow_2_1`` (u negated), which is again u = -d <= 0.  TF1 DDFlow flipped image pairs
of a single camera, where no swap is needed.

All randomness comes from :func:`draw_augment_params` (and, when ``[data]
photometric_augment`` is on, :func:`draw_photometric_params`, FlowNet's photometric jitter:
shared by the 4 views except for the per-view noise; see the section below), pure functions
of a stateless seed, so the same (seed, element index) always gives the same augmentation.
"""
from __future__ import annotations

import re
from typing import Dict, Mapping, Tuple

import tensorflow as tf

# View swap applied with a horizontal flip: (left t, right t, left t+1, right t+1).
VIEW_SWAP = {1: 2, 2: 1, 3: 4, 4: 3}
# The 6 orders of (R, G, B); index 0 is the identity.
CHANNEL_PERMUTATIONS = ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0))
_VIEW_SUFFIX = re.compile(r"^(.*?)((?:_[1-4])+)$")
GROUPS = ("images", "flows", "masks")


# --------------------------------------------------------------------------- view swap
def swapped_key(key: str) -> str:
    """``"flow_1_3"`` -> ``"flow_2_4"``, ``"image_1"`` -> ``"image_2"`` (applies VIEW_SWAP)."""
    m = _VIEW_SUFFIX.match(key)
    if not m:
        raise ValueError(f"key {key!r} does not end in view indices like '_1' or '_1_2'")
    idx = [int(i) for i in m.group(2).split("_")[1:]]
    return m.group(1) + "".join(f"_{VIEW_SWAP[i]}" for i in idx)


def swap_stereo_views(example: Mapping[str, Mapping[str, tf.Tensor]]) -> Dict[str, Dict[str, tf.Tensor]]:
    """Rename every entry by VIEW_SWAP (I1 <-> I2, I3 <-> I4); values are untouched.

    The key set of each group must be closed under the swap (e.g. both flow_1_2 and
    flow_2_1), otherwise the flipped and unflipped examples would differ in structure.
    """
    out = {}
    for group, items in example.items():
        new = {swapped_key(k): v for k, v in items.items()}
        if set(new) != set(items):
            missing = sorted(set(new) - set(items))
            raise ValueError(f"{group}: keys are not closed under the left/right swap; add {missing}")
        out[group] = new
    return out


# --------------------------------------------------------------------------- elementary ops
def random_crop_offsets(seed, height, width, crop_height: int, crop_width: int) -> Tuple[tf.Tensor, tf.Tensor]:
    """Mirrors TF1 ``data_augmentation.random_crop``: offsets uniform in [0, size - crop], inclusive.

    Args:
      seed: [2] int stateless seed.  height, width: scalar int tensors (the image size).
    Returns:
      (offset_y, offset_x): int32 scalars.
    """
    sy, sx = tf.unstack(tf.random.experimental.stateless_split(seed, 2))
    oy = tf.random.stateless_uniform([], sy, 0, height - crop_height + 1, dtype=tf.int32)
    ox = tf.random.stateless_uniform([], sx, 0, width - crop_width + 1, dtype=tf.int32)
    return oy, ox


def crop(x: tf.Tensor, offset_y, offset_x, crop_height: int, crop_width: int) -> tf.Tensor:
    """[H, W, ...] -> [crop_height, crop_width, ...] window starting at (offset_y, offset_x)."""
    x = tf.convert_to_tensor(x)
    out = x[offset_y:offset_y + crop_height, offset_x:offset_x + crop_width]
    return tf.ensure_shape(out, [crop_height, crop_width] + x.shape[2:].as_list())


def flow_horizontal_flip(flow: tf.Tensor) -> tf.Tensor:
    """Mirrors TF1 ``data_augmentation.flow_horizontal_flip``: [H, W, 2] left-right flip, u negated."""
    flow = tf.reverse(flow, axis=[1])
    return flow * tf.constant([-1.0, 1.0], flow.dtype)


def flow_vertical_flip(flow: tf.Tensor) -> tf.Tensor:
    """Mirrors TF1 ``data_augmentation.flow_vertical_flip``: [H, W, 2] up-down flip, v negated."""
    flow = tf.reverse(flow, axis=[0])
    return flow * tf.constant([1.0, -1.0], flow.dtype)


def channel_permute(image: tf.Tensor, index) -> tf.Tensor:
    """Mirrors TF1 ``data_augmentation.random_channel_swap`` (one of 6 orders, here chosen by index).

    image: [..., 3]; index: int scalar in [0, 6).
    """
    order = tf.gather(tf.constant(CHANNEL_PERMUTATIONS, tf.int32), index)
    return tf.gather(image, order, axis=-1)


# --------------------------------------------------------------------------- parameters
def draw_augment_params(seed, height, width, crop_height: int, crop_width: int,
                        flip_horizontal: float = 0.5, flip_vertical: float = 0.5,
                        channel_permutation: bool = True) -> Dict[str, tf.Tensor]:
    """Draw one example's augmentation from a stateless seed.

    Args:
      seed: [2] int stateless seed (e.g. from (run seed, element index)).
      height, width: the source image size (scalar tensors or ints).
      crop_height, crop_width: static crop size.
      flip_horizontal, flip_vertical: flip probabilities (TF1: 0.5 each, independent).
      channel_permutation: draw one of the 6 channel orders (TF1: yes), else identity.
    Returns:
      {"offset_y", "offset_x": int32, "flip_horizontal", "flip_vertical": bool,
       "channel_permutation": int32, "crop_height", "crop_width": python ints}.
    """
    s_crop, s_h, s_v, s_c = tf.unstack(tf.random.experimental.stateless_split(seed, 4))
    tf.debugging.assert_greater_equal(
        tf.stack([height, width]), tf.constant([crop_height, crop_width], tf.int32),
        message=f"image smaller than the {crop_height}x{crop_width} crop")
    oy, ox = random_crop_offsets(s_crop, height, width, crop_height, crop_width)
    perm = (tf.random.stateless_uniform([], s_c, 0, 6, dtype=tf.int32) if channel_permutation
            else tf.constant(0, tf.int32))
    return {
        "offset_y": oy, "offset_x": ox, "crop_height": crop_height, "crop_width": crop_width,
        "flip_horizontal": tf.random.stateless_uniform([], s_h) < flip_horizontal,
        "flip_vertical": tf.random.stateless_uniform([], s_v) < flip_vertical,
        "channel_permutation": perm,
    }


# --------------------------------------------------------------------------- whole examples
def _hflip(group: str, x: tf.Tensor) -> tf.Tensor:
    return flow_horizontal_flip(x) if group == "flows" else tf.reverse(x, axis=[1])


def _vflip(group: str, x: tf.Tensor) -> tf.Tensor:
    return flow_vertical_flip(x) if group == "flows" else tf.reverse(x, axis=[0])


def geometric_augment(example: Mapping[str, Mapping[str, tf.Tensor]],
                      params: Mapping[str, tf.Tensor]) -> Dict[str, Dict[str, tf.Tensor]]:
    """Crop, horizontal flip with the left/right view swap, vertical flip (TF1 order: crop, flips).

    Every tensor is [H, W, ...] of the same H, W; a flow keeps mapping its cropped/flipped
    source view onto its cropped/flipped target view (pixel coordinates of the crop).
    """
    unknown = set(example) - set(GROUPS)
    if unknown:
        raise ValueError(f"unknown example groups {sorted(unknown)}; use {GROUPS}")
    ch, cw = params["crop_height"], params["crop_width"]
    cropped = {g: {k: crop(v, params["offset_y"], params["offset_x"], ch, cw) for k, v in items.items()}
               for g, items in example.items()}
    swapped = swap_stereo_views(cropped)  # swapped[g][k] = cropped[g][swapped_key(k)]
    out = {}
    for g, items in cropped.items():
        out[g] = {}
        for k, v in items.items():
            flipped_h = tf.cond(params["flip_horizontal"],
                                lambda g=g, k=k: _hflip(g, swapped[g][k]), lambda v=v: v)
            out[g][k] = tf.cond(params["flip_vertical"],
                                lambda g=g, x=flipped_h: _vflip(g, x), lambda x=flipped_h: x)
    return out


def photometric_augment(example: Mapping[str, Mapping[str, tf.Tensor]],
                        params: Mapping[str, tf.Tensor]) -> Dict[str, Dict[str, tf.Tensor]]:
    """The channel permutation, shared by all images of the example (flows/masks untouched)."""
    out = {g: dict(items) for g, items in example.items()}
    out["images"] = {k: channel_permute(v, params["channel_permutation"])
                     for k, v in example["images"].items()}
    return out


def augment_example(example, params):
    """``photometric_augment(geometric_augment(example))``: the full TF1 training augmentation."""
    return photometric_augment(geometric_augment(example, params), params)


# --------------------------------------------------------------------------- photometric jitter
# The paper (Sec. 4) adopts "similar data augmentation strategy as FlowNet"; TF1 DDFlow has
# none (crop, flips and channel permutation only), so it is off by default ([data]
# photometric_augment).  Only FlowNet's photometric part is used:
#
# * brightness (additive), contrast (multiplicative about 0.5), per-channel colour scaling and
#   gamma are drawn ONCE per sample and applied to all 4 views.  L_p compares every view with
#   every other one (12 maps, left/right and t/t+1); a transform that differed between views
#   would be a change of appearance the census loss is asked to explain by motion, and the
#   rig's own right-camera gain difference stays what it is.  So it models a global camera
#   change.
# * Gaussian noise: its std is drawn once per sample, its values independently per view
#   (sensor noise is independent between exposures and cameras).
# * Values are clipped to [0, 1] after the shared transform and again after the noise.
#
# FlowNet's geometric part (per-image rotation, scaling, translation) is left out on purpose:
# applied per view it breaks rectified stereo (epipolar lines no longer horizontal, the
# left->right map is no longer (-d, 0)) and the quadrilateral and triangle constraints that
# tie the 4 views together; applied identically to all views it is already covered by the
# shared crop and flips above.
PHOTOMETRIC_KEYS = ("brightness", "contrast", "colour", "gamma", "noise_std", "noise_seeds")


def draw_photometric_params(seed, views: int = 4, brightness_std: float = 0.2,
                            contrast_range=(0.2, 1.4), colour_range=(0.5, 2.0),
                            gamma_range=(0.7, 1.5), noise_std_max: float = 0.04) -> Dict[str, tf.Tensor]:
    """One sample's photometric jitter from a [2] stateless seed.

    Returns {"brightness": [], "contrast": [], "colour": [3], "gamma": [], "noise_std": []
    float32 (shared by the views), "noise_seeds": [views, 2] (one noise seed per view)}.
    A range (lo, hi) with lo == hi, brightness_std 0 or noise_std_max 0 switches that part off.
    """
    for name, (lo, hi) in (("contrast", contrast_range), ("colour", colour_range), ("gamma", gamma_range)):
        if not 0.0 < lo <= hi:
            raise ValueError(f"{name} range must satisfy 0 < min <= max, got ({lo}, {hi})")
    if brightness_std < 0 or noise_std_max < 0:
        raise ValueError("brightness_std and noise_std_max must be >= 0")
    s_b, s_c, s_col, s_g, s_n, s_views = tf.unstack(tf.random.experimental.stateless_split(seed, 6))
    uniform = lambda shape, s, lo, hi: tf.random.stateless_uniform(shape, s, float(lo), float(hi))
    return {
        "brightness": tf.random.stateless_normal([], s_b) * float(brightness_std),
        "contrast": uniform([], s_c, *contrast_range),
        "colour": uniform([3], s_col, *colour_range),
        "gamma": uniform([], s_g, *gamma_range),
        "noise_std": uniform([], s_n, 0.0, noise_std_max),
        "noise_seeds": tf.random.experimental.stateless_split(s_views, views),
    }


def photometric_jitter_image(image: tf.Tensor, params: Mapping[str, tf.Tensor], view: int) -> tf.Tensor:
    """[..., 3] float image in [0, 1] -> jittered, in [0, 1].  ``view``: index into noise_seeds.

    Order: contrast about 0.5, colour scale, brightness, clip; gamma; noise (this view's seed), clip.
    """
    x = tf.convert_to_tensor(image, tf.float32)
    x = (x - 0.5) * params["contrast"] + 0.5
    x = x * params["colour"] + params["brightness"]
    x = tf.clip_by_value(x, 0.0, 1.0)
    x = tf.pow(x, params["gamma"])
    noise = tf.random.stateless_normal(tf.shape(x), params["noise_seeds"][view]) * params["noise_std"]
    return tf.clip_by_value(x + noise, 0.0, 1.0)


def photometric_jitter(images: Mapping[str, tf.Tensor], params: Mapping[str, tf.Tensor]) -> Dict[str, tf.Tensor]:
    """{"image_1".."image_K": float [H, W, 3] in [0, 1]} -> the same keys, jittered.

    The shared transform is the same for every view; view ``image_k`` gets noise seed k - 1.
    """
    out = {}
    for k, v in images.items():
        view = int(_VIEW_SUFFIX.match(k).group(2)[1:]) - 1
        out[k] = photometric_jitter_image(v, params, view)
    return out


def photometric_params_from_config(seed, data_config, views: int = 4) -> Dict[str, tf.Tensor]:
    """:func:`draw_photometric_params` with the ranges of ``[data]``."""
    d = data_config
    return draw_photometric_params(seed, views, d.brightness_std, (d.contrast_min, d.contrast_max),
                                   (d.colour_min, d.colour_max), (d.gamma_min, d.gamma_max),
                                   d.noise_std_max)
