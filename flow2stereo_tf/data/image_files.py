"""What a training image file is, read from its first and last bytes: PNG and JPEG frames.

Listing thousands of video frames must not decode them, yet a truncated copy, a 16-bit PNG or a
file that is not an image must be found before training starts (an error inside ``tf.data``
names no file).  :func:`image_header` reads the size from the PNG IHDR chunk or the JPEG SOF
segment, and checks the end of the file: a PNG ends with its IEND chunk, a JPEG with the EOI
marker (``FF D9``; some cameras pad after it, so the last bytes are searched).
"""
from __future__ import annotations

import os
import struct
from typing import NamedTuple, Optional, Sequence, Tuple

from flow2stereo_tf.errors import DataError

PNG_EXTENSIONS = (".png",)
JPEG_EXTENSIONS = (".jpg", ".jpeg")
IMAGE_EXTENSIONS = PNG_EXTENSIONS + JPEG_EXTENSIONS

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"IEND\xaeB`\x82"
_JPEG_SOI = b"\xff\xd8"
_JPEG_EOI = b"\xff\xd9"
_JPEG_TAIL = 64  # bytes searched for EOI: padding some encoders write after it
# Start-of-frame markers (C0-CF except DHT C4, JPG C8, DAC CC) carry the frame size.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_JPEG_HEADER_MAX = 1 << 20  # EXIF thumbnails can push SOF a few tens of kB in


class ImageHeader(NamedTuple):
    height: int
    width: int
    bit_depth: int
    channels: int  # JPEG: components; PNG: from the colour type (palette = 3)
    format: str  # "png" or "jpeg"


def is_image_file(name: str) -> bool:
    """A file name a training folder may hold: .png, .jpg, .jpeg (any case)."""
    return name.lower().endswith(IMAGE_EXTENSIONS)


def named_format(path: str) -> Optional[str]:
    """The format a file's extension names: "png", "jpeg", or None (another extension)."""
    ext = os.path.splitext(path)[1].lower()
    return "png" if ext in PNG_EXTENSIONS else "jpeg" if ext in JPEG_EXTENSIONS else None


def misnamed_note(files: Sequence[Tuple[str, str]], shown: int = 5) -> str:
    """One line about [(file, the format it holds)] whose extension names another format.

    Every reader (training's ``pipeline.decode_image``, ``data.io.read_image``) reads such a
    file by its content; the note says so once for a whole folder instead of once a file.
    """
    items = ", ".join(f"{path} (a {fmt.upper()})" for path, fmt in files[:shown])
    more = f" ... and {len(files) - shown} more" if len(files) > shown else ""
    return (f"{len(files)} image(s) hold another format than their extension says; they are read "
            f"by their content: {items}{more}")


def _png_header(head: bytes, tail: bytes, path: str) -> ImageHeader:
    if len(head) < 33 or head[12:16] != b"IHDR":
        raise DataError(f"not a PNG image (bad header): {path}")
    width, height, depth, colour = struct.unpack(">IIBB", head[16:26])
    if not tail.endswith(_PNG_IEND):
        raise DataError(f"image is truncated or corrupt (no IEND chunk at the end): {path}")
    channels = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}.get(colour, 0)
    return ImageHeader(height, width, depth, channels, "png")


def _jpeg_header(f, tail: bytes, path: str) -> ImageHeader:
    f.seek(2)
    while f.tell() < _JPEG_HEADER_MAX:
        marker = f.read(2)
        if len(marker) < 2 or marker[0] != 0xFF:
            break
        kind = marker[1]
        if kind == 0xFF:  # fill byte before a marker
            f.seek(-1, os.SEEK_CUR)
            continue
        if 0xD0 <= kind <= 0xD7 or kind == 0x01:  # markers without a length
            continue
        length_bytes = f.read(2)
        if len(length_bytes) < 2:
            break
        (length,) = struct.unpack(">H", length_bytes)
        if kind in _JPEG_SOF:
            body = f.read(6)
            if len(body) < 6:
                break
            depth, height, width, channels = struct.unpack(">BHHB", body)
            if _JPEG_EOI not in tail:
                raise DataError(f"image is truncated or corrupt (no JPEG end marker): {path}")
            return ImageHeader(height, width, depth, channels, "jpeg")
        if kind == 0xDA:  # start of scan before any frame header
            break
        f.seek(length - 2, os.SEEK_CUR)
    raise DataError(f"not a JPEG image (no frame header found): {path}")


def image_header(path: str) -> ImageHeader:
    """The size of a PNG or JPEG file from its header, after checking that the file is complete.

    Raises DataError naming ``path`` for a missing or unreadable file, one that is neither a
    PNG nor a JPEG, or one whose end is missing (a truncated copy).
    """
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(33)
            f.seek(max(0, size - _JPEG_TAIL))
            tail = f.read(_JPEG_TAIL)
            if head.startswith(_PNG_SIGNATURE):
                return _png_header(head, tail, path)
            if head.startswith(_JPEG_SOI):
                return _jpeg_header(f, tail, path)
    except OSError as e:
        if os.path.islink(path) and not os.path.exists(path):
            raise DataError(f"image cannot be read: {path} is a symbolic link to {os.readlink(path)}, "
                            "which does not exist") from None
        raise DataError(f"image cannot be read: {path} ({e.strerror})") from None
    raise DataError(f"not a PNG or JPEG image (bad signature): {path}")


def check_frame(path: str) -> ImageHeader:
    """:func:`image_header`, plus the checks training needs: 8 bits, 1, 3 or 4 channels (RGB or grey)."""
    header = image_header(path)
    if header.bit_depth != 8:
        raise DataError(f"image must have 8 bits per channel, got {header.bit_depth}: {path}")
    allowed = (1, 2, 3, 4) if header.format == "png" else (1, 3)  # no CMYK JPEG
    if header.channels not in allowed or min(header.height, header.width) < 1:
        raise DataError(f"image has an unsupported colour format ({header.channels} channels, "
                        f"{header.width}x{header.height}): {path}")
    return header
