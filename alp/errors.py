"""Errors a user causes (bad name, key, value or file) or meets (a full disk, a read-only
path). The CLI prints them as one line."""
from __future__ import annotations

import errno
import os
from pathlib import Path


class UserError(ValueError):
    """A bad input; its message names the bad value and what would be valid."""


# What an OSError at the edges (writing outputs, reading inputs) means, and what to do about it.
_OS_ERRORS = {
    errno.ENOSPC: ("no space left on the device", "free some space"),
    errno.EDQUOT: ("the disk quota is exceeded", "free some space"),
    errno.EROFS: ("the file system is read-only", "pick a writable path"),
    errno.EACCES: ("permission denied", "pick a path you may write (or read), or change its permissions"),
    errno.EPERM: ("operation not permitted", "pick a path you may write (or read), or change its permissions"),
    errno.ENOENT: ("no such file or directory", "check the path (a folder in it may be missing)"),
    errno.ENOTDIR: ("a part of the path is a file, not a folder", "check the path"),
    errno.EISDIR: ("it is a folder, not a file", "give a file's path"),
    errno.EIO: ("input/output error", "check the disk"),
}


def os_error_message(e: OSError, resume_hint: str = "") -> str:
    """One line for an OSError: the path, what went wrong, what to do; ``resume_hint`` (e.g.
    "then rerun with --resume") is added for errors that freeing space or a fix of the path cures."""
    path = e.filename if e.filename is not None else None
    what, todo = _OS_ERRORS.get(e.errno, (e.strerror or type(e).__name__, "check the path"))
    where = f"{path}: " if path is not None else ""
    if e.filename2 is not None:
        where = f"{path} -> {e.filename2}: "
    hint = f", {resume_hint}" if resume_hint and e.errno in (errno.ENOSPC, errno.EDQUOT) else ""
    return f"{where}{what} (errno {e.errno}, {errno.errorcode.get(e.errno, '?')}); {todo}{hint}"


def check_writable_dir(path: str | os.PathLike, what: str) -> None:
    """Raise a one-line UserError unless files can be written in the folder ``path``, or, while
    it does not exist, in the nearest existing folder above it, where it would be made.

    A probe file of one byte is written there and removed, so that a read-only mount, a
    missing permission (also for root, on a read-only file system) or a full disk shows now,
    before a command writes anything; the folder itself is not created."""
    path = Path(path)
    probe_dir = path
    while not probe_dir.exists() and probe_dir != probe_dir.parent:
        probe_dir = probe_dir.parent
    if not probe_dir.is_dir():
        raise UserError(f"{what} {path}: cannot write there ({probe_dir} is not a folder)")
    probe = probe_dir / f".alp-write-probe-{os.getpid()}"
    try:
        fd = os.open(probe, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.write(fd, b"\0")
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as e:
        e.filename = str(probe_dir)
        raise UserError(f"{what} {path}: cannot write there: {os_error_message(e)}") from None
    finally:
        try:
            os.unlink(probe)
        except OSError:
            pass
