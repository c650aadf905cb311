"""Augmentation and tf.data pipelines, against TF1 goldens, exact correspondences and numpy."""
import itertools
import os

import cv2
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.data import augment, datasets, kitti, pipeline
from flow2stereo_tf.errors import DataError

GOLDEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "tf1_golden")
GOLDEN = os.environ.get("FLOW2STEREO_GOLDEN_DIR") or GOLDEN


# ----------------------------------------------------------------------------- elementary ops
def test_flow_flips_match_tf1_goldens():
    flow = np.load(f"{GOLDEN}/resize_cases/flip_in.npy")
    np.testing.assert_array_equal(augment.flow_horizontal_flip(tf.constant(flow)).numpy(),
                                  np.load(f"{GOLDEN}/resize_cases/flip_horizontal_out.npy"))
    np.testing.assert_array_equal(augment.flow_vertical_flip(tf.constant(flow)).numpy(),
                                  np.load(f"{GOLDEN}/resize_cases/flip_vertical_out.npy"))


def test_swapped_keys():
    assert augment.swapped_key("image_1") == "image_2"
    assert augment.swapped_key("image_4") == "image_3"
    assert augment.swapped_key("flow_1_3") == "flow_2_4"
    assert augment.swapped_key("conf_fw_4_2") == "conf_fw_3_1"
    with pytest.raises(ValueError):
        augment.swapped_key("disp")
    with pytest.raises(ValueError, match="closed"):
        augment.swap_stereo_views({"flows": {"flow_1_2": tf.zeros([2, 2, 2])}})


def test_channel_permutations_are_the_six():
    img = tf.constant([[[10, 20, 30]]], tf.uint8)
    got = {tuple(augment.channel_permute(img, k).numpy()[0, 0]) for k in range(6)}
    assert got == set(itertools.permutations((10, 20, 30)))
    assert tuple(augment.channel_permute(img, 0).numpy()[0, 0]) == (10, 20, 30)


# ----------------------------------------------------------------------------- exact 4-view world
H, W = 14, 20


