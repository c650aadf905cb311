"""Files in, files out: what ``flow2stereo predict`` does with an image pair or stereo sequences.

One pair (``IMG1 IMG2``) writes today's files into OUT::

    flow.flo  flow.png  flow_color.png  [disparity.png  disparity_color.png]   (with stereo=True)
    [disparity.pfm]                                   (with disparity_pfm=True too)

and its ``predict.json`` (the model, the settings, stereo or not, the two images' contents): a
rerun into OUT made otherwise is refused unless ``overwrite``, which removes the old files first.

A stereo sequence (a folder holding left/ and right/, several such folders, or a left and a
right folder; frames as in ``data/stereo_folders``) writes, for every frame t of the left view::

    flow/<t>.flo  flow/<t>.png  flow_color/<t>.png     the flow left t -> left t+1 (not for the last frame)
    disparity/<t>.png  disparity_color/<t>.png          from the flow left t -> right t
    [disparity/<t>.pfm]                                 the same disparity in float32 (disparity_pfm=True)

into OUT (one sequence) or OUT/<sequence>/ (several).  Every file is written under a temporary
name and renamed into place, so a file that exists is complete; a frame whose files all exist
is skipped, so a killed run resumes where it stopped, if its ``predict.json``
(:mod:`~flow2stereo_tf.serving.predict_record`) names the same model and settings.  The flow
format is data.io's (.flo: Middlebury, .png: KITTI 16-bit); disparity comes from
``views.disparity_from_flow``.

The stereo model assumes rectified cameras: rows aligned, disparity purely horizontal.  The
net's left -> right flow still has a vertical component, and its mean |v| is the check
reported (:data:`RECTIFICATION_TOLERANCE`): much above zero, the pair is not rectified.  Its
mean u is minus the mean disparity: above :data:`SWAP_TOLERANCE`, left and right look swapped.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import tensorflow as tf
from tqdm import tqdm

from flow2stereo_tf.atomic import check_out_dir, remove_stale_temporaries
from flow2stereo_tf.data.image_files import check_frame, misnamed_note, named_format
from flow2stereo_tf.data.io import (
    read_image,
    write_disp_png,
    write_flo,
    write_flow_png,
    write_image,
    write_pfm,
)
from flow2stereo_tf.data.stereo_folders import (
    LEFT,
    RIGHT,
    FolderFrameWarning,
    StereoFrame,
    find_sequences,
    is_sequence,
    sequence_frames,
)
from flow2stereo_tf.errors import ConfigError, DataError, ShapeError
from flow2stereo_tf.folder_lock import lock_folder
from flow2stereo_tf.hardware import explain, resolve_precision
from flow2stereo_tf.networks.model_io import load_two_frame_model
from flow2stereo_tf.serving.predict import check_inference_size, predict_flow
from flow2stereo_tf.serving.predict_record import check_folder, claim_folder, predict_maker
from flow2stereo_tf.storage.identity import model_identity
from flow2stereo_tf.storage.names import PREDICT_LOCK_FILENAME
from flow2stereo_tf.views import disparity_from_flow
from flow2stereo_tf.visualize import disparity_to_color, flow_to_color

# Mean |v| (pixels) of the left -> right flow above which the pair is reported as not rectified.
RECTIFICATION_TOLERANCE = 1.0
# Mean u (pixels) of the left -> right flow above which the views are reported as swapped: seen
# from the left camera a point of the right image lies to the left (u = -d <= 0).
SWAP_TOLERANCE = 0.5
FLOW_KINDS = ("flo", "flow_png", "flow_color")
DISPARITY_KINDS = ("disp_png", "disp_color")
# The float disparity (PFM, written on request): the 16-bit PNG clips at 255.996 px in 1/256 steps.
PFM_KIND = "disp_pfm"
_SEQUENCE_FILES = {"flo": ("flow", ".flo"), "flow_png": ("flow", ".png"), "flow_color": ("flow_color", ".png"),
                   "disp_png": ("disparity", ".png"), "disp_color": ("disparity_color", ".png"),
                   PFM_KIND: ("disparity", ".pfm")}
_PAIR_FILES = {"flo": "flow.flo", "flow_png": "flow.png", "flow_color": "flow_color.png",
               "disp_png": "disparity.png", "disp_color": "disparity_color.png", PFM_KIND: "disparity.pfm"}


# ----------------------------------------------------------------------------- writing
def _make_dirs(path: str) -> None:
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise DataError(f"cannot create the output folder {path}: {e.strerror or e}") from None


def write_flow_files(paths: Dict[str, str], flow: np.ndarray) -> None:
    """flow [H, W, 2] as .flo, KITTI PNG and colour image at ``paths["flo" | "flow_png" | "flow_color"]``.

    Each file is encoded in memory and written whole or not at all (``atomic.write_bytes``):
    a killed run or a full disk never leaves a half-written file under its name.
    """
    write_flo(paths["flo"], flow)
    write_flow_png(paths["flow_png"], flow)
    write_image(paths["flow_color"], flow_to_color(flow))


def write_disparity_files(paths: Dict[str, str], disparity: np.ndarray) -> None:
    """disparity [H, W] as KITTI PNG (negative or non-finite: invalid) and colour image, and as
    float32 PFM where ``paths`` names one."""
    d = np.asarray(disparity, np.float32)
    write_disp_png(paths["disp_png"], d, valid=np.isfinite(d) & (d >= 0))
    write_image(paths["disp_color"], disparity_to_color(d))
    if PFM_KIND in paths:
        write_pfm(paths[PFM_KIND], d)


def disparity_kinds(pfm: bool) -> Tuple[str, ...]:
    return DISPARITY_KINDS + ((PFM_KIND,) if pfm else ())


def pair_output_paths(out_dir: str, stereo: bool, pfm: bool = False) -> Dict[str, str]:
    kinds = FLOW_KINDS + (disparity_kinds(pfm) if stereo else ())
    return {k: os.path.join(out_dir, _PAIR_FILES[k]) for k in kinds}


def frame_output_paths(out_dir: str, stem: str, kinds: Sequence[str]) -> Dict[str, str]:
    return {k: os.path.join(out_dir, _SEQUENCE_FILES[k][0], stem + _SEQUENCE_FILES[k][1]) for k in kinds}


# ----------------------------------------------------------------------------- inference
def mean_abs_vertical(flow_l2r) -> float:
    """Mean |v| in pixels of left -> right flow(s) [..., 2]: about 0 for a rectified pair."""
    return float(np.mean(np.abs(np.asarray(flow_l2r)[..., 1])))


def rectification_warning(mean_abs_v: float) -> Optional[str]:
    """A warning line when the left -> right flow is too vertical for rectified cameras, else None."""
    if mean_abs_v <= RECTIFICATION_TOLERANCE:
        return None
    return (f"warning: the left -> right flow has a mean vertical component |v| of {mean_abs_v:.2f} px "
            f"(> {RECTIFICATION_TOLERANCE:g}): the images look unrectified (rows not aligned), "
            "so the disparity (horizontal only) is not reliable; rectify the pair first")


def mean_horizontal(flow_l2r) -> float:
    """Mean u in pixels of left -> right flow(s) [..., 2]: minus the mean disparity, <= 0."""
    return float(np.mean(np.asarray(flow_l2r)[..., 0]))


def swap_warning(mean_u: float) -> Optional[str]:
    """A warning line when the left -> right flow points right on average, else None."""
    if mean_u <= SWAP_TOLERANCE:
        return None
    return (f"warning: the left -> right flow points right on average (mean u {mean_u:+.2f} px, a "
            "negative disparity): the left and right views look swapped; give the left camera's "
            "frames as left (the folder left/, or the first of the two)")


class FlowRunner:
    """``predict_flow`` of one model at one inference size, as the pair form and the evaluation
    run it (``serving.predict.run_infer_flow``: the first pairs eager, then one traced graph), so
    a frame gets their numbers up to the batch's and the graph's rounding."""

    def __init__(self, model, size: Optional[Tuple[int, int]] = None, resize_method: str = "bilinear"):
        self.model, self.size, self.resize_method = model, size, resize_method

    def __call__(self, first: np.ndarray, second: np.ndarray) -> np.ndarray:
        """uint8 [B, H, W, 3] x2 -> float32 [B, H, W, 2]."""
        return predict_flow(self.model, first, second, size=self.size, resize_method=self.resize_method)


def disparity_of(flow_l2r: np.ndarray) -> np.ndarray:
    """[B, H, W, 2] left -> right flow -> [B, H, W] disparity (views.disparity_from_flow)."""
    return disparity_from_flow(tf.constant(flow_l2r)).numpy()[..., 0]


# ----------------------------------------------------------------------------- one pair
@dataclass
class PairJob:
    image1: np.ndarray
    image2: np.ndarray
    out_dir: str
    stereo: bool
    pfm: bool = False


def prepare_pair(image1: str, image2: str, out_dir: str, stereo: bool, pfm: bool = False) -> PairJob:
    """Read and check the two images (DataError / ShapeError naming them) before any model is loaded."""
    a, b = read_image(image1), read_image(image2)
    if a.shape != b.shape:
        raise ShapeError(f"{image1} is {a.shape[1]}x{a.shape[0]} but {image2} is {b.shape[1]}x{b.shape[0]}")
    return PairJob(a, b, out_dir, stereo, pfm)


def predict_pair_files(model, job: PairJob, size=None, resize_method: str = "bilinear") -> Dict[str, object]:
    """Flow (and, for a stereo pair, disparity) of one pair written into ``job.out_dir``.

    Returns {"paths": {kind: path}, "mean_abs_v": float or None (stereo only), "warning": str or None}.
    """
    _make_dirs(job.out_dir)
    flow = FlowRunner(model, size, resize_method)(job.image1[None], job.image2[None])
    paths = pair_output_paths(job.out_dir, job.stereo, job.pfm)
    write_flow_files(paths, flow[0])
    result: Dict[str, object] = {"paths": paths, "mean_abs_v": None, "warning": None, "swap_warning": None}
    if job.stereo:
        write_disparity_files(paths, disparity_of(flow)[0])
        result["mean_abs_v"] = mean_abs_vertical(flow)
        result["warning"] = rectification_warning(result["mean_abs_v"])
        result["swap_warning"] = swap_warning(mean_horizontal(flow))
    return result


# ----------------------------------------------------------------------------- sequences
@dataclass
class FrameTask:
    """What to compute for frame ``stem``: flow (left t -> left t+1) and / or disparity (left t -> right t)."""

    stem: str
    paths: Dict[str, str]
    flow_pair: Optional[Tuple[str, str]]
    stereo_pair: Optional[Tuple[str, str]]

    def done(self) -> bool:
        return all(os.path.exists(p) for p in self.paths.values())


@dataclass
class SequenceJob:
    name: str
    out_dir: str
    frames: List[FrameTask]
    problems: List[str] = field(default_factory=list)


def _usable(path: Optional[str], problems: List[str], seen: Dict[str, Optional[str]]) -> bool:
    """Whether a frame's header and end check out; ``seen``: path -> the format it holds (None: unusable)."""
    if path is None:
        return False
    if path not in seen:
        try:
            seen[path] = check_frame(path).format
        except DataError as e:
            problems.append(str(e))
            seen[path] = None
    return seen[path] is not None


