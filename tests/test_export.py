"""SavedModel export: signatures, numbers against the Keras model, assets, CLI and input errors.

One randomly initialised PWCFlow is exported once (through the CLI) per module.
The SavedModel is then used the ways a user would: reloaded in a *fresh* Python
process with tf.saved_model.load, inspected and run with ``saved_model_cli``.
Every flow is compared with :func:`predict_flow` on the Keras model in this
process - the independent result the SavedModel must reproduce.
"""
import json
import os
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import tensorflow as tf

import flow2stereo_tf as f2s
from flow2stereo_tf import cli
from flow2stereo_tf.config import Config
from flow2stereo_tf.networks.model_io import load_model, save_model
from flow2stereo_tf.serving.saved_model import ExportError, export_saved_model, read_saved_model_metadata

# Two sizes not divisible by 64, with different inference sizes (64x128 and 128x192).
SIZES = [(50, 90), (100, 150)]
TOL_PX = 1e-5  # the bound for SavedModel vs Keras
SUBPROCESS_TIMEOUT = 300
FLIPS = "the warp's border rule, where the flows differ by rounding"

# Runs in a fresh interpreter: only TensorFlow and numpy, no flow2stereo_tf import,
# as a serving client would.  Writes every output and every error message.
FRESH_SCRIPT = textwrap.dedent('''
    import json, sys
    import numpy as np
    import tensorflow as tf

    sm_dir, data, out = sys.argv[1:4]
    inputs = dict(np.load(data))
    loaded = tf.saved_model.load(sm_dir)
    sig = loaded.signatures
    res = {"signatures": sorted(sig.keys()), "version": loaded.version.numpy().decode(),
           "architecture": loaded.architecture.numpy().decode(),
           "assets": {k: a.asset_path.numpy().decode() for k, a in loaded.assets.items()}}
    arrays = {}
    for i in range(2):
        a, b = inputs[f"a{i}"], inputs[f"b{i}"]
        a8, b8 = inputs[f"a{i}_u8"], inputs[f"b{i}_u8"]
        arrays[f"flow{i}"] = sig["flow"](image1=tf.constant(a), image2=tf.constant(b))["flow"].numpy()
        arrays[f"default{i}"] = sig["serving_default"](image1=tf.constant(a), image2=tf.constant(b))["flow"].numpy()
        arrays[f"method{i}"] = loaded.flow(tf.constant(a), tf.constant(b))["flow"].numpy()
        arrays[f"flow_u8_{i}"] = sig["flow_uint8"](image1=tf.constant(a8), image2=tf.constant(b8))["flow"].numpy()
        arrays[f"disp{i}"] = sig["disparity"](left=tf.constant(a), right=tf.constant(b))["disparity"].numpy()
        arrays[f"disp_u8_{i}"] = sig["disparity_uint8"](left=tf.constant(a8), right=tf.constant(b8))["disparity"].numpy()
    np.savez(out + ".npz", **arrays)

    a, b = inputs["a0"], inputs["b0"]
    bad = {
        "float64": ("flow", a.astype(np.float64), b.astype(np.float64)),
        "uint8_into_float": ("flow", inputs["a0_u8"], inputs["b0_u8"]),
        # one bad input each, so that the message must name that input
        "rank3": ("flow", a[0], b),
        "channels4": ("flow", np.concatenate([a, a[..., :1]], -1), b),
        "size_mismatch": ("flow", a, b[:, :-1]),
        "float_0_255": ("flow", a * 255.0, b),
        "disparity_rank3": ("disparity", a[0], b),
        "empty_batch": ("flow", a[:0], b[:0]),
    }
    errors = {}
    for name, (signature, x, y) in bad.items():
        keys = ("image1", "image2") if signature == "flow" else ("left", "right")
        try:
            sig[signature](**{keys[0]: tf.constant(x), keys[1]: tf.constant(y)})
            errors[name] = None
        except Exception as e:  # what a serving client sees
            errors[name] = type(e).__name__ + ": " + str(e)
    res["errors"] = errors
    with open(out + ".json", "w") as f:
        json.dump(res, f)
''')


