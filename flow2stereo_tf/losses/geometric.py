"""The geometric constraint losses of stage 1: quadrilateral L_q (Eq. 13-14) and triangle L_t (Eq. 15-16)."""
from __future__ import annotations

from typing import Dict, Iterable, Mapping, Tuple

import tensorflow as tf

from flow2stereo_tf.config import choices
from flow2stereo_tf.losses.robust import PSI_ZERO, ROBUST_EPSILON, ROBUST_Q, check_mask, robust_loss
from flow2stereo_tf.ops.warp import warp
from flow2stereo_tf.views import SQUARE_CORNERS, Flows, Masks, Pair

N_QUADRILATERAL_TERMS = 4  # one per corner of the 4-view square
N_TRIANGLE_TERMS = 8  # 4 cross maps x 2 decompositions
QUADRILATERAL_FLOOR = N_QUADRILATERAL_TERMS * PSI_ZERO  # 0.633957277
TRIANGLE_FLOOR = N_TRIANGLE_TERMS * PSI_ZERO  # 1.267914554


# --------------------------------------------------------------------------------------
# L_q (Eq. 13-14) and L_t (Eq. 15-16)
# --------------------------------------------------------------------------------------

def require_pairs(mapping: Mapping[Pair, tf.Tensor], pairs: Iterable[Pair], what: str) -> None:
    missing = [p for p in pairs if p not in mapping]
    if missing:
        raise KeyError(f"{what} is missing pairs {missing}")


def _corner_fields(flows: Flows, masks: Masks, corner: Tuple[int, int, int, int]):
    """Maps, sampled maps and masks that the constraints of one square corner need.

    For corner (a, b, c, d) (``views.square_corner``; (1, 2, 3, 4) is the paper's
    labelling): w_ab, w_ac, w_ad at p; w_bd sampled at p + w_ab (= w_2->4(p_t^r)) and
    w_cd sampled at p + w_ac (= w_3->4(p_t+1^l)) with ``ops.warp``; the masks
    M_ab, M_ac, M_ad with the gradient stopped.
    """
    a, b, c, d = corner
    needed = [(a, b), (a, c), (a, d), (b, d), (c, d)]
    require_pairs(flows, needed, "flows")
    require_pairs(masks, [(a, b), (a, c), (a, d)], "masks")
    f = {p: tf.cast(flows[p], tf.float32) for p in needed}
    m = {p: tf.stop_gradient(tf.cast(masks[p], tf.float32)) for p in [(a, b), (a, c), (a, d)]}
    for p, mask in m.items():
        check_mask(mask, f"masks[{p}]")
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
      with a in 1..4 (corner (a, b, c, d) of ``views.square_corner``) and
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


REDUCTIONS = choices("loss", "geometric_reduction")


def geometric_losses(flows: Flows, masks: Masks, quadrilateral: bool = True,
                     triangle: bool = True, epsilon: float = ROBUST_EPSILON,
                     q: float = ROBUST_Q, reduction: str = "sum") -> Dict[str, tf.Tensor]:
    """{"quadrilateral": L_q, "triangle": L_t} as scalars (Eq. 13-16).

    ``reduction`` (``[loss] geometric_reduction``): "sum" over the 4 corners and the 8 cross-map
    decompositions, as Eq. 13 and 15 write L_q and L_t (the default); "mean" divides them by 4
    and 8, so lambda_1 = 0.1 and lambda_2 = 0.2 weigh one average residual each (the paper's text
    allows both readings).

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
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
    terms = geometric_terms(flows, masks, quadrilateral, triangle, epsilon, q)
    quad = tf.add_n(list(terms["quadrilateral"].values())) if quadrilateral else tf.constant(0.0)
    tri = tf.add_n(list(terms["triangle"].values())) if triangle else tf.constant(0.0)
    if reduction == "mean":
        quad, tri = quad / N_QUADRILATERAL_TERMS, tri / N_TRIANGLE_TERMS
    return {"quadrilateral": quad, "triangle": tri}
