"""Readers and writers for the file formats of KITTI, Middlebury and SceneFlow.

* KITTI flow PNG: 3-channel uint16, channels (R, G, B) = (u*64 + 2^15, v*64 + 2^15, valid).
* KITTI disparity PNG: 1-channel uint16, disp = I / 256, I == 0 means invalid.
* Middlebury ``.flo``: float32 magic 202021.25 ("PIEH"), int32 W, int32 H, then H*W*2 float32.
* PFM: text header ("PF" colour / "Pf" grey, "W H", scale whose sign gives the endianness),
  then float32 rows stored bottom-to-top.
* 8-bit images: RGB PNG (or anything OpenCV reads).

PNGs go through OpenCV because PIL/imageio silently drop 16-bit RGB to 8 bits.
OpenCV works in BGR; every function here speaks RGB / (u, v) to its caller.

Writers clip to the encodable range instead of wrapping around (uint16 overflow
turned a flow of 600 px into -424 px in the TF1 writer) and round to the
nearest code instead of truncating (TF1 ``cast`` truncated, a bias of up to
1/64 px).  Every user mistake raises :class:`DataError` (bad file) or
:class:`ShapeError` (bad array) naming the file or argument.
"""
from __future__ import annotations

import os
import struct
from typing import Optional, Tuple

import cv2
import numpy as np

from flow2stereo_tf.atomic import write_bytes
from flow2stereo_tf.data.image_files import image_header, named_format
from flow2stereo_tf.errors import DataError, ShapeError

FLO_MAGIC = 202021.25
# KITTI flow PNG: 64 codes per pixel around 2^15; 0..65535 covers [-512, 511.984375].
FLOW_SCALE = 64.0
FLOW_OFFSET = 32768.0
FLOW_MIN = (0.0 - FLOW_OFFSET) / FLOW_SCALE
FLOW_MAX = (65535.0 - FLOW_OFFSET) / FLOW_SCALE
# KITTI disparity PNG: 256 codes per pixel, 0 = invalid; 65535 / 256 = 255.996.
DISP_SCALE = 256.0
DISP_MAX = 65535.0 / DISP_SCALE

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"IEND\xaeB`\x82"
_JPEG_SOI = b"\xff\xd8"


# --------------------------------------------------------------------------- helpers
def _check_png_file(path: str, what: str) -> None:
    """Raise DataError unless ``path`` is a complete PNG file (signature and IEND chunk)."""
    if not os.path.isfile(path):
        raise DataError(f"{what} not found: {path}")
    size = os.path.getsize(path)
    with open(path, "rb") as f:
        head = f.read(8)
        f.seek(max(0, size - 8))
        tail = f.read(8)
    if head != _PNG_SIGNATURE:
        raise DataError(f"{what} is not a PNG file (bad signature): {path}")
    # cv2.imread returns a partly decoded image for a truncated file; the missing
    # IEND trailer is the reliable sign of truncation.
    if tail != _PNG_IEND:
        raise DataError(f"{what} is truncated or corrupt (no IEND chunk at the end): {path}")


def _imread_png(path: str, what: str) -> np.ndarray:
    """Decode a PNG with OpenCV keeping bit depth and channels (BGR order)."""
    _check_png_file(path, what)
    img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{what} could not be decoded: {path}")
    return img


def _imdecode_png(data: bytes, source: str, what: str) -> np.ndarray:
    """:func:`_imread_png` of a PNG held in memory (``source`` names it in errors)."""
    if not data.startswith(_PNG_SIGNATURE):
        raise DataError(f"{what} is not a PNG file (bad signature): {source}")
    if not data.endswith(_PNG_IEND):
        raise DataError(f"{what} is truncated or corrupt (no IEND chunk at the end): {source}")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DataError(f"{what} could not be decoded: {source}")
    return img


def _check_folder(path: str, what: str) -> None:
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise DataError(f"cannot write {what}: folder does not exist: {parent}")


def _imwrite(path: str, img: np.ndarray, what: str) -> None:
    """Encode in memory (format from the extension), then write whole or not at all
    (``atomic.write_bytes``: ``cv2.imwrite`` reports success when a full disk cut the file)."""
    _check_folder(path, what)
    try:
        ok, encoded = cv2.imencode(os.path.splitext(path)[1], img)
    except cv2.error:
        ok = False
    if not ok:
        raise DataError(f"cannot write {what} (OpenCV refused the file name or format): {path}")
    write_bytes(path, encoded.tobytes(), what)


