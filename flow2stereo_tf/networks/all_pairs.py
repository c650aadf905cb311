"""The batched 12-pair forward pass: every ordered pair of the 4 views through one network call.

The 12 pairs share one model, so stacking them on the batch axis runs each
feature-pyramid level once per view (not once per pair) and keeps the GEMMs large.
Pairs, views and their keys are defined in :mod:`flow2stereo_tf.views`.
"""
from __future__ import annotations

from typing import Callable, Dict, Iterable, Mapping, Sequence

import tensorflow as tf

from flow2stereo_tf.views import PAIRS, VIEWS, Pair, as_views, pair_kind


def _image_size(image: tf.Tensor):
    """(H, W) as Python ints when static, else as scalar tensors."""
    static = image.shape[1:3]
    if static.is_fully_defined():
        return int(static[0]), int(static[1])
    dynamic = tf.shape(image)
    return dynamic[1], dynamic[2]


def _split_outputs(outputs: Mapping[str, tf.Tensor], pairs: Sequence[Pair]
                   ) -> Dict[Pair, Dict[str, tf.Tensor]]:
    """Split every [P*B, ...] output into P chunks of B, pair-major."""
    per_key = {key: tf.split(value, len(pairs), axis=0) for key, value in outputs.items()}
    return {pair: {key: chunks[k] for key, chunks in per_key.items()}
            for k, pair in enumerate(pairs)}


def forward_all_pairs(model, images, pairs: Iterable[Pair] = PAIRS, target_images=None
                      ) -> Dict[Pair, Dict[str, tf.Tensor]]:
    """All requested maps in one pyramid call and one estimator call.

    The 4 images are stacked into one [4B, H, W, 3] batch for ``model.pyramid``
    (each image's features are computed once, not once per pair); the source and
    target features of the P pairs are gathered from it into [P*B, ...] batches
    (pair-major: rows k*B .. k*B+B-1 belong to ``pairs[k]``) and
    ``model.estimate`` runs once on them.

    Args:
      model: an object with ``pyramid(images [N,H,W,3]) -> {level: [N,h,w,c]}`` and
        ``estimate(features_1, features_2, (H, W)) -> {key: [N,h,w,2]}`` (``PWCFlow``).
      images: the 4 views, see :func:`as_views` ([B,4,H,W,3], a list or a dict).
      pairs: ordered (i, j) pairs, default all 12 (:data:`PAIRS`).
      target_images: optional 4 views for the *target* role (the second image of a
        pair), same forms and shapes as ``images``; default ``images``.  Given, the
        pyramid runs once on the 8 images ([8B]) and pair (i, j) takes the features of
        ``images[i]`` and ``target_images[j]`` (stage 2: noise in the second image only).

    Returns:
      ``{(i, j): outputs}`` where ``outputs`` has the model's keys (``level_6`` ..
      ``level_2``, ``refined``, ``full_res``), each [B, h, w, 2], map w_i->j.
    """
    pairs = tuple(pairs)
    for pair in pairs:
        pair_kind(pair)  # validates the pair
    views = as_views(images)
    batch = tf.shape(views[1])[0]
    stacked = [views[v] for v in VIEWS]
    target_offset = 0
    if target_images is not None:
        targets = as_views(target_images)
        stacked += [targets[v] for v in VIEWS]
        target_offset = len(VIEWS)
    features = model.pyramid(tf.concat(stacked, axis=0))  # [4B or 8B, H, W, 3], view-major

    def rows(view_ids, offset=0):
        # Row indices into the view-major batch, pair-major order [P*B].
        starts = tf.constant([VIEWS.index(v) + offset for v in view_ids], tf.int32)
        return tf.reshape(starts[:, tf.newaxis] * batch + tf.range(batch)[tf.newaxis, :], [-1])

    src_rows = rows([i for i, _ in pairs])
    tgt_rows = rows([j for _, j in pairs], target_offset)
    features_1 = {level: tf.gather(f, src_rows) for level, f in features.items()}
    features_2 = {level: tf.gather(f, tgt_rows) for level, f in features.items()}
    outputs = model.estimate(features_1, features_2, _image_size(views[1]))
    return _split_outputs(outputs, pairs)


def forward_pairs_separately(model: Callable, images, pairs: Iterable[Pair] = PAIRS
                             ) -> Dict[Pair, Dict[str, tf.Tensor]]:
    """Reference / benchmark path: one ``model([I_i, I_j])`` call per pair.

    Same arguments and result as :func:`forward_all_pairs`, but the pyramid of
    each image is recomputed for every pair it takes part in (12 two-image calls).
    """
    views = as_views(images)
    return {(i, j): dict(model([views[i], views[j]])) for (i, j) in pairs}


def flows_of(outputs: Mapping[Pair, Mapping[str, tf.Tensor]], key: str = "full_res"
             ) -> Dict[Pair, tf.Tensor]:
    """``{pair: outputs[pair][key]}``: pick one output (default the full-resolution map)."""
    return {pair: out[key] for pair, out in outputs.items()}
