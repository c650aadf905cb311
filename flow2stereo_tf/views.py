"""The vocabulary of the pipeline: the four stereoscopic views, their 12 ordered pairs, and the keys
that name images, flows and confidence maps everywhere (data, targets, training, evaluation).

Views (paper Sec. 3.2, "Geometric Relationship in Motion")::

    I1 = left,  time t        I2 = right, time t
    I3 = left,  time t+1      I4 = right, time t+1

    1 ---stereo--- 2
    |  \\        /  |
  flow   cross     flow
    |  /        \\  |
    3 ---stereo--- 4

``flows[(i, j)]`` is the correspondence map w_i->j on the grid of I_i:
``I_i(p)`` corresponds to ``I_j(p + w_i->j(p))``, (u, v) = (x right, y down) in pixels.
Stereo maps (1<->2, 3<->4) are horizontal for rectified cameras (v = 0 by
geometry, Eq. 5/9), flow maps (1<->3, 2<->4) are optical flow of one camera,
cross maps (1<->4, 2<->3) are the "diagonal" cross-view flows.

Disparity sign convention: d >= 0 (paper, after Eq. 5); a left->right map
shifts a point to the left in the right image, so u_1->2 = -d_t, u_3->4 = -d_t+1
and ``disparity_from_flow(w_left_to_right) = max(-u, 0)``.

Keys: a view is an int (1..4) in code and ``image_key(view)`` = ``"image_<view>"`` (``IMAGE_KEYS``)
in every dict of images - training batches, evaluation samples, targets; a pair (i, j) is
``flow_key((i, j))`` = ``"flow_i_j"`` / ``conf_key((i, j))`` = ``"conf_i_j"``.  Keys end in the
view indices they refer to, which is what lets ``data.augment`` swap left and right views by
renaming keys.
"""
from __future__ import annotations

from typing import Dict, Mapping, Sequence, Tuple, Union

import tensorflow as tf

from flow2stereo_tf.errors import ShapeError

__all__ = ["Pair", "VIEWS", "VIEW_NAMES", "PAIRS", "STEREO_PAIRS", "FLOW_PAIRS", "CROSS_PAIRS",
           "LEFT_TO_RIGHT_PAIRS", "stereo_partner", "temporal_partner", "opposite", "pair_kind",
           "square_corner", "SQUARE_CORNERS", "disparity_from_flow", "flow_from_disparity",
           "as_views", "Flows", "Masks", "flow_key", "conf_key", "image_key", "IMAGE_KEYS"]

Pair = Tuple[int, int]

LEFT_T, RIGHT_T, LEFT_T1, RIGHT_T1 = 1, 2, 3, 4
VIEWS: Tuple[int, ...] = (LEFT_T, RIGHT_T, LEFT_T1, RIGHT_T1)
VIEW_NAMES: Dict[int, str] = {1: "left_t", 2: "right_t", 3: "left_t+1", 4: "right_t+1"}

# All 12 ordered pairs, in lexicographic order (the order of the batched forward pass).
PAIRS: Tuple[Pair, ...] = tuple((i, j) for i in VIEWS for j in VIEWS if i != j)

STEREO_PAIRS: Tuple[Pair, ...] = ((1, 2), (2, 1), (3, 4), (4, 3))
FLOW_PAIRS: Tuple[Pair, ...] = ((1, 3), (3, 1), (2, 4), (4, 2))
CROSS_PAIRS: Tuple[Pair, ...] = ((1, 4), (4, 1), (2, 3), (3, 2))
# Left -> right stereo maps: their -u is the disparity of the left image.
LEFT_TO_RIGHT_PAIRS: Tuple[Pair, ...] = ((1, 2), (3, 4))

_STEREO_PARTNER = {1: 2, 2: 1, 3: 4, 4: 3}
_TEMPORAL_PARTNER = {1: 3, 3: 1, 2: 4, 4: 2}
_OPPOSITE = {1: 4, 4: 1, 2: 3, 3: 2}


def stereo_partner(view: int) -> int:
    """The other camera at the same time (1<->2, 3<->4)."""
    return _STEREO_PARTNER[view]


def temporal_partner(view: int) -> int:
    """The same camera at the other time (1<->3, 2<->4)."""
    return _TEMPORAL_PARTNER[view]


def opposite(view: int) -> int:
    """The diagonal view: other camera, other time (1<->4, 2<->3)."""
    return _OPPOSITE[view]


def pair_kind(pair: Pair) -> str:
    """"stereo", "flow" or "cross" for an ordered pair of distinct views."""
    i, j = pair
    if j == _STEREO_PARTNER.get(i):
        return "stereo"
    if j == _TEMPORAL_PARTNER.get(i):
        return "flow"
    if j == _OPPOSITE.get(i):
        return "cross"
    raise ValueError(f"not a pair of distinct views 1..4: {pair!r}")