def _as_flow(flow, name: str = "flow", dtype=np.float32) -> np.ndarray:
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[-1] != 2:
        raise ShapeError(f"{name} must have shape [H, W, 2], got {flow.shape}")
    return flow.astype(dtype, copy=False)


def _as_valid(valid, shape: Tuple[int, int], name: str = "valid") -> Optional[np.ndarray]:
    if valid is None:
        return None
    valid = np.asarray(valid)
    if valid.ndim == 3 and valid.shape[-1] == 1:
        valid = valid[..., 0]
    if valid.shape != tuple(shape):
        raise ShapeError(f"{name} must have shape {tuple(shape)} (the image size), got {valid.shape}")
    return valid.astype(bool)


# --------------------------------------------------------------------------- KITTI flow
def read_flow_png(path: str) -> Tuple[np.ndarray, np.ndarray]:
    """Read a KITTI 16-bit flow PNG.

    Mirrors TF1 ``DD:datasets.py`` flow decoding (u, v = (R, G - 2^15) / 64, valid = B > 0).

    Returns:
      flow: [H, W, 2] float32 (u = x right, v = y down), in pixels.
      valid: [H, W] bool (the 3rd channel > 0; in DDFlow teacher files that channel is
        the occlusion flag instead, so there it means "occluded").
    """
    return _flow_of_png(_imread_png(path, "flow PNG"), path)


def flow_from_png_bytes(data: bytes, source: str) -> Tuple[np.ndarray, np.ndarray]:
    """:func:`read_flow_png` of a PNG held in memory; ``source`` names it in errors."""
    return _flow_of_png(_imdecode_png(data, source, "flow PNG"), source)


def _flow_of_png(img: np.ndarray, source: str) -> Tuple[np.ndarray, np.ndarray]:
    if img.dtype != np.uint16:
        raise DataError(
            f"flow PNG must be 16-bit (KITTI format), got {img.dtype} "
            f"(was it saved by PIL/imageio, which drop to 8 bits?): {source}")
    if img.ndim != 3 or img.shape[2] != 3:
        channels = 1 if img.ndim == 2 else img.shape[2]
        raise DataError(f"flow PNG must have 3 channels (u, v, valid), got {channels}: {source}")
    img = img.astype(np.float32)
    # OpenCV gives BGR: B = valid, G = v, R = u.
    flow = (img[..., [2, 1]] - FLOW_OFFSET) / FLOW_SCALE
    valid = img[..., 0] > 0
    return flow, valid


def write_flow_png(path: str, flow, valid=None) -> None:
    """Write a KITTI 16-bit flow PNG.

    Counterpart of TF1 ``DDFlowModel.generate_fake_flow_occlusion``'s writer, except that
    values are clipped to [-512, 511.984] and rounded (TF1 truncated and wrapped).
    Non-finite flow values are written as invalid.

    Args:
      flow: [H, W, 2] (u, v) in pixels.
      valid: [H, W] bool (or [H, W, 1]); None = every finite pixel is valid.
    """
    _imwrite(path, _flow_bgr(flow, valid), "flow PNG")


def flow_png_bytes(flow, valid=None, compression: Optional[int] = None) -> bytes:
    """The bytes :func:`write_flow_png` would write; ``compression``: zlib level 0-9
    (None = OpenCV's default, its fastest)."""
    params = [] if compression is None else [cv2.IMWRITE_PNG_COMPRESSION, int(compression)]
    ok, encoded = cv2.imencode(".png", _flow_bgr(flow, valid), params)
    if not ok:
        raise DataError("OpenCV could not encode a flow PNG")
    return encoded.tobytes()


def _flow_bgr(flow, valid) -> np.ndarray:
    """[H, W, 3] uint16 (valid, v code, u code): what OpenCV writes as a KITTI flow PNG.

    The codes are computed in float64: in float32, x * 64 + 2^15 is itself rounded to 1/256
    of a code, which moves a value next to a half code to the wrong side now and then."""
    flow = _as_flow(flow, dtype=np.float64)
    finite = np.all(np.isfinite(flow), axis=-1)
    valid = _as_valid(valid, flow.shape[:2])
    valid = finite if valid is None else (valid & finite)
    clean = np.where(finite[..., None], flow, 0.0)
    codes = np.rint(np.clip(clean, FLOW_MIN, FLOW_MAX) * FLOW_SCALE + FLOW_OFFSET)
    codes = np.clip(codes, 0, 65535).astype(np.uint16)
    return np.dstack([valid.astype(np.uint16), codes[..., 1], codes[..., 0]])