def _frame_tasks(frames: Sequence[StereoFrame], out_dir: str, problems: List[str],
                 seen: Dict[str, Optional[str]], pfm: bool = False) -> List[FrameTask]:
    tasks = []
    for t, frame in enumerate(frames):
        if frame.left is None:
            problems.append(f"no left frame {frame.name} (only right/ has it): nothing written for it")
            continue
        if not _usable(frame.left, problems, seen):
            continue
        nxt = frames[t + 1].left if t + 1 < len(frames) else None
        flow_pair = (frame.left, nxt) if _usable(nxt, problems, seen) else None
        if frame.right is None:
            problems.append(f"no right frame {frame.name}: no disparity for it")
        stereo_pair = (frame.left, frame.right) if _usable(frame.right, problems, seen) else None
        kinds = (FLOW_KINDS if flow_pair else ()) + (disparity_kinds(pfm) if stereo_pair else ())
        if kinds:
            tasks.append(FrameTask(frame.stem, frame_output_paths(out_dir, frame.stem, kinds),
                                   flow_pair, stereo_pair))
    return tasks


def prepare_sequences(inputs: Sequence[str], out_dir: str, pfm: bool = False) -> List[SequenceJob]:
    """The sequences named by ``inputs``: [LEFT_DIR, RIGHT_DIR], or [FOLDER] holding left/ and right/
    (written into ``out_dir``) or several sequence folders (into ``out_dir/<sequence>``);
    ``pfm``: each frame's disparity also as float32 PFM.

    Lists and header-checks every frame (a missing or unreadable one is noted in ``problems``);
    reads no pixels and writes nothing.
    """
    if len(inputs) == 2:
        for p in inputs:
            if not os.path.isdir(p):
                raise DataError(f"{p} is not a folder: give a left and a right folder, or two images")
        pairs = [(os.path.basename(os.path.abspath(inputs[0])), out_dir, inputs[0], inputs[1])]
    else:
        (root,) = inputs
        pairs = [(name, out_dir if is_sequence(root) else os.path.join(out_dir, name),
                  os.path.join(folder, LEFT), os.path.join(folder, RIGHT)) for name, folder in find_sequences(root)]
    jobs, seen = [], {}
    for name, seq_out, left, right in pairs:
        problems: List[str] = []
        jobs.append(SequenceJob(name, seq_out, _frame_tasks(sequence_frames(left, right), seq_out, problems, seen, pfm),
                                problems))
    misnamed = [(p, fmt) for p, fmt in seen.items() if fmt is not None and fmt != named_format(p)]
    if misnamed:  # read by their content, as training reads them
        warnings.warn(misnamed_note(misnamed), FolderFrameWarning, stacklevel=2)
    if not any(job.frames for job in jobs):
        raise DataError(f"no stereo frames to predict in {', '.join(inputs)}"
                        + (f" ({jobs[0].problems[0]})" if jobs and jobs[0].problems else ""))
    return jobs


