"""Inference on images of any size, exactly as the SavedModel does it.

Preprocessing (one definition, used by :func:`predict_flow`, the evaluation
and the exported SavedModel):

1. uint8 images are divided by 255; float images must already be in [0, 1];
2. both images are resized to the inference size (default: H and W rounded up
   to a multiple of 64, e.g. KITTI 375x1242 -> 384x1280, the paper's test size)
   with align_corners bilinear (``resize_method="bilinear"``) or nearest
   neighbour (``"nearest"``, what SelFlow's test code did);
3. the network's ``full_res`` flow is resized back to the input size with the
   same method and its u, v scaled by the size ratios (``flow_resize``).

Disparity is ``d = max(-u, 0)`` of the left->right flow: a rectified pair has
d >= 0, so negative values (pixels whose match the net places to the right,
mostly occluded borders) are clipped to 0 rather than reported as negative
disparities.
"""
from __future__ import annotations

import weakref
from typing import Optional, Tuple

import numpy as np
import tensorflow as tf

from flow2stereo_tf.errors import DataError, ShapeError
from flow2stereo_tf.ops.resize import flow_resize, resize_align_corners
from flow2stereo_tf.views import disparity_from_flow

# The network halves the images 6 times, and the export accepts only multiples of 64.
SIZE_MULTIPLE = 64
# A larger fixed inference size would need tens of GB for the cost volumes.
MAX_INFERENCE_SIDE = 8192


def check_inference_size(height, width, what: str = "inference size") -> Optional[Tuple[int, int]]:
    """A fixed inference size as (H, W), or None for 0 x 0 / None x None (round each input up).

    Raises ShapeError for one side without the other, negative or non-integer sides, sides
    that are not multiples of 64 (what the SavedModel export requires) or over 8192.
    """
    unset = [v is None or (not isinstance(v, (str, bytes)) and v == 0) for v in (height, width)]
    if all(unset):
        return None
    if any(unset):
        raise ShapeError(f"{what}: give both height and width (or neither), got {height} x {width}")
    try:
        h, w = int(height), int(width)
        if (h, w) != (height, width):
            raise ValueError
    except (TypeError, ValueError):
        raise ShapeError(f"{what} must be integers, got {height!r} x {width!r}") from None
    if h < 0 or w < 0:
        raise ShapeError(f"{what} must be positive, got {h}x{w}")
    if h % SIZE_MULTIPLE or w % SIZE_MULTIPLE:
        raise ShapeError(f"{what} must be multiples of {SIZE_MULTIPLE} (e.g. 384x1280), got {h}x{w}; "
                         "0 x 0 rounds each input up to a multiple of 64")
    if max(h, w) > MAX_INFERENCE_SIDE:
        raise ShapeError(f"{what} must be at most {MAX_INFERENCE_SIDE} per side, got {h}x{w}")
    return h, w


