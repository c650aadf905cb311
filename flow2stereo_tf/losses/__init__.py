"""The losses of both stages, one concept a module (paper Sec. 4.3, "Loss Functions").

* :mod:`.robust` - the robust penalty psi (Eq. 2) and the masked robust mean;
* :mod:`.photometric` - the census photometric loss L_p (Eq. 3);
* :mod:`.confidence` - the forward-backward confidence maps M (Eq. 1);
* :mod:`.geometric` - the quadrilateral L_q (Eq. 5-7) and triangle L_t (Eq. 8-9) constraints;
* :mod:`.teacher` - the stage-1 objective (Sec. 4.3, unnumbered);
* :mod:`.self_supervision` - the stage-2 loss L_s (Eq. 17).

The names below are re-exported so that ``from flow2stereo_tf.losses import teacher_loss`` works.
"""
from flow2stereo_tf.losses.confidence import confidence_masks, in_frame_masks  # noqa: F401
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
from flow2stereo_tf.losses.teacher import teacher_loss  # noqa: F401