def frames_to_do(jobs: Sequence[SequenceJob], overwrite: bool = False) -> int:
    """How many frames of ``jobs`` still lack a file (0: a finished run; no model needed)."""
    return sum(overwrite or not t.done() for job in jobs for t in job.frames)


def _outputs(job: SequenceJob) -> List[str]:
    """Every file of the job's frames, with the PFM disparity whether asked for or not: an
    --overwrite removes an earlier run's PFM too, never leaving it beside another model's PNGs."""
    pfm = [frame_output_paths(job.out_dir, t.stem, (PFM_KIND,))[PFM_KIND]
           for t in job.frames if t.stereo_pair and PFM_KIND not in t.paths]
    return [p for t in job.frames for p in t.paths.values()] + pfm


def job_inputs(job: SequenceJob) -> List[str]:
    """The frame files a sequence's outputs are made from, each once, in the order first used."""
    return list(dict.fromkeys(p for t in job.frames for pair in (t.flow_pair, t.stereo_pair) if pair
                              for p in pair))


def job_root(job: SequenceJob) -> Optional[str]:
    """The folder that holds a sequence's left/ and right/ frames (their names are relative to it)."""
    paths = job_inputs(job)
    return os.path.commonpath([os.path.dirname(os.path.dirname(p)) for p in paths]) if paths else None


