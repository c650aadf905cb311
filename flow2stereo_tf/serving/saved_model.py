"""Export a trained PWCFlow as a TF SavedModel for serving.

The SavedModel is a :class:`FlowServingModule` (a ``tf.Module``) with four
signatures, all on ``[B, H, W, 3]`` images of any batch and size::

    flow(image1, image2)            float32 in [0, 1] -> {"flow": [B,H,W,2] float32}
    flow_uint8(image1, image2)      uint8 in 0..255   -> {"flow": [B,H,W,2] float32}
    disparity(left, right)          float32 in [0, 1] -> {"disparity": [B,H,W,1] float32}
    disparity_uint8(left, right)    uint8 in 0..255   -> {"disparity": [B,H,W,1] float32}
    serving_default                 = flow

Every signature runs :func:`flow2stereo_tf.serving.predict.infer_flow` - the same code
as :func:`~flow2stereo_tf.serving.predict.predict_flow` - so the SavedModel's outputs
equal the Python API's (tested to 1e-5 px).  Disparity is
``max(-u, 0)`` of the left->right flow (never negative).

Assets (under ``DIR/assets/``): the model folder of :mod:`flow2stereo_tf.storage`
(``config.ini``, ``model.json`` and, by default, ``model.weights.h5``, so that
``load_model(DIR + "/assets")`` gives back the Keras model for fine-tuning) and
``serving.json`` (package version, signatures, preprocessing, precision, and ``made_by``:
the source checkpoint's identity - path, checkpoint, step, sha256 - and the export's settings).
The loaded object has string variables ``version`` and ``architecture``.  The SavedModel is
built in a hidden staging folder beside ``DIR`` and renamed into place; a killed export's
staging folder is removed by the next export there.

See docs/serving.md for usage (tf.saved_model.load, saved_model_cli, TF Serving).
"""
from __future__ import annotations

import json
import os
import shutil
from typing import Optional, Sequence, Tuple

import tensorflow as tf

from flow2stereo_tf import __version__, hardware
from flow2stereo_tf.atomic import staging_folder, write_json
from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import Flow2StereoError
from flow2stereo_tf.made_by import made_by, refusal
from flow2stereo_tf.networks.precision import precision_policy
from flow2stereo_tf.networks.pwc_net import PWCFlow
from flow2stereo_tf.serving.predict import image_spec, infer_flow, to_float_images
from flow2stereo_tf.storage.models import write_model_folder
from flow2stereo_tf.storage.names import (
    META_FILENAME,
    SAVED_MODEL_ASSETS,
    SAVED_MODEL_FILENAME,
    SERVING_FILENAME,
    WEIGHTS_FILENAME,
)
from flow2stereo_tf.views import disparity_from_flow

SAVED_MODEL_FORMAT = "flow2stereo-tf SavedModel"

# name -> (input names, input dtype, output key); "flow" is also serving_default.
SIGNATURES = {
    "flow": (("image1", "image2"), tf.float32, "flow"),
    "flow_uint8": (("image1", "image2"), tf.uint8, "flow"),
    "disparity": (("left", "right"), tf.float32, "disparity"),
    "disparity_uint8": (("left", "right"), tf.uint8, "disparity"),
}
# Float inputs must be in [0, 1]; this slack admits rounding noise (as predict_flow does).
FLOAT_RANGE_SLACK = 1e-3


class ExportError(Flow2StereoError):
    """The model cannot be exported as asked (wrong architecture, missing extra, bad folder)."""


# ----------------------------------------------------------------- helpers
def check_exportable(model) -> None:
    """Only the 2-frame network (PWCFlow, used for all Flow2Stereo pairs) has these signatures."""
    if not isinstance(model, PWCFlow):
        raise ExportError(f"export supports the 2-frame DDFlow/Flow2Stereo network (PWCFlow); "
                          f"got {type(model).__name__}, whose 3-frame inputs do not fit "
                          "flow(image1, image2)")


