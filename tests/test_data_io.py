"""flow2stereo_tf.data.io against third-party writers/readers, hand-built files and TF1 goldens."""
import os
import struct
import zlib

import cv2
import numpy as np
import png  # pypng: an independent 16-bit PNG writer
import pytest

from flow2stereo_tf.data import io
from flow2stereo_tf.errors import DataError, ShapeError

GOLDEN = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "tf1_golden")
GOLDEN = os.path.join(os.environ.get("FLOW2STEREO_GOLDEN_DIR") or GOLDEN, "ddflow_teacher")


def numpy_png(path, array, bit_depth):
    """Write a PNG with numpy + zlib + struct only (filter 0 on every row)."""
    array = np.asarray(array)
    h, w = array.shape[:2]
    channels = 1 if array.ndim == 2 else array.shape[2]
    color_type = {1: 0, 3: 2, 4: 6}[channels]
    dtype = ">u2" if bit_depth == 16 else "u1"
    rows = array.astype(dtype).reshape(h, -1).view(np.uint8).reshape(h, -1)
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rows], axis=1).tobytes()

    def chunk(tag, data):
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data))

    ihdr = struct.pack(">IIBBBBB", w, h, bit_depth, color_type, 0, 0, 0)
    with open(path, "wb") as f:
        f.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw))
                + chunk(b"IEND", b""))


def random_flow(rng, h=5, w=7, scale=100.0):
    # multiples of 1/64 are exactly encodable
    return (np.round(rng.uniform(-scale, scale, (h, w, 2)) * 64) / 64).astype(np.float32)


# ----------------------------------------------------------------------------- flow PNG
def test_flow_png_round_trip_exact_on_grid(tmp_path):
    rng = np.random.default_rng(0)
    flow = random_flow(rng)
    valid = rng.uniform(size=(5, 7)) > 0.3
    p = str(tmp_path / "f.png")
    io.write_flow_png(p, flow, valid)
    got, got_valid = io.read_flow_png(p)
    assert got.dtype == np.float32 and got.shape == (5, 7, 2)
    np.testing.assert_array_equal(got, flow)
    np.testing.assert_array_equal(got_valid, valid)


def test_flow_png_rounds_and_clips(tmp_path):
    near_half = (1.5 - 2 ** -11) / 64  # 64 x + 2^15 = 32769.4995: 32769.5 in float32, 32770 by rint
    flow = np.array([[[0.01, -0.01], [0.0078, 0.0079], [600.0, -600.0], [511.99, -512.5],
                      [near_half, -near_half]]], np.float32)
    p = str(tmp_path / "f.png")
    io.write_flow_png(p, flow)
    got, valid = io.read_flow_png(p)
    # hand-computed: round(x*64)/64, clipped to [-512, (65535-32768)/64]; TF1's truncation
    # would give 0 and -1/64 for the first pixel
    expected = np.array([[[1 / 64, -1 / 64], [0.0, 1 / 64], [32767 / 64, -512.0], [32767 / 64, -512.0],
                          [1 / 64, -1 / 64]]])
    np.testing.assert_array_equal(got, expected)
    assert valid.all()


def test_flow_png_written_is_rgb_for_tensorflow(tmp_path):
    # tf.io.decode_png reads channels in file order (R, G, B) = (u, v, valid): an independent reader
    import tensorflow as tf
    flow = np.array([[[1.5, -2.0], [3.25, 0.5]]], np.float32)
    p = str(tmp_path / "f.png")
    io.write_flow_png(p, flow, np.array([[True, False]]))
    raw = tf.io.decode_png(tf.io.read_file(p), dtype=tf.uint16).numpy().astype(np.int64)
    np.testing.assert_array_equal(raw[..., 0], [[32768 + 96, 32768 + 208]])
    np.testing.assert_array_equal(raw[..., 1], [[32768 - 128, 32768 + 32]])
    np.testing.assert_array_equal(raw[..., 2], [[1, 0]])


def test_flow_png_nonfinite_is_invalid(tmp_path):
    flow = np.array([[[np.nan, 1.0], [2.0, 3.0]]], np.float32)
    p = str(tmp_path / "f.png")
    io.write_flow_png(p, flow)
    got, valid = io.read_flow_png(p)
    np.testing.assert_array_equal(valid, [[False, True]])
    np.testing.assert_array_equal(got[0, 1], [2.0, 3.0])


def test_flow_png_from_pypng(tmp_path):
    rng = np.random.default_rng(1)
    flow = random_flow(rng, 4, 6)
    valid = rng.uniform(size=(4, 6)) > 0.5
    rgb = np.dstack([flow[..., 0] * 64 + 32768, flow[..., 1] * 64 + 32768, valid]).astype(np.uint16)
    p = str(tmp_path / "pypng.png")
    with open(p, "wb") as f:
        png.Writer(width=6, height=4, bitdepth=16, greyscale=False).write(f, rgb.reshape(4, -1).tolist())
    got, got_valid = io.read_flow_png(p)
    np.testing.assert_array_equal(got, flow)
    np.testing.assert_array_equal(got_valid, valid)


