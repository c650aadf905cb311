"""The losses of both stages, one concept a module (paper Sec. 4.3, "Loss Functions").

* :mod:`.robust` - the robust penalty psi (Sec. 4.3, after Eq. 12) and the masked robust mean;
* :mod:`.photometric` - the census photometric loss L_p (Eq. 12);
* :mod:`.confidence` - the forward-backward confidence maps M (Sec. 4.2);
* :mod:`.geometric` - the quadrilateral L_q (Eq. 13-14) and triangle L_t (Eq. 15-16) constraints;
* :mod:`.self_supervision` - the stage-2 loss L_s (Eq. 17);
* :mod:`.stage_terms` - L_p, L_q and L_t as ``[loss]`` configures them, shared by both objectives;
* :mod:`.teacher` - the stage-1 objective (Sec. 4.3, unnumbered);
* :mod:`.student` - the stage-2 objective (L_s under the variant's mask, v4's L_q / L_t).

The names below are re-exported so that ``from flow2stereo_tf.losses import teacher_loss`` works.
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
from flow2stereo_tf.losses.robust import PSI_ZERO, ROBUST_EPSILON, ROBUST_Q, psi, robust_loss  # noqa: F401
from flow2stereo_tf.losses.self_supervision import self_supervision_loss  # noqa: F401
from flow2stereo_tf.losses.student import student_loss, v1_mask  # noqa: F401
from flow2stereo_tf.losses.teacher import teacher_loss  # noqa: F401