def with_implementations(model, correlation: Optional[str], dilation_form: Optional[str] = None):
    """``model`` itself, or a copy with another cost-volume implementation (``correlation``)
    and / or another form of the context network's dilated convs, and the same weights and
    precision policy (None keeps the model's).

    All implementations give the same numbers; "matmul" (tiled GEMMs) is the
    fastest at inference on CPU, "shifted" (pad + static slices) is the one
    tf2onnx turns into an ONNX graph that runs with dynamic H and W; likewise the
    dilated convs' "space_to_batch" form (``layers.DILATION_FORMS``) for ONNX Runtime.
    """
    same_correlation = correlation is None or model.correlation_implementation == correlation
    forms = {conv.dilation_form for conv in model.context_network.convs}
    if same_correlation and (dilation_form is None or forms == {dilation_form}):
        return model
    with precision_policy(model.dtype_policy.name):  # a bf16 model stays bf16
        clone = type(model)(correlation=correlation or model.correlation_implementation,
                            normalize_images=model.normalize_images, name=model.name)
    clone.set_weights(model.get_weights())
    if dilation_form is not None:
        clone.context_network.set_dilation_form(dilation_form)
    return clone


def validate_images(images: tf.Tensor, name: str) -> tf.Tensor:
    """Runtime shape check with the input's name in the error.

    The signature's [None, None, None, 3] spec is not enforced when a
    signature is called directly (``loaded.signatures[...]``, TF Serving), and
    Grappler folds rank asserts away using that same spec; EnsureShape is the
    op that still checks at run time.  Its node name shows up in the error, so
    it says what is expected: "Shape of tensor image1 [70,130] is not
    compatible with expected shape [?,?,?,3] ... {{node image1_must_be_BxHxWx3}}".
    """
    return tf.ensure_shape(images, [None, None, None, 3], name=f"{name}_must_be_BxHxWx3")


def check_float_range(images: tf.Tensor, name: str) -> tf.Operation:
    """Float inputs outside [0, 1] (usually 0..255 floats) would give silent garbage."""
    # An empty batch gives min = +inf, max = -inf and passes; NaN fails.
    lo, hi = tf.reduce_min(images), tf.reduce_max(images)
    ok = tf.logical_and(lo >= -FLOAT_RANGE_SLACK, hi <= 1.0 + FLOAT_RANGE_SLACK)
    return tf.debugging.Assert(ok, [f"{name}: float32 images must be in [0, 1] (use the *_uint8 "
                                    "signature for 0..255 images); got min", lo, "max", hi])


def check_same_shape(a: tf.Tensor, b: tf.Tensor, names: Sequence[str]) -> tf.Operation:
    return tf.debugging.assert_equal(
        tf.shape(a), tf.shape(b),
        message=f"{names[0]} and {names[1]} must have the same [B,H,W,3] shape")


def check_not_empty(images: tf.Tensor, name: str) -> tf.Operation:
    """An empty batch or a 0-pixel image would fail deep inside a conv with an obscure message."""
    return tf.debugging.assert_positive(
        tf.size(images), message=f"{name} is empty: B, H and W must all be at least 1")


def prepare_inputs(a: tf.Tensor, b: tf.Tensor, names: Sequence[str]) -> Tuple[tf.Tensor, tf.Tensor]:
    """Validate a pair (shape, equal shapes, not empty, float range); return it as float32 in [0, 1]."""
    a, b = validate_images(a, names[0]), validate_images(b, names[1])
    checks = [check_same_shape(a, b, names), check_not_empty(a, names[0])]
    if a.dtype != tf.uint8:
        checks += [check_float_range(a, names[0]), check_float_range(b, names[1])]
    with tf.control_dependencies(checks):
        # to_float_images is infer_flow's own conversion (uint8 / 255), done here
        # so that both dtypes share one traced copy of the network.
        return tf.identity(to_float_images(a)), tf.identity(to_float_images(b))


