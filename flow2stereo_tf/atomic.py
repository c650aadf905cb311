"""The one way the project writes a file: whole or not at all, under its final name.

Every writer (images, flows, teacher targets, configs, records, logs) encodes its bytes in
memory and hands them to :func:`write_bytes`, which writes them to a hidden temporary in the
target's folder (``.<name>.tmp-<pid><ext>``), checks that every byte went out (a full disk
can cut the last write short, and ``cv2.imwrite`` reports success anyway), flushes them to
the disk (fsync), only then renames the temporary onto the target, and flushes the folder
(fsync) so that the rename reaches the disk too.  A crash, a kill or a
full disk leaves either the old file or the new one, never half of one; the temporary of a
process that died is recognised by its pid (:func:`remove_stale_temporaries`).  A whole folder
is built the same way: in a temporary sibling, then swapped in (:func:`replace_folder`).
An output folder or file is checked before any work starts (:func:`check_out_dir`,
:func:`check_out_file`), so a command or a serving call that cannot write fails before it computes.

No TensorFlow here: the config, the records and the provenance write through this module.
"""
from __future__ import annotations

import errno
import io
import json
import os
import re
import shutil
from typing import Callable, Optional

from flow2stereo_tf.errors import DataError, OutputError

__all__ = ["pid_alive", "why_not_written", "write_bytes", "write_text", "write_json", "read_json", "write_npz",
           "make_folder", "remove_stale_temporaries", "replace_folder", "staging_folder", "temporary_path",
           "check_out_dir", "check_out_file"]

# .<name>.tmp-<pid><ext>: hidden, so no folder listing takes it for a frame, a record or a
# checkpoint; the pid tells whether its writer still runs; the extension is kept for tools.
_TEMPORARY = re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)(\.[A-Za-z0-9]+)?$")


def temporary_path(path: str) -> str:
    """Where :func:`write_bytes` stages ``path`` in this process (a folder written whole, e.g. an
    exported SavedModel, is staged under the same name)."""
    folder, name = os.path.split(os.path.abspath(path))
    return os.path.join(folder, f".{name}.tmp-{os.getpid()}{os.path.splitext(name)[1]}")


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this host (another user's process counts as running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: alive, but not ours
        return True
    return True


def why_not_written(error: OSError) -> str:
    """The reason of a failed write, in a few words: 'disk full (No space left on device)'."""
    reason = error.strerror or str(error)
    if error.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"disk full ({reason})"
    return reason


def _remove(path: str) -> None:
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data).cast("B")
    while view:
        written = os.write(fd, view)
        if written <= 0:  # a short write that makes no progress: the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        view = view[written:]
    size = os.fstat(fd).st_size  # before the fsync: a cut file is never flushed as if whole
    if size != len(data):
        raise OSError(errno.EIO, f"{size} of {len(data)} bytes reached the file")
    os.fsync(fd)


def write_bytes(path: str, data: bytes, what: Optional[str] = None) -> str:
    """Write ``data`` to ``path`` atomically (see the module docstring); returns ``path``.

    The folder must exist.  Raises OutputError (one line naming ``path`` and the reason, e.g. a
    full disk) when the bytes cannot all be written; then nothing is left under ``path``'s name
    but what was there before, and no temporary.
    """
    tmp = temporary_path(path)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        try:
            _write_all(fd, data)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except OSError as e:
        _remove(tmp)
        raise OutputError(f"cannot write {what + ' ' if what else ''}{path}: {why_not_written(e)}; "
                          "nothing was written under that name") from None
    except BaseException:  # Ctrl-C mid-write: no temporary left behind either
        _remove(tmp)
        raise
    _sync_folder(os.path.dirname(os.path.abspath(path)))
    return path


def _sync_folder(folder: str) -> None:
    # The rename itself reaches the disk only with the folder's own fsync; where a file
    # system cannot (some network mounts), the file is still complete, only its name may wait.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_text(path: str, text: str, what: Optional[str] = None) -> str:
    """:func:`write_bytes` of UTF-8 text."""
    return write_bytes(path, text.encode("utf-8"), what)


