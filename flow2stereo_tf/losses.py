"""Flow2Stereo losses (paper Sec. 4.3, "Loss Functions") on top of the DDFlow building blocks.

Pure functions of tensors.  Maps are passed as ``flows[(i, j)]`` = w_i->j,
[B, H, W, 2] on the grid of image i (views 1..4, see :mod:`flow2stereo_tf.geometry`),
confidence maps as ``masks[(i, j)]`` = M_i->j, [B, H, W, 1] (1 = confident).

Normalisation (kept from the TF1 code, ``DDFlowModel.abs_robust_loss``)::

    robust_loss(x, M) = sum_{b,p,c} psi(x) * M  /  (2 * sum_{b,p} M + 1e-6),
    psi(x) = (|x| + 0.01)^0.4

one scalar over the whole batch.  The paper writes sum(psi M) / sum(M); the TF1
denominator has a factor 2 regardless of the channel count C, so a TF1 term is
C/2 times the paper's per-channel mean: 1/2 for the 1-channel census distance
(L_p), 1 per component pair for 2-channel flow residuals (so L_qu + L_qv of the
paper is 2x our per-corner quadrilateral term), 3/2 for RGB.  We keep it because
the released recipe (learning rate, lambda_1 = 0.1, lambda_2 = 0.2 of Flow2Stereo,
which the authors built on this code) was tuned with it; docs/losses.md has the
table.

Zero-residual floor: psi(0) = 0.01^0.4 = 0.15848932, so a 2-channel geometric term
with zero residual is 0.15848932 * 2 sum(M) / (2 sum(M) + 1e-6), i.e. 0.15848932
to 7 digits whenever sum(M) >= 1.  L_q sums 4 such terms (:data:`QUADRILATERAL_FLOOR`
= 0.63395728), L_t sums 8 (:data:`TRIANGLE_FLOOR` = 1.26791455).
"""
from __future__ import annotations

from typing import Dict, Iterable, Mapping, Optional, Sequence, Tuple

import tensorflow as tf

from flow2stereo_tf.errors import ShapeError
from flow2stereo_tf.geometry import SQUARE_CORNERS, Pair, as_views
from flow2stereo_tf.ops.census import border_mask, census_transform, soft_hamming
from flow2stereo_tf.ops.occlusion import occlusion
from flow2stereo_tf.ops.warp import warp

ROBUST_EPSILON = 0.01
ROBUST_Q = 0.4
PSI_ZERO = ROBUST_EPSILON ** ROBUST_Q  # 0.158489319..., psi(0) for the default constants
N_QUADRILATERAL_TERMS = 4  # one per corner of the 4-view square
N_TRIANGLE_TERMS = 8  # 4 cross maps x 2 decompositions
QUADRILATERAL_FLOOR = N_QUADRILATERAL_TERMS * PSI_ZERO  # 0.633957277
TRIANGLE_FLOOR = N_TRIANGLE_TERMS * PSI_ZERO  # 1.267914554

Flows = Mapping[Pair, tf.Tensor]
Masks = Mapping[Pair, tf.Tensor]


# --------------------------------------------------------------------------------------
# psi and the TF1 normalisation
# --------------------------------------------------------------------------------------

def psi(x: tf.Tensor, epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q) -> tf.Tensor:
    """Generalised Charbonnier psi(x) = (|x| + epsilon)^q, element-wise (paper, after Eq. 12)."""
    return tf.pow(tf.abs(x) + epsilon, q)


def _check_mask(mask: tf.Tensor, name: str = "mask") -> None:
    if mask.shape.rank is not None and (mask.shape.rank != 4 or mask.shape[-1] not in (None, 1)):
        raise ShapeError(f"{name} must be [B,H,W,1], got shape {mask.shape}")


