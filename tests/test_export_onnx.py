"""ONNX export: onnxruntime against the Keras model, dynamic sizes, the graph's ops, the CLI.

The conversion tests need the optional extra (``pip install -e .[onnx]``) and
are skipped with that reason without it; the graph checks on the TF side and
the missing-extra message run everywhere.
"""
import contextlib
import importlib.util
import io
import os
import sys

import numpy as np
import pytest
import tensorflow as tf

import flow2stereo_tf as f2s
from flow2stereo_tf import cli
from flow2stereo_tf.config import Config
from flow2stereo_tf.networks.model_io import load_model, save_model
from flow2stereo_tf.serving.onnx_export import (
    check_onnx_friendly,
    dilated_conv_nodes,
    onnx_function,
    require_tf2onnx,
    tf_op_types,
    unchecked_inputs,
)
from flow2stereo_tf.serving.saved_model import ExportError, with_implementations

HAVE_EXTRA = all(importlib.util.find_spec(m) is not None for m in ("tf2onnx", "onnx", "onnxruntime"))
needs_extra = pytest.mark.skipif(
    not HAVE_EXTRA, reason="ONNX extra not installed (pip install -e .[onnx]: tf2onnx, onnxruntime)")

SIZES = [(50, 90), (100, 150)]  # not multiples of 64; inference at 64x128 and 128x192
# onnxruntime's conv/reduce kernels round differently from TF's oneDNN ones, and
# a randomly initialised PWC-Net amplifies rounding: moving the input by 1e-6
# moves its Keras flow by ~1e-4 px.  Measured ORT - Keras: max 1.6e-4 px, so the
# max bound is 5e-4; the mean bound catches systematic errors (a wrong resize
# convention gives ~1e-2 px).  See docs/serving.md.
TOL_PX = 5e-4
TOL_MEAN_PX = 2e-5
FLIPS = "the warp's border rule, where the flows differ by rounding"


# ------------------------------------------------------------ no extra needed
def test_missing_extra_is_reported_with_the_install_command(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "tf2onnx", None)  # import tf2onnx -> ImportError
    with pytest.raises(ExportError, match=r"pip install -e \.\[onnx\]"):
        require_tf2onnx()
    code = cli.main(["export", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "m.onnx"),
                     "--format", "onnx"])
    err = capsys.readouterr().err
    assert code == 2
    assert "pip install -e .[onnx]" in err and "tf2onnx" in err and "Traceback" not in err


def test_graph_for_onnx_has_the_shifted_correlation_only():
    model = f2s.PWCFlow(correlation="extract_patches")
    # the model as configured would bring ExtractImagePatches (breaks dynamic H, W in ORT)...
    original = onnx_function(model).get_concrete_function()
    assert "ExtractImagePatches" in tf_op_types(original)
    with pytest.raises(ExportError, match="shifted"):
        check_onnx_friendly(original)
    # ...the export's copy has none, keeps the weights, and resizes with align_corners
    swapped = with_implementations(model, "shifted")
    assert swapped.correlation_implementation == "shifted"
    for a, b in zip(swapped.get_weights(), model.get_weights()):
        np.testing.assert_array_equal(a, b)
    ops = tf_op_types(onnx_function(swapped).get_concrete_function())
    assert "ExtractImagePatches" not in ops
    assert "ResizeBilinear" in ops


def test_graph_for_onnx_has_no_dilated_conv2d():
    from flow2stereo_tf.hardware import native_dilation_supported
    if not native_dilation_supported():
        pytest.skip("this TF build has no native dilated conv gradient, so nothing to swap")
    model = f2s.PWCFlow(correlation="shifted")
    model.context_network.set_dilation_form("native")
    native = onnx_function(model).get_concrete_function()
    # the context network's dilations 2, 4, 8, 16 as native Conv2D attributes (ORT refuses them)
    assert len(dilated_conv_nodes(native)) == 4
    with pytest.raises(ExportError, match="space_to_batch"):
        check_onnx_friendly(native)
    portable = with_implementations(model, "shifted", dilation_form="space_to_batch")
    assert portable is not model and model.context_network.convs[1].dilation_form == "native"
    for a, b in zip(portable.get_weights(), model.get_weights()):
        np.testing.assert_array_equal(a, b)
    graph = onnx_function(portable).get_concrete_function()
    assert dilated_conv_nodes(graph) == [] and "SpaceToBatchND" in tf_op_types(graph)
    check_onnx_friendly(graph)