# ------------------------------------------------------------------ module
class _Untracked:
    """A plain holder: tf.Module does not track attributes that are not Trackables."""

    def __init__(self, model):
        self.model = model


def _tf_variable(weight) -> tf.Variable:
    """The tf.Variable behind a Keras 3 weight (``.value`` outside an autocast scope)."""
    value = getattr(weight, "value", weight)
    if not isinstance(value, tf.Variable):
        raise ExportError(f"weight {weight.name} is not backed by a tf.Variable "
                          f"({type(value).__name__}); export needs the TensorFlow backend")
    return value


class FlowServingModule(tf.Module):
    """A PWCFlow with the serving signatures (see the module docstring).

    Args:
      model: a PWCFlow.
      size: fixed inference (height, width); None = round each input up to a multiple of 64.
      resize_method: "bilinear" or "nearest" (both resizes, as in infer_flow).
      asset_paths: files to store under ``assets/`` (tracked as tf.saved_model.Asset).
    """

    def __init__(self, model, size: Optional[Tuple[int, int]] = None,
                 resize_method: str = "bilinear", asset_paths: Sequence[str] = (),
                 name: str = "flow2stereo"):
        super().__init__(name=name)
        # The Keras model is deliberately *not* tracked: a SavedModel whose object
        # graph holds Keras 3 layers loads in tf.saved_model.load but not in the
        # TF1/C++ loader used by TF Serving and ``saved_model_cli run`` ("Could
        # not find variable ...", keras-team/keras#19274, tensorflow#72963).
        # Tracking the bare tf.Variables instead is what keras.export.ExportArchive does.
        self._keras = _Untracked(model)
        self.model_variables = [_tf_variable(w) for w in model.weights]
        self.size = None if size is None else (int(size[0]), int(size[1]))
        self.resize_method = resize_method
        # String variables survive save/load; plain Python attributes do not.
        self.version = tf.Variable(__version__, trainable=False, name="version")
        self.architecture = tf.Variable("ddflow", trainable=False, name="architecture")
        self.assets = {os.path.basename(p).replace(".", "_"): tf.saved_model.Asset(p)
                       for p in asset_paths}
        float_pair = [image_spec("a"), image_spec("b")]
        # One traced network shared by all four signatures (a nested tf.function
        # is stored once): the float32 [0, 1] core.
        self._flow_core = tf.function(self._infer, input_signature=float_pair,
                                      autograph=False)

    def _infer(self, a, b):
        return infer_flow(self._keras.model, a, b, self.size, self.resize_method)

    def _serve(self, x, y, names, key):
        a, b = prepare_inputs(x, y, names)
        flow = self._flow_core(a, b)
        return {key: flow if key == "flow" else disparity_from_flow(flow)}

    # The Python argument names are the signatures' input names.
    @tf.function(autograph=False, input_signature=[image_spec("image1"), image_spec("image2")])
    def flow(self, image1, image2):
        return self._serve(image1, image2, ("image1", "image2"), "flow")

    @tf.function(autograph=False, input_signature=[image_spec("image1", tf.uint8), image_spec("image2", tf.uint8)])
    def flow_uint8(self, image1, image2):
        return self._serve(image1, image2, ("image1", "image2"), "flow")

    @tf.function(autograph=False, input_signature=[image_spec("left"), image_spec("right")])
    def disparity(self, left, right):
        return self._serve(left, right, ("left", "right"), "disparity")

    @tf.function(autograph=False, input_signature=[image_spec("left", tf.uint8), image_spec("right", tf.uint8)])
    def disparity_uint8(self, left, right):
        return self._serve(left, right, ("left", "right"), "disparity")

    def signatures(self) -> dict:
        """The ``signatures=`` dict for tf.saved_model.save."""
        sigs = {name: getattr(self, name) for name in SIGNATURES}
        sigs["serving_default"] = self.flow
        return sigs


