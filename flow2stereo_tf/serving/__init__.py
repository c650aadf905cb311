"""Inference and export.

* :mod:`.predict` - :func:`predict_flow` / :func:`predict_disparity`, numpy in, numpy out;
  :func:`infer_flow`, the TF code they, the SavedModel and the ONNX graph run, and
  :func:`traced_infer_flow`, it as one ``tf.function``;
* :mod:`.predict_files` - :func:`predict_to_files` (inputs, out, :class:`PredictOptions` ->
  :class:`PredictResult`): files in, files out, the one call ``flow2stereo predict`` makes;
* :mod:`.saved_model` - the TF SavedModel export with its serving signatures;
* :mod:`.onnx_export` - ONNX export through tf2onnx (optional extra).
"""

from flow2stereo_tf.lazy import public_names

__all__, __getattr__, __dir__ = public_names(__name__, {
    "predict": ("infer_flow", "predict_disparity", "predict_flow", "traced_infer_flow"),
    "predict_files": ("PredictOptions", "PredictResult", "predict_to_files"),
    "saved_model": ("export_saved_model",),
    "onnx_export": ("export_onnx",),
})
