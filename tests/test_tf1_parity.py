"""Parity with the authors' original TF1 code (tf1_golden/), per parity_notes.md.

The bar per output is 3x the original's own run-to-run spread (numerical_spread.json,
pooled per model output over sizes, directions and kernel variants), floor 1e-5 px,
applied to the max, the 99.9th percentile and the median of |ours - golden|.
"""
import os

import numpy as np
import pytest

import flow2stereo_tf as f2s
from flow2stereo_tf.errors import CheckpointError

from numpy_reference import ddflow_forward_np

CASES = ["ddflow_128x256", "ddflow_100x200"]
KEYS = ["level_6", "level_5", "level_4", "level_3", "level_2", "refined", "full_res"]


def pooled_bar(spread, key):
    """3x the largest spread of `flow_*_{key}` over files and variants, floor 1e-5."""
    stats = {"max_abs": 0.0, "p999_abs": 0.0, "median_abs": 0.0}
    for variant in spread.values():
        for name, s in variant["files"].items():
            if name.startswith("ddflow_1") and name.endswith(f"_{key}.npy") and "/flow_" in name:
                for k in stats:
                    stats[k] = max(stats[k], s[k])
    return {k: max(3 * v, 1e-5) for k, v in stats.items()}


FLIPS = "the warp's border rule, where TF1's and our kernels round the flows differently"


def assert_within(gap, diff, bar):
    diff = np.abs(diff).ravel()
    got = {"max_abs": diff.max(), "p999_abs": np.percentile(diff, 99.9), "median_abs": np.median(diff)}
    for k in got:
        gap.check(f"flows vs TF1, {k} px", got[k], bar[k], FLIPS)


@pytest.fixture(scope="module")
def outputs(tf1_model, golden_dir):
    res = {}
    for case in CASES:
        i1 = np.load(os.path.join(golden_dir, case, "img1.npy"))[None]
        i2 = np.load(os.path.join(golden_dir, case, "img2.npy"))[None]
        res[case] = {"fw": tf1_model([i1, i2]), "bw": tf1_model([i2, i1])}
    return res


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("key", KEYS)
def test_flows_match_original(outputs, golden_dir, golden_spread, case, key, gap):
    bar = pooled_bar(golden_spread, key)
    for d in ("fw", "bw"):
        golden = np.load(os.path.join(golden_dir, case, f"flow_{d}_{key}.npy"))
        ours = outputs[case][d][key].numpy()
        assert ours.shape == golden.shape
        assert_within(gap, ours - golden, bar)


@pytest.mark.parametrize("level", [6, 4, 2])
def test_estimator_inputs_match_original(tf1_model, golden_dir, level, gap):
    """The concatenation [cost volume, normalised x1, flow] fed to conv1, read from the TF1 graph."""
    from flow2stereo_tf.ops import flow_resize, l2_normalize, warp
    case = "ddflow_128x256"
    i1 = np.load(os.path.join(golden_dir, case, "img1.npy"))[None]
    i2 = np.load(os.path.join(golden_dir, case, "img2.npy"))[None]
    f1, f2 = tf1_model.pyramid(i1), tf1_model.pyramid(i2)
    golden = np.load(os.path.join(golden_dir, case, "intermediate", f"estimator_level_{level}_input_fw.npy"))
    if level == 6:
        flow = np.zeros(golden.shape[:3] + (2,), np.float32)
    else:
        prev = np.load(os.path.join(golden_dir, case, f"flow_fw_level_{level + 1}.npy"))
        flow = flow_resize(prev, golden.shape[1:3]).numpy()
    x1n = l2_normalize(f1[level])
    cv = tf1_model.correlation([x1n, l2_normalize(warp(f2[level], flow))])
    ours = np.concatenate([cv.numpy(), x1n.numpy(), flow], -1)
    assert ours.shape == golden.shape
    # channel blocks: cost volume, features, flow; rounding near-zero warped features is amplified
    diff = np.abs(ours - golden)
    gap.check("estimator input vs TF1, median", np.median(diff), 1e-5, FLIPS)
    gap.check("estimator input vs TF1, 99th percentile", np.percentile(diff, 99), 1e-3, FLIPS)


def test_parity_at_another_size_against_numpy_reference(tf1_model, golden_dir):
    """Same golden weights, a size and seed the goldens do not have, vs an independent numpy forward."""
    import tensorflow as tf
    reader = tf.train.load_checkpoint(os.path.join(golden_dir, "ddflow_ckpt", "model"))
    weights = {k: reader.get_tensor(k).astype(np.float64)
               for k in reader.get_variable_to_shape_map() if k != "Variable"}
    rng = np.random.default_rng(7)
    h, w = 72, 104
    base = rng.random((h + 8, w + 8, 3))
    base = (base + np.roll(base, 1, 0) + np.roll(base, 1, 1)) / 3  # a little spatial correlation
    i1 = np.round(base[4:4 + h, 4:4 + w] * 255)[None] / 255
    i2 = np.round(base[3:3 + h, 6:6 + w] * 255)[None] / 255
    ref = ddflow_forward_np(weights, i1, i2)
    ours = tf1_model([i1.astype(np.float32), i2.astype(np.float32)])
    for key in ("level_6", "level_4", "level_3"):
        np.testing.assert_allclose(ours[key].numpy(), ref[key], atol=1e-3, err_msg=key)
    for key in ("level_2", "full_res"):
        diff = np.abs(ours[key].numpy() - ref[key])
        assert np.median(diff) < 1e-3 and np.percentile(diff, 99) < 5e-2, key


