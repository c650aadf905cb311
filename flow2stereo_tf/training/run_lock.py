"""One training process per run folder: a lock file that says who holds it.

Two ``flow2stereo train`` into one ``--out`` would resume from each other's checkpoints,
overwrite config.ini and interleave metrics.jsonl.  :func:`lock_run_folder` takes an
exclusive ``fcntl.flock`` on ``<run folder>/train.lock`` and writes the holder (pid, host,
start time) into it:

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
from dataclasses import dataclass
from typing import Callable, Optional

from flow2stereo_tf.atomic import pid_alive
from flow2stereo_tf.errors import RunFolderInUse
from flow2stereo_tf.storage.names import LOCK_FILENAME

_NO_FLOCK = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)
_HELD = (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)


@dataclass
class RunLock:
    """The held lock of a run folder; :meth:`release` (or ``with``) gives it back."""

    path: str
    fd: Optional[int]

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            os.ftruncate(self.fd, 0)
        finally:
            os.close(self.fd)  # closing drops the flock
            self.fd = None

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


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


def _in_use(folder: str, holder: Optional[dict], path: str) -> RunFolderInUse:
    who = f"pid {holder['pid']}" if holder else "another process"
    detail = f" ({_describe(holder)})" if holder else ""
    return RunFolderInUse(f"run folder {folder} is in use by {who}{detail}; wait for it to end, "
                          f"or train into another --out (lock file {path})")


def lock_run_folder(folder: str, log: Callable[[str], None]) -> RunLock:
    """Take the run folder ``folder`` (created if missing) for this process.

    Raises:
      RunFolderInUse: a live process holds it.
    """
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, LOCK_FILENAME)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            flock = True
        except OSError as e:
            if e.errno in _HELD:
                raise _in_use(folder, read_holder(fd), path) from None
            if e.errno not in _NO_FLOCK:
                raise
            flock = False
        me = {"pid": os.getpid(), "host": socket.gethostname()}
        previous = read_holder(fd)
        if previous and (previous["pid"], previous.get("host")) != (me["pid"], me["host"]):
            if not flock and (previous.get("host") != me["host"] or pid_alive(previous["pid"])):
                raise _in_use(folder, previous, path)
            log(f"taking over run folder {folder}: its lock was left by {_describe(previous)}, "
                "which is no longer running")
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, holder_text(me["pid"], me["host"], time.time()).encode("utf-8"))
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        raise
    return RunLock(path, fd)