def check_makers(jobs: Sequence[SequenceJob], makers: Dict[str, dict], overwrite: bool = False) -> None:
    """DataError when a sequence folder holds frames another model, other settings or other frame
    contents made (``makers``: {sequence folder: ``predict_record.predict_maker``}); before any
    model is loaded or anything is written."""
    for job in jobs:
        check_folder(job.out_dir, _outputs(job), makers[job.out_dir], overwrite)


def _open_outputs(job: SequenceJob) -> None:
    for kind in sorted({_SEQUENCE_FILES[k][0] for t in job.frames for k in t.paths}):
        _make_dirs(os.path.join(job.out_dir, kind))
        remove_stale_temporaries(os.path.join(job.out_dir, kind))  # of a killed earlier run


def _run_batch(runner: FlowRunner, batch: List[FrameTask], totals: Dict[str, float],
               problems: List[str], unreadable: Dict[str, str]) -> set:
    """Infer every pair of a few frames in as few calls as their sizes allow, then write them.

    ``unreadable``: path -> why, of the images that failed to decode (each reported once).
    Returns the ``id`` of every task that got files.
    """
    images: Dict[str, np.ndarray] = {}
    work = []  # (task, kind, pair)
    for task in batch:
        for kind, pair in (("flow", task.flow_pair), ("stereo", task.stereo_pair)):
            if pair is None or any(p in unreadable for p in pair):
                continue
            try:
                for p in pair:
                    if p not in images:
                        images[p] = read_image(p)
            except DataError as e:
                unreadable[p] = str(e)
                problems.append(str(e))
                continue
            if images[pair[0]].shape != images[pair[1]].shape:
                problems.append(f"{pair[1]} is not the size of {pair[0]}: no {kind} for frame {task.stem}")
                continue
            work.append((task, kind, pair))
    by_size: Dict[tuple, list] = {}
    for item in work:
        by_size.setdefault(images[item[2][0]].shape, []).append(item)
    wrote = set()
    for items in by_size.values():
        flows = runner(np.stack([images[p[0]] for _, _, p in items]), np.stack([images[p[1]] for _, _, p in items]))
        stereo = [k for k, (_, kind, _) in enumerate(items) if kind == "stereo"]
        disparities = dict(zip(stereo, disparity_of(flows[stereo]))) if stereo else {}
        for k, (task, kind, _) in enumerate(items):
            if kind == "flow":
                write_flow_files(task.paths, flows[k])
            else:
                write_disparity_files(task.paths, disparities[k])
                totals["abs_v"] += float(np.abs(flows[k][..., 1]).sum())
                totals["u"] += float(flows[k][..., 0].sum())
                totals["pixels"] += flows[k][..., 1].size
            wrote.add(id(task))
    return wrote