# --------------------------------------------------------------------------- KITTI disparity
def read_disp_png(path: str) -> Tuple[np.ndarray, np.ndarray]:
    """Read a KITTI 16-bit disparity PNG.

    Returns:
      disp: [H, W] float32, I / 256 (0 where invalid).
      valid: [H, W] bool, I > 0.
    """
    img = _imread_png(path, "disparity PNG")
    if img.dtype != np.uint16:
        raise DataError(f"disparity PNG must be 16-bit (KITTI format), got {img.dtype}: {path}")
    if img.ndim != 2:
        raise DataError(
            f"disparity PNG must have 1 channel, got {img.shape[2]}: {path}")
    return img.astype(np.float32) / DISP_SCALE, img > 0


def write_disp_png(path: str, disp, valid=None) -> None:
    """Write a KITTI 16-bit disparity PNG (round(d * 256), clipped to [0, 255.996]).

    Because code 0 means "invalid", a valid pixel whose disparity rounds to code 0
    (d < 1/512, e.g. the sky at infinite depth) is stored as code 1 (d = 1/256) so it
    stays valid.  Invalid and non-finite pixels are stored as 0.

    Args:
      disp: [H, W] (or [H, W, 1]) disparity in pixels, d >= 0.
      valid: [H, W] bool; None = every finite pixel is valid.
    """
    disp = np.asarray(disp)
    if disp.ndim == 3 and disp.shape[-1] == 1:
        disp = disp[..., 0]
    if disp.ndim != 2:
        raise ShapeError(f"disp must have shape [H, W], got {disp.shape}")
    disp = disp.astype(np.float32)
    finite = np.isfinite(disp)
    valid = _as_valid(valid, disp.shape)
    valid = finite if valid is None else (valid & finite)
    codes = np.rint(np.clip(np.where(finite, disp, 0.0), 0.0, DISP_MAX) * DISP_SCALE)
    codes = np.clip(codes, 1, 65535)
    codes = np.where(valid, codes, 0).astype(np.uint16)
    _imwrite(path, codes, "disparity PNG")


# --------------------------------------------------------------------------- Middlebury .flo
def read_flo(path: str) -> np.ndarray:
    """Read a Middlebury .flo file (TF1 ``flowlib.read_flo``) -> [H, W, 2] float32."""
    if not os.path.isfile(path):
        raise DataError(f".flo file not found: {path}")
    with open(path, "rb") as f:
        data = f.read()
    if len(data) < 12:
        raise DataError(f".flo file is too short for its 12-byte header: {path}")
    magic = struct.unpack("<f", data[:4])[0]
    if magic != FLO_MAGIC:
        raise DataError(f".flo file has a bad magic number {magic!r} (expected 202021.25, 'PIEH'): {path}")
    width, height = struct.unpack("<ii", data[4:12])
    if width <= 0 or height <= 0 or width * height > 1 << 30:
        raise DataError(f".flo file has an implausible size {width}x{height}: {path}")
    expected = 12 + 8 * width * height
    # TF1 used np.resize, which silently repeats or cuts data; we insist on the exact size.
    if len(data) != expected:
        raise DataError(
            f".flo file is {len(data)} bytes, expected {expected} for {width}x{height} "
            f"(truncated or corrupt): {path}")
    flow = np.frombuffer(data, dtype="<f4", offset=12).reshape(height, width, 2)
    return flow.astype(np.float32)


def write_flo(path: str, flow) -> None:
    """Write a Middlebury .flo file from [H, W, 2] (u, v)."""
    flow = _as_flow(flow)
    _check_folder(path, ".flo")
    height, width = flow.shape[:2]
    write_bytes(path, struct.pack("<fii", FLO_MAGIC, width, height)
                + np.ascontiguousarray(flow, dtype="<f4").tobytes(), ".flo")


# --------------------------------------------------------------------------- PFM
def _read_line(f, path: str) -> bytes:
    line = f.readline()
    if not line:
        raise DataError(f"PFM file ends inside its header: {path}")
    return line.strip()


