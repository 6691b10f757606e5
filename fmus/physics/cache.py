"""An on-disk cache of arrays that are slow to build (the radiation kernel), keyed by
every input they depend on.

Folder: $IMPACTNOISE_CACHE_DIR if set (empty: no cache), else the user cache folder
(~/.cache/impactnoise, or $XDG_CACHE_HOME/impactnoise). A file holds its key; a file
that cannot be read, is corrupt or holds another key is rebuilt, never used. Writes go
to a temporary file renamed into place, so processes that build the same entry at
once each leave a whole file and read only whole files.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

VERSION = b"impactnoise-cache-1"


def cache_dir() -> Path | None:
    """The cache folder, or None when caching is off."""
    configured = os.environ.get("IMPACTNOISE_CACHE_DIR")
    if configured is not None:
        return Path(configured) if configured else None
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "impactnoise"


def key_of(name: str, parts: Sequence[np.ndarray | float | int | bool | str]) -> str:
    """A digest of ``name`` and every part (arrays by dtype, shape and bytes)."""
    digest = hashlib.sha256(VERSION + name.encode())
    for part in parts:
        array = np.ascontiguousarray(part)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def cached(name: str, parts: Sequence, build: Callable[[], dict[str, np.ndarray]]
           ) -> dict[str, np.ndarray]:
    """The arrays ``build()`` returns for these ``parts``: from the cache when a whole
    file with the same key is there, else built and stored (best effort: a cache that
    cannot be written costs only the build)."""
    folder = cache_dir()
    if folder is None:
        return build()
    key = key_of(name, parts)
    path = folder / f"{name}-{key[:32]}.npz"
    try:
        with np.load(path, allow_pickle=False) as stored:
            if str(stored["key"]) == key:
                return {k: stored[k] for k in stored.files if k != "key"}
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
        pass  # missing, corrupt or foreign: rebuilt below
    arrays = build()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, temporary = tempfile.mkstemp(prefix=path.stem, suffix=".npz", dir=folder)
        with os.fdopen(fd, "wb") as file:
            np.savez(file, key=np.array(key), **arrays)  # type: ignore[arg-type]  # no allow_pickle
        os.replace(temporary, path)
    except OSError:
        pass
    return arrays
