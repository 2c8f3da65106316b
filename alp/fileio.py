"""Atomic file writes: a reader (or a resumed run after kill -9) sees the old file or the
new one, never half of one.

Every writer goes through :func:`atomic_path`: write to a temporary file beside the target
(same directory, so the rename never crosses file systems), then ``os.replace`` it over
the target, which POSIX makes atomic. The temporary file is ``NAME.tmp``, or
``NAME.PID.tmp`` with ``unique=True`` where several processes may write the same file at
once (env workers preparing one WAD: each writes its own, the last rename wins). Either
way it ends in ``.tmp``, so a dataset's cleanup of leftovers after a crash
(``alp.data.coco``) finds it. On an error the temporary file is removed and the target
is left as it was.

Writers that take a path (PIL, matplotlib, ``torch.save``) use :func:`atomic_path`;
writers that take a file object (``numpy.savez``, ``json.dump``) use :func:`atomic_open`.
"""
from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path
from typing import IO, Any, Iterator


def _tmp_for(path: Path, unique: bool) -> Path:
    return path.with_name(f"{path.name}.{os.getpid()}.tmp" if unique else f"{path.name}.tmp")


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, unique: bool = False, fsync: bool = False,
                mkdir: bool = False) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces ``path``.

    ``fsync``: flush the temporary file to disk before the rename (a dataset's images, so
    that a power loss cannot leave a renamed but empty file). ``mkdir``: create the parent
    directory first. The temporary name has no extension of its own (``x.png.tmp``): give
    writers that guess the format from the name the format explicitly.
    """
    path = Path(path)
    if mkdir:
        path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp_for(path, unique)
    try:
        yield tmp
        if fsync:
            _fsync_file(tmp)
        os.replace(tmp, path)
    except OSError as e:
        # A write() on a full disk says no file name: name the file being written (the target,
        # not its temporary name), for the one-line error the CLI prints.
        if e.filename is None or str(e.filename) == str(tmp):
            e.filename = str(path)
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", *, unique: bool = False, fsync: bool = False,
                mkdir: bool = False, **open_kw) -> Iterator[IO]:
    """``open(path, mode)`` whose file replaces ``path`` only when the block finishes."""
    if not mode.startswith("w"):
        raise ValueError(f"atomic_open writes a whole file; mode {mode!r} is not a 'w' mode")
    with atomic_path(path, unique=unique, mkdir=mkdir) as tmp:
        with open(tmp, mode, **open_kw) as f:
            yield f
            if fsync:
                f.flush()
                os.fsync(f.fileno())


def atomic_write_bytes(path: str | os.PathLike, data: bytes, **kw) -> Path:
    """Write ``data`` to ``path`` atomically (keywords as :func:`atomic_path`); returns the path."""
    with atomic_open(path, "wb", **kw) as f:
        f.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike, text: str, **kw) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (keywords as :func:`atomic_path`); returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"), **kw)


def atomic_write_json(path: str | os.PathLike, obj: Any, *, indent: int | None = 1, newline: bool = True,
                      mkdir: bool = False, unique: bool = False, **dumps_kw) -> Path:
    """``json.dumps(obj, indent=indent, **dumps_kw)`` (plus a final newline) written atomically."""
    text = json.dumps(obj, indent=indent, **dumps_kw) + ("\n" if newline else "")
    return atomic_write_text(path, text, mkdir=mkdir, unique=unique)


def atomic_torch_save(obj: Any, path: str | os.PathLike, *, mkdir: bool = True) -> Path:
    """``torch.save(obj, path)`` atomically: a checkpoint is whole or absent after a kill."""
    import torch

    with atomic_path(path, mkdir=mkdir) as tmp:
        try:
            torch.save(obj, tmp)
        except RuntimeError as e:
            raise _torch_write_error(e, tmp, Path(path)) from None
    return Path(path)


def _torch_write_error(e: RuntimeError, tmp: Path, path: Path) -> BaseException:
    """torch.save reports a failed write as a RuntimeError of its zip writer ("unexpected pos",
    "file write failed"), without errno: an OSError(ENOSPC) naming ``path`` when the disk is
    (nearly) full, else an OSError(EIO); any other RuntimeError as it was."""
    import errno

    if "inline_container" not in str(e) and "PytorchStreamWriter" not in str(e):
        return e
    try:
        st = os.statvfs(tmp.parent)
        full = st.f_bavail * st.f_frsize < (1 << 20)
    except OSError:
        full = False
    code = errno.ENOSPC if full else errno.EIO
    return OSError(code, os.strerror(code), str(path))
