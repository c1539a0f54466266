"""Ctrl-C in a training run: held during checkpoint writes, and never lost (jaxform.train)."""

from __future__ import annotations

import contextlib
import signal
import threading


@contextlib.contextmanager
def deferred():
    """Ctrl-C during a checkpoint write is held until the write ends: interrupted inside it, orbax's
    writer threads were left half done and the process hung instead of exiting."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    old = signal.signal(signal.SIGINT, lambda *_: got.append(1))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if got:
        raise KeyboardInterrupt


@contextlib.contextmanager
def remembered(flag: list):
    """Ctrl-C raises KeyboardInterrupt as usual and is also remembered in `flag`: one that lands while
    XLA compiles was swallowed there (the run went on), so the training loop checks the flag too."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(*_):
        flag.append(1)
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
