"""4-view training samples from folders of rectified stereo video frames (``[data] dataset = folders``).

Layout (docs/data.md): ``ROOT`` is one sequence, holding ``left/`` and ``right/``, or holds
several sequence folders (at any depth) that each hold them::

    ROOT/left/000000.png  ROOT/right/000000.png  ...            one sequence
    ROOT/drive_1/left/...  ROOT/drive_1/right/...  ROOT/drive_2/...   several

A frame is a file name present in both ``left/`` and ``right/`` (PNG or JPEG, 8 bits, any
size; hidden names, starting with ".", are ignored).  Frames follow each other in sorted name order, numbers compared as numbers
(``f2.png`` before ``f10.png``); the sample of frames (t, t+1) is (I1, I2, I3, I4) = (left t,
right t, left t+1, right t+1), as in views.VIEWS.  A frame missing on one side, a file that
is not a complete PNG / JPEG, and a size change between two frames (or between the left and
right image of one frame) skip the samples that need them; they are reported once, by name
and with a count, as a :class:`FolderFrameWarning` (or a DataError with ``strict``).
"""
from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

from flow2stereo_tf.data import pipeline
from flow2stereo_tf.data.image_files import check_frame, is_image_file, misnamed_note, named_format
from flow2stereo_tf.data.kitti import FourViewSample, RootArg, SampleList, root_folders
from flow2stereo_tf.errors import DataError

DATASET = "folders"
LEFT, RIGHT = "left", "right"
_DIGITS = re.compile(r"(\d+)")
_SHOWN = 5  # names listed per kind of problem


class FolderFrameWarning(UserWarning):
    """Frames of a stereo folder were missing, unreadable or of another size; their samples were skipped."""


def natural_key(name: str) -> Tuple:
    """Sort key comparing the digit runs of ``name`` as numbers: f2.png < f10.png."""
    parts = tuple((0, int(part)) if part.isdigit() else (1, part.lower()) for part in _DIGITS.split(name) if part)
    return parts, name  # names equal as numbers (07 / 7) still sort one way


def is_sequence(folder: str) -> bool:
    return os.path.isdir(os.path.join(folder, LEFT)) and os.path.isdir(os.path.join(folder, RIGHT))


def find_sequences(root: str) -> List[Tuple[str, str]]:
    """[(name, folder)] of ``root`` itself or every folder under it that holds left/ and right/.

    The name is the folder's path relative to ``root`` (``root``'s own name when it is the
    sequence); sequences come in natural order of their names.
    """
    if not os.path.isdir(root):
        raise DataError(f"dataset root not found: {root}")
    if is_sequence(root):
        return [(os.path.basename(os.path.abspath(root)), root)]
    found, visited = [], set()
    for dirpath, dirnames, _ in os.walk(root, followlinks=True):
        real = os.path.realpath(dirpath)
        if real in visited:  # a link back up the tree
            dirnames[:] = []
            continue
        visited.add(real)
        if is_sequence(dirpath):
            found.append((os.path.relpath(dirpath, root), dirpath))
            dirnames[:] = []  # left/ and right/ hold frames, not sequences
        else:
            dirnames.sort()
    if not found:
        shown = ", ".join(sorted(os.listdir(root))[:5]) or "nothing"
        raise DataError(f"no stereo frames under {root}: expected {root}/left/ and {root}/right/, "
                        f"or sequence folders that each hold left/ and right/ (it holds {shown})")
    return sorted(found, key=lambda item: natural_key(item[0]))


@dataclass(frozen=True)
class StereoFrame:
    """One time step of a sequence: ``name`` (the file name) and its left / right files (None = absent)."""

    name: str
    left: Optional[str]
    right: Optional[str]

    @property
    def stem(self) -> str:
        return os.path.splitext(self.name)[0]


def sequence_frames(left_dir: str, right_dir: str) -> List[StereoFrame]:
    """Every image name in ``left_dir`` or ``right_dir``, in natural order, with its two files.

    A frame is known by its name without the extension (its samples and its predict outputs
    are named so): two files of one folder that share it (``00.jpg`` and ``00.png``) are a
    DataError naming them.
    """
    names: Dict[str, Dict[str, str]] = {}
    for side, folder in ((LEFT, left_dir), (RIGHT, right_dir)):
        for name in os.listdir(folder):
            # hidden files (macOS "._*" companions, temporaries) are not frames; a symbolic link
            # whose target is gone is one, which its reader reports (rather than a missing frame)
            path = os.path.join(folder, name)
            if is_image_file(name) and not name.startswith(".") and (os.path.isfile(path) or os.path.islink(path)):
                names.setdefault(name, {})[side] = os.path.join(folder, name)
    frames = [StereoFrame(n, names[n].get(LEFT), names[n].get(RIGHT)) for n in sorted(names, key=natural_key)]
    _check_stems(frames)
    return frames


def _check_stems(frames: Sequence[StereoFrame]) -> None:
    by_stem: Dict[Tuple[str, str], List[str]] = {}
    for frame in frames:
        for path in (frame.left, frame.right):
            if path is not None:
                by_stem.setdefault((os.path.dirname(path), frame.stem), []).append(path)
    clashes = [paths for paths in by_stem.values() if len(paths) > 1]
    if clashes:
        shown = "; ".join(" and ".join(paths) for paths in clashes[:3])
        more = f" (and {len(clashes) - 3} more)" if len(clashes) > 3 else ""
        raise DataError(f"frames that differ only in their extension: {shown}{more}; a frame is "
                        "known by its name without the extension, so rename or remove one of each")


