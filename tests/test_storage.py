"""storage/ owns the saved layouts: checkpoint numbers, one model.json for every writer, the locator.

Expectations are written out here (file names, numbers, JSON content), not taken from the code."""
import json
import os

import numpy as np
import pytest
import tensorflow as tf

import flow2stereo_tf as f2s
from flow2stereo_tf import storage
from flow2stereo_tf.config import Config
from flow2stereo_tf.errors import CheckpointError
from flow2stereo_tf.networks.model_io import load_model, save_model
from flow2stereo_tf.serving.saved_model import _write_assets, export_metadata, read_saved_model_metadata
from flow2stereo_tf.storage import names as storage_names


@pytest.mark.parametrize("name, number", [
    ("ckpt-12", 12), ("/runs/a/checkpoints/ckpt-12", 12), ("ckpt-12.index", 12),
    ("ckpt-7.data-00000-of-00001", 7), ("ckpt-3_temp", 3), ("/runs/run-9/checkpoints/ckpt", None),
    ("model", None), ("ckpt-x", None), ("ckpt-12.index.damaged", None), ("my-model-40", 40),
])
def test_checkpoint_numbers_are_read_from_the_name_only(name, number):
    assert storage.checkpoint_number(name) == number


def test_temp_folders_are_only_unfinished_saves_of_numbered_checkpoints(tmp_path):
    for name in ("ckpt-3_temp", "ckpt-10_temp", "ckpt_temp", "notes_temp", "ckpt-4"):
        (tmp_path / name).mkdir()
    (tmp_path / "ckpt-5_temp").write_text("a file, not a folder")
    assert [os.path.basename(p) for p in storage.temp_checkpoint_folders(str(tmp_path))] == [
        "ckpt-10_temp", "ckpt-3_temp"]
    assert storage.temp_checkpoint_folders(str(tmp_path / "missing")) == []


@pytest.fixture(scope="module")
def model():
    tf.keras.utils.set_random_seed(3)
    net = f2s.PWCFlow()
    net([tf.zeros([1, 64, 64, 3]), tf.zeros([1, 64, 64, 3])])
    return net


def test_a_model_folder_and_a_saved_models_assets_hold_the_same_model_json(tmp_path, model):
    folder = save_model(model, None, str(tmp_path / "model"))
    assets = tmp_path / "sm" / "assets"
    assets.mkdir(parents=True)
    config = Config().override({"model.correlation": "matmul"})
    _write_assets(str(assets), model, config, export_metadata(model, config, None, "bilinear", True), True)
    expected = {"format": "flow2stereo-tf model folder", "architecture": "ddflow",
                "version": f2s.__version__}
    from_folder = open(os.path.join(folder, "model.json"), encoding="utf-8").read()
    assert json.loads(from_folder) == expected
    assert open(assets / "model.json", encoding="utf-8").read() == from_folder
    assert sorted(os.listdir(folder)) == ["config.ini", "model.json", "model.weights.h5"]
    assert sorted(os.listdir(assets)) == ["config.ini", "model.json", "model.weights.h5", "serving.json"]
    (tmp_path / "sm" / "saved_model.pb").write_bytes(b"")
    serving = read_saved_model_metadata(str(tmp_path / "sm"))
    assert serving["serving_default"] == "flow" and serving["keras_weights"] == "model.weights.h5"
    again = load_model(str(tmp_path / "sm"))
    for a, b in zip(model.get_weights(), again.get_weights()):
        np.testing.assert_array_equal(a, b)


def test_the_serving_description_of_an_older_export_is_still_read(tmp_path):
    assets = tmp_path / "sm" / "assets"
    assets.mkdir(parents=True)
    (assets / "model.json").write_text(json.dumps({"serving_default": "flow", "version": "0.0.9"}))
    assert read_saved_model_metadata(str(tmp_path / "sm"))["version"] == "0.0.9"


def test_locate_model_finds_each_layout(tmp_path, model):
    folder = save_model(model, Config().override({"train.steps": 7}), str(tmp_path / "model"))
    found = storage.locate_model(folder)
    assert found.weights == os.path.join(folder, "model.weights.h5") and found.prefix is None
    assert found.config.train.steps == 7 and found.config.model.architecture == "ddflow"
    run = tmp_path / "run"
    manager = tf.train.CheckpointManager(tf.train.Checkpoint(model=model), str(run / "checkpoints"),
                                         max_to_keep=3, checkpoint_name="ckpt")
    manager.save(checkpoint_number=4)
    manager.save(checkpoint_number=9)
    assert storage.locate_model(str(run)).prefix == str(run / "checkpoints" / "ckpt-9")
    assert storage.locate_model(str(run / "checkpoints" / "ckpt-4")).prefix.endswith("ckpt-4")
    with pytest.raises(CheckpointError, match="no model or checkpoint"):
        storage.locate_model(str(tmp_path / "nothing"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="no checkpoint found"):
        storage.locate_model(str(tmp_path / "empty"))


def test_saved_file_names_are_spelt_only_in_storage():
    """world.json, the damaged-checkpoint suffix, the result file, the teacher's targets and the
    worker's temporary folder: one spelling each, storage/names.py's (a string equal to one of them
    anywhere else in the package is a second owner)."""
    import ast
    names = {"world.json", ".damaged", "train_result.json", "flow2stereo_"}
    package = os.path.dirname(f2s.__file__)
    found = []
    for folder, _, files in os.walk(package):
        for name in files:
            path = os.path.join(folder, name)
            if not name.endswith(".py") or path == storage_names.__file__:
                continue
            tree = ast.parse(open(path, encoding="utf-8").read())
            found += [f"{os.path.relpath(path, package)}: {n.value!r}" for n in ast.walk(tree)
                      if isinstance(n, ast.Constant) and isinstance(n.value, str)
                      and n.value in names]  # f"flow2stereo_{...}" holds "flow2stereo_"
    assert not found
    assert storage.targets_path("/p", "s_1") == "/p/s_1.zip"
    assert os.path.basename(storage.worker_temp_dir("worker", 1, 42)) == "flow2stereo_worker_1_42"