def test_flow_png_from_numpy_zlib_writer(tmp_path):
    rng = np.random.default_rng(2)
    flow = random_flow(rng, 3, 9)
    valid = rng.uniform(size=(3, 9)) > 0.5
    rgb = np.dstack([flow[..., 0] * 64 + 32768, flow[..., 1] * 64 + 32768, valid]).astype(np.uint16)
    p = str(tmp_path / "np.png")
    numpy_png(p, rgb, 16)
    got, got_valid = io.read_flow_png(p)
    np.testing.assert_array_equal(got, flow)
    np.testing.assert_array_equal(got_valid, valid)


@pytest.mark.parametrize("name", ["fw_ddflow_128x256", "bw_ddflow_128x256", "fw_ddflow_100x200", "bw_ddflow_100x200"])
def test_flow_png_tf1_teacher_goldens(name):
    flow, third = io.read_flow_png(os.path.join(GOLDEN, f"flow_occ_{name}.png"))
    np.testing.assert_array_equal(flow, np.load(os.path.join(GOLDEN, f"decoded_flow_{name}.npy")))
    # in DDFlow teacher files the 3rd channel is the occlusion flag (read back as B > 0)
    occ = np.load(os.path.join(GOLDEN, f"decoded_occ_{name}.npy"))[..., 0]
    np.testing.assert_array_equal(third.astype(np.float32), occ)
    assert 0 < occ.mean() < 1


# ----------------------------------------------------------------------------- disparity PNG
def test_disp_png_round_trip_and_rules(tmp_path):
    disp = np.array([[0.0, 1 / 1024, 3.5, 300.0], [12.3, -1.0, 7.0, np.inf]], np.float32)
    valid = np.array([[True, True, True, True], [True, True, False, True]])
    p = str(tmp_path / "d.png")
    io.write_disp_png(p, disp, valid)
    got, got_valid = io.read_disp_png(p)
    # valid d ~ 0 -> code 1 (stays valid), 300 clipped to 65535/256, -1 clipped -> code 1,
    # invalid and inf -> 0
    expected = np.array([[1 / 256, 1 / 256, 3.5, 65535 / 256], [round(12.3 * 256) / 256, 1 / 256, 0, 0]])
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-7)
    np.testing.assert_array_equal(got_valid, [[True] * 4, [True, True, False, False]])


def test_disp_png_from_numpy_zlib_and_pypng(tmp_path):
    codes = np.array([[0, 1, 256, 65535], [1000, 0, 5, 4096]], np.uint16)
    p1, p2 = str(tmp_path / "a.png"), str(tmp_path / "b.png")
    numpy_png(p1, codes, 16)
    with open(p2, "wb") as f:
        png.Writer(width=4, height=2, bitdepth=16, greyscale=True).write(f, codes.tolist())
    for p in (p1, p2):
        disp, valid = io.read_disp_png(p)
        np.testing.assert_array_equal(disp, codes / 256.0)
        np.testing.assert_array_equal(valid, codes > 0)


# ----------------------------------------------------------------------------- .flo / PFM
def test_flo_round_trip_and_opencv(tmp_path):
    rng = np.random.default_rng(3)
    flow = rng.normal(size=(6, 11, 2)).astype(np.float32) * 50
    ours, theirs = str(tmp_path / "a.flo"), str(tmp_path / "b.flo")
    io.write_flo(ours, flow)
    np.testing.assert_array_equal(io.read_flo(ours), flow)
    assert cv2.writeOpticalFlow(theirs, flow)
    np.testing.assert_array_equal(io.read_flo(theirs), flow)
    np.testing.assert_array_equal(cv2.readOpticalFlow(ours), flow)
    with open(ours, "rb") as f:
        assert f.read(4) == b"PIEH"


def test_pfm_hand_built_and_round_trip(tmp_path):
    # hand-built big-endian grey PFM: rows bottom-to-top
    arr = np.arange(6, dtype=np.float32).reshape(2, 3)
    p = str(tmp_path / "g.pfm")
    with open(p, "wb") as f:
        f.write(b"Pf\n3 2\n1.0\n" + arr[::-1].astype(">f4").tobytes())
    np.testing.assert_array_equal(io.read_pfm(p), arr)
    colour = np.random.default_rng(4).normal(size=(4, 5, 3)).astype(np.float32)
    q = str(tmp_path / "c.pfm")
    io.write_pfm(q, colour)
    np.testing.assert_array_equal(io.read_pfm(q), colour)
    with open(q, "rb") as f:
        assert f.read(3) == b"PF\n"
        f.readline(), f.readline()
        first_stored_row = np.frombuffer(f.read(4 * 15), "<f4").reshape(5, 3)
    np.testing.assert_array_equal(first_stored_row, colour[-1])