def robust_loss(diff: tf.Tensor, mask: Optional[tf.Tensor] = None,
                epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q) -> tf.Tensor:
    """Masked psi with the TF1 normalisation; one scalar over the batch.

    Args:
      diff: [B, H, W, C] residual (RGB difference, census distance, flow difference).
      mask: [B, H, W, 1] weights (broadcast over C), default all ones.

    Returns:
      scalar sum(psi(diff) * mask) / (2 * sum(mask) + 1e-6).

    Mirrors ``DDFlowModel.abs_robust_loss(diff, mask, q=0.4)`` (epsilon 0.01).  The
    factor 2 is independent of C (see the module docstring).
    """
    diff = tf.convert_to_tensor(diff, tf.float32)
    if mask is None:
        mask = tf.ones_like(diff[..., :1])
    mask = tf.convert_to_tensor(mask, tf.float32)
    _check_mask(mask)
    total = tf.reduce_sum(psi(diff, epsilon, q) * mask)
    return total / (tf.reduce_sum(mask) * 2.0 + 1e-6)


def _robust_loss_per_group(diff: tf.Tensor, mask: tf.Tensor, groups: int,
                           epsilon: float, q: float) -> tf.Tensor:
    """[groups] robust_loss of each block of a [groups*B, H, W, C] stack (group-major)."""
    weighted = psi(diff, epsilon, q) * mask
    per_row_num = tf.reduce_sum(weighted, axis=[1, 2, 3])
    per_row_den = tf.reduce_sum(mask, axis=[1, 2, 3])
    num = tf.reduce_sum(tf.reshape(per_row_num, [groups, -1]), axis=1)
    den = tf.reduce_sum(tf.reshape(per_row_den, [groups, -1]), axis=1)
    return num / (den * 2.0 + 1e-6)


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
    dist = soft_hamming(census_transform(image1, max_distance),
                        census_transform(image2_warped, max_distance))
    if mask is None:
        mask = tf.ones_like(dist)
    mask = tf.convert_to_tensor(mask, tf.float32)
    _check_mask(mask)
    return robust_loss(dist, mask * border_mask(dist, max_distance), epsilon, q)


def confidence_masks(flows: Flows, alpha1: float = 0.01, alpha2: float = 0.5
                     ) -> Dict[Pair, tf.Tensor]:
    """Forward-backward confidence maps M_i->j = 1 - occ_i->j.

    Args:
      flows: ``{(i, j): w_i->j [B,H,W,2]}``.
      alpha1, alpha2: fb-check tolerances (0.01, 0.5; config ``occ_alpha1/2``).

    Returns:
      ``{(i, j): M_i->j [B,H,W,1]}`` (float 0/1, no gradient) for every pair whose
      reverse (j, i) is also in ``flows``; pairs without a reverse are left out.

    Mirrors ``mask = 1 - occ`` with ``utils.occlusion`` of DDFlow (stage-1 confident
    maps of the paper, Sec. 4.2).
    """
    masks: Dict[Pair, tf.Tensor] = {}
    for (i, j) in flows:
        if (j, i) not in flows or (i, j) in masks:
            continue
        occ_ij, occ_ji = occlusion(flows[(i, j)], flows[(j, i)], alpha1, alpha2)
        masks[(i, j)] = 1.0 - occ_ij
        masks[(j, i)] = 1.0 - occ_ji
    return masks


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
                      epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q
                      ) -> Dict[Pair, tf.Tensor]:
    """Per-pair photometric terms of L_p (Eq. 12), one scalar per pair in ``flows``.

    Term (i, j) compares I_i with I^w_{j->i} = warp(I_j, w_i->j) under M_i->j:
    census: ``census_loss`` (soft Hamming, 3-px border mask); "abs_robust": psi of
    the RGB difference (DDFlow ``abs_robust_mean``).  All pairs are warped and
    census-transformed in one batch, then normalised per pair (TF1 normalisation
    2 sum(M) + 1e-6 per pair; the paper writes sum(M)).

    Args:
      images: the 4 views (dict / list / [B,4,H,W,3], see ``geometry.as_views``); a
        dict may hold only the views that ``flows`` uses (e.g. {1: I1, 2: I2}).
      flows: ``{(i, j): w_i->j [B,H,W,2]}`` at the image resolution.
      masks: ``{(i, j): M_i->j [B,H,W,1]}``; None = all ones (TF1 "no_occlusion").
      kind: "census" or "abs_robust".
    """
    if kind not in ("census", "abs_robust"):
        raise ValueError(f"unknown photometric loss {kind!r} (census or abs_robust)")
    pairs = tuple(flows)
    if not pairs:
        return {}
    views = _views_for(images, pairs)
    if masks is not None:
        missing = [p for p in pairs if p not in masks]
        if missing:
            raise KeyError(f"no confidence map for pairs {missing}")
    flow = _stack([tf.cast(flows[p], tf.float32) for p in pairs], "flows")
    target = tf.concat([views[j] for (_, j) in pairs], axis=0)
    reference = tf.concat([views[i] for (i, _) in pairs], axis=0)
    warped = warp(target, flow)  # I^w_{j->i}, [P*B, H, W, 3]
    if masks is None:
        mask = tf.ones_like(warped[..., :1])
    else:
        mask = _stack([tf.cast(masks[p], tf.float32) for p in pairs], "masks")
        _check_mask(mask)
    if kind == "census":
        # Census of each view once, then gathered per pair (3 pairs share a reference).
        t_views = {v: census_transform(img, max_distance) for v, img in views.items()}
        t_reference = tf.concat([t_views[i] for (i, _) in pairs], axis=0)
        diff = soft_hamming(t_reference, census_transform(warped, max_distance))
        mask = mask * border_mask(diff, max_distance)
    else:
        diff = reference - warped
    values = _robust_loss_per_group(diff, mask, len(pairs), epsilon, q)
    return {p: values[k] for k, p in enumerate(pairs)}