# ------------------------------------------------------------ conversion
@pytest.fixture(scope="module")
def onnx_export(tmp_path_factory):
    """(Keras model, .onnx path) from ``flow2stereo export --format onnx`` of an extract_patches model."""
    if not HAVE_EXTRA:
        pytest.skip("ONNX extra not installed (pip install -e .[onnx]: tf2onnx, onnxruntime)")
    tf.keras.utils.set_random_seed(11)
    root = tmp_path_factory.mktemp("onnx")
    config = Config().override({"model.correlation": "extract_patches"})
    model_dir = save_model(f2s.PWCFlow(correlation="extract_patches"), config, str(root / "model"))
    path = str(root / "flow2stereo.onnx")
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        assert cli.main(["export", "--checkpoint", model_dir, "--out", path, "--format", "onnx"]) == 0
    model = load_model(model_dir)
    assert model.correlation_implementation == "extract_patches"  # the export swapped it itself
    _EXPORT_STDOUT.append(printed.getvalue())
    return model, path, model_dir


_EXPORT_STDOUT = []  # what the module fixture's export printed


@pytest.fixture(scope="module")
def session(onnx_export):
    import onnxruntime as ort
    return ort.InferenceSession(onnx_export[1], providers=["CPUExecutionProvider"])


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
@needs_extra
@pytest.mark.parametrize("i", range(len(SIZES)))
def test_onnxruntime_equals_keras_at_dynamic_sizes(onnx_export, session, i, draw, gap):
    model = onnx_export[0]
    rng = np.random.default_rng(100 + i + 10 * draw)
    h, w = SIZES[i]
    batch = 2 - i
    a = rng.random((batch, h, w, 3), dtype=np.float32)
    b = rng.random((batch, h, w, 3), dtype=np.float32)
    flow, disparity = session.run(["flow", "disparity"], {"image1": a, "image2": b})
    ref = f2s.predict_flow(model, a, b)
    assert flow.shape == ref.shape == (batch, h, w, 2)
    assert np.abs(ref).max() > 1e-3
    gap.check("flow, max |ORT - Keras| px", np.abs(flow - ref).max(), TOL_PX, FLIPS)
    gap.check("flow, mean |ORT - Keras| px", np.abs(flow - ref).mean(), TOL_MEAN_PX, FLIPS)
    assert disparity.shape == (batch, h, w, 1) and disparity.min() >= 0.0
    gap.check("disparity, max |ORT - Keras| px",
              np.abs(disparity[..., 0] - f2s.predict_disparity(model, a, b)).max(), TOL_PX, FLIPS)


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
@needs_extra
def test_onnx_graph_is_dynamic_and_documented(onnx_export):
    import onnx
    proto = onnx.load(onnx_export[1])
    inputs = {i.name: i.type.tensor_type for i in proto.graph.input}
    assert set(inputs) == {"image1", "image2"}
    for t in inputs.values():
        dims = t.shape.dim
        assert t.elem_type == onnx.TensorProto.FLOAT
        assert [d.HasField("dim_value") for d in dims] == [False, False, False, True]  # B, H, W dynamic
        assert dims[3].dim_value == 3
    assert {o.name for o in proto.graph.output} == {"flow", "disparity"}
    assert not any("ExtractImagePatches" in n.name or n.op_type == "ExtractImagePatches"
                   for n in proto.graph.node)
    resizes = [n for n in proto.graph.node if n.op_type == "Resize"]
    assert resizes
    for node in resizes:
        modes = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
        assert modes["coordinate_transformation_mode"] == b"align_corners"
    meta = {p.key: p.value for p in proto.metadata_props}
    assert meta["flow2stereo_version"] == f2s.__version__
    assert Config.from_string(meta["config.ini"]).model.correlation == "shifted"


@needs_extra
@pytest.mark.parametrize("shape,dtype,expected", [
    ((1, 50, 90, 3), np.float64, r"Actual: \(tensor\(double\)\) , expected: \(tensor\(float\)\)"),
    ((50, 90, 3), np.float32, r"Invalid rank for input: image\d Got: 3 Expected: 4"),
    ((1, 50, 90, 4), np.float32, r"(?s)invalid dimensions for input: image\d.*index: 3 Got: 4 Expected: 3"),
])
@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_onnxruntime_rejects_wrong_inputs_clearly(session, shape, dtype, expected):
    # no Assert ops survive tf2onnx: these checks are onnxruntime's, against the declared inputs
    a = np.zeros(shape, dtype)
    with pytest.raises(Exception, match=expected) as info:
        session.run(["flow"], {"image1": a, "image2": a})
    assert "INVALID_ARGUMENT" in str(info.value)