def square_corner(reference: int) -> Tuple[int, int, int, int]:
    """Relabel the 4-view square with ``reference`` in the role of I1.

    Returns (a, b, c, d): a = reference, b = its stereo partner (role of I2),
    c = its temporal partner (role of I3), d = the opposite view (role of I4).
    a->b and c->d are stereo maps, a->c and b->d flow maps, a->d the cross map:

        reference 1: (1, 2, 3, 4)     reference 2: (2, 1, 4, 3)
        reference 3: (3, 4, 1, 2)     reference 4: (4, 3, 2, 1)
    """
    return (reference, _STEREO_PARTNER[reference], _TEMPORAL_PARTNER[reference],
            _OPPOSITE[reference])


SQUARE_CORNERS: Tuple[Tuple[int, int, int, int], ...] = tuple(square_corner(v) for v in VIEWS)


def disparity_from_flow(flow_l2r) -> tf.Tensor:
    """Disparity d = max(-u, 0) of a left->right map, the KITTI convention (d >= 0).

    Args:
      flow_l2r: [..., 2] map w_1->2 (or w_3->4) on the left image's grid (e.g. [B,H,W,2]
        or [H,W,2]), a tensor or numpy array.

    Returns:
      [..., 1] float disparity tensor.  A rectified pair has d >= 0 for points in front of
      the cameras, so a positive u (a match to the right, which no point has) is clamped
      to 0 - as the KITTI PNGs store disparity and the benchmarks score it.  NaN stays NaN.
      Every disparity of the package (evaluation, submission, serving) is this one.
    """
    flow_l2r = tf.convert_to_tensor(flow_l2r)
    if flow_l2r.shape.rank == 0 or (flow_l2r.shape.rank and flow_l2r.shape[-1] not in (None, 2)):
        raise ShapeError(f"flow_l2r must be [..., 2], got shape {flow_l2r.shape}")
    return tf.maximum(-flow_l2r[..., 0:1], 0.0)


def flow_from_disparity(disparity: tf.Tensor) -> tf.Tensor:
    """[B,H,W,1] disparity d >= 0 -> [B,H,W,2] left->right map (-d, 0) (inverse of the above)."""
    disparity = tf.convert_to_tensor(disparity)
    return tf.concat([-disparity, tf.zeros_like(disparity)], axis=-1)


def as_views(images: Union[Mapping[int, tf.Tensor], Sequence[tf.Tensor], tf.Tensor]
             ) -> Dict[int, tf.Tensor]:
    """Normalise the 4 images to ``{1: I1, 2: I2, 3: I3, 4: I4}``, each [B, H, W, 3].

    Accepts a mapping view -> [B,H,W,3], a sequence of 4 such tensors (in view
    order), or one tensor [B, 4, H, W, 3] (axis 1 = view 1..4).
    """
    if isinstance(images, Mapping):
        missing = [v for v in VIEWS if v not in images]
        if missing:
            raise ShapeError(f"images is missing views {missing} (need keys 1, 2, 3, 4)")
        views = {v: tf.convert_to_tensor(images[v]) for v in VIEWS}
    elif isinstance(images, (list, tuple)):
        if len(images) != 4:
            raise ShapeError(f"need 4 images (I1..I4), got {len(images)}")
        views = {v: tf.convert_to_tensor(img) for v, img in zip(VIEWS, images)}
    else:
        images = tf.convert_to_tensor(images)
        if images.shape.rank != 5 or images.shape[1] != 4:
            raise ShapeError(f"images must be [B,4,H,W,3], got shape {images.shape}")
        views = {v: images[:, k] for k, v in enumerate(VIEWS)}
    first = views[1].shape
    for v, img in views.items():
        if img.shape.rank != 4:
            raise ShapeError(f"image {v} must be [B,H,W,3], got shape {img.shape}")
        if img.shape != first:
            raise ShapeError(f"all 4 images must have one shape; I1 is {first}, I{v} is {img.shape}")
    return views


Flows = Mapping[Pair, tf.Tensor]
Masks = Mapping[Pair, tf.Tensor]


def flow_key(pair: Pair) -> str:
    return f"flow_{pair[0]}_{pair[1]}"


def conf_key(pair: Pair) -> str:
    return f"conf_{pair[0]}_{pair[1]}"


def image_key(view: int) -> str:
    """The key of view ``view``'s image in every dict of images: ``image_key(LEFT_T) == "image_1"``."""
    if view not in VIEWS:
        raise ValueError(f"a view is one of {VIEWS}, got {view!r}")
    return f"image_{view}"


IMAGE_KEYS: Tuple[str, ...] = tuple(image_key(v) for v in VIEWS)
