"""Teacher targets for stage 2: the teacher's 12 flows and confidence maps per 4-view sample.

Paper Sec. 4.2, Stage 2: the stage-1 teacher's predictions w~_i->j (the paper's "proxy
optical flow") and its forward-backward confidence maps M~_i->j are the student's targets.  As in
DDFlow's ``generate_fake_flow_occlusion`` the teacher runs on the **full**
training images (not on the training crop), so a pixel whose match leaves a
crop is still supervised: that is what makes the crop a challenge.

On-disk format (one file per sample, ``<targets_dir>/<sample.name>.zip``, see docs/stage2.md)::

    flow_I_J.png   12 KITTI 16-bit flow PNGs (data.io), one per pair I != J:
                   R, G = round(64 u) + 2^15, round(64 v) + 2^15; B = M~_I->J (1 = confident)
    meta.json      format, sample, dataset, height, width, pairs, clipped (pixels outside the
                   range, see below) and ``made_by`` (flow2stereo_tf/made_by.py): the teacher's
                   identity, the settings (alpha1, alpha2, inference_size) and the 4 images'
                   paths and content digests

The archive stores the PNGs as they are (no second compression); ``unzip`` gives KITTI flow
files any KITTI tool reads, with the confidence map where KITTI has its valid bit (DDFlow wrote
its teacher's flows in the same PNG format, with 1 = occluded in the third channel instead).
Decoding: flow = (code - 2^15) / 64, steps of 1/64 px, |error| <= 1/128 px, inside the PNG's
range [-512, 511.984] px.  A teacher value outside that range (or not finite) cannot be stored:
it is clipped, its confidence set to 0 so it never becomes a target, and counted (the file's
``clipped``, the generate-targets log line).  Files of the older ``.npz`` format are refused
with one line asking for ``generate-targets --overwrite``.

Crash safety: a file is encoded in memory and written by ``atomic.write_bytes`` (a hidden
temporary, checked, fsynced and renamed into place), so a sample is either complete or absent,
also on a full disk; leftover temporaries are ignored and overwritten.

A rerun keeps a sample's file only when it is whole (every member present, its CRC right, each
PNG of the recorded size) and was made by the same teacher, settings and image contents; one
made by another teacher is refused (``--overwrite``), one made otherwise is redone, saying why.
"""
from __future__ import annotations

import json
import os
import zipfile
import zlib
from io import BytesIO
from typing import Callable, Dict, Iterable, Mapping, Optional, Sequence, Tuple

import numpy as np
import tensorflow as tf

from flow2stereo_tf.atomic import make_folder, write_bytes
from flow2stereo_tf.data.image_files import image_header
from flow2stereo_tf.data.io import FLOW_MAX, FLOW_MIN, flow_from_png_bytes, flow_png_bytes, read_image
from flow2stereo_tf.errors import DataError, ShapeError
from flow2stereo_tf.losses.confidence import stopped_confidence_masks
from flow2stereo_tf.made_by import describe_differences, differences, made_by
from flow2stereo_tf.networks.all_pairs import forward_all_pairs
from flow2stereo_tf.networks.model_io import load_two_frame_model
from flow2stereo_tf.ops.resize import flow_resize, resize_align_corners
from flow2stereo_tf.storage.identity import describe_identity, model_identity, same_model
from flow2stereo_tf.storage.names import OLDER_TARGETS_SUFFIX, TARGETS_SUFFIX, targets_path
from flow2stereo_tf.views import PAIRS, Pair, flow_key

FORMAT = "flow2stereo-teacher-proxies-2"  # -1 was the .npz of int16 arrays
SUFFIX = TARGETS_SUFFIX
OLDER_SUFFIX = OLDER_TARGETS_SUFFIX
META_NAME = "meta.json"
# zlib level of the PNGs: zlib's own default (OpenCV's default is 1, its fastest; the sizes of
# levels 1, 6 and 9 are in docs/runs/targets_size.json).
PNG_COMPRESSION = 6
COMPILE_THRESHOLD = 50


def png_name(pair: Pair) -> str:
    """The archive member of a pair's flow and confidence: ``flow_1_2.png``."""
    return flow_key(pair) + ".png"


