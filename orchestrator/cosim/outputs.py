"""Result folders written whole or not at all, by one writer at a time.

``writing(folder)`` holds the folder's lock, refuses an existing non-empty folder unless
``overwrite``, and yields a temporary sibling to write into. When the block ends, the
sibling takes the folder's place in one rename (an old result is replaced only then).
When it ends by an error or an interrupt, what was written moves to
``<folder>.incomplete``, with INCOMPLETE.txt saying why, and the folder is left as it
was. A file-system error (read-only, full disk, a file in the way, no permission) is an
``OutputError`` whose one-line message names the path.
"""

from __future__ import annotations

import ctypes
import errno
import os
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from filelock import FileLock, Timeout

from . import interrupts
from .errors import CosimError

INCOMPLETE = "INCOMPLETE.txt"
TEXT_FILES = {".toml", ".json", ".md", ".txt", ".csv", ".ssd"}
_REASONS = {errno.EROFS: "the file system is read-only", errno.ENOSPC: "no space left",
            errno.EDQUOT: "the disk quota is exceeded", errno.EACCES: "permission denied",
            errno.EPERM: "permission denied", errno.ENOTDIR: "a file is in the way",
            errno.EEXIST: "a file is in the way", errno.EISDIR: "it is a folder",
            errno.EFBIG: "the file is too large for this process's limit"}


class OutputError(CosimError):
    """A result cannot be written where asked; the message names the path and why."""


def output_error(error: OSError, path: Path | str | None = None) -> OutputError:
    """An OutputError of one line for a file-system error at ``path``."""
    where = path or error.filename or "?"
    reason = _REASONS.get(error.errno or 0, error.strerror or str(error))
    return OutputError(f"cannot write {where}: {reason}")


def lock_path(folder: Path) -> Path:
    return folder.parent / f".{folder.name}.lock"


@contextmanager
def locked(folder: Path) -> Iterator[None]:
    """Hold ``folder``'s lock (a sibling lock file); another holder is named in the error."""
    lock = lock_path(folder)
    holder = lock.with_suffix(".pid")
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        guard = FileLock(lock, timeout=0)
        guard.acquire()
    except Timeout:
        pid = holder.read_text().strip() if holder.exists() else "unknown"
        raise OutputError(f"{folder} is being written by another process (pid {pid}); wait "
                          f"for it to finish or choose another folder") from None
    except OSError as error:
        raise output_error(error, folder.parent) from None
    try:
        with suppress(OSError):
            holder.write_text(f"{os.getpid()}\n")
        yield
    finally:
        with suppress(OSError):
            holder.unlink()
        guard.release()


def holds_result(folder: Path) -> bool:
    """Whether ``folder`` exists and is not an empty folder."""
    return folder.exists() and (not folder.is_dir() or any(folder.iterdir()))


@contextmanager
def writing(folder: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """A temporary sibling of ``folder`` to write a result into, put in its place when the
    block ends; ``overwrite`` allows replacing an existing result (only then)."""
    folder = Path(folder).absolute()
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"cannot write {folder}: it is a file, not a folder")
    with locked(folder):
        if holds_result(folder) and not overwrite:
            raise OutputError(f"{folder} already holds a result; give --overwrite to replace "
                              f"it once the new one is complete, or choose another folder")
        partial = folder.with_name(f".{folder.name}.partial-{os.getpid()}")
        try:
            shutil.rmtree(partial, ignore_errors=True)
            partial.mkdir()
        except OSError as error:
            raise output_error(error, partial) from None
        try:
            yield partial
            interrupts.check()  # a result interrupted while it was finished is incomplete
            _relocate(partial, folder)
            _put_in_place(partial, folder)
        except BaseException as error:
            _keep_incomplete(partial, folder, error)
            if isinstance(error, OSError):
                raise output_error(error, error.filename or folder) from error
            raise


def _relocate(partial: Path, folder: Path) -> None:
    """Paths a result records to its own files name the final folder, not the sibling."""
    old, new = str(partial).encode(), str(folder).encode()
    for path in partial.rglob("*"):
        if path.suffix in TEXT_FILES and path.is_file():
            data = path.read_bytes()
            if old in data:
                path.write_bytes(data.replace(old, new))


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one atomic rename (Linux renameat2); False where unsupported."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (AttributeError, OSError):
        return False
    at_fdcwd = -100
    done = renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    return done == 0


def _put_in_place(partial: Path, folder: Path) -> None:
    if not folder.exists():
        os.replace(partial, folder)
        return
    if not _exchange(partial, folder):  # two renames: the old result is set aside first
        aside = folder.with_name(f".{folder.name}.old-{os.getpid()}")
        os.replace(folder, aside)
        os.replace(partial, folder)
        partial = aside
    shutil.rmtree(partial, ignore_errors=True)


def _keep_incomplete(partial: Path, folder: Path, error: BaseException) -> None:
    """Move what was written to ``<folder>.incomplete`` with the reason, or drop it."""
    incomplete = folder.with_name(folder.name + ".incomplete")
    reason = "interrupted" if isinstance(error, KeyboardInterrupt) else (
        f"{type(error).__name__}: {error}".splitlines()[0])
    try:
        (partial / INCOMPLETE).write_text(
            f"This result is incomplete: {reason}\n"
            f"Stopped at {time.strftime('%Y-%m-%d %H:%M:%S %Z')}; the complete result, if "
            f"any, is in {folder}.\n")
        shutil.rmtree(incomplete, ignore_errors=True)
        os.replace(partial, incomplete)
        error.incomplete = incomplete  # type: ignore[attr-defined]  # for the one-line report
    except OSError:
        shutil.rmtree(partial, ignore_errors=True)


@contextmanager
def writing_file(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """A temporary sibling of the file ``path`` to write one result into, renamed into
    place when the block ends; an existing file is refused unless ``overwrite``."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder")
    if path.exists() and not overwrite:
        raise OutputError(f"{path} exists; give --overwrite to replace it, or another name")
    partial = path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise output_error(error, path.parent) from None
    try:
        yield partial
        os.replace(partial, path)
    except OSError as error:
        raise output_error(error, error.filename or path) from None
    finally:
        with suppress(OSError):
            partial.unlink()


def write_file(path: str | Path, data: bytes, overwrite: bool = False) -> Path:
    """Write one result file whole, refusing to replace one unless ``overwrite``."""
    with writing_file(path, overwrite) as partial:
        partial.write_bytes(data)
    return Path(path)
