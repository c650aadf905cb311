"""the proxy tasks of stage 2 (paper Sec. 4.2, Stage 2): crop, noise, down-scaling.

Pure TF functions on a batched *stage-2 example*::

    {"images": {1: I1, 2: I2, 3: I3, 4: I4},      each [B, H, W, 3] float in [0, 1]
     "flows":  {(i, j): w~_i->j},                   [B, H, W, 2] teacher targets, pixels
     "masks":  {(i, j): M~_i->j},                   [B, H, W, 1] teacher confidence 0/1
     "target_images": {1: I1', ..}}                 optional, added by the noise: the
                                                    views as the *second* image of a pair

The student sees the transformed images; the targets are transformed *exactly* so
that w~ still maps the transformed I_i onto the transformed I_j:

* **patch crop** (:func:`random_patch_crop`; DDFlow's second crop, 224x640 out of the
  320x896 training crop): one window for the whole batch and every tensor; flows are
  unchanged (a crop moves both images by the same offset).  Offsets ``uniform(0, size - patch)`` with the maximum
  **exclusive**, as DDFlow's ``build_data_distillation``.  Pixels whose match leaves
  the patch keep the teacher's (full-image) target: hallucinated occlusions.
* **scale** (the paper's "random scale (down-sample)"): all 4 images resized by one
  factor s ~ U(scale_min, scale_max) per batch to round(s H) x round(s W) with
  bilinear, align_corners resizing; flows resampled the same way and multiplied by
  the align_corners coordinate ratios ((w' - 1)/(w - 1), (h' - 1)/(h - 1)) - the exact
  map of pixel positions - rather than ``flow_resize``'s w'/w (a TF1 quirk that
  would bias every target by ~0.1-0.5 %); masks resized with NEAREST neighbour so they
  stay 0/1.  A flow with a mask is resampled from its *confident* pixels only
  (:func:`resize_flow_confident`): a bilinear blend with an unconfident neighbour (the
  oracle's 0 at invisible pixels, a teacher's failed fb check) would be a confident target
  that no pixel has.
* **noise** (the paper's "injecting random noise into the second image", and SelFlow's
  superpixel noise in the target frame I_t+1): per example, with probability p, one of
  the 4 views k (uniform) is corrupted **in its target role only**.  ``images`` stay
  clean and a second set ``target_images`` (view k noisy, the others clean) is added;
  the student's forward (``networks.all_pairs.forward_all_pairs(..., target_images=)``)
  gives pair (i, j) the reference ``images[i]`` and the target ``target_images[j]``, so
  the 3 pairs (i, k) see the noise in their second image and the 3 pairs (k, j) see a
  clean first image.  All 12 keep the teacher's targets - the noised pixels are where
  the student is challenged (its own fb check fails there: v1's mask).  Types:
    - ``superpixel``: ``noise_regions`` cells of a random Voronoi partition into
      ``num_cells`` cells (a cheap TF-native stand-in for SLIC superpixels, computed
      on a 1/4-resolution grid: compact, convex regions of similar size, which is what
      SLIC produces on texture; it ignores image edges, which only matters for where
      the hole's border falls) are replaced by i.i.d. U(0, 1) per pixel and channel
      (the third-party SelFlow fork's recipe: 3 regions, U(0, 1)).  Not SLIC itself:
      SelFlow ran ``skimage.segmentation.slic`` offline, but scikit-image is only a
      test extra here and opencv-python-headless has no ``ximgproc`` (contrib), so no
      runtime dependency provides SLIC; the Voronoi cells also run in the graph (no
      ``numpy_function``, so on any device, under XLA and for random crops/scales);
    - ``gaussian``: i.i.d. N(0, noise_std^2) added to every pixel of view k, clipped
      to [0, 1];
    - ``none``.

All randomness is stateless, from per-example [2] int seeds carried in the batch, so
a resumed run draws the same tasks.  Order: crop, scale, noise (noise last so it
stays pixel-level at the network input).
"""
from __future__ import annotations

