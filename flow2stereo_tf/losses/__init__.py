"""The losses of both stages, one concept a module (paper Sec. 4.3, "Loss Functions").

* :mod:`.robust` - the robust penalty psi (Sec. 4.3, after Eq. 12) and the masked robust mean;
* :mod:`.photometric` - the census photometric loss L_p (Eq. 12);
* :mod:`.confidence` - the forward-backward confidence maps M (Sec. 4.2);
* :mod:`.geometric` - the quadrilateral L_q (Eq. 13-14) and triangle L_t (Eq. 15-16) constraints;
* :mod:`.stage_terms` - L_p, L_q and L_t as ``[loss]`` configures them, shared by both objectives;
* :mod:`.teacher` - the stage-1 objective (Sec. 4.3, unnumbered).

Stage 2's own loss, L_s (Eq. 17) and the student objective, lives with the rest of stage 2 in
:mod:`flow2stereo_tf.training.stage2`.

The names below (``__all__``) are re-exported so that ``from flow2stereo_tf.losses import teacher_loss``
works; :mod:`.photometric` is public as a module too (the benchmarks swap its census kernel).
"""
from flow2stereo_tf.losses.confidence import (  # noqa: F401
    confidence_masks,
    in_frame_masks,
    stopped_confidence_masks,
)
from flow2stereo_tf.losses.geometric import (  # noqa: F401
                                          N_QUADRILATERAL_TERMS,
                                          N_TRIANGLE_TERMS,
                                          QUADRILATERAL_FLOOR,
                                          TRIANGLE_FLOOR,
                                          geometric_losses,
                                          geometric_terms,
                                          quadrilateral_loss,
                                          triangle_loss,
)
from flow2stereo_tf.losses.photometric import census_loss, photometric_loss, photometric_terms  # noqa: F401
from flow2stereo_tf.losses.robust import (  # noqa: F401
    PSI_ZERO,
    ROBUST_EPSILON,
    ROBUST_Q,
    psi,
    robust_loss,
    robust_loss_per_group,
)
from flow2stereo_tf.losses.teacher import teacher_loss  # noqa: F401

__all__ = ["confidence_masks", "in_frame_masks", "stopped_confidence_masks", "N_QUADRILATERAL_TERMS",
           "N_TRIANGLE_TERMS", "QUADRILATERAL_FLOOR", "TRIANGLE_FLOOR", "geometric_losses",
           "geometric_terms", "quadrilateral_loss", "triangle_loss", "census_loss", "photometric_loss",
           "photometric_terms", "PSI_ZERO", "ROBUST_EPSILON", "ROBUST_Q", "psi", "robust_loss",
           "robust_loss_per_group", "teacher_loss", "photometric"]