def _inputs(rng):
    """Float [0, 1] and uint8 pairs at both sizes (batch 2 at the first, 1 at the second)."""
    arrays = {}
    for i, (h, w) in enumerate(SIZES):
        batch = 2 if i == 0 else 1
        for key in ("a", "b"):
            u8 = rng.integers(0, 256, (batch, h, w, 3), dtype=np.uint8)
            arrays[f"{key}{i}_u8"] = u8
            arrays[f"{key}{i}"] = rng.random((batch, h, w, 3), dtype=np.float32)
    return arrays


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(Keras model, model folder, SavedModel folder, config), exported via ``flow2stereo export``."""
    tf.keras.utils.set_random_seed(7)
    root = tmp_path_factory.mktemp("export")
    config = Config().override({"train.steps": 123})  # a non-default value to find in the asset
    model_dir = save_model(f2s.PWCFlow(), config, str(root / "model"))
    sm_dir = str(root / "saved_model")
    assert cli.main(["export", "--checkpoint", model_dir, "--out", sm_dir]) == 0
    return load_model(model_dir), model_dir, sm_dir, config


@pytest.fixture(scope="module")
def inputs(draw):
    return _inputs(np.random.default_rng(2024 + draw))


@pytest.fixture(scope="module")
def fresh(exported, inputs, tmp_path_factory):
    """Outputs and error messages of the SavedModel reloaded in a fresh Python process."""
    _, _, sm_dir, _ = exported
    work = tmp_path_factory.mktemp("fresh")
    data = str(work / "inputs.npz")
    np.savez(data, **inputs)
    out = str(work / "out")
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"}
    proc = subprocess.run([sys.executable, "-c", FRESH_SCRIPT, sm_dir, data, out],
                          capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out + ".json") as f:
        meta = json.load(f)
    return meta, dict(np.load(out + ".npz"))


def _keras_flow(model, inputs, i, uint8=False):
    suffix = "_u8" if uint8 else ""
    return f2s.predict_flow(model, inputs[f"a{i}{suffix}"], inputs[f"b{i}{suffix}"])


# ------------------------------------------------------------ numbers
@pytest.mark.parametrize("i", range(len(SIZES)))
def test_fresh_process_flow_equals_keras(exported, inputs, fresh, i, gap):
    model = exported[0]
    _, out = fresh
    ref = _keras_flow(model, inputs, i)
    h, w = SIZES[i]
    assert out[f"flow{i}"].shape == ref.shape == (inputs[f"a{i}"].shape[0], h, w, 2)
    assert np.abs(ref).max() > 1e-3  # a random net still gives a non-trivial flow
    gap.check("flow, max |SavedModel - Keras| px", np.abs(out[f"flow{i}"] - ref).max(), TOL_PX, FLIPS)
    # serving_default is the flow signature; the restored tf.function agrees too
    np.testing.assert_array_equal(out[f"default{i}"], out[f"flow{i}"])
    gap.check("flow, max |SavedModel - Keras| px", np.abs(out[f"method{i}"] - ref).max(), TOL_PX, FLIPS)


@pytest.mark.parametrize("i", range(len(SIZES)))
def test_fresh_process_uint8_and_disparity_equal_keras(exported, inputs, fresh, i, gap):
    model = exported[0]
    _, out = fresh
    ref_u8 = _keras_flow(model, inputs, i, uint8=True)
    gap.check("flow, max |SavedModel - Keras| px", np.abs(out[f"flow_u8_{i}"] - ref_u8).max(), TOL_PX, FLIPS)
    # disparity = max(-u, 0), [B,H,W,1], never negative; as predict_disparity computes it
    for key, suffix in ((f"disp{i}", ""), (f"disp_u8_{i}", "_u8")):
        disp = out[key]
        ref = f2s.predict_disparity(model, inputs[f"a{i}{suffix}"], inputs[f"b{i}{suffix}"])
        assert disp.shape == ref.shape + (1,)
        assert disp.min() >= 0.0
        gap.check("disparity, max |SavedModel - Keras| px", np.abs(disp[..., 0] - ref).max(), TOL_PX, FLIPS)
    flow = _keras_flow(model, inputs, i)
    assert (flow[..., 0] > 0).any()  # so the clipping above was exercised
    np.testing.assert_allclose(out[f"disp{i}"][..., 0], np.maximum(-flow[..., 0], 0), atol=TOL_PX)


# ------------------------------------------------------------ errors
@pytest.mark.parametrize("case,expected", [
    ("float64", ["float", "double"]),
    ("uint8_into_float", ["float", "uint8"]),
    ("rank3", ["image1", "[50,90,3]", "expected shape [?,?,?,3]"]),
    ("channels4", ["image1", "[2,50,90,4]", "expected shape [?,?,?,3]"]),
    ("size_mismatch", ["image1 and image2 must have the same [B,H,W,3] shape"]),
    ("float_0_255", ["image1", "must be in [0, 1]", "_uint8"]),
    ("disparity_rank3", ["left", "[50,90,3]", "expected shape [?,?,?,3]"]),
    ("empty_batch", ["image1 is empty"]),
])
def test_bad_inputs_give_clear_errors(fresh, case, expected):
    meta, _ = fresh
    message = meta["errors"][case]
    assert message is not None, f"{case} was accepted"
    for text in expected:
        assert text in message, f"{case}: {text!r} not in {message[:600]}"


# ------------------------------------------------------------ assets, metadata
def test_signatures_version_and_assets(exported, fresh):
    _, _, sm_dir, config = exported
    meta, _ = fresh
    assert meta["signatures"] == ["disparity", "disparity_uint8", "flow", "flow_uint8",
                                  "serving_default"]
    assert meta["version"] == f2s.__version__ and meta["architecture"] == "ddflow"
    # asset paths resolve inside the loaded SavedModel's assets/ folder
    assert {os.path.basename(p) for p in meta["assets"].values()} == {
        "config.ini", "model.json", "model.weights.h5", "serving.json"}
    assert all(os.path.dirname(p) == os.path.join(sm_dir, "assets") for p in meta["assets"].values())
    saved = Config.from_ini(os.path.join(sm_dir, "assets", "config.ini"))
    assert saved.train.steps == 123 and saved.model.architecture == "ddflow"
    info = read_saved_model_metadata(sm_dir)
    assert info["version"] == f2s.__version__
    assert info["serving_default"] == "flow"
    assert info["signatures"]["disparity_uint8"] == {"inputs": ["left", "right"], "dtype": "uint8",
                                                     "output": "disparity"}
    # A float32 export, and what to export for which kind of server, each with its reason.
    assert info["precision"] == "float32"
    assert info["precision_choice"] == {"asked": "float32", "resolved": "float32",
                                        "why": "given (--precision or the caller)"}
    recommended = info["recommended_precision"]
    assert set(recommended) == {"gpu", "amx", "avx512_bf16", "avx512", "avx2", "other"}
    for kind in ("gpu", "avx512", "avx2", "other"):
        assert recommended[kind].startswith("precision float32, XLA off - "), kind
    for kind in ("amx", "avx512_bf16"):  # native bf16: the faster forward, its EPE change measured
        assert recommended[kind].startswith("precision mixed_bfloat16, XLA off - "), kind
        assert "docs/runs/bf16_training_ab.json" in recommended[kind]
    assert recommended["avx2"].endswith("(docs/runs/bench_amd_epyc_avx2.json)")


@pytest.mark.slow  # a long training / benchmark / conversion: CI's slow step
def test_export_auto_bakes_and_names_the_inference_choice_of_the_machine(tmp_path, monkeypatch):
    """``--precision auto`` on a CPU with AVX512_BF16: a bf16 SavedModel, and serving.json
    saying it was asked auto and why (the row's records); on an AVX2-only CPU: float32."""
    from flow2stereo_tf import hardware
    monkeypatch.setattr(hardware, "has_gpu", lambda: False)
    tf.keras.utils.set_random_seed(3)
    model_dir = save_model(f2s.PWCFlow(), Config(), str(tmp_path / "model"))
    for flags, expected in (({"avx512f", "avx512_bf16", "avx2"}, "mixed_bfloat16"),
                            ({"avx2", "fma"}, "float32")):
        monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset(flags))
        sm_dir = str(tmp_path / f"sm_{expected}")
        assert cli.main(["export", "--checkpoint", model_dir, "--out", sm_dir, "--precision", "auto",
                         "--no-keras-weights"]) == 0
        info = read_saved_model_metadata(sm_dir)
        assert info["precision"] == expected
        choice = info["precision_choice"]
        assert (choice["asked"], choice["resolved"]) == ("auto", expected)
        assert choice["why"].startswith(f"auto for inference on this {hardware.machine_kind()} machine")
        assert f"precision {expected}" in choice["why"] and "docs/runs/" in choice["why"]
        # the SavedModel computes in what serving.json says (bf16 convs in its graph or none)
        graph = tf.saved_model.load(sm_dir).signatures["flow"].graph.as_graph_def()
        convs = [n.attr["T"].type for f in graph.library.function for n in f.node_def
                 if n.op in ("Conv2D", "_FusedConv2D")]
        assert convs and (tf.bfloat16.as_datatype_enum in convs) == (expected == "mixed_bfloat16")