from typing import Dict, Mapping, Optional, Tuple

import tensorflow as tf

from flow2stereo_tf.config import SelfSupervisionConfig, choices
from flow2stereo_tf.ops.resize import resize_align_corners
from flow2stereo_tf.views import VIEWS

Example = Dict[str, Dict]
NOISE_TYPES = choices("self_supervision", "noise_type")
DEFAULT_NUM_CELLS = 100  # skimage.segmentation.slic's default n_segments
VORONOI_STRIDE = 4

# Purposes of the stateless sub-seeds (fold_in constants).
_CROP_APPLY, _CROP_Y, _CROP_X, _SCALE_APPLY, _SCALE_S = 11, 12, 13, 21, 22
_NOISE_APPLY, _NOISE_VIEW, _NOISE_CELLS, _NOISE_PICK, _NOISE_VALUES = 31, 32, 33, 34, 35


def _sub(seed, purpose: int) -> tf.Tensor:
    return tf.random.experimental.stateless_fold_in(tf.cast(seed, tf.int64), purpose)


def _size(x: tf.Tensor) -> Tuple[tf.Tensor, tf.Tensor]:
    shape = tf.shape(x)
    return shape[1], shape[2]


def _map(example: Mapping, image_fn, flow_fn, mask_fn) -> Example:
    out = {"images": {k: image_fn(v) for k, v in example["images"].items()},
           "flows": {k: flow_fn(v) for k, v in example.get("flows", {}).items()},
           "masks": {k: mask_fn(v) for k, v in example.get("masks", {}).items()}}
    if "target_images" in example:
        out["target_images"] = {k: image_fn(v) for k, v in example["target_images"].items()}
    return out


def _reference(example: Mapping) -> tf.Tensor:
    return example["images"][next(iter(example["images"]))]


# ----------------------------------------------------------------------------- patch crop
# (named apart from data.augment.crop, the stage-1 crop of one tensor to the training size)
def crop_patch(example: Mapping, offset_y, offset_x, patch_height, patch_width) -> Example:
    """Cut the window [oy, oy + ph) x [ox, ox + pw) out of every tensor; flows unchanged.

    Args:
      example: a stage-2 example (tensors [B, H, W, C]).
      offset_y, offset_x, patch_height, patch_width: int scalars (Python or tensors).
    Returns:
      the example with every tensor [B, ph, pw, C].
    """
    cut = lambda x: x[:, offset_y:offset_y + patch_height, offset_x:offset_x + patch_width]  # noqa: E731
    return _map(example, cut, cut, cut)


def patch_offsets(seed, height, width, patch_height, patch_width) -> Tuple[tf.Tensor, tf.Tensor]:
    """DDFlow offsets: uniform in [0, size - patch) (maxval exclusive; 0 when size == patch)."""
    def draw(purpose, size, patch):
        hi = tf.maximum(size - patch, 1)
        return tf.random.stateless_uniform([], _sub(seed, purpose), 0, hi, dtype=tf.int32)
    return draw(_CROP_Y, height, patch_height), draw(_CROP_X, width, patch_width)


def random_patch_crop(example: Mapping, seed, patch_height: int, patch_width: int,
                probability: float = 1.0) -> Example:
    """With ``probability``, crop one ``patch_height x patch_width`` window for the whole batch.

    seed: [2] int.  A patch larger than the images is clamped to the image size.
    """
    height, width = _size(_reference(example))
    ph = tf.minimum(tf.constant(patch_height, tf.int32), height)
    pw = tf.minimum(tf.constant(patch_width, tf.int32), width)
    oy, ox = patch_offsets(seed, height, width, ph, pw)
    apply = tf.random.stateless_uniform([], _sub(seed, _CROP_APPLY)) < probability
    oy = tf.where(apply, oy, 0)
    ox = tf.where(apply, ox, 0)
    return crop_patch(example, oy, ox, tf.where(apply, ph, height), tf.where(apply, pw, width))