def older_format_refusal(targets_dir: str, sample_names: Iterable[str]) -> Optional[str]:
    """One line asking for ``--overwrite`` if a sample of ``sample_names`` has only a file of
    the older .npz format in ``targets_dir``; else None."""
    older = [n for n in sample_names if os.path.isfile(os.path.join(targets_dir, n + OLDER_SUFFIX))
             and not os.path.isfile(targets_path(targets_dir, n))]
    if not older:
        return None
    return (f"{targets_dir} holds teacher targets in the older .npz format (e.g. {older[0]}{OLDER_SUFFIX}, "
            f"{len(older)} in all): re-run flow2stereo generate-targets with --overwrite (it rewrites "
            "them as KITTI flow PNGs and deletes the .npz files)")


# ----------------------------------------------------------------------------- encoding
def representable(flow: np.ndarray) -> np.ndarray:
    """[H, W, 2] flow -> bool [H, W]: both components finite and inside the PNG's
    [-512, 511.984] px, where a stored value is within 1/128 px of the flow."""
    flow = np.asarray(flow)
    if flow.ndim != 3 or flow.shape[-1] != 2:
        raise ShapeError(f"flow must be [H,W,2], got shape {flow.shape}")
    return (np.isfinite(flow) & (flow >= FLOW_MIN) & (flow <= FLOW_MAX)).all(-1)


def encode_targets(flows: Mapping[Pair, np.ndarray], masks: Mapping[Pair, np.ndarray]
                   ) -> Tuple[Dict[str, bytes], int]:
    """({member name: KITTI flow PNG}, pixels clipped) from 12 flows [H,W,2] and masks [H,W(,1)].

    A pixel whose flow is not representable is stored clipped with confidence 0 and counted.
    """
    out: Dict[str, bytes] = {}
    clipped = 0
    for pair in PAIRS:
        if pair not in flows or pair not in masks:
            raise ShapeError(f"targets need all 12 pairs; {pair} is missing")
        ok = representable(flows[pair])
        m = np.asarray(masks[pair])
        if m.ndim == 3:
            m = m[..., 0]
        if m.shape != ok.shape:
            raise ShapeError(f"mask {pair} has shape {m.shape}, flow has {ok.shape}")
        out[png_name(pair)] = flow_png_bytes(flows[pair], (m > 0.5) & ok, PNG_COMPRESSION)
        clipped += int(ok.size - ok.sum())
    return out, clipped


def write_targets_file(path: str, flows: Mapping[Pair, np.ndarray], masks: Mapping[Pair, np.ndarray],
                     meta: Optional[dict] = None) -> int:
    """Write one sample's targets atomically (temp file + rename); returns the pixels clipped."""
    members, clipped = encode_targets(flows, masks)
    h, w = np.asarray(flows[PAIRS[0]]).shape[:2]
    info = {"format": FORMAT, "height": int(h), "width": int(w),
            "pairs": [list(p) for p in PAIRS], "clipped": clipped}
    info.update(meta or {})
    archive = BytesIO()
    with zipfile.ZipFile(archive, "w", zipfile.ZIP_STORED) as z:  # PNGs are compressed already
        z.writestr(META_NAME, json.dumps(info, sort_keys=True))
        for name, data in members.items():
            z.writestr(name, data)
    make_folder(os.path.dirname(os.path.abspath(path)))
    write_bytes(path, archive.getvalue(), "teacher targets")
    return clipped


# ----------------------------------------------------------------------------- reading
_READ_ERRORS = (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, zlib.error)


def _checked_meta(z: zipfile.ZipFile, path: str) -> dict:
    meta = json.loads(z.read(META_NAME))
    if meta.get("format") != FORMAT:
        raise DataError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    return meta


def read_meta(path: str) -> dict:
    """The JSON ``meta`` of a targets file (DataError if it is not one)."""
    try:
        with zipfile.ZipFile(path) as z:
            return _checked_meta(z, path)
    except _READ_ERRORS as e:
        raise DataError(f"not a readable teacher targets file: {path} ({e})") from None


