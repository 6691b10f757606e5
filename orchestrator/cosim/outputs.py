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
import json
import os
import shutil
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

from filelock import FileLock, Timeout

from . import interrupts
from .errors import CosimError

INCOMPLETE = "INCOMPLETE.txt"
TEXT_FILES = {".toml", ".json", ".md", ".txt", ".ssd"}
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
    folder = Path(os.path.realpath(folder))  # a link's target is what gets replaced
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"cannot write {folder}: it is a file, not a folder")
    if os.path.ismount(folder):
        raise OutputError(f"cannot write {folder}: it is a mount point, which cannot be "
                          f"replaced; choose a folder inside it")
    with locked(folder):
        if holds_result(folder) and not overwrite:
            raise OutputError(f"{folder} already holds a result; give --overwrite to replace "
                              f"it once the new one is complete, or choose another folder")
        for stale in folder.parent.glob(f".{folder.name}.partial-*"):  # a killed writer's
            _keep_incomplete(stale, folder, "its writer was killed")
        partial = folder.with_name(f".{folder.name}.partial-{os.getpid()}")
        try:
            partial.mkdir()
        except OSError as error:
            raise output_error(error, partial) from None
        placed = False
        try:
            yield partial
            interrupts.check()  # a result interrupted while it was finished is incomplete
            with _signals_held():
                _relocate(partial, folder)
                aside = _put_in_place(partial, folder)
                placed = True
                shutil.rmtree(aside, ignore_errors=True)
        except BaseException as error:
            if placed:
                raise
            kept = _keep_incomplete(partial, folder, error)
            if isinstance(error, OSError):
                where = str(error.filename or folder)
                if kept is not None:
                    where = where.replace(str(partial), str(kept))
                raise output_error(error, where) from error
            raise


@contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM held back (in the main thread) while a result is put in place."""
    held = {signal.SIGINT, signal.SIGTERM}
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, held)


def _relocate(partial: Path, folder: Path) -> None:
    """Paths a result records to its own files (settings, summaries, reports: not its
    data) name the final folder, not the sibling; JSON's escaped form too."""
    pairs = {str(partial).encode(): str(folder).encode(),
             json.dumps(str(partial))[1:-1].encode(): json.dumps(str(folder))[1:-1].encode()}
    for path in partial.rglob("*"):
        if path.suffix in TEXT_FILES and path.is_file():
            data = path.read_bytes()
            changed = data
            for old, new in pairs.items():
                changed = changed.replace(old, new)
            if changed != data:
                path.write_bytes(changed)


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


def _put_in_place(partial: Path, folder: Path) -> Path:
    """Put ``partial`` at ``folder``; return where the old result went (to delete)."""
    if not folder.exists():
        os.replace(partial, folder)
        return partial
    if _exchange(partial, folder):
        return partial
    aside = folder.with_name(f".{folder.name}.old-{os.getpid()}")
    os.replace(folder, aside)  # two renames where the file system cannot swap
    try:
        os.replace(partial, folder)
    except BaseException:
        os.replace(aside, folder)
        raise
    return aside


def _keep_incomplete(partial: Path, folder: Path, why: BaseException | str) -> Path | None:
    """Move what was written to ``<folder>.incomplete`` with the reason (returned), or
    drop it where it cannot be kept."""
    incomplete = folder.with_name(folder.name + ".incomplete")
    if isinstance(why, KeyboardInterrupt):
        reason = "interrupted"
    elif isinstance(why, BaseException):
        reason = f"{type(why).__name__}: {why}".splitlines()[0]
    else:
        reason = why
    try:
        (partial / INCOMPLETE).write_text(
            f"This result is incomplete: {reason}\n"
            f"Stopped at {time.strftime('%Y-%m-%d %H:%M:%S %Z')}; the complete result, if "
            f"any, is in {folder}.\n")
        shutil.rmtree(incomplete, ignore_errors=True)
        os.replace(partial, incomplete)
    except OSError:
        shutil.rmtree(partial, ignore_errors=True)
        return None
    if isinstance(why, BaseException):
        why.incomplete = incomplete  # type: ignore[attr-defined]  # for the one-line report
    return incomplete


@contextmanager
def writing_file(path: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """A temporary sibling of the file ``path`` to write one result into, renamed into
    place when the block ends; an existing file is refused unless ``overwrite``."""
    path = Path(os.path.realpath(path))
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder")
    with locked(path):
        if path.exists() and not overwrite:
            raise OutputError(f"{path} exists; give --overwrite to replace it, or another "
                              f"name")
        partial = path.with_name(f".{path.stem}.partial-{os.getpid()}{path.suffix}")
        try:
            yield partial
            interrupts.check()
            os.replace(partial, path)
        except OSError as error:
            raise output_error(error, path) from None
        finally:
            with suppress(OSError):
                partial.unlink()