# ----------------------------------------------------------------------------- scale
def scaled_size(height, width, factor) -> tf.Tensor:
    """[2] int32 (round(factor H), round(factor W)), at least 2 x 2."""
    hw = tf.cast(tf.stack([height, width]), tf.float32) * tf.cast(factor, tf.float32)
    return tf.maximum(tf.cast(tf.round(hw), tf.int32), 2)


def resize_flow_exact(flow: tf.Tensor, size) -> tf.Tensor:
    """[B, H, W, 2] flow -> [B, h, w, 2] on the align_corners-resized grid.

    Resampled bilinearly (align_corners) and scaled by ((w - 1)/(W - 1), (h - 1)/(H - 1)):
    with align_corners a pixel x of the input sits at x (w - 1)/(W - 1) in the output,
    so a displacement u becomes u (w - 1)/(W - 1) exactly.
    """
    flow = tf.convert_to_tensor(flow, tf.float32)
    size = tf.cast(tf.convert_to_tensor(size), tf.int32)
    height, width = _size(flow)
    out = resize_align_corners(flow, size, "bilinear")
    ratio = lambda new, old: tf.cast(new - 1, tf.float32) / tf.cast(tf.maximum(old - 1, 1), tf.float32)  # noqa: E731
    return out * tf.stack([ratio(size[1], width), ratio(size[0], height)])


def resize_flow_confident(flow: tf.Tensor, mask: tf.Tensor, size) -> tf.Tensor:
    """:func:`resize_flow_exact` from the confident pixels alone.

    flow [B, H, W, 2], mask [B, H, W, 1] 0/1 -> [B, h, w, 2].  Each output pixel is the
    bilinear (align_corners) blend of its confident neighbours, their weights renormalised
    to sum to 1; a pixel with no confident neighbour gets the plain blend (its nearest-
    neighbour mask is 0 then: the nearest input pixel is one of the neighbours).
    """
    flow = tf.convert_to_tensor(flow, tf.float32)
    mask = tf.cast(mask, tf.float32)
    weight = resize_align_corners(mask, size, "bilinear")
    confident = resize_flow_exact(flow * mask, size) / tf.maximum(weight, 1e-6)
    return tf.where(weight > 1e-6, confident, resize_flow_exact(flow, size))


def scale(example: Mapping, size) -> Example:
    """Resize every image (bilinear), flow (:func:`resize_flow_confident` with its mask,
    :func:`resize_flow_exact` without one) and mask (nearest) to ``size``."""
    out = _map(example,
               lambda x: resize_align_corners(x, size, "bilinear"),
               lambda f: f,
               lambda m: resize_align_corners(m, size, "nearest"))
    masks = example.get("masks", {})
    out["flows"] = {k: resize_flow_confident(f, masks[k], size) if k in masks
                    else resize_flow_exact(f, size) for k, f in example.get("flows", {}).items()}
    return out


def random_scale(example: Mapping, seed, probability: float = 0.5, scale_min: float = 0.5,
                 scale_max: float = 1.0) -> Example:
    """With ``probability``, down-scale the whole batch by one s ~ U(scale_min, scale_max).

    seed: [2] int.  Returns the example at round(s H) x round(s W) (unchanged size otherwise).
    """
    height, width = _size(_reference(example))
    s = tf.random.stateless_uniform([], _sub(seed, _SCALE_S), scale_min, scale_max)
    apply = tf.random.stateless_uniform([], _sub(seed, _SCALE_APPLY)) < probability
    size = tf.where(apply, scaled_size(height, width, s), tf.stack([height, width]))
    same = tf.reduce_all(tf.equal(size, tf.stack([height, width])))
    # Resizing to the same size is the identity only up to rounding; skip it exactly.
    return tf.cond(same, lambda: _map(example, tf.identity, tf.identity, tf.identity),
                   lambda: scale(example, size))