def read_target_arrays(path: str) -> Tuple[np.ndarray, np.ndarray]:
    """(flows float32 [12, H, W, 2], masks float32 [12, H, W, 1]) in :data:`PAIRS` order."""
    if not os.path.isfile(path):
        raise DataError(f"teacher targets file not found: {path} (run flow2stereo generate-targets)")
    try:
        with zipfile.ZipFile(path) as z:  # reading a member checks its CRC-32
            meta = _checked_meta(z, path)
            decoded = [flow_from_png_bytes(z.read(png_name(p)), f"{path}:{png_name(p)}") for p in PAIRS]
    except _READ_ERRORS as e:
        raise DataError(f"corrupt teacher targets file {path}: {e}") from None
    size = (meta.get("height"), meta.get("width"))
    if any(flow.shape[:2] != size for flow, _ in decoded):
        raise DataError(f"corrupt teacher targets file {path}: a flow is not of the size its meta "
                        f"records ({size[1]}x{size[0]})")
    flows = np.stack([flow for flow, _ in decoded])
    masks = np.stack([valid for _, valid in decoded]).astype(np.float32)[..., None]
    return flows, masks


def read_targets(path: str) -> Tuple[Dict[Pair, np.ndarray], Dict[Pair, np.ndarray]]:
    """({pair: flow [H,W,2] float32}, {pair: mask [H,W,1] float32 0/1}) of one file."""
    flows, masks = read_target_arrays(path)
    return ({p: flows[k] for k, p in enumerate(PAIRS)}, {p: masks[k] for k, p in enumerate(PAIRS)})


def tf_read_targets(path: tf.Tensor) -> Tuple[tf.Tensor, tf.Tensor]:
    """tf.data-friendly reader: string path -> (flows [12,H,W,2], masks [12,H,W,1]) float32."""
    def load(p):
        p = p.item() if isinstance(p, np.ndarray) else p  # numpy_function passes a 0-d array
        return read_target_arrays(p.decode() if isinstance(p, bytes) else str(p))

    flows, masks = tf.numpy_function(load, [path], [tf.float32, tf.float32], stateful=False)
    return (tf.ensure_shape(flows, [len(PAIRS), None, None, 2]),
            tf.ensure_shape(masks, [len(PAIRS), None, None, 1]))


def complete_meta(path: str, verify: bool = False) -> Optional[dict]:
    """The meta of ``path`` if it is a readable targets file with all 12 PNGs, else None
    (the zip directory is at the end: a cut file has none).  ``verify``: also read every
    member (its CRC-32) and check that each PNG is of the size the meta records."""
    if not os.path.isfile(path):
        return None
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            meta = json.loads(z.read(META_NAME))
            need = {png_name(p) for p in PAIRS} | {META_NAME}
            if not (need <= names and meta.get("format") == FORMAT):
                return None
            if verify and not all(_png_size(z.read(png_name(p))) == (meta.get("height"), meta.get("width"))
                                  for p in PAIRS):  # z.read checks the CRC
                return None
    except Exception:  # a truncated, damaged or foreign file is simply redone
        return None
    return meta


def _png_size(data: bytes) -> Tuple[int, int]:
    """(H, W) from a PNG's IHDR chunk (bytes 16-24 after the signature)."""
    if data[:8] != b"\x89PNG\r\n\x1a\n" or data[12:16] != b"IHDR":
        return (-1, -1)
    return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")


def recorded_teacher(meta: dict) -> Optional[dict]:
    """The teacher's identity a targets file's meta records (None: none)."""
    record = meta.get("made_by")
    return record.get("model") if isinstance(record, dict) else meta.get("teacher_identity")


def is_complete(path: str, height: Optional[int] = None, width: Optional[int] = None) -> bool:
    """True when ``path`` is a readable targets file (of the given size, if given) with all 12 PNGs."""
    meta = complete_meta(path)
    return meta is not None and (height is None or meta.get("height") == height) and \
        (width is None or meta.get("width") == width)


def sample_size(sample) -> Tuple[int, int]:
    """(H, W) of a sample's images, from the first one's header: the size its targets must have."""
    header = image_header(sample.paths[0])
    return header.height, header.width


def maker_of(meta: dict) -> str:
    """The teacher a targets file's meta names, in a few words."""
    recorded = recorded_teacher(meta)
    return describe_identity(recorded) if recorded else (meta.get("teacher") or "an unrecorded teacher")


