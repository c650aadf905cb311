"""Inference and export.

* :mod:`.predict` - :func:`predict_flow` / :func:`predict_disparity`, numpy in, numpy out;
* :mod:`.saved_model` - the TF SavedModel export with its serving signatures;
* :mod:`.onnx_export` - ONNX export through tf2onnx (optional extra).
"""