def inference_size(height, width, multiple: int = 64):
    """(H, W) rounded up to a multiple of ``multiple`` (ints or int tensors)."""
    return ((height + multiple - 1) // multiple) * multiple, ((width + multiple - 1) // multiple) * multiple


def to_float_images(images: tf.Tensor) -> tf.Tensor:
    """uint8 -> float32 / 255; float -> float32 unchanged (expected in [0, 1])."""
    if images.dtype == tf.uint8:
        return tf.cast(images, tf.float32) / 255.0
    return tf.cast(images, tf.float32)


def image_spec(name: Optional[str] = None, dtype=tf.float32) -> tf.TensorSpec:
    """The input spec of every traced inference (predict, the SavedModel's signatures, the ONNX
    export): any batch, height and width, 3 channels."""
    return tf.TensorSpec([None, None, None, 3], dtype, name=name)


def infer_flow(model, image1: tf.Tensor, image2: tf.Tensor, size=None,
               method: str = "bilinear") -> tf.Tensor:
    """TF graph code: [B,H,W,3] x2 (uint8 or float) -> [B,H,W,2] flow at the input size.

    Args:
      model: a PWCFlow (anything returning ``{"full_res": ...}`` for ``[im1, im2]``).
      size: inference (h, w); None = round the input size up to a multiple of 64.
      method: "bilinear" or "nearest" for both resizes.
    """
    image1 = to_float_images(image1)
    image2 = to_float_images(image2)
    shape = tf.shape(image1)
    height, width = shape[1], shape[2]
    if size is None:
        size = inference_size(height, width)
    size = tf.stack([tf.cast(size[0], tf.int32), tf.cast(size[1], tf.int32)])
    im1 = resize_align_corners(image1, size, method)
    im2 = resize_align_corners(image2, size, method)
    flow = model([im1, im2], training=False)["full_res"]
    return flow_resize(flow, tf.stack([height, width]), method)


# A model's calls at one input dtype, inference size and resize method run eagerly until they
# reach EAGER_PAIRS image pairs, the later ones one traced graph (grappler's conv + bias +
# activation fusions make it faster than eager execution). A trace costs what the graph saves
# over 4-7 pairs at 375x1242-720x1280 (docs/runs/bench_predict_trace_zen5.json), so a one-pair
# predict skips it and a long sequence pays it once.
EAGER_PAIRS = 4
# model -> {(dtype, size, method): pairs run so far, or the traced function}; an entry dies with its model.
_TRACED = weakref.WeakKeyDictionary()


def traced_infer_flow(model, dtype, size=None, method: str = "bilinear"):
    """:func:`infer_flow` of ``model`` at inference ``size`` (None or (h, w)) with ``method``,
    as one ``tf.function`` of ``(image1, image2)``, [B, H, W, 3] images of ``dtype`` of any
    batch and size; the function holds only a weak reference to ``model``."""
    ref = weakref.ref(model)  # the function must not keep its model alive
    spec = image_spec(dtype=dtype)
    return tf.function(lambda image1, image2: infer_flow(ref(), image1, image2, size, method),
                       input_signature=[spec, spec], autograph=False)


def run_infer_flow(model, image1: tf.Tensor, image2: tf.Tensor, size=None,
                   method: str = "bilinear") -> tf.Tensor:
    """:func:`infer_flow`, eager while the model has run fewer than :data:`EAGER_PAIRS` pairs at
    this input dtype, ``size`` and ``method``, then one traced graph (:func:`traced_infer_flow`,
    traced once per model and key: frames of other sizes or batches reuse it)."""
    key = (image1.dtype, size, method)
    try:
        by_key = _TRACED.setdefault(model, {})
    except TypeError:  # a model that takes no weak reference: always eager
        return infer_flow(model, image1, image2, size, method)
    done = by_key.get(key, 0)
    if isinstance(done, int):
        if done < EAGER_PAIRS:
            by_key[key] = done + int(image1.shape[0])
            return infer_flow(model, image1, image2, size, method)
        by_key[key] = traced_infer_flow(model, key[0], size, method)
    return by_key[key](image1, image2)


def _as_batch(image, name: str) -> Tuple[np.ndarray, bool]:
    arr = np.asarray(image)
    given = arr.shape
    if arr.ndim == 3:
        arr, single = arr[np.newaxis], True
    elif arr.ndim == 4:
        single = False
    else:
        raise ShapeError(f"{name} must be [H,W,3] or [B,H,W,3], got shape {arr.shape}")
    if arr.shape[-1] != 3:  # the shape as given, not as batched here
        raise ShapeError(f"{name} must have 3 channels (RGB), got shape {given}")
    if min(arr.shape[:3]) < 1:
        raise ShapeError(f"{name} is empty (shape {given}): batch, height and width must all "
                         "be at least 1")
    if arr.dtype == np.uint8:
        return arr, single
    if not np.issubdtype(arr.dtype, np.floating):
        raise ShapeError(f"{name} must be uint8 or float in [0, 1], got dtype {arr.dtype}")
    finite = np.isfinite(arr)
    if not finite.all():
        raise DataError(f"{name} has {int(arr.size - finite.sum())} NaN or infinite values "
                        "(one would turn the whole flow into NaN)")
    if np.min(arr) < -1e-3 or np.max(arr) > 1 + 1e-3:
        raise ShapeError(f"{name} is float but not in [0, 1] (range {arr.min():.3g}..{arr.max():.3g}); "
                         "pass uint8 or divide by 255")
    return arr.astype(np.float32), single


def _pair(image1, image2, names=("image1", "image2")):
    a, single_a = _as_batch(image1, names[0])
    b, single_b = _as_batch(image2, names[1])
    if a.shape[:3] != b.shape[:3] or single_a != single_b:
        raise ShapeError(f"{names[0]} {np.shape(image1)} and {names[1]} {np.shape(image2)} differ in size")
    if a.dtype != b.dtype:  # one uint8, one float: bring both to float in [0, 1]
        a = a.astype(np.float32) / 255.0 if a.dtype == np.uint8 else a
        b = b.astype(np.float32) / 255.0 if b.dtype == np.uint8 else b
    return a, b, single_a


def _fixed_size(size, height, width) -> Optional[Tuple[int, int]]:
    if size is not None:
        if height or width:
            raise ShapeError("give size or height and width, not both")
        try:
            height, width = size
        except (TypeError, ValueError):
            raise ShapeError(f"size must be (height, width), got {size!r}") from None
        if height == 0 or width == 0:  # an explicit size of 0 is not "round up"
            raise ShapeError(f"inference size must be positive, got {height}x{width}")
    return check_inference_size(height, width)


def predict_flow(model, image1, image2, size: Optional[Tuple[int, int]] = None,
                 resize_method: str = "bilinear", height: Optional[int] = None,
                 width: Optional[int] = None) -> np.ndarray:
    """Flow from ``image1`` to ``image2`` as numpy, at the input size.

    Args:
      model: a PWCFlow.
      image1, image2: [H,W,3] or [B,H,W,3], uint8 or float in [0, 1].
      size / height, width: inference size, multiples of 64 (at most 8192); default
        (None or 0 x 0) rounds each input up to a multiple of 64.
      resize_method: "bilinear" (default) or "nearest".

    Returns:
      [H,W,2] (or [B,H,W,2]) float32 flow in pixels of the input grid.

    Raises:
      ShapeError: wrong rank, channels, dtype, range, empty images, a bad inference size.
      DataError: NaN or infinite pixel values.
    """
    size = _fixed_size(size, height, width)
    a, b, single = _pair(image1, image2)
    flow = run_infer_flow(model, tf.constant(a), tf.constant(b), size, resize_method).numpy()
    return flow[0] if single else flow


def predict_disparity(model, left, right, size: Optional[Tuple[int, int]] = None,
                      resize_method: str = "bilinear", height: Optional[int] = None,
                      width: Optional[int] = None) -> np.ndarray:
    """Disparity ``max(-u, 0)`` of the left->right flow; [H,W] (or [B,H,W]) float32."""
    size = _fixed_size(size, height, width)
    a, b, single = _pair(left, right, ("left", "right"))
    flow = run_infer_flow(model, tf.constant(a), tf.constant(b), size, resize_method)
    disp = disparity_from_flow(flow).numpy()[..., 0]
    return disp[0] if single else disp
