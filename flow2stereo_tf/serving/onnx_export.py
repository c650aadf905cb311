"""ONNX export through tf2onnx (optional extra: ``pip install -e .[onnx]``).

The ONNX graph computes the same thing as the SavedModel's signatures, in one
graph with two inputs and two outputs::

    inputs   image1, image2   [B, H, W, 3] float32 in [0, 1] (or uint8 with input_dtype="uint8")
    outputs  flow             [B, H, W, 2] float32
             disparity        [B, H, W, 1] float32, max(-u, 0) (meaningful for a left, right pair)

B, H and W are dynamic.  What makes that work with tf2onnx 1.17 under TF 2.21 /
Keras 3 (see docs/serving.md, "ONNX"):

* the cost volume must be the "shifted" form (zero pad + 81 static slices): the
  extract_patches form converts, but its Reshape has several -1 dimensions
  with dynamic H, W and onnxruntime refuses to load it.  :func:`export_onnx`
  swaps the implementation (same weights, same numbers) and checks that no
  ExtractImagePatches op is left in the TF graph;
* the context network's dilated convs must be SpaceToBatch + Conv2D
  (``dilation_form = "space_to_batch"``): ONNX Runtime's Conv refuses dilations with
  SAME auto-padding, which is what a native dilated Conv2D converts to;
* the align_corners resizes are the TF1 ResizeBilinear / ResizeNearestNeighbor
  kernels, which tf2onnx maps to ONNX Resize with
  ``coordinate_transformation_mode="align_corners"`` (opset >= 11);
* we convert a concrete tf.function of :func:`~flow2stereo_tf.serving.predict.infer_flow`
  (``tf2onnx.convert.from_function``), not the Keras model: the
  preprocessing and the flow resize back to the input size belong to the graph.
"""
from __future__ import annotations

import json
import os
from typing import Optional, Tuple

import tensorflow as tf

from flow2stereo_tf import __version__
from flow2stereo_tf.atomic import write_bytes
from flow2stereo_tf.config import Config
from flow2stereo_tf.made_by import made_by, refusal
from flow2stereo_tf.serving.predict import image_spec, infer_flow
from flow2stereo_tf.serving.saved_model import ExportError, check_exportable, with_implementations
from flow2stereo_tf.views import disparity_from_flow

DEFAULT_OPSET = 17
ONNX_INPUTS = ("image1", "image2")
ONNX_OUTPUTS = ("flow", "disparity")
# TF ops that must not reach tf2onnx: they break dynamic H, W in onnxruntime.
FORBIDDEN_TF_OPS = ("ExtractImagePatches",)
INSTALL_HINT = "pip install -e .[onnx]  (installs tf2onnx and onnxruntime)"


def unchecked_inputs(input_dtype: str = "float32") -> list:
    """What the ONNX model accepts although the SavedModel refuses it, one line each.

    tf2onnx drops Assert ops, so the SavedModel's runtime checks (serving/saved_model.
    prepare_inputs) are not in the ONNX graph; onnxruntime itself checks only the declared
    dtype, rank and channel count.  Printed by ``flow2stereo export --format onnx`` and
    stored in the model's metadata ("unchecked_inputs").
    """
    notes = ["image1 and image2 of different sizes are not refused: image2 is resized to "
             "image1's inference size and the flow comes back at image1's size, silently wrong"]
    if input_dtype == "float32":
        notes.append("float images outside [0, 1] (e.g. 0..255 floats) are not refused and give a "
                     "meaningless flow: divide by 255 first, or export with --onnx-input-dtype uint8")
    notes.append("an empty batch or a 0-pixel image fails inside onnxruntime, not with a clear message")
    return notes


def require_tf2onnx():
    """Import tf2onnx and onnx, or explain how to get them."""
    try:
        import onnx  # noqa: F401
        import tf2onnx
    except ImportError as e:
        raise ExportError(f"ONNX export needs the optional extra ({e.name} is not installed): "
                          f"{INSTALL_HINT}") from None
    return tf2onnx


def onnx_function(model, input_dtype: str = "float32", size: Optional[Tuple[int, int]] = None,
                  resize_method: str = "bilinear"):
    """The tf.function that is converted: (image1, image2) -> {"flow", "disparity"}."""
    dtype = {"float32": tf.float32, "uint8": tf.uint8}.get(input_dtype)
    if dtype is None:
        raise ExportError(f"input_dtype must be 'float32' or 'uint8', got {input_dtype!r}")

    # No in-graph asserts here (tf2onnx drops Assert ops); onnxruntime itself
    # rejects inputs whose dtype, rank or channel count differ from the declared ones.
    @tf.function(autograph=False, input_signature=[image_spec(n, dtype) for n in ONNX_INPUTS])
    def flow_and_disparity(image1, image2):
        flow = infer_flow(model, image1, image2, size, resize_method)
        return {"flow": tf.identity(flow, name="flow"),
                "disparity": tf.identity(disparity_from_flow(flow), name="disparity")}

    return flow_and_disparity


def _graph_nodes(concrete_function):
    graph_def = concrete_function.graph.as_graph_def()
    yield from graph_def.node
    for fn in graph_def.library.function:
        yield from fn.node_def