def predict_sequences(model, jobs: Sequence[SequenceJob], size=None, resize_method: str = "bilinear",
                      batch_size: int = 4, progress: bool = True, maker: Optional[Dict[str, dict]] = None,
                      overwrite: bool = False) -> Dict[str, object]:
    """Flow and disparity files for every frame of ``jobs`` (see the module docstring).

    ``maker`` ({sequence folder: ``predict_record.predict_maker``}) is recorded in every sequence
    folder before its first frame; ``overwrite`` recomputes every frame (after removing the old ones).

    Returns {"written" (frames complete now), "partial" (some of their files written now),
    "failed" (none written: see the problems), "skipped" (complete before), "frames",
    "problems" (one line each, each once), "mean_abs_v" (over the stereo pairs computed now,
    None if none), "warning" (rectification), "swap_warning" (left and right swapped)}.
    """
    if batch_size < 1:
        raise ShapeError(f"batch size must be at least 1, got {batch_size}")
    for job in jobs:
        _open_outputs(job)
        if maker is not None:
            claim_folder(job.out_dir, _outputs(job), maker[job.out_dir], overwrite)
    runner = FlowRunner(model, size, resize_method)
    totals = {"abs_v": 0.0, "u": 0.0, "pixels": 0}
    problems = [p for job in jobs for p in job.problems]
    unreadable: Dict[str, str] = {}
    tasks = [t for job in jobs for t in job.frames]
    todo = [t for t in tasks if overwrite or not t.done()]
    wrote = set()
    with tqdm(total=len(tasks), initial=len(tasks) - len(todo), unit="frame", desc="predict",
              disable=not progress) as bar:
        for start in range(0, len(todo), batch_size):
            batch = todo[start:start + batch_size]
            wrote |= _run_batch(runner, batch, totals, problems, unreadable)
            bar.update(len(batch))
    written = sum(t.done() for t in todo)
    partial = sum(id(t) in wrote and not t.done() for t in todo)
    pixels = totals["pixels"]
    mean_v = totals["abs_v"] / pixels if pixels else None
    return {"written": written, "partial": partial, "failed": len(todo) - written - partial,
            "skipped": len(tasks) - len(todo), "frames": len(tasks), "problems": list(dict.fromkeys(problems)),
            "mean_abs_v": mean_v, "warning": rectification_warning(mean_v) if pixels else None,
            "swap_warning": swap_warning(totals["u"] / pixels) if pixels else None}


# ----------------------------------------------------------------------------- the one call
@dataclass(frozen=True)
class PredictOptions:
    """How :func:`predict_to_files` predicts.

    stereo: read a pair as (left, right) and also write its disparity (sequences always do);
    size: the inference (H, W), multiples of 64; None or (0, 0): each pair's size rounded up;
    resize_method: "bilinear" or "nearest" (``[eval] resize_method``);
    precision: "auto" (this machine's choice, ``hardware``) or a dtype policy;
    batch_size: frames of a sequence per network call;
    disparity_pfm: also write each disparity as float32 PFM (no 255.996 px clip, no 1/256 steps);
    overwrite: recompute every frame of a sequence folder, or a pair's files, after removing the
      old ones (else keep the complete frames, when the same model, settings and frame contents
      made them, and refuse other makers);
    progress: a progress bar for sequences;
    log: where the resolved precision and why is told (None: not told).
    """

    stereo: bool = False
    size: Optional[Tuple[int, int]] = None
    resize_method: str = "bilinear"
    precision: str = "auto"
    batch_size: int = 4
    disparity_pfm: bool = False
    overwrite: bool = False
    progress: bool = True
    log: Optional[Callable[[str], None]] = None