def _write_bundle(prefix, tensors):
    import tensorflow as tf
    names = sorted(tensors)
    tf.raw_ops.SaveV2(prefix=prefix, tensor_names=names, shape_and_slices=[""] * len(names),
                      tensors=[tf.constant(tensors[n]) for n in names])


def test_checkpoint_errors_name_the_variable(tmp_path, golden_dir):
    import tensorflow as tf
    reader = tf.train.load_checkpoint(os.path.join(golden_dir, "ddflow_ckpt", "model"))
    tensors = {k: reader.get_tensor(k) for k in reader.get_variable_to_shape_map()}
    missing = dict(tensors)
    del missing["estimator_level_3/conv4/biases"]
    _write_bundle(str(tmp_path / "missing"), missing)
    with pytest.raises(CheckpointError, match="estimator_level_3/conv4/biases"):
        f2s.load_tf1_checkpoint(str(tmp_path / "missing"))
    bad = dict(tensors)
    bad["context_network/dilated_conv3/weights"] = np.zeros((3, 3, 128, 127), np.float32)
    _write_bundle(str(tmp_path / "bad"), bad)
    with pytest.raises(CheckpointError, match="dilated_conv3/weights"):
        f2s.load_tf1_checkpoint(str(tmp_path / "bad"))
    with pytest.raises(CheckpointError, match="not found"):
        f2s.load_tf1_checkpoint(str(tmp_path / "nothing"))


def test_convert_tf1_cli_round_trip(tmp_path, golden_dir, tf1_model):
    from flow2stereo_tf.cli import main
    out = tmp_path / "converted"
    assert main(["convert-tf1", os.path.join(golden_dir, "ddflow_ckpt", "model"), str(out)]) == 0
    model = f2s.load_model(str(out))
    rng = np.random.default_rng(3)
    a, b = (rng.random((1, 40, 60, 3)).astype(np.float32) for _ in range(2))
    np.testing.assert_array_equal(model([a, b])["full_res"].numpy(), tf1_model([a, b])["full_res"].numpy())
    assert main(["convert-tf1", str(tmp_path / "nope"), str(tmp_path / "x")]) == 2


def _authors_layout(root, golden_dir, names=("census_occlusion", "census_no_occlusion")):
    """The goldens' TF1 checkpoint laid out as the authors' DDFlow repository lays out
    models/KITTI: each checkpoint two files named after it, several side by side, no
    ``checkpoint`` file."""
    import shutil
    folder = root / "DDFlow" / "models" / "KITTI"
    folder.mkdir(parents=True)
    for name in names:
        for part in ("index", "data-00000-of-00001"):
            shutil.copy(os.path.join(golden_dir, "ddflow_ckpt", f"model.{part}"), folder / f"{name}.{part}")
    return folder


def _readme_convert_prefix():
    """The PREFIX of the README's ``flow2stereo convert-tf1 PREFIX OUT`` line."""
    readme = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")
    with open(readme, encoding="utf-8") as f:
        lines = [line.split() for line in f if line.startswith("flow2stereo convert-tf1 ")]
    assert len(lines) == 1, lines
    return lines[0][2]


def _same_weights(a, b):
    return all(np.array_equal(x, y) for x, y in zip(a.get_weights(), b.get_weights()))


def test_convert_tf1_takes_the_readme_prefix_of_the_authors_layout(tmp_path, golden_dir, tf1_model, capsys):
    from flow2stereo_tf.cli import main
    _authors_layout(tmp_path, golden_dir)
    prefix = str(tmp_path / _readme_convert_prefix())
    assert prefix.endswith(os.path.join("models", "KITTI", "census_occlusion"))
    assert main(["convert-tf1", prefix, str(tmp_path / "converted")]) == 0
    assert _same_weights(f2s.load_model(str(tmp_path / "converted")), tf1_model)


def test_a_tf1_bundle_file_or_a_folder_of_one_checkpoint_means_its_prefix(tmp_path, golden_dir, tf1_model):
    folder = _authors_layout(tmp_path, golden_dir)
    for given in ("census_occlusion.index", "census_occlusion.data-00000-of-00001"):
        assert _same_weights(f2s.load_tf1_checkpoint(str(folder / given)), tf1_model), given
    single = _authors_layout(tmp_path / "single", golden_dir, names=("census_occlusion",))
    assert _same_weights(f2s.load_tf1_checkpoint(str(single)), tf1_model)


def test_a_wrong_tf1_prefix_says_which_prefix_to_give(tmp_path, golden_dir, capsys):
    from flow2stereo_tf.cli import main
    folder = _authors_layout(tmp_path, golden_dir)
    # a folder of several checkpoints: ambiguous, each named
    assert main(["convert-tf1", str(folder), str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "census_occlusion" in err and "census_no_occlusion" in err, err
    # the old README path, one folder too deep: the prefix it meant
    assert main(["convert-tf1", str(folder / "census_occlusion" / "model"), str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"did you mean {folder / 'census_occlusion'}?" in err, err
    assert not os.path.exists(tmp_path / "a") and not os.path.exists(tmp_path / "b")


def test_the_readme_status_claims_parity_with_the_random_weight_goldens_only(golden_dir):
    """What the parity tests rest on (the goldens' own manifest: the original code at seeded
    random weights) is what README's status line says, and it claims no trained checkpoint."""
    with open(os.path.join(golden_dir, "MANIFEST.md"), encoding="utf-8") as f:
        assert "random-init checkpoint" in " ".join(f.read().split())
    readme = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "README.md")
    with open(readme, encoding="utf-8") as f:
        status = " ".join(f.read().split("**Status.**", 1)[1].split("\n\n", 1)[0].split())
    assert "seeded random weights" in status, status
    assert "No trained checkpoint of the authors has been loaded or scored" in status, status
    assert "original outputs and checkpoints" not in status, status
