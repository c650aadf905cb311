"""The network and its weights: images -> pyramid -> cost volumes -> flow, for one pair or all 12.

* :mod:`.layers` - the Keras layers of the DDFlow/SelFlow PWC-Net (pyramid, estimators, context);
* :mod:`.pwc_net` - :class:`PWCFlow` (DDFlow, 2 frames) and :class:`SelFlowNet` (SelFlow, 3 frames);
* :mod:`.all_pairs` - the batched forward pass over the 12 ordered pairs of the 4 views;
* :mod:`.model_io` - our model folder format, :func:`load_model` for every checkpoint kind;
* :mod:`.tf1_checkpoint` - import of the authors' TF1 (TF-slim) checkpoints.
"""

from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "layers": ("CONTEXT_CHANNELS", "ESTIMATOR_CHANNELS", "LEVELS", "PYRAMID_CHANNELS", "resolve_correlation"),
    "pwc_net": ("OUTPUT_KEYS", "PWCFlow", "SelFlowNet"),
    "all_pairs": ("forward_all_pairs", "forward_pairs_separately"),
    "model_io": ("build_model", "init_weights", "load_model", "load_two_frame_model", "save_model"),
    "precision": ("FLOW_PATH_PIECES", "float32_pieces", "precision_policy"),
    "tf1_checkpoint": ("load_tf1_checkpoint",),
})