def _maps():
    """Separable, strictly increasing integer maps: view k shows T[Y_k(y), X_k(x)].

    Y_1 = Y_2 and X_2 >= X_1 (so I1 -> I2 is horizontal with u <= 0: a rectified stereo
    pair with d >= 0 varying along x); the same for I3/I4; t -> t+1 moves along both axes.
    """
    x, y = np.arange(W), np.arange(H)
    xs = [x + x // 5, x + 3 + x // 4, x - 2 + x // 7, x + 1 + x // 3]
    ys = [y + y // 6, y + y // 6, y - 1 + y // 3, y - 1 + y // 3]
    return xs, ys


def exact_world(seed=0):
    xs, ys = _maps()
    rng = np.random.default_rng(seed)
    texture = rng.integers(0, 256, (40, 48, 3), dtype=np.uint8)
    off = 5  # maps go slightly negative
    images = {f"image_{k + 1}": texture[np.ix_(ys[k] + off, xs[k] + off)] for k in range(4)}
    flows, masks = {}, {}
    for i, j in itertools.permutations(range(4), 2):
        inv_x = {v: n for n, v in enumerate(xs[j])}
        inv_y = {v: n for n, v in enumerate(ys[j])}
        tx = np.array([inv_x.get(v, -1) for v in xs[i]])
        ty = np.array([inv_y.get(v, -1) for v in ys[i]])
        u = np.where(tx >= 0, tx - np.arange(W), 0)
        v = np.where(ty >= 0, ty - np.arange(H), 0)
        flows[f"flow_{i + 1}_{j + 1}"] = np.stack(np.broadcast_arrays(u[None, :], v[:, None]), -1).astype(np.float32)
        masks[f"valid_{i + 1}_{j + 1}"] = (ty[:, None] >= 0) & (tx[None, :] >= 0)
    return images, flows, masks


def check_correspondences(images, flows, masks, min_pixels=20):
    """Every valid flow maps image i onto image j exactly; returns the number of checked pixels."""
    checked = 0
    for key, flow in flows.items():
        i, j = key.split("_")[1:]
        src, dst = images[f"image_{i}"], images[f"image_{j}"]
        h, w = flow.shape[:2]
        yy, xx = np.mgrid[:h, :w]
        tx, ty = xx + flow[..., 0].astype(int), yy + flow[..., 1].astype(int)
        ok = masks[f"valid_{i}_{j}"] & (tx >= 0) & (tx < w) & (ty >= 0) & (ty < h)
        np.testing.assert_array_equal(dst[ty[ok], tx[ok]], src[ok], err_msg=key)
        assert ok.sum() >= min_pixels, key
        checked += ok.sum()
    return checked


def _params(oy, ox, ch, cw, fh, fv):
    return {"offset_y": tf.constant(oy), "offset_x": tf.constant(ox), "crop_height": ch, "crop_width": cw,
            "flip_horizontal": tf.constant(fh), "flip_vertical": tf.constant(fv),
            "channel_permutation": tf.constant(0)}


def test_world_is_exact_before_augmentation():
    images, flows, masks = exact_world()
    check_correspondences(images, flows, masks)
    assert np.all(flows["flow_1_2"][..., 1] == 0) and np.all(flows["flow_1_2"][..., 0] <= 0)


@pytest.mark.parametrize("fh,fv", [(False, False), (True, False), (False, True), (True, True)])
@pytest.mark.parametrize("oy,ox", [(0, 0), (3, 5)])
def test_geometric_augment_keeps_exact_correspondences(fh, fv, oy, ox):
    images, flows, masks = exact_world()
    ch, cw = 10, 14
    example = {"images": {k: tf.constant(v) for k, v in images.items()},
               "flows": {k: tf.constant(v) for k, v in flows.items()},
               "masks": {k: tf.constant(v) for k, v in masks.items()}}
    out = augment.geometric_augment(example, _params(oy, ox, ch, cw, fh, fv))
    out = {g: {k: v.numpy() for k, v in items.items()} for g, items in out.items()}
    check_correspondences(out["images"], out["flows"], out["masks"])
    # I1/I2 stay left/right: horizontal, d >= 0, d > 0 somewhere
    for a, b in (("1", "2"), ("3", "4")):
        f, m = out["flows"][f"flow_{a}_{b}"], out["masks"][f"valid_{a}_{b}"]
        assert np.all(f[..., 1][m] == 0) and np.all(f[..., 0][m] <= 0) and np.any(f[..., 0][m] < 0)
    # independent numpy reference for the images: crop, then mirror + swap, then up-down
    for k in range(1, 5):
        src = k if not fh else {1: 2, 2: 1, 3: 4, 4: 3}[k]
        ref = images[f"image_{src}"][oy:oy + ch, ox:ox + cw]
        ref = ref[:, ::-1] if fh else ref
        ref = ref[::-1] if fv else ref
        np.testing.assert_array_equal(out["images"][f"image_{k}"], ref)


def test_random_params_keep_exact_correspondences():
    images, flows, masks = exact_world(seed=1)
    example = {"images": images, "flows": flows, "masks": masks}
    seen = set()
    for s in range(12):
        p = augment.draw_augment_params(tf.constant([7, s], tf.int64), H, W, 9, 13, 0.5, 0.5, True)
        seen.add((bool(p["flip_horizontal"]), bool(p["flip_vertical"])))
        out = augment.augment_example(example, p)
        out = {g: {k: np.asarray(v) for k, v in items.items()} for g, items in out.items()}
        # the channel permutation is shared, so correspondences stay exact
        check_correspondences(out["images"], out["flows"], out["masks"], min_pixels=10)
    assert len(seen) == 4


# ----------------------------------------------------------------------------- training pipeline
SH, SW = 20, 28  # source image size
CH, CW = 17, 24  # crop size: offsets y in 0..3, x in 0..4


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    # one scene tells neither benchmark by content: the KITTI 2015 folder name says which
    root = tmp_path_factory.mktemp("mv") / "data_scene_flow_multiview"
    rng = np.random.default_rng(5)
    sources = {}
    for cam in ("image_2", "image_3"):
        os.makedirs(root / "training" / cam)
        for t in range(21):
            rgb = rng.integers(0, 256, (SH, SW, 3), dtype=np.uint8)
            cv2.imwrite(str(root / "training" / cam / f"000000_{t:02d}.png"), rgb[..., ::-1])
            sources[str(root / "training" / cam / f"000000_{t:02d}.png")] = rgb
    return str(root), sources


def _cfg(**kw):
    values = {"data.crop_height": CH, "data.crop_width": CW, "data.flip_horizontal": 0.0,
              "data.flip_vertical": 0.0, "data.channel_permutation": False}
    values.update({f"data.{k}": v for k, v in kw.items()})
    return Config().override(values)


def _batches(samples, cfg, seed, n, batch_size=3):
    ds = pipeline.train_dataset(samples, cfg, seed=seed, batch_size=batch_size)
    out = []
    for b in ds.take(n):
        out.append({k: np.rint(v.numpy() * 255).astype(np.uint8) for k, v in b.items()})
    return out


def _locate(img, sources, paths_by_frame):
    """Find (sample frame, oy, ox) whose crop of I1 equals img (exhaustive, numpy)."""
    hits = []
    for frame, path in paths_by_frame.items():
        src = sources[path]
        for oy in range(SH - CH + 1):
            for ox in range(SW - CW + 1):
                if np.array_equal(src[oy:oy + CH, ox:ox + CW], img):
                    hits.append((frame, oy, ox))
    assert len(hits) == 1, hits
    return hits[0]


def test_train_dataset_crops_epochs_and_range(tree):
    root, sources = tree
    samples = kitti.find_multiview_samples(root, "training")
    assert len(samples) == 15
    by_frame = {s.frame: s for s in samples}
    batches = _batches(samples, _cfg(), seed=1, n=20)  # 60 elements = 4 epochs
    b0 = pipeline.train_dataset(samples, _cfg(), seed=1, batch_size=3).element_spec
    assert b0["image_1"].shape.as_list() == [3, CH, CW, 3] and b0["image_1"].dtype == tf.float32
    found = []
    for b in batches:
        for n in range(3):
            frame, oy, ox = _locate(b["image_1"][n], sources, {f: s.paths[0] for f, s in by_frame.items()})
            paths = by_frame[frame].paths
            for k in range(1, 4):  # the one crop is shared by the 4 images
                np.testing.assert_array_equal(b[f"image_{k + 1}"][n], sources[paths[k]][oy:oy + CH, ox:ox + CW])
            found.append((frame, oy, ox))
    for e in range(4):  # every epoch visits every sample once, in a fresh order
        assert sorted(f for f, _, _ in found[15 * e:15 * (e + 1)]) == sorted(by_frame)
    assert [f for f, _, _ in found[:15]] != [f for f, _, _ in found[15:30]]
    assert {oy for _, oy, _ in found} == set(range(SH - CH + 1))  # inclusive range
    assert {ox for _, _, ox in found} == set(range(SW - CW + 1))


def test_train_dataset_flip_swap_and_channels(tree):
    root, sources = tree
    samples = kitti.find_multiview_samples(root, "training")
    by_frame = {s.frame: s for s in samples}
    b = _batches(samples, _cfg(flip_horizontal=1.0), seed=2, n=2)
    for batch in b:
        for n in range(3):
            # output I1 = mirrored crop of the source RIGHT image (I2), and so on
            mirrored = batch["image_2"][n][:, ::-1]
            frame, oy, ox = _locate(mirrored, sources, {f: s.paths[0] for f, s in by_frame.items()})
            p = by_frame[frame].paths
            for k, src in ((1, 1), (3, 3), (4, 2)):
                np.testing.assert_array_equal(batch[f"image_{k}"][n][:, ::-1], sources[p[src]][oy:oy + CH, ox:ox + CW])
    perms = set()
    for batch in _batches(samples, _cfg(channel_permutation=True), seed=3, n=8):
        for n in range(3):
            img = batch["image_1"][n]
            for perm in itertools.permutations(range(3)):
                try:
                    frame, oy, ox = _locate(img[..., np.argsort(perm)], sources,
                                            {f: s.paths[0] for f, s in by_frame.items()})
                except AssertionError:
                    continue
                p = by_frame[frame].paths
                for k in range(1, 4):  # the same permutation for all 4 images
                    ref = sources[p[k]][oy:oy + CH, ox:ox + CW][..., list(perm)]
                    np.testing.assert_array_equal(batch[f"image_{k + 1}"][n], ref)
                perms.add(perm)
                break
            else:
                raise AssertionError("output is no channel permutation of a source crop")
    assert len(perms) == 6


def test_train_dataset_deterministic(tree):
    root, _ = tree
    samples = kitti.find_multiview_samples(root, "training")
    cfg = _cfg(flip_horizontal=0.5, flip_vertical=0.5, channel_permutation=True)
    a = _batches(samples, cfg, seed=11, n=4)
    tf.random.set_seed(999)  # global seeds must not matter
    b = _batches(samples, cfg.override({"data.parallel_calls": 1}), seed=11, n=4)
    c = _batches(samples, cfg, seed=12, n=4)
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    assert any(not np.array_equal(x[k], y[k]) for x, y in zip(a, c) for k in x)


def test_train_dataset_errors(tmp_path, tree):
    root, _ = tree
    samples = kitti.find_multiview_samples(root, "training")
    with pytest.raises(DataError, match=r"smaller than the 64x17 crop.*000000_00.png"):
        pipeline.train_dataset(samples, _cfg(crop_width=64), seed=0)
    p16 = tmp_path / "x.png"
    cv2.imwrite(str(p16), np.zeros((SH, SW, 3), np.uint16))
    bad = [kitti.FourViewSample("x", "x", 0, (samples[0].paths[0], str(p16)) + samples[0].paths[2:])]
    with pytest.raises(DataError, match="8-bit.*x.png"):
        pipeline.train_dataset(bad, _cfg(), seed=0)
    with pytest.raises(DataError, match="no training samples"):
        pipeline.train_dataset([], _cfg(), seed=0)


# ----------------------------------------------------------------------------- decoding / eval
def test_eval_dataset_yields_full_size_examples(tmp_path):
    split = tmp_path / "data_scene_flow" / "training"
    h, w = 5, 9
    rgb = np.arange(h * w * 3, dtype=np.uint8).reshape(h, w, 3)
    for sub in ("image_2", "image_3", "flow_occ", "flow_noc", "disp_occ_0", "disp_noc_0",
                "disp_occ_1", "disp_noc_1", "obj_map"):
        os.makedirs(split / sub)
    for s in ("000000", "000001"):
        for cam in ("image_2", "image_3"):
            for t in (10, 11):
                cv2.imwrite(str(split / cam / f"{s}_{t}.png"), rgb[..., ::-1])
        for sub in ("flow_occ", "flow_noc"):
            cv2.imwrite(str(split / sub / f"{s}_10.png"), np.full((h, w, 3), 32768 + 64, np.uint16))
        for sub in ("disp_occ_0", "disp_noc_0", "disp_occ_1", "disp_noc_1"):
            cv2.imwrite(str(split / sub / f"{s}_10.png"), np.full((h, w), 768, np.uint16))
        cv2.imwrite(str(split / "obj_map" / f"{s}_10.png"), np.zeros((h, w), np.uint8))
    examples = list(pipeline.eval_dataset(datasets.eval_samples(str(tmp_path), "synthetic")))
    assert [e["name"] for e in examples] == ["000000", "000001"]
    e = examples[0]
    np.testing.assert_array_equal(e["image_1"], rgb)
    assert e["flow_gt"].shape == (h, w, 2) and np.all(e["flow_gt"] == 1.0)
    assert np.all(e["disp_gt"] == 3.0) and not e["fg_mask"].any()
