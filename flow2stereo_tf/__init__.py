"""flow2stereo-tf: Flow2Stereo (Liu et al., CVPR 2020) in TensorFlow 2 / Keras.

Public entry points (imported lazily so that ``import flow2stereo_tf`` is cheap):

* :class:`PWCFlow` - the DDFlow 2-frame PWC-Net used for all 12 cross-view maps;
* :class:`SelFlowNet` - the SelFlow 3-frame network (for the released SelFlow checkpoints);
* :func:`load_tf1_checkpoint`, :func:`load_model` - weights in, from TF1 or our own format;
* :func:`predict_flow`, :func:`predict_disparity` - numpy in, numpy out, as the SavedModel does.
"""
__version__ = "0.1.0"

_LAZY = {
    "PWCFlow": "flow2stereo_tf.networks.pwc_net",
    "SelFlowNet": "flow2stereo_tf.networks.pwc_net",
    "load_tf1_checkpoint": "flow2stereo_tf.networks.tf1_checkpoint",
    "load_model": "flow2stereo_tf.networks.model_io",
    "save_model": "flow2stereo_tf.networks.model_io",
    "predict_flow": "flow2stereo_tf.serving.predict",
    "predict_disparity": "flow2stereo_tf.serving.predict",
    "Config": "flow2stereo_tf.config",
}

__all__ = sorted(_LAZY) + ["__version__"]


def __getattr__(name):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'flow2stereo_tf' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))