@dataclass
class PredictResult:
    """What :func:`predict_to_files` did.

    kind: "pair" or "sequences"; precision: the resolved precision; paths: {kind: path} of a
    pair's files; frames, written, skipped, partial, failed: a sequence run's frame counts
    (written: complete now; skipped: complete before; partial: some files written; failed: none,
    see problems); problems: one line each; mean_abs_v: the rectification check of the stereo
    pairs computed (None: none); warning, swap_warning: not rectified, left and right swapped.
    """

    kind: str
    precision: str
    paths: Dict[str, str] = field(default_factory=dict)
    frames: int = 0
    written: int = 0
    skipped: int = 0
    partial: int = 0
    failed: int = 0
    problems: List[str] = field(default_factory=list)
    mean_abs_v: Optional[float] = None
    warning: Optional[str] = None
    swap_warning: Optional[str] = None

    @property
    def already_complete(self) -> bool:
        """A sequence run with nothing left to do (no model was loaded)."""
        return self.kind == "sequences" and self.skipped == self.frames


def predict_to_files(checkpoint: str, inputs: Sequence[str], out: str,
                     options: PredictOptions = PredictOptions()) -> PredictResult:
    """Flow (and disparity) files for an image pair or stereo sequences: ``flow2stereo predict``.

    ``checkpoint``: anything ``networks.model_io.load_two_frame_model`` reads (model folder,
    training run, SavedModel, TF2 or TF1 prefix); ``inputs``: two images, or a folder of stereo
    frames (left/ and right/, or several such folders), or a left and a right folder; ``out``:
    the output folder (created).  Every mistake in the inputs, the output folder, the options
    or a sequence folder's earlier maker is reported before the model is loaded, and a sequence
    run with every frame complete loads none.
    """
    if options.batch_size < 1:
        raise ConfigError(f"batch size must be at least 1, got {options.batch_size}")
    size = check_inference_size(*(options.size or (0, 0)))
    check_out_dir(out, "output folder")
    inputs = list(inputs)
    sequences = bool(inputs) and os.path.isdir(inputs[0])
    if sequences:
        jobs = prepare_sequences(inputs, out, options.disparity_pfm)
    elif len(inputs) != 2:
        raise ConfigError(f"{inputs[0] if inputs else 'no input'} is not a folder: give two images, "
                          "or a folder of stereo frames")
    elif options.disparity_pfm and not options.stereo:
        raise ConfigError("a disparity PFM needs a stereo pair: give --stereo (left, right)")
    else:
        pair = prepare_pair(inputs[0], inputs[1], out, options.stereo, options.disparity_pfm)
    precision = resolve_precision(options.precision, purpose="inference")
    # one writer per --out: a second predict into it would pass the maker check as well (a
    # call that fails before writing removes the folder it created)
    with lock_folder(out, PREDICT_LOCK_FILENAME, options.log or (lambda line: None),
                     hint="predict into another --out"):
        return _predict_locked(checkpoint, inputs, out, options, size, precision,
                               jobs if sequences else None, None if sequences else pair)


def _predict_locked(checkpoint: str, inputs: List[str], out: str, options: PredictOptions, size,
                    precision: str, jobs: Optional[List[SequenceJob]], pair: Optional[PairJob]
                    ) -> PredictResult:
    """:func:`predict_to_files` once its inputs are checked and ``out`` is locked."""
    sequences = jobs is not None
    if sequences:  # what made the frames a folder holds must be what would make them now
        identity = model_identity(checkpoint)
        maker = {job.out_dir: predict_maker(identity, size, options.resize_method, precision,
                                            inputs=job_inputs(job), root=job_root(job)) for job in jobs}
        check_makers(jobs, maker, options.overwrite)
        if not frames_to_do(jobs, options.overwrite):
            frames = sum(len(j.frames) for j in jobs)
            return PredictResult("sequences", precision, frames=frames, skipped=frames)
    else:  # a pair's files too: never one model's flow beside another's disparity
        maker = predict_maker(model_identity(checkpoint), size, options.resize_method, precision,
                              stereo=options.stereo, inputs=inputs)
        pair_outputs = list(pair_output_paths(out, True, pfm=True).values())
        check_folder(out, pair_outputs, maker, options.overwrite)
    if options.log is not None:
        why = explain("inference") if options.precision == "auto" else "given by --precision"
        options.log(f"predict: precision {options.precision} -> {precision}; {why}")
    model = load_two_frame_model(checkpoint, "predict", precision=options.precision)
    if sequences:
        done = predict_sequences(model, jobs, size, options.resize_method, options.batch_size,
                                 options.progress, maker=maker, overwrite=options.overwrite)
        return PredictResult("sequences", precision, **done)
    claim_folder(out, pair_outputs, maker, options.overwrite)
    return PredictResult("pair", precision, **predict_pair_files(model, pair, size, options.resize_method))
