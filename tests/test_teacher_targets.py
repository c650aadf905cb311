"""Teacher targets: format round trip, equality with the teacher's own outputs, resumability, CLI."""
import os

import numpy as np
import pytest
import tensorflow as tf

from flow2stereo_tf.errors import ConfigError
from flow2stereo_tf.training.stage2 import targets as teacher_targets
from flow2stereo_tf.views import PAIRS

SIZE = (64, 96)


def fb_confidence_np(fw, bw, a1=0.01, a2=0.5):
    """Independent fb check (spec: occluded iff |w_f + w_b(p + w_f)|^2 > a1 (|w_f|^2 + |w_b'|^2) + a2).

    Uses scipy bilinear sampling (edge clamp) instead of tf_warp's quirks, so a few
    border pixels may differ; callers compare the agreement rate.
    """
    from scipy.ndimage import map_coordinates
    h, w = fw.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    coords = [ys + fw[..., 1], xs + fw[..., 0]]
    bw_w = np.stack([map_coordinates(bw[..., c], coords, order=1, mode="nearest") for c in range(2)], -1)
    lhs = ((fw + bw_w) ** 2).sum(-1)
    rhs = a1 * ((fw ** 2).sum(-1) + (bw_w ** 2).sum(-1)) + a2
    return (lhs <= rhs).astype(np.float32)


FLIPS = "fb-check masks may flip (float32 vs float64, batched vs plain): a share of pixels"

@pytest.fixture(scope="module")
def setup(tmp_path_factory, draw):
    from flow2stereo_tf.data.kitti import find_multiview_samples
    from flow2stereo_tf.data.synthetic import render_world
    from flow2stereo_tf.networks.model_io import build_model

    root = tmp_path_factory.mktemp("world")
    render_world(str(root), scenes=1, size=SIZE, seed=5 + draw, correspondences="none")
    samples = list(find_multiview_samples(str(root), "training"))[:3]
    tf.keras.utils.set_random_seed(draw)
    model = build_model()
    out = tmp_path_factory.mktemp("targets")
    result = teacher_targets.generate_targets(model, samples, str(out), progress=False)
    return {"root": root, "samples": samples, "model": model, "out": out, "result": result}


def kitti_codes_np(flow):
    """Reference KITTI flow PNG codes (u, v) of a float flow, written from the KITTI devkit's
    rule (code = x * 64 + 2^15, rounded to the nearest, 16 bits), not from data.io."""
    flow = np.where(np.isfinite(flow), flow, 0.0)
    return np.clip(np.floor(flow * 64.0 + 32768.0 + 0.5), 0, 65535).astype(np.int64)


def test_targets_are_kitti_flow_pngs_in_a_zip_read_back_within_1_128_px(tmp_path):
    import zipfile

    import png  # pypng: an independent 16-bit PNG decoder
    rng = np.random.default_rng(0)
    h, w = 6, 9
    flows = {p: rng.uniform(-500, 500, (h, w, 2)) for p in PAIRS}
    masks = {p: rng.uniform(size=(h, w, 1)) for p in PAIRS}
    bad = [(0, 0, 600.0), (0, 1, -512.5), (0, 2, np.nan)]  # outside [-512, 511.984] or not finite
    for f in flows.values():
        for y, x, value in bad:
            f[y, x, 1] = value
    path = str(tmp_path / "s.zip")
    assert teacher_targets.write_targets_file(path, flows, masks, {"sample": "s"}) == 12 * len(bad)
    good = np.ones((h, w), bool)
    good[0, :3] = False
    with zipfile.ZipFile(path) as z:
        assert sorted(z.namelist()) == sorted(["meta.json"] + [f"flow_{i}_{j}.png" for i, j in PAIRS])
        for p in PAIRS:
            width, height, rows, info = png.Reader(bytes=z.read(f"flow_{p[0]}_{p[1]}.png")).read()
            rgb = np.array(list(rows), np.int64).reshape(height, width, 3)
            assert info["bitdepth"] == 16 and (height, width) == (h, w)
            codes = kitti_codes_np(flows[p])
            np.testing.assert_array_equal(rgb[..., :2][good], codes[good])
            np.testing.assert_array_equal(rgb[..., 2], (masks[p][..., 0] > 0.5) & good)
            assert list(rgb[0, :2, 1]) == [65535, 0]  # clipped, never wrapped around
    read_flows, read_masks = teacher_targets.read_targets(path)
    for p in PAIRS:
        assert np.abs(read_flows[p] - flows[p])[good].max() <= 1 / 128 + 1e-6
        np.testing.assert_array_equal(read_masks[p][..., 0], (masks[p][..., 0] > 0.5) & good)
    meta = teacher_targets.read_meta(path)
    assert (meta["height"], meta["width"], meta["clipped"], meta["sample"]) == (h, w, 12 * len(bad), "s")