# ----------------------------------------------------------------------------- the teacher
def compute_targets(teacher_model, images: Sequence[tf.Tensor], alpha1: float = 0.01,
                    alpha2: float = 0.5, size: Optional[Tuple[int, int]] = None
                    ) -> Tuple[Dict[Pair, tf.Tensor], Dict[Pair, tf.Tensor]]:
    """The teacher's 12 full-resolution flows and their confidence maps (no gradient).

    Args:
      teacher_model: a PWCFlow (``pyramid``/``estimate``, see ``networks.all_pairs.forward_all_pairs``).
      images: the 4 views, each float32 [B, H, W, 3] in [0, 1], any H, W.
      alpha1, alpha2: fb-check tolerances (``[loss] occ_alpha1/2``, the stage-1 values).
      size: the inference size (h, w), as evaluation's (``[eval] height / width``): the views
        are resized to it (bilinear, align_corners), the flows resized back to H x W and
        rescaled (``ops.resize.flow_resize``), and the confidence maps checked on those, so the
        targets are the flows the evaluation would predict.  None: the views as they are.

    Returns:
      ({pair: w~ [B,H,W,2]}, {pair: M~ [B,H,W,1]}) for the 12 pairs.
    """
    images = list(images)
    frame = tf.shape(images[0])[1:3]
    if size is not None:
        images = [resize_align_corners(im, size) for im in images]
    outputs = forward_all_pairs(teacher_model, images)
    flows = {p: tf.cast(o["full_res"], tf.float32) for p, o in outputs.items()}
    if size is not None:
        flows = {p: flow_resize(f, frame) for p, f in flows.items()}
    flows = {p: tf.stop_gradient(f) for p, f in flows.items()}
    return flows, stopped_confidence_masks(flows, alpha1, alpha2)


def _load_sample_images(sample) -> np.ndarray:
    """[4, H, W, 3] float32 in [0, 1] of a FourViewSample (DataError if the sizes differ)."""
    imgs = [read_image(p) for p in sample.paths]
    shapes = {im.shape for im in imgs}
    if len(shapes) != 1:
        raise DataError(f"the 4 images of sample {sample.name} differ in size: {sorted(shapes)}")
    return np.stack(imgs).astype(np.float32) / 255.0