def test_what_onnx_does_not_check_is_listed_per_input_dtype():
    floats, uint8 = unchecked_inputs("float32"), unchecked_inputs("uint8")
    assert any("different sizes" in n for n in floats) and any("different sizes" in n for n in uint8)
    assert any("[0, 1]" in n and "0..255" in n for n in floats)
    assert not any("[0, 1]" in n for n in uint8)  # uint8 cannot be out of range


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
@needs_extra
def test_export_prints_what_the_onnx_model_accepts_unchecked_and_it_does(onnx_export, session):
    printed = _EXPORT_STDOUT[0].splitlines()
    notes = [ln[len("not checked "):] for ln in printed if ln.startswith("not checked ")]
    assert notes == unchecked_inputs("float32"), printed
    # ... and what the notes say is so: both inputs are accepted and give a flow.
    rng = np.random.default_rng(0)
    a = rng.random((1, 50, 90, 3), dtype=np.float32)
    b = rng.random((1, 70, 110, 3), dtype=np.float32)
    flow = session.run(["flow"], {"image1": a, "image2": b})[0]
    assert flow.shape == (1, 50, 90, 2) and np.all(np.isfinite(flow))
    flow = session.run(["flow"], {"image1": a * 255, "image2": a * 255})[0]
    assert flow.shape == (1, 50, 90, 2)
    meta = {p.key: p.value for p in __import__("onnx").load(onnx_export[1]).metadata_props}
    assert meta["unchecked_inputs"] == " | ".join(unchecked_inputs("float32"))


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
@needs_extra
def test_the_onnx_file_records_its_source_and_another_export_over_it_is_refused(onnx_export, tmp_path,
                                                                                 capsys):
    """made_by in the metadata: the weights' sha256 (of model.weights.h5) and the export's
    settings; an export of other weights, or at another opset, onto that file is refused before
    any conversion and leaves the file as it was; --overwrite is what replaces it."""
    import hashlib
    import json

    import onnx
    _, path, model_dir = onnx_export
    record = json.loads({p.key: p.value for p in onnx.load(path).metadata_props}["made_by"])
    weights = os.path.join(model_dir, "model.weights.h5")
    # storage.model_identity's digest: each file's name, a NUL, then its bytes
    expected = hashlib.sha256(b"model.weights.h5\0" + open(weights, "rb").read()).hexdigest()
    assert record["model"]["sha256"] == expected
    assert record["settings"] == {"format": "onnx", "opset": 17, "input_dtype": "float32",
                                  "inference_size": None, "resize_method": "bilinear"}
    before = open(path, "rb").read()
    other = save_model(f2s.PWCFlow(), Config(), str(tmp_path / "other"))
    for argv in (["--checkpoint", other], ["--checkpoint", model_dir, "--opset", "13"]):
        capsys.readouterr()
        assert cli.main(["export", *argv, "--out", path, "--format", "onnx"]) == 2
        assert "holds an ONNX model made otherwise" in capsys.readouterr().err
        assert open(path, "rb").read() == before


@needs_extra
@pytest.mark.slow  # a second conversion (~1-2 min on 2 cores)
def test_uint8_onnx_equals_keras(tmp_path, draw, gap):
    import onnxruntime as ort

    from flow2stereo_tf.serving.onnx_export import export_onnx
    tf.keras.utils.set_random_seed(12)
    model = f2s.PWCFlow()
    path = export_onnx(model, str(tmp_path / "u8.onnx"), input_dtype="uint8")
    rng = np.random.default_rng(5 + draw)
    a = rng.integers(0, 256, (1, 70, 130, 3), dtype=np.uint8)
    b = rng.integers(0, 256, (1, 70, 130, 3), dtype=np.uint8)
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    flow, = sess.run(["flow"], {"image1": a, "image2": b})
    gap.check("flow, max |ORT - Keras| px", np.abs(flow - f2s.predict_flow(model, a, b)).max(), TOL_PX, FLIPS)
