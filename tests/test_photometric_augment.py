"""FlowNet-style photometric augmentation ([data] photometric_augment), against numpy.

Rule under test: brightness / contrast / colour / gamma are one draw per sample, shared by
the 4 views; the Gaussian noise is drawn per view; values stay in [0, 1]; off = identity.
"""
import os

import cv2
import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.config import Config
from flow2stereo_tf.data import augment, kitti, pipeline

KEYS = ("image_1", "image_2", "image_3", "image_4")
SEED = tf.constant([7, 11], tf.int64)


def _numpy_jitter(x, p):
    """The documented transform in numpy (without the noise)."""
    y = (x.astype(np.float64) - 0.5) * p["contrast"] + 0.5
    y = np.clip(y * p["colour"] + p["brightness"], 0.0, 1.0)
    return y ** p["gamma"]


def _params(**kw):
    return {k: v.numpy() for k, v in augment.draw_photometric_params(SEED, **kw).items()}


def _views(rng, same=False, shape=(16, 24, 3)):
    first = rng.random(shape).astype(np.float32)
    return {k: first if same else rng.random(shape).astype(np.float32) for k in KEYS}


def test_shared_transform_matches_numpy_in_every_view(rng):
    views = _views(rng)
    params = augment.draw_photometric_params(SEED, noise_std_max=0.0)
    out = augment.photometric_jitter({k: tf.constant(v) for k, v in views.items()}, params)
    p = {k: v.numpy() for k, v in params.items()}
    assert p["noise_std"] == 0.0
    for k in KEYS:  # one set of parameters, applied to each view
        np.testing.assert_allclose(out[k].numpy(), _numpy_jitter(views[k], p), atol=2e-6)
    # identical views stay identical: the transform is shared
    same = _views(rng, same=True)
    out = augment.photometric_jitter({k: tf.constant(v) for k, v in same.items()}, params)
    for k in KEYS[1:]:
        np.testing.assert_array_equal(out[k].numpy(), out["image_1"].numpy())


def test_parameters_are_drawn_in_their_ranges_and_vary_with_the_seed():
    draws = [augment.draw_photometric_params(tf.constant([s, 3], tf.int64)) for s in range(200)]
    get = lambda k: np.stack([d[k].numpy() for d in draws])
    assert 0.2 <= get("contrast").min() and get("contrast").max() <= 1.4
    assert 0.5 <= get("colour").min() and get("colour").max() <= 2.0
    assert 0.7 <= get("gamma").min() and get("gamma").max() <= 1.5
    assert 0.0 <= get("noise_std").min() and get("noise_std").max() <= 0.04
    assert abs(get("brightness").std() - 0.2) < 0.04 and abs(get("brightness").mean()) < 0.05
    assert get("colour").shape == (200, 3) and np.std(get("colour"), axis=0).min() > 0.2
    # the same seed gives the same draw (stateless)
    again = augment.draw_photometric_params(tf.constant([5, 3], tf.int64))
    for k, v in again.items():
        np.testing.assert_array_equal(v.numpy(), draws[5][k].numpy())


def test_noise_is_independent_per_view(rng):
    views = _views(rng, same=True, shape=(64, 64, 3))
    neutral = dict(brightness_std=0.0, contrast_range=(1.0, 1.0), colour_range=(1.0, 1.0),
                   gamma_range=(1.0, 1.0))
    # mid-grey images so that clipping does not touch the noise
    views = {k: np.full_like(v, 0.5) for k, v in views.items()}
    params = augment.draw_photometric_params(SEED, noise_std_max=0.04, **neutral)
    std = float(params["noise_std"])
    assert std > 0.005
    out = augment.photometric_jitter({k: tf.constant(v) for k, v in views.items()}, params)
    noise = {k: out[k].numpy().ravel() - 0.5 for k in KEYS}
    for k in KEYS:
        assert abs(noise[k].std() - std) < 0.1 * std and abs(noise[k].mean()) < 0.1 * std
    for i, a in enumerate(KEYS):
        for b in KEYS[i + 1:]:
            assert not np.allclose(noise[a], noise[b])
            assert abs(np.corrcoef(noise[a], noise[b])[0, 1]) < 0.05