def generate_targets(teacher_model, samples: Iterable, out_dir: str, alpha1: float = 0.01,
                     alpha2: float = 0.5, overwrite: bool = False, progress: bool = True,
                     teacher_identity: Optional[dict] = None, log: Optional[Callable[[str], None]] = None,
                     compiled: Optional[bool] = None,
                     size: Optional[Tuple[int, int]] = None) -> Dict[str, int]:
    """Run the teacher on every sample's full images and write one targets file per sample.

    Resumable: a sample whose file is complete and of its images' size is skipped (unless
    ``overwrite``); temp files of an interrupted run are ignored.  With ``teacher_identity``
    (a ``storage.model_identity``, recorded in every file), a complete file that another teacher
    made, or that names none, is a DataError naming both before anything is computed
    (``overwrite`` recomputes it instead).  A sample with only a file of the older .npz
    format is a DataError asking for ``overwrite``, which deletes the .npz once its
    replacement is written.

    Args:
      teacher_model: the teacher (PWCFlow).
      samples: FourViewSample-like objects (``name``, ``paths`` = 4 image files).
      out_dir: the targets folder (``[self_supervision] targets_dir``).
      alpha1, alpha2: fb-check tolerances of the confidence maps.
      teacher_identity: what the teacher is (``storage.model_identity`` of its checkpoint), or None.
      compiled: run the teacher in a tf.function; None = only for more than
        COMPILE_THRESHOLD samples (tracing the 12-pair forward costs tens of seconds on a
        CPU, more than eager execution saves on a handful of samples).
      size: the teacher's inference size (h, w) (see :func:`compute_targets`; recorded in
        each file's meta as ``inference_size``); None = the images' own size.
    Returns:
      {"written": n, "skipped": n, "total": n, "clipped": pixels outside the PNG's range}.
    """
    from tqdm import tqdm

    samples = list(samples)
    if not samples:
        raise DataError("generate-targets: no training samples")
    names = [s.name for s in samples]
    if len(set(names)) != len(names):
        raise DataError("generate-targets: sample names are not unique")
    refusal = None if overwrite else older_format_refusal(out_dir, names)
    if refusal:
        raise DataError(refusal)
    settings = targets_settings(alpha1, alpha2, size)
    redone = {}  # sample name: why its complete file is made again
    todo = [s for s in samples
            if overwrite or not _reusable(targets_path(out_dir, s.name), s, teacher_identity, out_dir,
                                          settings, redone)]
    make_folder(out_dir)
    if redone and log:
        name, why = next(iter(redone.items()))
        log(f"generate-targets: redoing {len(redone)} complete file(s) made otherwise (e.g. {name}: {why})")

    def run(views):
        return compute_targets(teacher_model, tf.unstack(views[tf.newaxis], axis=1), alpha1, alpha2,
                               size)

    if compiled is None:
        compiled = len(samples) > COMPILE_THRESHOLD
    if compiled:
        run = tf.function(run, reduce_retracing=True)

    written, skipped, clipped = 0, len(samples) - len(todo), 0
    bar = tqdm(todo, disable=not progress, unit="sample", desc="generate-targets",
               dynamic_ncols=True)
    for sample in bar:
        path = targets_path(out_dir, sample.name)
        views = _load_sample_images(sample)
        flows, masks = run(tf.constant(views))
        meta = {"sample": sample.name, "dataset": getattr(sample, "dataset", ""),
                "made_by": made_by(teacher_identity, settings, sample.paths)}
        clipped += write_targets_file(path, {p: f[0].numpy() for p, f in flows.items()},
                                    {p: m[0].numpy() for p, m in masks.items()}, meta)
        _remove_older_file(out_dir, sample.name)
        written += 1
    bar.close()
    if log:
        log(f"generate-targets: wrote {written}, skipped {skipped} complete, of {len(samples)}")
        if clipped:
            log(clipped_note(clipped))
    return {"written": written, "skipped": skipped, "total": len(samples), "clipped": clipped}


def generate_targets_from_checkpoint(checkpoint: str, samples: Iterable, out_dir: str,
                                     **options) -> Dict[str, int]:
    """:func:`generate_targets` of the teacher in ``checkpoint`` (a run, model folder, TF2 or
    TF1 checkpoint; ``networks.model_io.load_two_frame_model``), each file recording that
    checkpoint's identity (``storage.model_identity``), so that another teacher's files are
    refused.  ``options``: those of :func:`generate_targets` (alpha1, alpha2, overwrite, ...)."""
    model = load_two_frame_model(checkpoint, "generate-targets")
    return generate_targets(model, samples, out_dir, teacher_identity=model_identity(checkpoint),
                            **options)


def clipped_note(clipped: int) -> str:
    """The line that says how many target pixels the format could not hold."""
    return (f"generate-targets: {clipped} target pixels had a flow outside [{FLOW_MIN:g}, {FLOW_MAX:g}] px "
            "or not finite: stored clipped and marked not confident (never a target)")


def _remove_older_file(out_dir: str, name: str) -> None:
    try:
        os.remove(os.path.join(out_dir, name + OLDER_SUFFIX))
    except FileNotFoundError:
        pass


def other_dataset_refusal(meta: dict, sample, path: str) -> Optional[str]:
    """The one line refusing a targets file whose meta names another dataset than its sample's
    (files are keyed by the sample name, which starts with the dataset); None when it matches or
    the file predates the key."""
    recorded, wanted = meta.get("dataset"), getattr(sample, "dataset", "")
    if recorded is None or recorded == wanted:
        return None
    return (f"{path} holds the teacher targets of a {recorded} sample, not of {wanted} "
            f"sample {sample.name}: give generate-targets --overwrite, or another targets folder")


def targets_settings(alpha1: float, alpha2: float, size: Optional[Tuple[int, int]]) -> dict:
    """The settings that change a sample's targets (its record's ``settings``)."""
    return {"alpha1": float(alpha1), "alpha2": float(alpha2), "inference_size": list(size) if size else None}