def photometric_loss(images, flows: Flows, masks: Optional[Masks] = None,
                     kind: str = "census", max_distance: int = 3,
                     epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q) -> tf.Tensor:
    """L_p (Eq. 12): sum over the pairs of psi(I_i - I^w_{j->i}) under M_i->j.

    Each pair's term is normalised on its own with the TF1 denominator
    2 sum(M_i->j) + 1e-6 (paper: sum(M_i->j)); for the 1-channel census distance
    our term is therefore half the paper's per-pixel mean.  Summed (not averaged)
    over the pairs as in Eq. 12, like DDFlow's fw + bw sum.  Arguments as
    :func:`photometric_terms`; returns a scalar.
    """
    terms = photometric_terms(images, flows, masks, kind, max_distance, epsilon, q)
    if not terms:
        return tf.constant(0.0)
    return tf.add_n(list(terms.values()))


# --------------------------------------------------------------------------------------
# L_q (Eq. 13-14) and L_t (Eq. 15-16)
# --------------------------------------------------------------------------------------

def _require(mapping: Mapping[Pair, tf.Tensor], pairs: Iterable[Pair], what: str) -> None:
    missing = [p for p in pairs if p not in mapping]
    if missing:
        raise KeyError(f"{what} is missing pairs {missing}")


def _corner_fields(flows: Flows, masks: Masks, corner: Tuple[int, int, int, int]):
    """Maps, sampled maps and masks that the constraints of one square corner need.

    For corner (a, b, c, d) (``geometry.square_corner``; (1, 2, 3, 4) is the paper's
    labelling): w_ab, w_ac, w_ad at p; w_bd sampled at p + w_ab (= w_2->4(p_t^r)) and
    w_cd sampled at p + w_ac (= w_3->4(p_t+1^l)) with ``ops.warp``; the masks
    M_ab, M_ac, M_ad with the gradient stopped.
    """
    a, b, c, d = corner
    needed = [(a, b), (a, c), (a, d), (b, d), (c, d)]
    _require(flows, needed, "flows")
    _require(masks, [(a, b), (a, c), (a, d)], "masks")
    f = {p: tf.cast(flows[p], tf.float32) for p in needed}
    m = {p: tf.stop_gradient(tf.cast(masks[p], tf.float32)) for p in [(a, b), (a, c), (a, d)]}
    for p, mask in m.items():
        _check_mask(mask, f"masks[{p}]")
    return {
        "ab": f[(a, b)], "ac": f[(a, c)], "ad": f[(a, d)],
        "bd_at_b": warp(f[(b, d)], f[(a, b)]),
        "cd_at_c": warp(f[(c, d)], f[(a, c)]),
        "M_ab": m[(a, b)], "M_ac": m[(a, c)], "M_ad": m[(a, d)],
    }