def tf_op_types(concrete_function) -> set:
    """Every op type in a concrete function's graph, including nested function bodies."""
    return {node.op for node in _graph_nodes(concrete_function)}


def dilated_conv_nodes(concrete_function) -> list:
    """Names of the Conv2D nodes with a dilation above 1 (ONNX Runtime cannot run them)."""
    return [node.name for node in _graph_nodes(concrete_function)
            if node.op == "Conv2D" and "dilations" in node.attr
            and any(d > 1 for d in node.attr["dilations"].list.i)]


def check_onnx_friendly(concrete_function) -> None:
    found = sorted(tf_op_types(concrete_function) & set(FORBIDDEN_TF_OPS))
    if found:
        raise ExportError(f"the graph still contains {found}: use the 'shifted' correlation for ONNX")
    dilated = dilated_conv_nodes(concrete_function)
    if dilated:
        raise ExportError(f"the graph has dilated Conv2D nodes ({', '.join(dilated[:3])}, ...): "
                          "set the context network's dilation_form to 'space_to_batch' for ONNX")


def _add_metadata(model_proto, config: Config, meta: dict) -> None:
    """Version, architecture and config as ONNX metadata_props (readable by onnxruntime)."""
    entries = {"flow2stereo_version": __version__, "architecture": "ddflow",
               "config.ini": config.to_string(), **meta}
    for key, value in entries.items():
        prop = model_proto.metadata_props.add()
        prop.key, prop.value = key, str(value)


def onnx_settings(opset: int, input_dtype: str, size: Optional[Tuple[int, int]],
                  resize_method: str) -> dict:
    """The settings that change an ONNX export (its ``made_by`` record's ``settings``)."""
    return {"format": "onnx", "opset": int(opset), "input_dtype": input_dtype,
            "inference_size": list(size) if size else None, "resize_method": resize_method}


def read_onnx_made_by(path: str) -> Optional[dict]:
    """The ``made_by`` record in an .onnx file's metadata (None: none, or not readable)."""
    import onnx
    try:
        props = {p.key: p.value for p in onnx.load(path, load_external_data=False).metadata_props}
        return json.loads(props["made_by"])
    except Exception:  # noqa: BLE001  protobuf's DecodeError, OSError, a missing key, bad JSON:
        return None    # a file that records no maker this export can compare


def _refuse_another_onnx(path: str, record: dict, overwrite: bool) -> None:
    if overwrite or not os.path.exists(path):
        return
    message = refusal(read_onnx_made_by(path), record, f"{path} holds an ONNX model")
    if message:
        raise ExportError(message)


def export_onnx(model, path: str, opset: int = DEFAULT_OPSET, config: Optional[Config] = None,
                input_dtype: str = "float32", size: Optional[Tuple[int, int]] = None,
                resize_method: str = "bilinear", source: Optional[dict] = None,
                overwrite: bool = False) -> str:
    """Write ``model`` (a PWCFlow) as an ONNX file with dynamic batch, height and width.

    Args:
      model: a PWCFlow; a copy with the "shifted" correlation and SpaceToBatch dilated
        convs is converted (same numbers).
      path: the .onnx file to write (whole or not at all: ``atomic.write_bytes``).
      opset: ONNX opset (>= 11 for align_corners Resize; 17 tested).
      config: stored in the metadata as "config.ini" (default: the defaults).
      input_dtype: "float32" (images in [0, 1]) or "uint8" (divided by 255 inside).
      size, resize_method: as for :func:`~flow2stereo_tf.serving.saved_model.export_saved_model`.
      source: the source checkpoint's ``storage.model_identity``; recorded with the settings
        (:func:`onnx_settings`) as ``made_by`` (JSON) in the metadata.  An existing file at
        ``path`` that another source or other settings made (or that records none) is
        replaced only with ``overwrite``, and the refusal comes before the conversion.

    Returns:
      ``path``.

    Raises:
      ExportError: the extra is not installed, not a PWCFlow, the graph holds an op
        that breaks dynamic shapes in onnxruntime, or ``path`` holds another export.
    """
    tf2onnx = require_tf2onnx()

    check_exportable(model)
    if opset < 11:
        raise ExportError(f"opset {opset} has no align_corners Resize; use 11 or later")
    record = made_by(source, onnx_settings(opset, input_dtype, size, resize_method))
    _refuse_another_onnx(path, record, overwrite)
    model = with_implementations(model, "shifted", dilation_form="space_to_batch")
    function = onnx_function(model, input_dtype, size, resize_method)
    check_onnx_friendly(function.get_concrete_function())  # traced once, reused below
    model_proto, _ = tf2onnx.convert.from_function(
        function, input_signature=function.input_signature, opset=opset)
    config = (config or Config()).override({"model.architecture": "ddflow",
                                            "model.correlation": "shifted"})
    _add_metadata(model_proto, config, {
        "input_dtype": input_dtype, "resize_method": resize_method,
        "inference_size": "x".join(map(str, size)) if size else "round up to a multiple of 64",
        "disparity": "max(-u, 0) of the left->right flow",
        "unchecked_inputs": " | ".join(unchecked_inputs(input_dtype)),
        "made_by": json.dumps(record)})
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    return write_bytes(path, model_proto.SerializeToString(), "ONNX model")