# ------------------------------------------------------------------ export
def precision_choice(asked: str, resolved: str) -> dict:
    """serving.json's ``precision_choice``: what export was asked (``auto`` or a policy), what
    it baked in and why (``auto``: this machine's inference row of ``hardware.AUTO``, with its
    records)."""
    why = hardware.explain("inference") if asked == "auto" else "given (--precision or the caller)"
    return {"asked": asked, "resolved": resolved, "why": why}


def export_metadata(model, config: Config, size, resize_method: str, with_weights: bool,
                    precision_asked: Optional[str] = None) -> dict:
    return {
        "format": SAVED_MODEL_FORMAT,
        "architecture": "ddflow",
        "version": __version__,
        "correlation": model.correlation_implementation,
        "signatures": {name: {"inputs": list(names), "dtype": dtype.name, "output": key}
                       for name, (names, dtype, key) in SIGNATURES.items()},
        "serving_default": "flow",
        "preprocessing": {
            "uint8": "divided by 255",
            "float32": "used as is; must be in [0, 1]",
            "inference_size": list(size) if size else "input size rounded up to a multiple of 64",
            "resize": f"{resize_method}, align_corners=True, both ways; flow rescaled by the size ratios",
        },
        "disparity": "max(-u, 0) of the left->right flow",
        "keras_weights": WEIGHTS_FILENAME if with_weights else None,
        "normalize_images": bool(model.normalize_images),
        "precision": model.dtype_policy.name,
        "precision_choice": precision_choice(precision_asked or model.dtype_policy.name,
                                             model.dtype_policy.name),
        "recommended_precision": RECOMMENDED_PRECISION,
        "config": config.to_string() if config is not None else None,
    }


# What to export for which kind of server: the inference rows of hardware.AUTO.  A SavedModel
# keeps the compute dtype it was exported with, so it is a choice for the serving machine.
RECOMMENDED_PRECISION = {kind: hardware.in_words(hardware.AUTO[(kind, "inference")])
                         for kind in hardware.KINDS}


def _write_assets(folder: str, model, config: Config, meta: dict, with_weights: bool):
    """The model folder (config.ini, model.json, the Keras weights unless ``with_weights`` is
    False) and serving.json into ``folder``; returns their paths."""
    paths = write_model_folder(folder, config, "ddflow", model.save_weights if with_weights else None)
    paths.append(os.path.join(folder, SERVING_FILENAME))
    write_json(paths[-1], {k: v for k, v in meta.items() if k != "config"}, allow_nan=True)
    return paths


def _prepare_out_dir(out_dir: str) -> None:
    """Refuse to replace a non-empty folder that is not a SavedModel (it may be the user's data)."""
    if os.path.isdir(out_dir) and os.listdir(out_dir) and \
            not os.path.isfile(os.path.join(out_dir, SAVED_MODEL_FILENAME)):
        raise ExportError(f"{out_dir} exists and is not a SavedModel; choose an empty or new folder")
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise ExportError(f"{out_dir} exists and is not a folder")


def export_settings(model, size: Optional[Tuple[int, int]], resize_method: str, with_weights: bool) -> dict:
    """The settings that change an export (its ``made_by`` record's ``settings``)."""
    return {"inference_size": list(size) if size else None, "resize_method": resize_method,
            "precision": model.dtype_policy.name, "keras_weights": bool(with_weights)}