@dataclass
class FolderReport:
    """What :func:`find_folder_samples` found, and each problem it skipped, by kind."""

    sequences: List[str] = field(default_factory=list)
    num_frames: int = 0
    problems: Dict[str, List[str]] = field(default_factory=dict)  # kind -> "file: detail"
    skipped_samples: List[str] = field(default_factory=list)
    misnamed: List[Tuple[str, str]] = field(default_factory=list)  # (file, format it holds)

    def add(self, kind: str, text: str) -> None:
        self.problems.setdefault(kind, []).append(text)

    def summary(self, separator: str = "\n  ") -> str:
        lines = [f"{len(self.skipped_samples)} sample(s) skipped in {len(self.sequences)} "
                 f"sequence(s) of stereo frames:"]
        for kind, items in self.problems.items():
            more = f" ... and {len(items) - _SHOWN} more" if len(items) > _SHOWN else ""
            lines.append(f"{kind}: {len(items)}: " + "; ".join(items[:_SHOWN]) + more)
        return separator.join(lines)


def _frame_size(frame: StereoFrame, seq: str, report: FolderReport,
                decode: bool) -> Optional[Tuple[int, int]]:
    """(H, W) of a usable frame, or None after reporting why it is not usable."""
    sizes = []
    for side, path in ((LEFT, frame.left), (RIGHT, frame.right)):
        if path is None:
            other = RIGHT if side == LEFT else LEFT
            report.add(f"missing {side} frame", f"{seq}/{side}/{frame.name} (only {other}/ has it)")
            return None
        try:
            header = check_frame(path)
        except DataError as e:
            report.add("unreadable frame", str(e))
            return None
        if header.format != named_format(path):
            report.misnamed.append((path, header.format))
        error = pipeline.decode_error(path) if decode else None
        if error:
            report.add("unreadable frame", f"cannot be decoded ({error}): {path}")
            return None
        sizes.append((header.height, header.width))
    if sizes[0] != sizes[1]:
        report.add("left and right differ in size",
                   f"{seq}/{frame.name}: left {sizes[0][1]}x{sizes[0][0]}, right {sizes[1][1]}x{sizes[1][0]}")
        return None
    return sizes[0]


def _flat(name: str) -> str:
    return name.replace(os.sep, "_").replace("/", "_")


def _scan_sequence(seq: str, folder: str, report: FolderReport, decode: bool) -> List[FourViewSample]:
    frames = sequence_frames(os.path.join(folder, LEFT), os.path.join(folder, RIGHT))
    report.num_frames += len(frames)
    sizes = [_frame_size(f, seq, report, decode) for f in frames]
    samples = []
    for t in range(len(frames) - 1):
        first, second = frames[t], frames[t + 1]
        name = f"{_flat(seq)}_{first.stem}"
        if sizes[t] is None or sizes[t + 1] is None:
            report.skipped_samples.append(name)
            continue
        if sizes[t] != sizes[t + 1]:
            (h0, w0), (h1, w1) = sizes[t], sizes[t + 1]
            report.add("size change inside a sequence",
                       f"{seq}/{second.name}: {w1}x{h1} after {w0}x{h0} at {first.name}")
            report.skipped_samples.append(name)
            continue
        paths = (first.left, first.right, second.left, second.right)  # (I1, I2, I3, I4)
        samples.append(FourViewSample(name, seq, t, paths, DATASET, ""))
    return samples


def find_folder_samples(root: RootArg, strict: bool = False) -> SampleList:
    """The 4-view samples of every sequence of stereo frames under ``root`` (see the module docstring).

    Args:
      root: a folder, or several (a list or a comma-separated string: ``kitti.root_folders``).
      strict: raise DataError instead of warning when frames had to be skipped.

    Every file's header and end are checked (PNG IHDR / IEND, JPEG SOF / EOI); a set of at
    most ``pipeline.FULL_DECODE_MAX_FILES`` files is also decoded in full, as training decodes
    it, so a damaged frame is skipped here rather than met mid-run.

    Returns:
      a SampleList (sequences in natural order, frames in natural order) whose ``.report`` is
      a :class:`FolderReport`.
    """
    roots = root_folders(root)
    sequences = [(seq if len(roots) == 1 else os.path.join(os.path.basename(os.path.abspath(r)), seq),
                  folder) for r in roots for seq, folder in find_sequences(r)]
    files = sum(len(os.listdir(os.path.join(folder, side))) for _, folder in sequences for side in (LEFT, RIGHT))
    decode = files <= pipeline.FULL_DECODE_MAX_FILES
    report = FolderReport(sequences=[seq for seq, _ in sequences])
    samples: List[FourViewSample] = []
    for seq, folder in sequences:
        samples.extend(_scan_sequence(seq, folder, report, decode))
    _check_unique(samples)
    if report.misnamed:
        warnings.warn(misnamed_note(report.misnamed), FolderFrameWarning, stacklevel=2)
    if report.problems:
        if strict:
            raise DataError(report.summary("; "))
        warnings.warn(report.summary(), FolderFrameWarning, stacklevel=2)
    if not samples:
        raise DataError(f"no pair of consecutive stereo frames under {root} "
                        f"({report.num_frames} frame(s) in {len(sequences)} sequence(s))"
                        + (f"; {report.summary('; ')}" if report.problems else ""))
    return SampleList(samples, report)


def _check_unique(samples: Sequence[FourViewSample]) -> None:
    """Sample names (<sequence path with "_" for "/">_<frame>) name the stage-2 target files, so two
    frames must not give the same one (``a/b`` + ``c`` and ``a`` + ``b_c``)."""
    seen: Dict[str, FourViewSample] = {}
    for s in samples:
        if s.name in seen:
            raise DataError(f"frames {seen[s.name].paths[0]} and {s.paths[0]} both give the sample name "
                            f"{s.name} (sequence folder and frame name joined by '_'); rename one of them")
        seen[s.name] = s
