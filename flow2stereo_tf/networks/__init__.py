"""The network and its weights: images -> pyramid -> cost volumes -> flow, for one pair or all 12.

* :mod:`.layers` - the Keras layers of the DDFlow/SelFlow PWC-Net (pyramid, estimators, context);
* :mod:`.pwc_net` - :class:`PWCFlow` (DDFlow, 2 frames) and :class:`SelFlowNet` (SelFlow, 3 frames);
* :mod:`.all_pairs` - the batched forward pass over the 12 ordered pairs of the 4 views;
* :mod:`.model_io` - our model folder format, :func:`load_model` for every checkpoint kind;
* :mod:`.tf1_checkpoint` - import of the authors' TF1 (TF-slim) checkpoints.
"""