def export_saved_model(model, out_dir: str, config: Optional[Config] = None,
                       size: Optional[Tuple[int, int]] = None, resize_method: str = "bilinear",
                       correlation: Optional[str] = "matmul", with_weights: bool = True,
                       precision_asked: Optional[str] = None, source: Optional[dict] = None,
                       overwrite: bool = False) -> str:
    """Write ``model`` as a SavedModel with the flow/disparity signatures into ``out_dir``.

    Args:
      model: a PWCFlow (e.g. from :func:`~flow2stereo_tf.networks.model_io.load_model`).
      out_dir: the SavedModel folder (replaced atomically if it is already a SavedModel).
        For TF Serving use ``MODEL_BASE/<integer version>``.
      config: the config saved as ``assets/config.ini`` (default: the defaults,
        with the model's architecture and correlation).
      size: fixed inference (height, width), multiples of 64; None = each
        input's size rounded up to a multiple of 64 (predict_flow's default).
      resize_method: "bilinear" (default) or "nearest", as in predict_flow.
      correlation: cost-volume implementation inside the SavedModel (same
        numbers; "matmul" is the fastest at inference); None = the model's.
      with_weights: also store ``assets/model.weights.h5`` (makes ``assets/``
        a model folder for :func:`load_model`).
      precision_asked: the precision the model was loaded with when it was not a policy
        (``"auto"``): serving.json's ``precision_choice`` then says why it became the
        model's policy.  None: the model's policy, as given.
      source: ``storage.model_identity`` of the checkpoint exported (path, checkpoint, step,
        sha256); recorded with the settings as ``made_by`` in ``assets/serving.json``.  With it,
        an existing SavedModel under ``out_dir`` that another source or other settings made
        (or that records none) is replaced only with ``overwrite``.

    Returns:
      ``out_dir``.

    Raises:
      ExportError: not a PWCFlow, ``out_dir`` is a non-empty non-SavedModel folder, or a
        SavedModel made otherwise (with ``source``, without ``overwrite``).
    """
    check_exportable(model)
    if resize_method not in ("bilinear", "nearest"):
        raise ExportError(f"resize_method must be 'bilinear' or 'nearest', got {resize_method!r}")
    if size is not None and (size[0] % 64 or size[1] % 64 or min(size) <= 0):
        raise ExportError(f"inference size must be positive multiples of 64, got {tuple(size)}")
    _prepare_out_dir(out_dir)
    model = with_implementations(model, correlation)
    config = (config or Config()).override({"model.architecture": "ddflow",
                                            "model.correlation": model.correlation_implementation,
                                            "model.normalize_images": bool(model.normalize_images)})
    meta = export_metadata(model, config, size, resize_method, with_weights, precision_asked)
    if source is not None:
        meta["made_by"] = made_by(source, export_settings(model, size, resize_method, with_weights))
        _refuse_another_export(out_dir, meta["made_by"], overwrite)
    staging = staging_folder(out_dir)  # a killed export's staging is removed here
    try:
        asset_dir = os.path.join(staging, "asset_sources")
        os.makedirs(asset_dir)
        paths = _write_assets(asset_dir, model, config, meta, with_weights)
        module = FlowServingModule(model, size, resize_method, paths)
        saved = os.path.join(staging, "saved_model")
        tf.saved_model.save(module, saved, signatures=module.signatures())
        if os.path.isdir(out_dir):
            shutil.rmtree(out_dir)
        os.replace(saved, out_dir)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return out_dir


def _refuse_another_export(out_dir: str, record: dict, overwrite: bool) -> None:
    if overwrite or not os.path.isfile(os.path.join(out_dir, SAVED_MODEL_FILENAME)):
        return
    try:
        old = read_saved_model_metadata(out_dir).get("made_by")
    except (ExportError, OSError, ValueError):
        old = None
    message = refusal(old, record, f"{out_dir} holds a SavedModel")
    if message:
        raise ExportError(message)


def read_saved_model_metadata(saved_model_dir: str) -> dict:
    """``assets/serving.json`` of an exported SavedModel (version, signatures, preprocessing);
    exports of versions before serving.json kept these keys in ``assets/model.json``."""
    assets = os.path.join(saved_model_dir, SAVED_MODEL_ASSETS)
    for name in (SERVING_FILENAME, META_FILENAME):
        path = os.path.join(assets, name)
        if os.path.isfile(path):
            with open(path, encoding="utf-8") as f:
                return json.load(f)
    raise ExportError(f"{saved_model_dir} is not a flow2stereo SavedModel "
                      f"(no {SAVED_MODEL_ASSETS}/{SERVING_FILENAME})")