def write_json(path: str, value, indent: int = 1, allow_nan: bool = False, end: str = "",
               **dump_options) -> str:
    """``value`` as JSON (then ``end``) written with :func:`write_bytes`, its folder created;
    returns ``path``.  The one JSON writer of the package.

    ``allow_nan=False`` refuses NaN / infinity (not JSON): a ValueError before anything is written.
    """
    text = json.dumps(value, indent=indent, allow_nan=allow_nan, **dump_options) + end
    make_folder(os.path.dirname(os.path.abspath(path)))
    return write_text(path, text)


_REQUIRED = object()


def read_json(path: str, default=_REQUIRED):
    """The JSON value in ``path``, the one JSON reader of the package; ``default`` when the
    file does not exist (if given)."""
    if default is not _REQUIRED and not os.path.isfile(path):
        return default
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def write_npz(path: str, arrays: dict, what: Optional[str] = None) -> str:
    """``np.savez_compressed`` of ``arrays`` encoded in memory, then :func:`write_bytes`."""
    import numpy as np  # only the array writers need it
    encoded = io.BytesIO()  # a file object: np.savez would append ".npz" to a name
    np.savez_compressed(encoded, **arrays)
    make_folder(os.path.dirname(os.path.abspath(path)))
    return write_bytes(path, encoded.getvalue(), what)


def make_folder(folder: str) -> str:
    """``os.makedirs(folder, exist_ok=True)``; a failure is a one-line OutputError naming it."""
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the folder {folder}: {why_not_written(e)}") from None
    return folder


def staging_folder(out_dir: str) -> str:
    """A fresh, empty hidden folder beside ``out_dir`` to build it in (:func:`temporary_path`:
    ``.<name>.tmp-<pid>``), after removing the staged folders and files of writers that died
    there (a kill or a power cut leaves them, a rerun removes them)."""
    parent = os.path.dirname(os.path.abspath(out_dir))
    os.makedirs(parent, exist_ok=True)
    remove_stale_temporaries(parent)
    tmp = temporary_path(out_dir)
    if os.path.isdir(tmp):  # this process's own, from a call that failed
        shutil.rmtree(tmp)
    os.makedirs(tmp)
    return tmp


def replace_folder(out_dir: str, fill: Callable[[str], None]) -> str:
    """Build ``out_dir`` in :func:`staging_folder` (``fill(tmp)``), then swap it in: a crash
    leaves either the old folder or the new one, never half of one."""
    tmp = staging_folder(out_dir)
    try:
        fill(tmp)
        if os.path.isdir(out_dir):
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    finally:
        if os.path.isdir(tmp):
            shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


def remove_stale_temporaries(folder: str) -> list:
    """Delete the temporaries (files and staged folders) in ``folder`` whose writer no longer
    runs; returns their paths."""
    removed = []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        match = _TEMPORARY.match(name)
        if match and not pid_alive(int(match.group("pid"))):
            path = os.path.join(folder, name)
            try:
                if os.path.isdir(path) and not os.path.islink(path):
                    shutil.rmtree(path)
                else:
                    os.remove(path)
                removed.append(path)
            except OSError:
                pass  # gone already, or not ours to remove: harmless either way
    return removed


# ------------------------------------------------------------------ output paths, checked before any work
def _nearest_existing(path: str) -> str:
    existing = os.path.abspath(path)
    while not os.path.exists(existing):
        existing = os.path.dirname(existing)
    return existing


def check_out_dir(out: str, flag: str = "--out") -> None:
    """``out`` is a folder, or a path that can become one: DataError naming it otherwise."""
    if os.path.exists(out) and not os.path.isdir(out):
        raise DataError(f"{flag} {out} is an existing file; give a folder for the outputs")
    existing = _nearest_existing(out)
    if not os.path.isdir(existing):
        raise DataError(f"{flag} {out}: {existing} is a file, so the folder cannot be created")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise DataError(f"{flag} {out}: no permission to write in {existing}")


def check_out_file(out: str, flag: str = "--out") -> None:
    """``out`` is a file that can be written (it may exist): DataError naming it otherwise."""
    if os.path.isdir(out):
        raise DataError(f"{flag} {out} is a folder; give the file to write")
    existing = _nearest_existing(os.path.dirname(os.path.abspath(out)))
    if not os.path.isdir(existing):
        raise DataError(f"{flag} {out}: {existing} is a file, so the folder cannot be created")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise DataError(f"{flag} {out}: no permission to write in {existing}")