def test_written_targets_equal_the_teachers_outputs(setup, gap):
    from flow2stereo_tf.data.io import read_image

    assert setup["result"] == {"written": 3, "skipped": 0, "total": 3, "clipped": 0}
    sample = setup["samples"][1]
    path = teacher_targets.targets_path(str(setup["out"]), sample.name)
    flows, masks = teacher_targets.read_targets(path)
    meta = teacher_targets.read_meta(path)
    assert meta["sample"] == sample.name and (meta["height"], meta["width"]) == SIZE
    views = [tf.constant(read_image(p)[None].astype(np.float32) / 255.0) for p in sample.paths]
    # Reference: one plain two-image model call per pair on the FULL images (not the
    # batched 12-pair path the generator uses) and a numpy fb check.
    ref = {(i, j): setup["model"]([views[i - 1], views[j - 1]])["full_res"][0].numpy() for i, j in PAIRS}
    for p in PAIRS:
        assert flows[p].shape == SIZE + (2,) and masks[p].shape == SIZE + (1,)
        gap.quantised("flows, max |written - plain model call|", flows[p], ref[p], 1 / 64, 1e-4, FLIPS)
        conf = fb_confidence_np(ref[p].astype(np.float64), ref[(p[1], p[0])].astype(np.float64))
        assert set(np.unique(masks[p])) <= {0.0, 1.0}
        gap.check("masks, share of pixels unlike a numpy fb check", (masks[p][..., 0] != conf).mean(), 0.03,
                  FLIPS)


