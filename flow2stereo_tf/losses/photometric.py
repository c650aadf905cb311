"""The census photometric loss L_p over the 12 directed maps (paper Eq. 12, DDFlow's census loss)."""
from __future__ import annotations

from typing import Dict, Mapping, Optional, Sequence

import tensorflow as tf

from flow2stereo_tf.errors import ShapeError
from flow2stereo_tf.losses.robust import (
    ROBUST_EPSILON,
    ROBUST_Q,
    check_mask,
    robust_loss,
    robust_loss_per_group,
)
from flow2stereo_tf.ops.census import (
    border_mask,
    census_distance_to,
    census_distance_to_grey,
    census_transform,
    census_transform_grey,
    grey_levels,
)
from flow2stereo_tf.ops.census_fused import census_distance_fused
from flow2stereo_tf.ops.recompute import checkpointed
from flow2stereo_tf.ops.warp import warp
from flow2stereo_tf.views import Flows, Masks, Pair, as_views

# How L_p computes the census distance (``[loss] census_kernel``, "auto" resolved per kind).
CENSUS_KERNELS = ("tf", "xla")

# --------------------------------------------------------------------------------------
# census loss and confidence maps
# --------------------------------------------------------------------------------------

def census_loss(image1: tf.Tensor, image2_warped: tf.Tensor, mask: Optional[tf.Tensor] = None,
                max_distance: int = 3, epsilon: float = ROBUST_EPSILON,
                q: float = ROBUST_Q) -> tf.Tensor:
    """Census photometric term of one direction.

    Args:
      image1: [B, H, W, 3] reference image I_i in [0, 1].
      image2_warped: [B, H, W, 3] target image warped to I_i, I^w_{j->i} = warp(I_j, w_i->j).
      mask: [B, H, W, 1] confidence map M_i->j (default all ones).
      max_distance: census radius (7x7 patch for 3); also the width of the border mask.

    Returns:
      scalar robust_loss(soft Hamming distance, mask * border mask): one term of L_p (Eq. 12).

    Mirrors ``DDFlowModel.census_loss(img1, img2_warped, mask, max_distance=3)``.
    """
    image1 = tf.convert_to_tensor(image1, tf.float32)
    dist = census_distance_to(census_transform(image1, max_distance), image2_warped, max_distance)
    if mask is None:
        mask = tf.ones_like(dist)
    mask = tf.convert_to_tensor(mask, tf.float32)
    check_mask(mask)
    return robust_loss(dist, mask * border_mask(dist, max_distance), epsilon, q)


# --------------------------------------------------------------------------------------
# L_p (Eq. 12)
# --------------------------------------------------------------------------------------

def _stack(values: Sequence[tf.Tensor], what: str) -> tf.Tensor:
    shapes = {tuple(v.shape) for v in values}
    if len(shapes) > 1:
        raise ShapeError(f"all {what} must have one shape to be batched, got {sorted(shapes)}")
    return tf.concat(values, axis=0)


def _views_for(images, pairs: Sequence[Pair]) -> Dict[int, tf.Tensor]:
    """{view: [B,H,W,3] float32}: a mapping may hold just the views the pairs use."""
    if isinstance(images, Mapping):
        needed = sorted({v for pair in pairs for v in pair})
        missing = [v for v in needed if v not in images]
        if missing:
            raise ShapeError(f"images is missing views {missing} used by the pairs")
        views = {v: tf.cast(images[v], tf.float32) for v in needed}
        for v, img in views.items():
            if img.shape.rank != 4 or img.shape[-1] not in (None, 3):
                raise ShapeError(f"image {v} must be [B,H,W,3], got shape {img.shape}")
        return views
    return {v: tf.cast(img, tf.float32) for v, img in as_views(images).items()}


