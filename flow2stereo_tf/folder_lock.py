"""One writing process per folder: a lock file inside it that says who holds it.

Two ``flow2stereo train`` into one ``--out`` would resume from each other's checkpoints,
overwrite config.ini and interleave metrics.jsonl; two ``flow2stereo predict`` into one
``--out`` would both pass the maker check and write every frame twice.  :func:`lock_folder`
takes an exclusive ``fcntl.flock`` on ``<folder>/<lock file>`` (``storage.names``:
``train.lock``, ``predict.lock``) and writes the holder (pid, host, start time) into it:

* the kernel drops the flock when its process dies, however it dies (kill -9 included),
  so a lock left behind is free by construction; its text then names a dead writer, and
  the taker logs that it takes the folder over;
* where the file system has no flock (some network mounts: ENOLCK, EOPNOTSUPP), the
  text decides: a live pid on this host holds the folder, a dead one is stale, and a
  pid on another host cannot be checked, so the folder counts as in use.

The file is emptied, not deleted, on release: deleting it would let a process that had
opened the old file lock an unlinked inode while a third locks a new one.
"""
from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from dataclasses import dataclass, field
from typing import Callable, List, Optional, Type

from flow2stereo_tf.atomic import make_folder, pid_alive
from flow2stereo_tf.errors import FolderInUse

__all__ = ["FolderLock", "lock_folder", "holder_text", "read_holder"]

_NO_FLOCK = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)
_HELD = (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)


@dataclass
class FolderLock:
    """The held lock of a folder; :meth:`release` (or ``with``) gives it back.

    ``created``: the folders :func:`lock_folder` created, deepest first.  A ``with`` block
    that fails while the folder holds nothing but the lock file removes them again, so a
    command that fails before writing leaves nothing behind.  (This deletes a lock file,
    which the module docstring warns of: only a second writer started into the same new
    folder in the instant after the first failed could lose its folder, and it then fails
    with an error instead of writing beside another.)"""

    path: str
    fd: Optional[int]
    created: List[str] = field(default_factory=list)

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.ftruncate(self.fd, 0)
        finally:
            os.close(self.fd)  # closing drops the flock
            self.fd = None

    def __enter__(self) -> "FolderLock":
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.release()
        folder = os.path.dirname(self.path)
        if exc_type is None or not self.created or os.listdir(folder) != [os.path.basename(self.path)]:
            return
        os.remove(self.path)
        for made in self.created:
            if os.path.isdir(made) and not os.listdir(made):
                os.rmdir(made)


def _missing_folders(folder: str) -> List[str]:
    """The folders from ``folder`` up that do not exist yet, deepest first."""
    missing, path = [], os.path.abspath(folder)
    while not os.path.exists(path):
        missing.append(path)
        path = os.path.dirname(path)
    return missing


def holder_text(pid: int, host: str, started: float) -> str:
    return json.dumps({"pid": int(pid), "host": host, "started": float(started)})


def read_holder(fd: int) -> Optional[dict]:
    """The holder recorded in the lock file, or None (empty or unreadable text)."""
    os.lseek(fd, 0, os.SEEK_SET)
    text = os.read(fd, 4096).decode("utf-8", "replace")
    try:
        holder = json.loads(text)
        return holder if isinstance(holder, dict) and isinstance(holder.get("pid"), int) else None
    except ValueError:
        return None


def _describe(holder: dict) -> str:
    started = time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(holder.get("started", 0)))
    return f"pid {holder['pid']} on {holder.get('host', '?')}, started {started}"


def _in_use(folder: str, holder: Optional[dict], path: str, error: Type[FolderInUse],
            what: str, hint: str) -> FolderInUse:
    who = f"pid {holder['pid']}" if holder else "another process"
    detail = f" ({_describe(holder)})" if holder else ""
    return error(f"{what} {folder} is in use by {who}{detail}; wait for it to end, or {hint} "
                 f"(lock file {path})")


def lock_folder(folder: str, filename: str, log: Callable[[str], None],
                error: Type[FolderInUse] = FolderInUse,
                what: str = "output folder", hint: str = "write into another --out") -> FolderLock:
    """Take ``folder`` (created if missing) for this process, by its lock file ``filename``;
    used as a context manager, a failed block that wrote nothing removes what it created.

    Raises:
      error (a :class:`~flow2stereo_tf.errors.FolderInUse`): a live process holds it; the
        message names the folder as ``what`` and ends with what to do instead (``hint``).
    """
    created = _missing_folders(folder)
    make_folder(folder)  # a folder that cannot be made is one line (OutputError)
    path = os.path.join(folder, filename)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            flock = True
        except OSError as e:
            if e.errno in _HELD:
                raise _in_use(folder, read_holder(fd), path, error, what, hint) from None
            if e.errno not in _NO_FLOCK:
                raise
            flock = False
        me = {"pid": os.getpid(), "host": socket.gethostname()}
        previous = read_holder(fd)
        if previous and (previous["pid"], previous.get("host")) != (me["pid"], me["host"]):
            if not flock and (previous.get("host") != me["host"] or pid_alive(previous["pid"])):
                raise _in_use(folder, previous, path, error, what, hint)
            log(f"taking over {what} {folder}: its lock was left by {_describe(previous)}, "
                "which is no longer running")
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, holder_text(me["pid"], me["host"], time.time()).encode("utf-8"))
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        raise
    return FolderLock(path, fd, created)