def _uv(x: tf.Tensor):
    return x[..., 0:1], x[..., 1:2]


def _quadrilateral_term(fields, epsilon: float, q: float) -> tf.Tensor:
    """One corner of L_q (Eq. 13-14, constraint Eq. 10) in the relabelled views.

    u: u_ab + u_bd(p+w_ab) - u_ac - u_cd(p+w_ac);  v: v_bd(p+w_ab) - v_ac  (v_ab, v_cd
    are stereo v's, 0 by geometry and dropped as in Eq. 10 / 14), under
    M_q = M_ab M_ac M_ad.
    """
    u_ab, _ = _uv(fields["ab"])
    u_ac, v_ac = _uv(fields["ac"])
    u_bd, v_bd = _uv(fields["bd_at_b"])
    u_cd, _ = _uv(fields["cd_at_c"])
    residual = tf.concat([u_ab + u_bd - u_ac - u_cd, v_bd - v_ac], axis=-1)
    mask = fields["M_ab"] * fields["M_ac"] * fields["M_ad"]
    return robust_loss(residual, mask, epsilon, q)


def _triangle_terms(fields, epsilon: float, q: float) -> Tuple[tf.Tensor, tf.Tensor]:
    """The two decompositions of the cross map w_ad (Eq. 15-16, constraints Eq. 11).

    via b (stereo, then flow), Eq. 11 rows 1-2 / Eq. 15-16 as printed:
        u_ad - u_bd(p+w_ab) - u_ab,   v_ad - v_bd(p+w_ab),   under M_ab M_ad;
    via c (flow, then stereo), Eq. 11 rows 3-4:
        u_ad - u_cd(p+w_ac) - u_ac,   v_ad - v_ac,           under M_ac M_ad.
    """
    u_ab, _ = _uv(fields["ab"])
    u_ac, v_ac = _uv(fields["ac"])
    u_ad, v_ad = _uv(fields["ad"])
    u_bd, v_bd = _uv(fields["bd_at_b"])
    u_cd, _ = _uv(fields["cd_at_c"])
    via_b = robust_loss(tf.concat([u_ad - u_bd - u_ab, v_ad - v_bd], axis=-1),
                        fields["M_ab"] * fields["M_ad"], epsilon, q)
    via_c = robust_loss(tf.concat([u_ad - u_cd - u_ac, v_ad - v_ac], axis=-1),
                        fields["M_ac"] * fields["M_ad"], epsilon, q)
    return via_b, via_c


def geometric_terms(flows: Flows, masks: Masks, quadrilateral: bool = True,
                    triangle: bool = True, epsilon: float = ROBUST_EPSILON,
                    q: float = ROBUST_Q) -> Dict[str, Dict[tuple, tf.Tensor]]:
    """Every term of L_q and L_t, for logging and tests.

    Returns:
      ``{"quadrilateral": {reference a: term}, "triangle": {((a, d), via): term}}``
      with a in 1..4 (corner (a, b, c, d) of ``geometry.SQUARE_CORNERS``) and
      via = b (stereo first) or c (flow first).  A disabled family is an empty dict.
    """
    quad: Dict[tuple, tf.Tensor] = {}
    tri: Dict[tuple, tf.Tensor] = {}
    if not (quadrilateral or triangle):
        return {"quadrilateral": quad, "triangle": tri}
    for corner in SQUARE_CORNERS:
        a, b, c, d = corner
        fields = _corner_fields(flows, masks, corner)
        if quadrilateral:
            quad[a] = _quadrilateral_term(fields, epsilon, q)
        if triangle:
            tri[((a, d), b)], tri[((a, d), c)] = _triangle_terms(fields, epsilon, q)
    return {"quadrilateral": quad, "triangle": tri}