# ----------------------------------------------------------------------------- noise
def voronoi_regions(seed, height, width, num_cells: int = DEFAULT_NUM_CELLS,
                    num_regions: int = 3, stride: int = VORONOI_STRIDE) -> tf.Tensor:
    """[H, W, 1] float 0/1: the union of ``num_regions`` random cells of a random Voronoi partition.

    ``num_cells`` sites uniform in the image; each pixel of a 1/stride grid goes to its
    nearest site; ``num_regions`` distinct cells are picked uniformly; the grid mask is
    upsampled with nearest neighbour.  seed: [2] int.
    """
    gh = (height + stride - 1) // stride
    gw = (width + stride - 1) // stride
    sites = tf.random.stateless_uniform([num_cells, 2], _sub(seed, _NOISE_CELLS)) * \
        tf.cast(tf.stack([gh, gw]), tf.float32)
    ys, xs = tf.meshgrid(tf.range(gh), tf.range(gw), indexing="ij")
    grid = tf.cast(tf.stack([tf.reshape(ys, [-1]), tf.reshape(xs, [-1])], -1), tf.float32) + 0.5
    dist = tf.reduce_sum(tf.square(grid[:, None, :] - sites[None, :, :]), -1)  # [gh*gw, K]
    cell = tf.argmin(dist, axis=1, output_type=tf.int32)
    scores = tf.random.stateless_uniform([num_cells], _sub(seed, _NOISE_PICK))
    picked = tf.math.top_k(scores, k=min(num_regions, num_cells)).indices
    inside = tf.reduce_any(tf.equal(cell[:, None], picked[None, :]), axis=1)
    coarse = tf.reshape(tf.cast(inside, tf.float32), [1, gh, gw, 1])
    fine = tf.image.resize(coarse, tf.stack([gh * stride, gw * stride]), method="nearest")
    return fine[0, :height, :width]


def superpixel_noise(image: tf.Tensor, seed, num_regions: int = 3,
                     num_cells: int = DEFAULT_NUM_CELLS) -> Tuple[tf.Tensor, tf.Tensor]:
    """One image [H, W, 3] -> (image with U(0,1) in the picked regions, region [H, W, 1])."""
    height, width = tf.shape(image)[0], tf.shape(image)[1]
    region = voronoi_regions(seed, height, width, num_cells, num_regions)
    noise = tf.random.stateless_uniform(tf.shape(image), _sub(seed, _NOISE_VALUES))
    return image * (1.0 - region) + noise * region, region


def gaussian_noise(image: tf.Tensor, seed, std: float = 0.1) -> Tuple[tf.Tensor, tf.Tensor]:
    """One image [H, W, 3] -> (clip(image + N(0, std^2), 0, 1), all-ones region [H, W, 1])."""
    noise = tf.random.stateless_normal(tf.shape(image), _sub(seed, _NOISE_VALUES), stddev=std)
    return tf.clip_by_value(image + noise, 0.0, 1.0), tf.ones_like(image[..., :1])