def test_values_are_clipped_to_0_1(rng):
    views = _views(rng, shape=(32, 32, 3))
    # strong brightness / colour and noise push values far outside [0, 1] before clipping
    for s in range(10):
        params = augment.draw_photometric_params(tf.constant([s, 1], tf.int64), brightness_std=1.0,
                                                 colour_range=(0.5, 3.0), noise_std_max=0.5)
        out = augment.photometric_jitter({k: tf.constant(v) for k, v in views.items()}, params)
        for k in KEYS:
            v = out[k].numpy()
            assert v.min() >= 0.0 and v.max() <= 1.0 and np.isfinite(v).all()


def test_neutral_parameters_are_the_identity(rng):
    views = _views(rng)
    params = augment.draw_photometric_params(
        SEED, brightness_std=0.0, contrast_range=(1.0, 1.0), colour_range=(1.0, 1.0),
        gamma_range=(1.0, 1.0), noise_std_max=0.0)
    out = augment.photometric_jitter({k: tf.constant(v) for k, v in views.items()}, params)
    for k in KEYS:
        np.testing.assert_allclose(out[k].numpy(), views[k], atol=1e-6)


def test_bad_ranges_are_rejected():
    with pytest.raises(ValueError):
        augment.draw_photometric_params(SEED, gamma_range=(1.5, 0.7))
    with pytest.raises(ValueError):
        augment.draw_photometric_params(SEED, contrast_range=(0.0, 1.0))
    with pytest.raises(ValueError):
        augment.draw_photometric_params(SEED, noise_std_max=-1.0)


# ----------------------------------------------------------------- the stage-1 pipeline
SH, SW, CH, CW = 20, 28, 16, 24


@pytest.fixture(scope="module")
def samples(tmp_path_factory):
    # one scene tells neither benchmark by content: the KITTI 2015 folder name says which
    root = tmp_path_factory.mktemp("mv") / "data_scene_flow_multiview"
    rng = np.random.default_rng(3)
    for cam in ("image_2", "image_3"):
        os.makedirs(root / "training" / cam)
        for t in range(21):
            rgb = rng.integers(0, 256, (SH, SW, 3), dtype=np.uint8)
            cv2.imwrite(str(root / "training" / cam / f"000000_{t:02d}.png"), rgb[..., ::-1])
    return kitti.find_multiview_samples(str(root), "training")


def _batches(samples, n=4, seed=2, **data):
    values = {"data.crop_height": CH, "data.crop_width": CW}
    values.update({f"data.{k}": v for k, v in data.items()})
    ds = pipeline.train_dataset(samples, Config().override(values), seed=seed, batch_size=2)
    return [{k: v.numpy() for k, v in b.items()} for b in ds.take(n)]


def test_pipeline_off_by_default_and_neutral_on_equals_off(samples, draw, gap):
    assert Config().data.photometric_augment is False
    off = _batches(samples, seed=2 + draw)
    neutral = _batches(samples, seed=2 + draw, photometric_augment=True, brightness_std=0.0, contrast_min=1.0,
                       contrast_max=1.0, colour_min=1.0, colour_max=1.0, gamma_min=1.0,
                       gamma_max=1.0, noise_std_max=0.0)
    for a, b in zip(off, neutral):  # same crops, flips and permutations; identity jitter
        for k in KEYS:
            gap.check("images, max |neutral jitter - off|", np.abs(a[k] - b[k]).max(), 1e-6,
                      "none (the same crops, flips and permutations)")


def test_pipeline_on_changes_the_images_and_stays_in_range(samples):
    off = _batches(samples)
    on = _batches(samples, photometric_augment=True)
    assert any(not np.allclose(a[k], b[k]) for a, b in zip(off, on) for k in KEYS)
    for b in on:
        for k in KEYS:
            assert b[k].dtype == np.float32 and b[k].min() >= 0.0 and b[k].max() <= 1.0