def read_pfm(path: str) -> np.ndarray:
    """Read a PFM file -> [H, W] (grey "Pf") or [H, W, 3] (colour "PF") float32, top row first."""
    if not os.path.isfile(path):
        raise DataError(f"PFM file not found: {path}")
    with open(path, "rb") as f:
        kind = _read_line(f, path)
        if kind not in (b"PF", b"Pf"):
            raise DataError(f"not a PFM file (header {kind[:8]!r}, expected 'PF' or 'Pf'): {path}")
        try:
            width, height = (int(t) for t in _read_line(f, path).split())
            scale = float(_read_line(f, path))
        except ValueError:
            raise DataError(f"PFM file has a malformed header: {path}") from None
        data = f.read()
    channels = 3 if kind == b"PF" else 1
    dtype = "<f4" if scale < 0 else ">f4"
    expected = 4 * width * height * channels
    if width <= 0 or height <= 0 or len(data) < expected:
        raise DataError(
            f"PFM file holds {len(data)} data bytes, expected {expected} for "
            f"{width}x{height}x{channels} (truncated or corrupt): {path}")
    arr = np.frombuffer(data[:expected], dtype=dtype).reshape(height, width, channels)
    arr = arr[::-1]  # PFM stores the bottom row first
    if channels == 1:
        arr = arr[..., 0]
    return np.ascontiguousarray(arr, dtype=np.float32)


def write_pfm(path: str, array) -> None:
    """Write a little-endian PFM from [H, W], [H, W, 1] or [H, W, 3] (top row first)."""
    arr = np.asarray(array, dtype=np.float32)
    if arr.ndim == 3 and arr.shape[-1] == 1:
        arr = arr[..., 0]
    if not (arr.ndim == 2 or (arr.ndim == 3 and arr.shape[-1] == 3)):
        raise ShapeError(f"PFM array must be [H, W], [H, W, 1] or [H, W, 3], got {arr.shape}")
    _check_folder(path, "PFM")
    height, width = arr.shape[:2]
    header = b"PF\n" if arr.ndim == 3 else b"Pf\n"
    write_bytes(path, header + f"{width} {height}\n-1.0\n".encode("ascii")
                + np.ascontiguousarray(arr[::-1], dtype="<f4").tobytes(), "PFM")


# --------------------------------------------------------------------------- 8-bit images
def read_image(path: str) -> np.ndarray:
    """Read an 8-bit image -> uint8 [H, W, 3] RGB.

    Like TF1's ``decode_png(channels=3)``: grey is replicated to 3 channels and an
    alpha channel is dropped.  16-bit images are refused (they are not camera frames).
    The format is the content's, not the name's: a JPEG named .png reads as the JPEG it is,
    as training's decoder (``pipeline.decode_image``) reads it.  A PNG or JPEG must be complete
    (PNG IEND chunk, JPEG end marker); other formats go to OpenCV as they are.
    """
    if not os.path.isfile(path):
        raise DataError(f"image not found: {path}")
    with open(path, "rb") as f:
        head = f.read(len(_PNG_SIGNATURE))
    if head == _PNG_SIGNATURE or (named_format(path) == "png" and not head.startswith(_JPEG_SOI)):
        img = _imread_png(path, "image")  # a .png that is neither: "not a PNG file"
    else:
        if head.startswith(_JPEG_SOI):
            image_header(path)  # a truncated JPEG: no end marker
        img = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DataError(f"image could not be decoded: {path}")
    if img.dtype != np.uint8:
        raise DataError(f"image must be 8-bit, got {img.dtype}: {path}")
    if img.ndim == 2:
        return np.repeat(img[..., None], 3, axis=2)
    if img.shape[2] == 4:
        img = img[..., :3]
    elif img.shape[2] != 3:
        raise DataError(f"image must have 1, 3 or 4 channels, got {img.shape[2]}: {path}")
    return np.ascontiguousarray(img[..., ::-1])


def write_image(path: str, rgb_uint8) -> None:
    """Write uint8 [H, W, 3] RGB (or [H, W] grey) to ``path`` (format from the extension)."""
    img = np.asarray(rgb_uint8)
    if img.dtype != np.uint8:
        raise ShapeError(f"image must be uint8, got {img.dtype}")
    if img.ndim == 3 and img.shape[2] == 3:
        img = img[..., ::-1]
    elif img.ndim != 2:
        raise ShapeError(f"image must have shape [H, W, 3] or [H, W], got {img.shape}")
    _imwrite(path, np.ascontiguousarray(img), "image")