def random_noise(example: Mapping, seeds: tf.Tensor, probability: float = 0.5,
                 noise_type: str = "superpixel", num_regions: int = 3, std: float = 0.1,
                 num_cells: int = DEFAULT_NUM_CELLS) -> Tuple[Example, Dict[int, tf.Tensor]]:
    """Per example, with ``probability``, corrupt one uniformly chosen view as a target image.

    Args:
      example: a stage-2 example with a static batch size B.
      seeds: [B, 2] int per-example seeds.
    Returns:
      (example, {view: [B, H, W, 1] region that was noised}).  The example's ``images``
      are the clean inputs (the reference role, first image of a pair); when noise is
      on, ``target_images`` holds the views as the second image of a pair: view k noisy
      for the examples that drew k, every other view clean.  Without noise (type
      ``none`` or probability 0) there is no ``target_images``: both roles see
      ``images``.  Flows and masks are untouched: the targets stay the teacher's.
    """
    if noise_type not in NOISE_TYPES:
        raise ValueError(f"unknown noise_type {noise_type!r}; use one of {NOISE_TYPES}")
    images = dict(example["images"])
    ref = _reference(example)
    empty = {v: tf.zeros_like(images[v][..., :1]) for v in images}
    if noise_type == "none" or probability <= 0:
        return _map(example, tf.identity, tf.identity, tf.identity), empty
    batch = ref.shape[0]
    if batch is None:
        raise ValueError("random_noise needs a static batch size")
    noised, regions, chosen = [], [], []
    for b in range(batch):
        seed = seeds[b]
        apply = tf.random.stateless_uniform([], _sub(seed, _NOISE_APPLY)) < probability
        view = tf.random.stateless_uniform([], _sub(seed, _NOISE_VIEW), 0, len(VIEWS), dtype=tf.int32)
        # The noise does not depend on the view, so one draw serves whichever is chosen.
        stack = tf.stack([images[v][b] for v in VIEWS])  # [4, H, W, 3]
        target = tf.gather(stack, view)
        if noise_type == "superpixel":
            out, region = superpixel_noise(target, seed, num_regions, num_cells)
        else:
            out, region = gaussian_noise(target, seed, std)
        noised.append(out)
        regions.append(region * tf.cast(apply, tf.float32))
        chosen.append(tf.where(apply, view, -1))
    chosen = tf.stack(chosen)  # [B], view index 0..3 or -1
    noised = tf.stack(noised)
    regions = tf.stack(regions)
    out_images, out_regions = {}, {}
    for k, v in enumerate(VIEWS):
        hit = tf.cast(tf.equal(chosen, k), tf.float32)[:, None, None, None]
        r = regions * hit
        out_images[v] = images[v] * (1.0 - hit) + noised * hit
        out_regions[v] = r
    out = _map(example, tf.identity, tf.identity, tf.identity)
    out["target_images"] = out_images
    return out, out_regions


# ----------------------------------------------------------------------------- all three
def apply_proxy_tasks(example: Mapping, seeds: tf.Tensor, config=None,
                          num_cells: Optional[int] = None, batch_seed: Optional[tf.Tensor] = None
                          ) -> Tuple[Example, Dict[int, tf.Tensor]]:
    """crop -> scale -> noise with the probabilities and ranges of ``[self_supervision]``.

    Args:
      example: a stage-2 example (static batch size B).
      seeds: [B, 2] int per-example seeds.
      batch_seed: [2] int seed of the batch-level draws (crop window, scale factor: the
        examples of a batch share one size); default ``seeds[0]``.  The student passes the
        whole batch's seed, so a micro-batch draws what the whole batch would.
      config: a SelfSupervisionConfig or a Config (its ``self_supervision``); None = defaults.
      num_cells: Voronoi cells of the superpixel noise (default ``noise_cells``).
    Returns:
      (transformed example, {view: [B, h, w, 1] noised region}); the example has
      ``target_images`` (the second-image role) when noise is on, see :func:`random_noise`.
    """
    c = getattr(config, "self_supervision", config) if config is not None else SelfSupervisionConfig()
    seeds = tf.cast(seeds, tf.int64)
    batch_seed = seeds[0] if batch_seed is None else tf.cast(batch_seed, tf.int64)
    out = example
    if c.crop_probability > 0:
        out = random_patch_crop(out, _sub(batch_seed, 1), c.patch_height, c.patch_width, c.crop_probability)
    if c.scale_probability > 0:
        out = random_scale(out, _sub(batch_seed, 2), c.scale_probability, c.scale_min, c.scale_max)
    num_cells = c.noise_cells if num_cells is None else num_cells
    return random_noise(out, seeds, c.noise_probability, c.noise_type, c.noise_regions,
                        c.noise_std, num_cells)