def photometric_terms(images, flows: Flows, masks: Optional[Masks] = None,
                      kind: str = "census", max_distance: int = 3,
                      epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q,
                      recompute: bool = False, census_kernel: str = "tf") -> Dict[Pair, tf.Tensor]:
    """Per-pair photometric terms of L_p (Eq. 12), one scalar per pair in ``flows``.

    Term (i, j) compares I_i with I^w_{j->i} = warp(I_j, w_i->j) under M_i->j:
    census: ``census_loss`` (soft Hamming, 3-px border mask); "abs_robust": psi of
    the RGB difference (DDFlow ``abs_robust_mean``).  All pairs are warped and
    census-transformed in one batch, then normalised per pair (TF1 normalisation
    2 sum(M) + 1e-6 per pair; the paper writes sum(M)).

    Args:
      images: the 4 views (dict / list / [B,4,H,W,3], see ``views.as_views``); a
        dict may hold only the views that ``flows`` uses (e.g. {1: I1, 2: I2}).
      flows: ``{(i, j): w_i->j [B,H,W,2]}`` at the image resolution.
      masks: ``{(i, j): M_i->j [B,H,W,1]}``; None = all ones (TF1 "no_occlusion").
      kind: "census" or "abs_robust".
      recompute: keep only the inputs of each reference view's pairs and recompute their
        warps, census maps and distances in the backward pass (``[loss] recompute``): the
        same numbers, a fraction of the memory (docs/performance.md).
      census_kernel: "tf" (TensorFlow ops, ``census_distance_to_grey``) or "xla" (one fused
        pass each way from the grey images, ``ops.census_fused``): the same numbers up to
        the order of the 49-term sum (``[loss] census_kernel``).
    """
    if kind not in ("census", "abs_robust"):
        raise ValueError(f"unknown photometric loss {kind!r} (census or abs_robust)")
    if census_kernel not in CENSUS_KERNELS:
        raise ValueError(f"unknown census kernel {census_kernel!r} (one of {', '.join(CENSUS_KERNELS)})")
    pairs = tuple(flows)
    if not pairs:
        return {}
    views = _views_for(images, pairs)
    if masks is not None:
        missing = [p for p in pairs if p not in masks]
        if missing:
            raise KeyError(f"no confidence map for pairs {missing}")
    if recompute:
        return _recomputed_terms(views, flows, masks, kind, max_distance, epsilon, q, census_kernel)
    flow = _stack([tf.cast(flows[p], tf.float32) for p in pairs], "flows")
    if masks is None:
        mask = tf.ones_like(flow[..., :1])
    else:
        mask = _stack([tf.cast(masks[p], tf.float32) for p in pairs], "masks")
        check_mask(mask)
    if kind == "census":
        # Grey levels and census of each view once, then gathered per pair (3 pairs share a
        # reference).  The census reads only the grey levels of I^w_{j->i}; the warp is linear
        # in the image, so warping the grey levels gives them with a third of the warp's work.
        grey = {v: grey_levels(img) for v, img in views.items()}
        warped = warp(tf.concat([grey[j] for (_, j) in pairs], axis=0), flow)  # [P*B,H,W,1]
        if census_kernel == "xla":
            reference = tf.concat([grey[i] for (i, _) in pairs], axis=0)
            diff = census_distance_fused(reference, warped, max_distance)
        else:
            t_views = {v: census_transform_grey(g, max_distance) for v, g in grey.items()}
            t_reference = tf.concat([t_views[i] for (i, _) in pairs], axis=0)
            diff = census_distance_to_grey(t_reference, warped, max_distance)
        mask = mask * border_mask(diff, max_distance)
    else:
        target = tf.concat([views[j] for (_, j) in pairs], axis=0)
        reference = tf.concat([views[i] for (i, _) in pairs], axis=0)
        diff = reference - warp(target, flow)  # I_i - I^w_{j->i}, [P*B, H, W, 3]
    values = robust_loss_per_group(diff, mask, len(pairs), epsilon, q)
    return {p: values[k] for k, p in enumerate(pairs)}


def _recomputed_terms(views, flows: Flows, masks: Optional[Masks], kind: str, max_distance: int,
                      epsilon: float, q: float, census_kernel: str) -> Dict[Pair, tf.Tensor]:
    """``photometric_terms`` in groups of the pairs that share a reference view, each group
    under ``tf.recompute_grad`` (its inputs are the only tensors kept for the backward pass)."""
    out = {}
    for ref in sorted({i for i, _ in flows}):
        group = [p for p in flows if p[0] == ref]
        needed = sorted({v for p in group for v in p})

        def terms(*tensors, group=group, needed=needed):
            n, k = len(needed), len(group)
            group_masks = dict(zip(group, tensors[n + k:])) if masks is not None else None
            values = photometric_terms(dict(zip(needed, tensors[:n])),
                                       dict(zip(group, tensors[n:n + k])), group_masks, kind,
                                       max_distance, epsilon, q, census_kernel=census_kernel)
            return tf.stack([values[p] for p in group])

        inputs = [views[v] for v in needed] + [tf.cast(flows[p], tf.float32) for p in group]
        if masks is not None:
            inputs += [tf.cast(masks[p], tf.float32) for p in group]
        values = checkpointed(terms)(*inputs)
        out.update({p: values[k] for k, p in enumerate(group)})
    return {p: out[p] for p in flows}


def photometric_loss(images, flows: Flows, masks: Optional[Masks] = None,
                     kind: str = "census", max_distance: int = 3,
                     epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q,
                     recompute: bool = False, census_kernel: str = "tf") -> tf.Tensor:
    """L_p (Eq. 12): sum over the pairs of psi(I_i - I^w_{j->i}) under M_i->j.

    Each pair's term is normalised on its own with the TF1 denominator
    2 sum(M_i->j) + 1e-6 (paper: sum(M_i->j)); for the 1-channel census distance
    our term is therefore half the paper's per-pixel mean.  Summed (not averaged)
    over the pairs as in Eq. 12, like DDFlow's fw + bw sum.  Arguments as
    :func:`photometric_terms`; returns a scalar.
    """
    terms = photometric_terms(images, flows, masks, kind, max_distance, epsilon, q, recompute,
                              census_kernel)
    if not terms:
        return tf.constant(0.0)
    return tf.add_n(list(terms.values()))