def quadrilateral_loss(flows: Flows, masks: Masks, epsilon: float = ROBUST_EPSILON,
                       q: float = ROBUST_Q) -> tf.Tensor:
    """L_q (Eq. 13-14): sum over the 4 corners of the square; floor 4 psi(0) = 0.63395728.

    Each corner a (views relabelled as (a, b, c, d) = (a, stereo partner, temporal
    partner, opposite); reference 1 gives the paper's (1, 2, 3, 4)) contributes
    robust_loss([r_u, r_v], M_q) with
        r_u = u_ab + u_bd(p + w_ab) - u_ac - u_cd(p + w_ac),
        r_v = v_bd(p + w_ab) - v_ac,
        M_q = M_ab M_ac M_ad (no gradient).
    With the TF1 normalisation one corner's term is (L_qu + L_qv) / 2 of the
    paper's notation.  Zero residuals give psi(0) 2 sum(M_q)/(2 sum(M_q) + 1e-6)
    = 0.15848932 per corner (sum(M_q) >= 1).
    """
    return tf.add_n(list(geometric_terms(flows, masks, True, False, epsilon, q)
                         ["quadrilateral"].values()))


def triangle_loss(flows: Flows, masks: Masks, epsilon: float = ROBUST_EPSILON,
                  q: float = ROBUST_Q) -> tf.Tensor:
    """L_t (Eq. 15-16): sum over the 4 cross maps x 2 decompositions; floor 8 psi(0) = 1.26791455.

    Cross map w_ad of corner (a, b, c, d), for (a, d) in 1->4, 2->3, 3->2, 4->1:
        via b:  [u_ad - u_bd(p + w_ab) - u_ab,  v_ad - v_bd(p + w_ab)]  under M_ab M_ad,
        via c:  [u_ad - u_cd(p + w_ac) - u_ac,  v_ad - v_ac]            under M_ac M_ad;
    the v of the stereo leg (v_ab resp. v_cd) is dropped as in Eq. 11 / 16.  Each
    term psi-normalised as robust_loss (0.15848932 at zero residual).
    """
    return tf.add_n(list(geometric_terms(flows, masks, False, True, epsilon, q)
                         ["triangle"].values()))


def geometric_losses(flows: Flows, masks: Masks, quadrilateral: bool = True,
                     triangle: bool = True, epsilon: float = ROBUST_EPSILON,
                     q: float = ROBUST_Q) -> Dict[str, tf.Tensor]:
    """{"quadrilateral": L_q, "triangle": L_t} as scalars (Eq. 13-16).

    Args:
      flows: ``flows[(i, j)]`` [B,H,W,2], the map from image i to image j (all 12
        pairs among views 1..4 are used).
      masks: ``masks[(i, j)]`` [B,H,W,1] confidence maps (``confidence_masks``);
        no gradient flows through them.
      quadrilateral, triangle: compute that family (a skipped one is 0.0).

    See :func:`quadrilateral_loss` and :func:`triangle_loss` for the formulas and
    the floors (4 psi(0) and 8 psi(0)).  The two families share the sampled maps
    w_bd(p + w_ab) and w_cd(p + w_ac) of each corner.
    """
    terms = geometric_terms(flows, masks, quadrilateral, triangle, epsilon, q)
    return {
        "quadrilateral": (tf.add_n(list(terms["quadrilateral"].values()))
                          if quadrilateral else tf.constant(0.0)),
        "triangle": (tf.add_n(list(terms["triangle"].values()))
                     if triangle else tf.constant(0.0)),
    }


# --------------------------------------------------------------------------------------
# L = L_p + 0.1 L_q + 0.2 L_t (stage 1) and L_s (Eq. 17, stage 2)
# --------------------------------------------------------------------------------------

