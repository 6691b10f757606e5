"""Interrupts taken between steps, never inside an FMU's code.

A Ctrl-C (SIGINT) or SIGTERM that lands while a Python FMU runs would surface as that
FMU's failure. Inside ``deferred()``, the first such signal is only recorded, and
``check()``, which the master calls between steps and a result folder calls before it
is put in place, raises KeyboardInterrupt there; a second signal raises at once.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

_requested: list[int] = []
_seen: list[int] = []  # every signal taken since ``deferred()`` began


def _record(signum: int, frame: FrameType | None) -> None:
    _seen.append(signum)
    if _requested:
        raise KeyboardInterrupt
    _requested.append(signum)


def seen() -> bool:
    """Whether an interrupt came inside the current ``deferred()`` (an error that follows
    it, such as an FMU's failure at a second Ctrl-C, is the interrupt's doing)."""
    return bool(_seen)


def _in_child() -> None:
    """A process forked inside ``deferred()`` (a study's worker) does not hold signals
    back: its parent ends it (SIGTERM, SIGKILL) and takes the interrupt itself."""
    if signal.getsignal(signal.SIGTERM) is _record:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    _requested.clear()
    _seen.clear()


os.register_at_fork(after_in_child=_in_child)


def check() -> None:
    """Raise KeyboardInterrupt if an interrupt was requested inside ``deferred()``."""
    if _requested:
        _requested.clear()
        raise KeyboardInterrupt


@contextmanager
def deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the next ``check()`` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, _record) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        _requested.clear()
        _seen.clear()