# ----------------------------------------------------------------------------- 8-bit images
def test_image_rgb_order(tmp_path):
    rgb = np.zeros((2, 3, 3), np.uint8)
    rgb[..., 0] = 200  # red
    rgb[0, 0] = [1, 2, 3]
    p = str(tmp_path / "i.png")
    numpy_png(p, rgb, 8)
    np.testing.assert_array_equal(io.read_image(p), rgb)
    q = str(tmp_path / "j.png")
    io.write_image(q, rgb)
    import tensorflow as tf
    np.testing.assert_array_equal(tf.io.decode_png(tf.io.read_file(q)).numpy(), rgb)
    assert tuple(cv2.imread(q, cv2.IMREAD_UNCHANGED)[1, 1]) == (0, 0, 200)   # cv2 reads BGR
    grey = str(tmp_path / "g.png")
    numpy_png(grey, rgb[..., 0], 8)
    np.testing.assert_array_equal(io.read_image(grey), np.repeat(rgb[..., :1], 3, axis=2))


# ----------------------------------------------------------------------------- errors
def test_errors_name_the_file(tmp_path):
    missing = str(tmp_path / "nope.png")
    for fn in (io.read_flow_png, io.read_disp_png, io.read_image, io.read_flo, io.read_pfm):
        with pytest.raises(DataError, match="nope.png"):
            fn(missing)

    eight = str(tmp_path / "eight.png")
    numpy_png(eight, np.zeros((2, 2, 3), np.uint8), 8)
    with pytest.raises(DataError, match="16-bit.*eight.png"):
        io.read_flow_png(eight)
    with pytest.raises(DataError, match="16-bit.*eight.png"):
        io.read_disp_png(eight)

    grey16 = str(tmp_path / "grey16.png")
    numpy_png(grey16, np.zeros((2, 2), np.uint16), 16)
    with pytest.raises(DataError, match="3 channels.*grey16.png"):
        io.read_flow_png(grey16)
    rgba16 = str(tmp_path / "rgba16.png")
    numpy_png(rgba16, np.zeros((2, 2, 4), np.uint16), 16)
    with pytest.raises(DataError, match="3 channels.*rgba16.png"):
        io.read_flow_png(rgba16)
    rgb16 = str(tmp_path / "rgb16.png")
    numpy_png(rgb16, np.zeros((2, 2, 3), np.uint16), 16)
    with pytest.raises(DataError, match="1 channel.*rgb16.png"):
        io.read_disp_png(rgb16)
    with pytest.raises(DataError, match="8-bit.*rgb16.png"):
        io.read_image(rgb16)

    good = str(tmp_path / "good.png")
    io.write_flow_png(good, np.zeros((20, 30, 2)))
    data = open(good, "rb").read()
    trunc = str(tmp_path / "trunc.png")
    open(trunc, "wb").write(data[: len(data) // 2])
    with pytest.raises(DataError, match="truncated.*trunc.png"):
        io.read_flow_png(trunc)
    notpng = str(tmp_path / "text.png")
    open(notpng, "wb").write(b"hello world, not a png")
    with pytest.raises(DataError, match="not a PNG.*text.png"):
        io.read_image(notpng)

    badflo = str(tmp_path / "bad.flo")
    open(badflo, "wb").write(struct.pack("<fii", 1.0, 2, 2) + bytes(32))
    with pytest.raises(DataError, match="magic.*bad.flo"):
        io.read_flo(badflo)
    shortflo = str(tmp_path / "short.flo")
    open(shortflo, "wb").write(struct.pack("<fii", io.FLO_MAGIC, 2, 2) + bytes(8))
    with pytest.raises(DataError, match="truncated.*short.flo"):
        io.read_flo(shortflo)
    badpfm = str(tmp_path / "bad.pfm")
    open(badpfm, "wb").write(b"P6\n2 2\n255\n")
    with pytest.raises(DataError, match="bad.pfm"):
        io.read_pfm(badpfm)


def test_shape_errors_on_write(tmp_path):
    with pytest.raises(ShapeError, match="flow"):
        io.write_flow_png(str(tmp_path / "a.png"), np.zeros((3, 4, 3)))
    with pytest.raises(ShapeError, match="valid"):
        io.write_flow_png(str(tmp_path / "a.png"), np.zeros((3, 4, 2)), np.zeros((4, 3), bool))
    with pytest.raises(ShapeError, match="disp"):
        io.write_disp_png(str(tmp_path / "a.png"), np.zeros((3, 4, 2)))
    with pytest.raises(ShapeError, match="uint8"):
        io.write_image(str(tmp_path / "a.png"), np.zeros((3, 4, 3), np.float32))
    with pytest.raises(ShapeError, match="PFM"):
        io.write_pfm(str(tmp_path / "a.pfm"), np.zeros((3, 4, 2)))
    with pytest.raises(DataError, match="folder does not exist"):
        io.write_flow_png(str(tmp_path / "no" / "a.png"), np.zeros((3, 4, 2)))