def teacher_loss(images, flows: Flows, masks: Optional[Masks] = None, config=None
                 ) -> Dict[str, tf.Tensor]:
    """Stage-1 loss L = w_p L_p + w_q L_q + w_t L_t (paper: 1, lambda_1 = 0.1, lambda_2 = 0.2).

    Args:
      images: the 4 views ([B,4,H,W,3], list or dict; RGB in [0, 1]).
      flows: ``{(i, j): w_i->j [B,H,W,2]}`` for all 12 pairs, full resolution.
      masks: confidence maps; None = ``confidence_masks(flows, occ_alpha1, occ_alpha2)``.
      config: ``LossConfig`` (or a ``Config``, its ``loss`` section is used); None =
        defaults.  ``photometric`` picks census / abs_robust; ``use_occlusion = False``
        drops the masks from L_p only (TF1's first, no-occlusion phase) - the
        geometric terms always use the confidence maps, as the paper applies them
        "only to those confident pixels".

    Returns:
      {"photometric", "quadrilateral", "triangle", "total"} scalars; the three
      terms are unweighted, "total" is the weighted sum.  A term whose weight is
      0 is not computed and reported as 0.0.
    """
    from flow2stereo_tf.config import LossConfig  # local: config is a leaf module

    cfg = getattr(config, "loss", config) if config is not None else LossConfig()
    eps, q = cfg.robust_epsilon, cfg.robust_q
    w_p, w_q, w_t = cfg.weight_photometric, cfg.weight_quadrilateral, cfg.weight_triangle
    need_masks = (w_p != 0 and cfg.use_occlusion) or w_q != 0 or w_t != 0
    if masks is None and need_masks:
        masks = confidence_masks(flows, cfg.occ_alpha1, cfg.occ_alpha2)
    zero = tf.constant(0.0)
    photometric = zero
    if w_p != 0:
        photometric = photometric_loss(images, flows, masks if cfg.use_occlusion else None,
                                       cfg.photometric, cfg.census_max_distance, eps, q)
    geometric = {"quadrilateral": zero, "triangle": zero}
    if w_q != 0 or w_t != 0:
        geometric = geometric_losses(flows, masks, w_q != 0, w_t != 0, eps, q)
    total = (w_p * photometric + w_q * geometric["quadrilateral"]
             + w_t * geometric["triangle"])
    return {"photometric": photometric, "quadrilateral": geometric["quadrilateral"],
            "triangle": geometric["triangle"], "total": total}


def self_supervision_loss(student_flows: Flows, teacher_flows: Flows, teacher_masks: Masks,
                          epsilon: float = ROBUST_EPSILON, q: float = ROBUST_Q) -> tf.Tensor:
    """L_s (Eq. 17): sum over the teacher's pairs of psi(w_i->j - w~_i->j) under M~_i->j.

    Args:
      student_flows: ``{(i, j): w_i->j [B,H,W,2]}`` of the student.
      teacher_flows: ``{(i, j): w~_i->j [B,H,W,2]}`` (targets, no gradient).
      teacher_masks: ``{(i, j): M~_i->j [B,H,W,1]}`` teacher confidence maps (no gradient).

    Returns:
      scalar; each pair normalised as robust_loss (TF1 2 sum(M) + 1e-6: for the
      2-channel flow difference that is the per-component mean).  No split into
      occluded / non-occluded pixels (the paper's change from DDFlow, whose
      distillation is the *mean* of fw and bw; Eq. 17 sums over pairs).
    """
    _require(student_flows, teacher_flows, "student_flows")
    _require(teacher_masks, teacher_flows, "teacher_masks")
    terms = [robust_loss(tf.cast(student_flows[p], tf.float32)
                         - tf.stop_gradient(tf.cast(teacher_flows[p], tf.float32)),
                         tf.stop_gradient(tf.cast(teacher_masks[p], tf.float32)), epsilon, q)
             for p in teacher_flows]
    if not terms:
        return tf.constant(0.0)
    return tf.add_n(terms)