def test_assets_folder_is_a_loadable_model_folder(exported, inputs):
    model, _, sm_dir, _ = exported
    again = load_model(os.path.join(sm_dir, "assets"))
    np.testing.assert_array_equal(f2s.predict_flow(again, inputs["a1"], inputs["b1"]),
                                  _keras_flow(model, inputs, 1))
    # The SavedModel folder itself is accepted wherever a checkpoint is (load_model, --checkpoint).
    np.testing.assert_array_equal(f2s.predict_flow(load_model(sm_dir), inputs["a1"], inputs["b1"]),
                                  _keras_flow(model, inputs, 1))


# ------------------------------------------------------------ saved_model_cli
def _saved_model_cli():
    found = shutil.which("saved_model_cli")
    if found is None:
        candidate = os.path.join(os.path.dirname(sys.executable), "saved_model_cli")
        found = candidate if os.path.isfile(candidate) else None
    if found is None:
        pytest.skip("saved_model_cli (installed with TensorFlow) is not on PATH")
    return found


def _signature_block(text, name):
    start = text.index(f"signature_def['{name}']:")
    nxt = text.find("signature_def['", start + 1)
    return text[start:nxt if nxt > 0 else len(text)]


def test_saved_model_cli_show_lists_signatures_dtypes_and_shapes(exported):
    sm_dir = exported[2]
    proc = subprocess.run([_saved_model_cli(), "show", "--dir", sm_dir, "--all"],
                          capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    text = proc.stdout
    expect = {"flow": ("image1", "image2", "DT_FLOAT", "flow", 2),
              "flow_uint8": ("image1", "image2", "DT_UINT8", "flow", 2),
              "disparity": ("left", "right", "DT_FLOAT", "disparity", 1),
              "disparity_uint8": ("left", "right", "DT_UINT8", "disparity", 1),
              "serving_default": ("image1", "image2", "DT_FLOAT", "flow", 2)}
    for name, (in1, in2, dtype, out, channels) in expect.items():
        block = _signature_block(text, name)
        inputs_part, outputs_part = block.split("The given SavedModel SignatureDef contains the following output(s):")
        for arg in (in1, in2):
            assert f"inputs['{arg}'] tensor_info:" in inputs_part
        assert inputs_part.count(f"dtype: {dtype}") == 2
        assert inputs_part.count("shape: (-1, -1, -1, 3)") == 2
        assert f"outputs['{out}'] tensor_info:" in outputs_part
        assert "dtype: DT_FLOAT" in outputs_part
        assert f"shape: (-1, -1, -1, {channels})" in outputs_part


def test_saved_model_cli_run_on_npy_files(exported, inputs, tmp_path, gap):
    model, _, sm_dir, _ = exported
    a, b = str(tmp_path / "a.npy"), str(tmp_path / "b.npy")
    np.save(a, inputs["a1"])
    np.save(b, inputs["b1"])
    outdir = tmp_path / "out"
    proc = subprocess.run([_saved_model_cli(), "run", "--dir", sm_dir, "--tag_set", "serve",
                           "--signature_def", "flow", "--inputs", f"image1={a};image2={b}",  # ";" separates inputs
                           "--outdir", str(outdir)],
                          capture_output=True, text=True, timeout=SUBPROCESS_TIMEOUT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    flow = np.load(outdir / "flow.npy")
    gap.check("flow, max |SavedModel - Keras| px", np.abs(flow - _keras_flow(model, inputs, 1)).max(), TOL_PX,
              FLIPS)


# ------------------------------------------------------------ API / CLI errors
def test_export_refuses_selflow_and_a_foreign_folder(tmp_path):
    with pytest.raises(ExportError, match="PWCFlow"):
        export_saved_model(f2s.SelFlowNet(), str(tmp_path / "sm"))
    foreign = tmp_path / "data"
    foreign.mkdir()
    (foreign / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match="not a SavedModel"):
        export_saved_model(f2s.PWCFlow(), str(foreign))
    assert (foreign / "keep.txt").read_text() == "mine"
    with pytest.raises(ExportError, match="multiples of 64"):
        export_saved_model(f2s.PWCFlow(), str(tmp_path / "sm2"), size=(100, 128))


def test_cli_errors_are_one_line_without_traceback(tmp_path, capsys):
    assert cli.main(["export", "--checkpoint", str(tmp_path / "missing"), "--out",
                     str(tmp_path / "sm")]) == 2
    err = capsys.readouterr().err
    assert "flow2stereo export: error:" in err and "missing" in err
    assert "Traceback" not in err
    assert cli.main(["export", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "sm"),
                     "--height", "128"]) == 2
    assert "--height and --width" in capsys.readouterr().err
    assert not os.path.exists(tmp_path / "sm")


def test_the_docs_export_savedmodels_into_a_version_folder_as_tf_serving_wants():
    """TF Serving serves MODEL_BASE/<integer version>/: every SavedModel export the docs show
    writes into such a folder, and what they inspect is that folder."""
    from doc_commands import doc_commands
    outs, shown = [], []
    for doc in ("docs/cli.md", "docs/serving.md", "README.md"):
        for _, argv in doc_commands(doc):
            if argv[:2] == ["flow2stereo", "export"] and "onnx" not in argv:
                outs.append(argv[argv.index("--out") + 1])
            if argv[:2] == ["saved_model_cli", "show"]:
                shown.append(argv[argv.index("--dir") + 1])
    assert outs and all(os.path.basename(o.rstrip("/")).isdigit() for o in outs), outs
    assert set(shown) <= set(outs), (shown, outs)


# ------------------------------------------------------------ what made an export, and a rerun over one
def test_an_export_records_its_source_and_another_checkpoints_is_not_replaced_silently(exported, tmp_path,
                                                                                        capsys):
    from flow2stereo_tf.storage import model_identity
    _, model_dir, sm_dir, _ = exported
    record = read_saved_model_metadata(sm_dir)["made_by"]
    source = model_identity(model_dir)
    assert {k: record["model"][k] for k in ("checkpoint", "step", "sha256")} == {
        k: source[k] for k in ("checkpoint", "step", "sha256")}
    assert record["settings"] == {"inference_size": None, "resize_method": "bilinear", "precision": "float32",
                                  "keras_weights": True}
    target = str(tmp_path / "served")
    shutil.copytree(sm_dir, target)
    tf.keras.utils.set_random_seed(8)
    other = save_model(f2s.PWCFlow(), Config(), str(tmp_path / "other"))
    kept = open(os.path.join(target, "saved_model.pb"), "rb").read()
    assert cli.main(["export", "--checkpoint", other, "--out", target]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "made otherwise (made by" in err and "--overwrite" in err, err
    assert open(os.path.join(target, "saved_model.pb"), "rb").read() == kept
    dead = int(subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                              text=True, check=True).stdout)
    stale = tmp_path / f".served.tmp-{dead}"  # what a killed export leaves: its staging folder
    (stale / "saved_model" / "variables").mkdir(parents=True)
    (stale / "saved_model" / "variables" / "variables.data-00000-of-00001").write_bytes(b"x" * 4096)
    assert cli.main(["export", "--checkpoint", other, "--out", target, "--overwrite"]) == 0
    assert read_saved_model_metadata(target)["made_by"]["model"]["sha256"] == model_identity(other)["sha256"]
    assert sorted(os.listdir(tmp_path)) == ["other", "served"]  # the stale staging is gone


SIGTERM_EXPORT = textwrap.dedent('''
    import os, signal, sys, time
    import tensorflow as tf
    from flow2stereo_tf import cli

    def killed_mid_save(*args, **kwargs):  # as `kill PID` while the SavedModel is being written
        os.makedirs(os.path.join(args[1], "variables"))
        open(os.path.join(args[1], "variables", "half"), "wb").write(b"x" * 4096)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(60)

    tf.saved_model.save = killed_mid_save
    sys.exit(cli.main(["export", "--checkpoint", sys.argv[1], "--out", sys.argv[2]]))
''')


def test_sigterm_during_export_says_so_and_leaves_no_staging_behind(exported, tmp_path):
    _, model_dir, _, _ = exported
    out = tmp_path / "exports" / "served"
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, "-c", SIGTERM_EXPORT, model_dir, str(out)], capture_output=True,
                          text=True, timeout=SUBPROCESS_TIMEOUT, cwd=repo,
                          env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"})
    assert proc.returncode == 143, proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("flow2stereo ")]
    assert lines == ["flow2stereo export: terminated (SIGTERM); what was being written was removed"], proc.stderr
    assert "Traceback" not in proc.stderr
    assert os.listdir(tmp_path / "exports") == []  # no hidden staging folder, no half SavedModel