def test_second_run_skips_done_samples_and_redoes_broken_ones(setup, tmp_path):
    out = str(setup["out"])
    paths = [teacher_targets.targets_path(out, s.name) for s in setup["samples"]]
    mtimes = [os.stat(p).st_mtime_ns for p in paths]
    r = teacher_targets.generate_targets(setup["model"], setup["samples"], out, progress=False)
    assert r == {"written": 0, "skipped": 3, "total": 3, "clipped": 0}
    assert [os.stat(p).st_mtime_ns for p in paths] == mtimes
    # A crash mid-write leaves at most a temp file (ignored) - simulate one, plus a
    # truncated final file from some other tool and a missing sample.
    with open(paths[0] + ".tmp-999", "wb") as f:
        f.write(b"PK\x03\x04 half a zip")
    with open(paths[1], "rb") as f:
        data = f.read()
    with open(paths[1], "wb") as f:
        f.write(data[: len(data) // 2])
    os.remove(paths[2])
    assert not teacher_targets.is_complete(paths[1]) and teacher_targets.is_complete(paths[0])
    r = teacher_targets.generate_targets(setup["model"], setup["samples"], out, progress=False)
    assert r == {"written": 2, "skipped": 1, "total": 3, "clipped": 0}
    assert all(teacher_targets.is_complete(p) for p in paths)
    assert os.stat(paths[0]).st_mtime_ns == mtimes[0]


def test_targets_of_the_older_npz_format_are_refused_until_overwritten(setup, tmp_path):
    from flow2stereo_tf.errors import DataError
    out = str(tmp_path / "older")
    os.makedirs(out)
    for s in setup["samples"]:  # what the format before the PNGs wrote: int16 arrays in an .npz
        arrays = {f"flow_{i}_{j}": np.zeros(SIZE + (2,), np.int16) for i, j in PAIRS}
        arrays.update({f"conf_{i}_{j}": np.ones(SIZE, np.uint8) for i, j in PAIRS})
        np.savez_compressed(os.path.join(out, s.name + ".npz"), meta=np.array(
            '{"format": "flow2stereo-teacher-proxies-1"}'), **arrays)
    for refused in (lambda: teacher_targets.check_targets(setup["samples"], out),
                    lambda: teacher_targets.generate_targets(setup["model"], setup["samples"], out,
                                                             progress=False)):
        with pytest.raises(DataError, match=r"older \.npz format.*generate-targets with --overwrite") as info:
            refused()
        assert "\n" not in str(info.value)
    r = teacher_targets.generate_targets(setup["model"], setup["samples"], out, progress=False,
                                         overwrite=True)
    assert r["written"] == 3 and sorted(os.listdir(out)) == sorted(s.name + ".zip" for s in setup["samples"])
    teacher_targets.check_targets(setup["samples"], out)


def test_check_targets_names_missing_samples(setup, tmp_path):
    from flow2stereo_tf.errors import DataError
    teacher_targets.check_targets(setup["samples"], str(setup["out"]))
    with pytest.raises(DataError, match="generate-targets"):
        teacher_targets.check_targets(setup["samples"], str(tmp_path))
    with pytest.raises(DataError, match="targets_dir is empty"):
        teacher_targets.check_targets(setup["samples"], "")


def test_a_targets_file_of_another_dataset_is_refused(tmp_path):
    """The file of a kitti2012 sample that holds a kitti2015 sample's targets (what two bare trees
    labelled alike used to leave behind) is refused, by training's check and by a rerun."""
    from flow2stereo_tf.data.kitti import FourViewSample
    from flow2stereo_tf.errors import DataError
    sample = FourViewSample("kitti2012_training_000000_00", "000000", 0, ("x",) * 4, "kitti2012")
    flows = {p: np.zeros((2, 3, 2)) for p in PAIRS}
    masks = {p: np.ones((2, 3, 1)) for p in PAIRS}
    path = teacher_targets.targets_path(str(tmp_path), sample.name)
    teacher_targets.write_targets_file(path, flows, masks, {"sample": sample.name, "dataset": "kitti2015"})
    with pytest.raises(DataError, match=r"targets of a kitti2015 sample, not of kitti2012 sample "
                                        r"kitti2012_training_000000_00.*--overwrite"):
        teacher_targets.check_targets([sample], str(tmp_path))
    with pytest.raises(DataError, match="targets of a kitti2015 sample"):
        teacher_targets.generate_targets(None, [sample], str(tmp_path), progress=False)


def test_tf_reader_matches_numpy_reader(setup):
    path = teacher_targets.targets_path(str(setup["out"]), setup["samples"][0].name)
    f_tf, m_tf = teacher_targets.tf_read_targets(tf.constant(path))
    flows, masks = teacher_targets.read_targets(path)
    np.testing.assert_array_equal(f_tf.numpy()[PAIRS.index((3, 2))], flows[(3, 2)])
    np.testing.assert_array_equal(m_tf.numpy()[PAIRS.index((4, 1))], masks[(4, 1)])


def test_cli_generate_targets(setup, tmp_path):
    from flow2stereo_tf.cli import main
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.networks.model_io import save_model

    teacher = str(tmp_path / "teacher")
    save_model(setup["model"], None, teacher)
    cfg = tmp_path / "c.ini"
    Config().override({"data.root": str(setup["root"]), "data.splits": "training"}).to_ini(str(cfg))
    out = tmp_path / "px"
    assert main(["generate-targets", "--checkpoint", teacher, "--config", str(cfg), "--out", str(out),
                 "--limit", "1", "--no-progress"]) == 0
    assert len([n for n in os.listdir(out) if n.endswith(teacher_targets.SUFFIX)]) == 1
    assert main(["generate-targets", "--checkpoint", teacher, "--config", str(cfg)]) == 2  # no --out


def test_targets_at_an_inference_size_are_the_flows_evaluation_predicts(setup):
    """generate-targets at the evaluation's inference size: each pair's target is what
    ``predict_flow`` (serving's resize, infer, resize back) gives for that pair at that size,
    and the confidence check runs on those flows at the frame's size."""
    from flow2stereo_tf.data.io import read_image
    from flow2stereo_tf.serving.predict import predict_flow

    sample = setup["samples"][0]
    images = [read_image(p) for p in sample.paths]
    views = [tf.constant(im[None].astype(np.float32) / 255.0) for im in images]
    size = (64, 128)  # the 64x96 frame seen wider, as kitti_geometry's 75x266 -> 64x256
    flows, masks = teacher_targets.compute_targets(setup["model"], views, size=size)
    for (i, j) in ((1, 3), (1, 2), (4, 2)):
        want = predict_flow(setup["model"], images[i - 1], images[j - 1], height=size[0],
                            width=size[1])
        got = flows[(i, j)][0].numpy()
        assert got.shape == images[0].shape[:2] + (2,)
        np.testing.assert_allclose(got, want, atol=1e-4)
    native, _ = teacher_targets.compute_targets(setup["model"], views)
    assert np.abs(native[(1, 3)][0].numpy() - flows[(1, 3)][0].numpy()).max() > 1e-3
    assert masks[(1, 3)].shape == (1,) + images[0].shape[:2] + (1,)


def test_targets_of_another_inference_size_are_redone(setup, tmp_path):
    out = str(tmp_path / "t")
    samples = setup["samples"][:1]
    r = teacher_targets.generate_targets(setup["model"], samples, out, progress=False, size=(64, 128))
    assert r["written"] == 1
    meta = teacher_targets.read_meta(teacher_targets.targets_path(out, samples[0].name))
    assert meta["made_by"]["settings"]["inference_size"] == [64, 128]
    again = teacher_targets.generate_targets(setup["model"], samples, out, progress=False, size=(64, 128))
    assert (again["written"], again["skipped"]) == (0, 1)
    other = teacher_targets.generate_targets(setup["model"], samples, out, progress=False)
    assert (other["written"], other["skipped"]) == (1, 0)


def test_the_old_command_and_keys_still_work_with_one_warning_each(setup, tmp_path, capsys):
    """``generate-proxies`` and ``[self_supervision] proxy_dir`` / ``proxy_mode`` were renamed;
    scripts and saved configs that use the old names keep working, each with one warning line."""
    import warnings

    from flow2stereo_tf.cli import main
    from flow2stereo_tf.config import Config
    from flow2stereo_tf.networks.model_io import save_model

    teacher = str(tmp_path / "teacher")
    save_model(setup["model"], None, teacher)
    cfg = tmp_path / "old.ini"
    cfg.write_text(f"[data]\nroot = {setup['root']}\nsplits = training\n"
                   f"[self_supervision]\nproxy_dir = {tmp_path / 'px'}\nproxy_mode = offline\n")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        config = Config.from_ini(str(cfg))
    assert config.self_supervision.targets_dir == str(tmp_path / "px")
    assert sorted(str(w.message).split("] ")[1] for w in caught) == [
        "proxy_dir is deprecated, use targets_dir", "proxy_mode is deprecated, use targets_mode"]
    assert all(issubclass(w.category, FutureWarning) for w in caught)
    with pytest.raises(ConfigError, match="old name of targets_dir"):
        Config().override({"self_supervision.proxy_dir": "a", "self_supervision.targets_dir": "b"})
    capsys.readouterr()
    assert main(["generate-proxies", "--checkpoint", teacher, "--config", str(cfg), "--limit", "1",
                 "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "generate-proxies is deprecated, use flow2stereo generate-targets" in err
    assert len([n for n in os.listdir(tmp_path / "px") if n.endswith(teacher_targets.SUFFIX)]) == 1


# ------------------------------------------------------------------ reuse: which files count as this teacher's
def small_sample(folder, size=(8, 12), seed=0):
    """A 4-view sample of ``size`` frames of random pixels."""
    import types

    import cv2
    os.makedirs(folder, exist_ok=True)
    paths = [os.path.join(folder, f"view{v}.png") for v in (1, 2, 3, 4)]
    rng = np.random.default_rng(seed)
    for p in paths:
        cv2.imwrite(p, rng.integers(0, 256, (*size, 3), dtype=np.uint8))
    return types.SimpleNamespace(name="s0", paths=paths)


TEACHER = {"path": "/models/a", "checkpoint": "/models/a/model.weights.h5", "step": None, "sha256": "a" * 64}
SETTINGS = {"alpha1": 0.01, "alpha2": 0.5, "inference_size": None}  # generate_targets' defaults


def write_small_targets(path, sample, model=TEACHER, settings=SETTINGS, size=(8, 12), record=True):
    """A complete targets file as generate_targets writes it, recording ``model`` and ``settings``
    (``record=False``: a meta that records neither teacher nor inputs)."""
    from flow2stereo_tf.made_by import made_by
    flows = {p: np.full((*size, 2), float(k), np.float32) for k, p in enumerate(PAIRS)}
    masks = {p: np.ones((*size, 1), np.float32) for p in PAIRS}
    meta = {"sample": sample.name, "made_by": made_by(model, settings, sample.paths)} if record else \
        {"sample": sample.name, "teacher": "", "teacher_identity": None}
    teacher_targets.write_targets_file(path, flows, masks, meta)


class CountingTeacher:
    """Stands in for compute_targets: counts its calls and gives flows of 7 px everywhere."""

    def __init__(self, monkeypatch):
        self.calls = 0
        monkeypatch.setattr(teacher_targets, "compute_targets", self)

    def __call__(self, model, images, alpha1, alpha2, size):
        self.calls += 1
        b, h, w = images[0].shape[:3]
        return ({p: tf.fill([b, h, w, 2], 7.0) for p in PAIRS}, {p: tf.ones([b, h, w, 1]) for p in PAIRS})


def rerun(out, sample, logs=None, **kw):
    return teacher_targets.generate_targets(None, [sample], out, progress=False, teacher_identity=TEACHER,
                                            log=(logs.append if logs is not None else None), **kw)


@pytest.mark.parametrize("model, record", [(None, True), (None, False)])
def test_targets_that_record_no_teacher_are_not_taken_for_this_teachers(model, record, tmp_path, monkeypatch):
    from flow2stereo_tf.errors import DataError
    teacher = CountingTeacher(monkeypatch)
    sample, out = small_sample(str(tmp_path / "frames")), str(tmp_path / "targets")
    write_small_targets(teacher_targets.targets_path(out, "s0"), sample, model=model, record=record)
    with pytest.raises(DataError, match="unrecorded teacher.*--overwrite"):
        rerun(out, sample)
    write_small_targets(teacher_targets.targets_path(out, "s0"), sample)
    assert rerun(out, sample) == {"written": 0, "skipped": 1, "total": 1, "clipped": 0}  # its own are kept
    assert teacher.calls == 0


@pytest.mark.parametrize("member", ["flow_1_2.png", "flow_4_2.png", "meta.json"])
def test_a_targets_zip_missing_one_of_its_members_is_not_complete(member, tmp_path):
    import zipfile

    from flow2stereo_tf.errors import DataError
    sample, out = small_sample(str(tmp_path / "frames")), str(tmp_path / "targets")
    path = teacher_targets.targets_path(out, "s0")
    write_small_targets(path, sample)
    assert teacher_targets.is_complete(path)
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    assert len(members) == 13 and member in members  # 12 flows and the meta
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            if name != member:
                z.writestr(name, data)
    assert not teacher_targets.is_complete(path)
    with pytest.raises(DataError, match="missing or incomplete.*s0"):
        teacher_targets.check_targets([sample], out)


@pytest.mark.parametrize("alpha1, alpha2", [(0.05, 0.5), (0.01, 0.3)])
def test_targets_of_other_confidence_thresholds_are_redone_saying_so(alpha1, alpha2, tmp_path, monkeypatch):
    teacher = CountingTeacher(monkeypatch)
    sample, out = small_sample(str(tmp_path / "frames")), str(tmp_path / "targets")
    path = teacher_targets.targets_path(out, "s0")
    write_small_targets(path, sample)
    assert rerun(out, sample) == {"written": 0, "skipped": 1, "total": 1, "clipped": 0}
    logs = []
    assert rerun(out, sample, logs, alpha1=alpha1, alpha2=alpha2)["written"] == 1 and teacher.calls == 1
    changed = "alpha1 0.01 -> 0.05" if alpha1 != 0.01 else "alpha2 0.5 -> 0.3"
    assert any("redoing 1" in line and changed in line for line in logs), logs
    settings = teacher_targets.read_meta(path)["made_by"]["settings"]
    assert (settings["alpha1"], settings["alpha2"]) == (alpha1, alpha2)
    assert rerun(out, sample, alpha1=alpha1, alpha2=alpha2)["skipped"] == 1 and teacher.calls == 1


def test_targets_of_a_frame_overwritten_since_are_redone(tmp_path, monkeypatch):
    import shutil
    teacher = CountingTeacher(monkeypatch)
    sample, out = small_sample(str(tmp_path / "frames")), str(tmp_path / "targets")
    write_small_targets(teacher_targets.targets_path(out, "s0"), sample)
    other = small_sample(str(tmp_path / "other"), seed=1)
    shutil.copyfile(other.paths[2], sample.paths[2])  # the same name and size, another picture
    logs = []
    assert rerun(out, sample, logs)["written"] == 1 and teacher.calls == 1
    assert any(f"input {sample.paths[2]} changed" in line for line in logs), logs
    moved = tmp_path / "moved"  # a folder that moved is not another input
    shutil.move(str(tmp_path / "frames"), str(moved))
    sample.paths = [str(moved / os.path.basename(p)) for p in sample.paths]
    assert rerun(out, sample)["skipped"] == 1 and teacher.calls == 1


def _rewrite_member(path, member, change):
    import zipfile
    with zipfile.ZipFile(path) as z:
        members = {n: z.read(n) for n in z.namelist()}
    members[member] = change(members[member])
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for name, data in members.items():
            z.writestr(name, data)


@pytest.mark.parametrize("damage", ["crc", "size"])
def test_a_targets_file_with_a_damaged_or_wrong_size_member_is_redone(damage, tmp_path, monkeypatch):
    from flow2stereo_tf.data.io import flow_png_bytes
    teacher = CountingTeacher(monkeypatch)
    sample, out = small_sample(str(tmp_path / "frames")), str(tmp_path / "targets")
    path = teacher_targets.targets_path(out, "s0")
    write_small_targets(path, sample)
    if damage == "crc":  # one byte of a stored PNG flipped inside the archive: its CRC-32 no longer fits
        data = bytearray(open(path, "rb").read())
        at = data.index(b"IDAT") + 8
        data[at] ^= 0xFF
        open(path, "wb").write(bytes(data))
    else:  # a whole PNG, CRC right, of another size than the meta's 8x12
        _rewrite_member(path, "flow_2_4.png", lambda _: flow_png_bytes(np.zeros((8, 10, 2), np.float32),
                                                                       np.ones((8, 10), bool), 6))
    assert teacher_targets.is_complete(path)  # the directory alone looks whole
    assert rerun(out, sample)["written"] == 1 and teacher.calls == 1
    flows, _ = teacher_targets.read_targets(path)
    assert all(np.all(f == 7.0) for f in flows.values())  # the teacher's flows now
