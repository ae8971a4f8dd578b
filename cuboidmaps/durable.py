"""Durable, atomic writes: a file appears under its real name whole, and stays whole after a crash.

A rename is atomic but not durable by itself: after a power loss the directory entry may have
reached the disk before the file's data, leaving an empty or short file under the real name
(and a dataset whose finished homes are skipped forever). So every write here

1. writes a temporary file in the same folder (same filesystem, so the rename is atomic),
2. fsyncs the temporary file (its data is on disk before any name points at it),
3. renames it into place (`os.replace`),
4. fsyncs the folder (the new name is on disk before we report success),

and removes the temporary file on any failure, so a full disk or a read-only folder leaves
nothing behind. `replace` does steps 2-4 for a temporary that another library wrote (OpenEXR,
pyarrow, torch.save, PIL); `atomic_path` wraps the whole sequence around such a writer;
`write_bytes` / `write_text` / `append_line` are the plain-data cases.

Errors: OSError as raised, with `filename` always set to the path concerned (the CLI prints one
line from it). Fault injection for the tests: with CUBOIDMAPS_FAULT_NOSPACE_AFTER=N in the
environment, every durable write of this process after the N-th raises ENOSPC ("No space left
on device") before touching the disk, as a full disk would.
"""
from __future__ import annotations

import errno
import os
import re
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

FAULT_ENV = "CUBOIDMAPS_FAULT_NOSPACE_AFTER"
_writes = 0  # durable writes started in this process (for the fault hook)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _with_path(e: OSError, path: str | os.PathLike) -> OSError:
    """The same OSError with `filename` set (os.write and friends leave it None)."""
    if e.filename is not None:
        return e
    new = type(e)(e.errno, e.strerror or str(e), str(path))
    new.__cause__ = e.__cause__
    return new


def check_fault(path: str | os.PathLike) -> None:
    """The fault-injection hook (see module docstring); a no-op unless the variable is set."""
    global _writes
    limit = os.environ.get(FAULT_ENV)
    if limit is None:
        return
    _writes += 1
    if _writes > int(limit):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))


def fsync_file(path: str | os.PathLike) -> None:
    """fsync an existing file's data and metadata."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: str | os.PathLike) -> None:
    """fsync a folder, so the names created, renamed or removed in it are on disk. Filesystems
    that cannot fsync a folder (EINVAL on some network and FUSE mounts) are let be."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError as e:
        raise _with_path(e, path) from None
    try:
        os.fsync(fd)
    except OSError as e:
        if e.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise _with_path(e, path) from None
    finally:
        os.close(fd)


def replace(tmp: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Durably rename the finished temporary file (or folder) `tmp` to `dst` in the same
    folder: fsync tmp, rename, fsync the folder. A folder's own files must already be durable
    (written through this module). Returns Path(dst)."""
    tmp, dst = Path(tmp), Path(dst)
    try:
        if tmp.is_dir():
            fsync_dir(tmp)
        else:
            fsync_file(tmp)
        os.replace(tmp, dst)
    except OSError as e:
        raise _with_path(e, dst) from None
    fsync_dir(dst.parent)
    return dst


def rename_dir(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Durably rename folder `src` to `dst`, which must not exist (os.rename: an existing
    non-empty `dst` raises OSError, so two runs racing for the same name cannot both win).
    fsyncs src first and both parents after."""
    src, dst = Path(src), Path(dst)
    fsync_dir(src)
    try:
        os.rename(src, dst)
    except OSError as e:
        raise _with_path(e, dst) from None
    fsync_dir(dst.parent)
    if src.parent != dst.parent:
        fsync_dir(src.parent)
    return dst


def make_dirs(path: str | os.PathLike) -> Path:
    """mkdir -p, with each folder created made durable in its parent."""
    path = Path(path)
    missing = []
    p = path
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _with_path(e, path) from None
    for p in reversed(missing):
        fsync_dir(p.parent)
    return path


@contextmanager
def atomic_path(path: str | os.PathLike, *, suffix: str = ".tmp") -> Iterator[Path]:
    """Yield a temporary path in `path`'s folder for a writer that takes a file name
    (OpenEXR, pyarrow, torch.save, PIL); when the block ends normally the file is made durable
    and renamed to `path`; on any exception it is removed. `suffix` lets writers that choose
    the format by extension see the right one (e.g. ".png"). The file is given the permissions
    of any file the user makes (mkstemp makes it private)."""
    p = Path(path)
    make_dirs(p.parent)
    check_fault(p)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=suffix, dir=p.parent)
    except OSError as e:
        raise _with_path(e, p) from None
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        replace(tmp, p)
    except BaseException as e:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        if isinstance(e, OSError):
            raise _with_path(e, p) from None
        raise


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically and durably. Returns Path(path)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            fh.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write UTF-8 `text` to `path` atomically and durably. Returns Path(path)."""
    return write_bytes(path, text.encode("utf-8"))


def append_line(path: str | os.PathLike, line: str) -> None:
    """Append one line (a newline added) to a log file and fsync it. A failed append (full
    disk) truncates the file back to its old length, so a log never ends in half a line."""
    p = Path(path)
    check_fault(p)
    data = (line.rstrip("\n") + "\n").encode("utf-8")
    created = not p.exists()
    try:
        fd = os.open(p, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    except OSError as e:
        raise _with_path(e, p) from None
    try:
        size = os.fstat(fd).st_size
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        except OSError as e:
            try:
                os.ftruncate(fd, size)
                if created:
                    os.unlink(p)
            except OSError:
                pass
            raise _with_path(e, p) from None
    finally:
        os.close(fd)
    if created:
        fsync_dir(p.parent)


#: the names `atomic_path` gives its temporaries: ".<name>.<mkstemp's 8 characters><suffix>"
_TEMPORARY = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.[A-Za-z0-9]+$")


def remove_temporaries(out: str | os.PathLike) -> list[Path]:
    """Remove the atomic-write temporaries (`atomic_path`'s names) a killed run left under its
    own output folder `out` (a stage run owns its folder; nothing else writes these names).
    Returns them. Without this a rerun after kill -9 completes but keeps the dead run's
    `.x.json.ab12cd34.tmp` files beside the real ones (found by the fault suite,
    tests/test_faults.py)."""
    out = Path(out)
    removed = []
    if out.is_dir():
        for p in sorted(out.rglob(".*")):
            if p.is_file() and _TEMPORARY.match(p.name):
                p.unlink(missing_ok=True)
                removed.append(p)
    return removed