def _reusable(path: str, sample, teacher_identity: Optional[dict], out_dir: str, settings: dict,
              redone: dict) -> bool:
    """Whether the complete file of ``sample`` can be kept (if not, and it was whole, why goes
    into ``redone``); DataError when another teacher made it."""
    meta = complete_meta(path, verify=True)
    refusal = meta and other_dataset_refusal(meta, sample, path)
    if refusal:
        raise DataError(refusal)
    if meta is None or (meta.get("height"), meta.get("width")) != sample_size(sample):
        return False  # missing, cut, damaged, or made from frames of another size: redone
    if teacher_identity and not same_model(recorded_teacher(meta), teacher_identity):
        raise DataError(f"{out_dir} holds teacher targets made by {maker_of(meta)}, not by "
                        f"{describe_identity(teacher_identity)} (e.g. {os.path.basename(path)}): give "
                        "--overwrite to recompute them, or another --out")
    changed = differences(meta.get("made_by"), made_by(teacher_identity, settings, sample.paths))
    if changed:
        redone[sample.name] = describe_differences(changed)
    return not changed


# check_targets reads the zip directory and meta of every file (a truncated file has no zip
# directory, so this catches it), and decodes every PNG only for a set of at most
# FULL_READ_MAX_SAMPLES samples: a KITTI sample is 12 PNGs of 375x1242, and damage inside a
# complete file is rare.  For a larger set the training loop catches the read error, saves a
# checkpoint and names the file with find_unreadable_targets.
FULL_READ_MAX_SAMPLES = 64


def find_unreadable_targets(samples: Iterable, targets_dir: str) -> Optional[str]:
    """Read every sample's targets file in full; the DataError message of the first bad one, or None."""
    for s in samples:
        try:
            read_target_arrays(targets_path(targets_dir, s.name))
        except DataError as e:
            return str(e)
    return None


def check_targets(samples: Iterable, targets_dir: str, teacher_identity: Optional[dict] = None) -> None:
    """DataError naming the first few samples whose targets file is missing, incomplete or of
    another size than its images; with ``teacher_identity`` (``storage.model_identity`` of
    ``[self_supervision] teacher_checkpoint``) also when a file records another teacher."""
    if not targets_dir:
        raise DataError("[self_supervision] targets_dir is empty: set it to the generate-targets "
                        "output, or use targets_mode = online")
    samples = list(samples)
    metas = [(s, complete_meta(targets_path(targets_dir, s.name))) for s in samples]
    missing = [s.name for s, meta in metas if meta is None]
    refusal = older_format_refusal(targets_dir, missing)
    if refusal:
        raise DataError(refusal)
    if missing:
        shown = ", ".join(missing[:5]) + (f" ... ({len(missing)} in all)" if len(missing) > 5 else "")
        raise DataError(f"teacher targets missing or incomplete in {targets_dir}: {shown}; "
                        f"run flow2stereo generate-targets (it resumes)")
    for s, meta in metas:
        refusal = other_dataset_refusal(meta, s, targets_path(targets_dir, s.name))
        if refusal:
            raise DataError(refusal)
        size = sample_size(s)
        if (meta.get("height"), meta.get("width")) != size:
            raise DataError(f"the teacher targets of sample {s.name} in {targets_dir} are {meta.get('width')}x"
                            f"{meta.get('height')} but its images are {size[1]}x{size[0]}; rerun "
                            "flow2stereo generate-targets (it redoes them)")
        recorded = recorded_teacher(meta)
        if teacher_identity and recorded and not same_model(recorded, teacher_identity):
            raise DataError(f"the teacher targets in {targets_dir} were made by {maker_of(meta)}, but "
                            f"[self_supervision] teacher_checkpoint is {describe_identity(teacher_identity)}; "
                            "regenerate them (flow2stereo generate-targets --overwrite) or set "
                            "teacher_checkpoint to the teacher that made them")
    bad = find_unreadable_targets(samples, targets_dir) if len(samples) <= FULL_READ_MAX_SAMPLES else None
    if bad:
        raise DataError(f"{bad}; delete it and rerun flow2stereo generate-targets (it resumes)")
