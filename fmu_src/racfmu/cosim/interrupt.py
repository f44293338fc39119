"""Ctrl-C and SIGTERM honoured where stopping is clean, never halfway through a call.

A KeyboardInterrupt raised in the middle of some calls does damage that outlives it:

- in dask's LocalCluster start or teardown it leaves workers half started, which dask's own
  exit hook then fails to close (a hang of 10 s and an AssertionError traceback);
- inside a pythonfmu slave, which runs in the master's own interpreter, it becomes the
  slave's exception: the FMU returns fmi2Fatal and the run is reported as the FMU's error.

Such calls run under :func:`deferred_interrupt`, and the caller raises KeyboardInterrupt at
the next clean point (the cluster up, a communication point).
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

#: The SIGINT and SIGTERM this process got under racfmu's handlers (:func:`stop_now` and
#: :func:`deferred_interrupt`'s), for :func:`received`.
_RECEIVED: list[int] = []


def stop_now(signum: int, frame: Any) -> None:
    """The handler of SIGINT and SIGTERM outside :func:`deferred_interrupt`: remembered
    (:func:`received`), and KeyboardInterrupt raised.
    """
    _RECEIVED.append(signum)
    raise KeyboardInterrupt


def received() -> bool:
    """Whether a SIGINT or SIGTERM came since :func:`forget`: the command's last check
    (a KeyboardInterrupt that a library caught and dropped is not a lost Ctrl-C).
    """
    return bool(_RECEIVED)


def forget() -> None:
    """Start a command with no signal received."""
    _RECEIVED.clear()


@contextmanager
def deferred_interrupt() -> Iterator[list[int]]:
    """SIGINT and SIGTERM remembered, not raised, while the block runs (in the main thread;
    elsewhere signals do not arrive and the list stays empty).

    The caller honours them where stopping is clean (raise KeyboardInterrupt when the list
    is not empty): a signal is never lost and never cuts a call in half.
    """
    import signal

    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    got: list[int] = []

    def remember(signum: int, frame: Any) -> None:
        got.append(signum)
        _RECEIVED.append(signum)

    # (a signal the process ignores stays ignored: nobody asked for it to be honoured)
    old = {s: signal.signal(s, remember) for s in (signal.SIGINT, signal.SIGTERM)
           if signal.getsignal(s) is not signal.SIG_IGN}
    try:
        yield got
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def install_stop_handlers() -> None:
    """A job scheduler's SIGTERM stops a command as Ctrl-C does (exit 130, one line, what
    was kept kept), from before the command starts any work to after it ends; both are
    remembered (:func:`received`), so that one a library caught and dropped still ends the
    command as interrupted. A signal that is ignored stays ignored; off the main thread
    nothing is installed.
    """
    import signal
    import threading

    forget()
    if threading.current_thread() is threading.main_thread():
        for s in (signal.SIGTERM, signal.SIGINT):
            if signal.getsignal(s) is not signal.SIG_IGN:
                signal.signal(s, stop_now)
