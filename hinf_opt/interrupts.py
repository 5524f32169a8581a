"""Ctrl+C and SIGTERM that end a run cleanly, with everything finished so far kept.

Inside `handling()` SIGINT (and, when asked, SIGTERM) raise `KeyboardInterrupt` as usual,
except inside a `deferred()` block: there the signal is only recorded, and the block's end (or
code that polls `requested()`, such as the IPOPT iteration callback, which then asks IPOPT to
stop) turns it into the `KeyboardInterrupt`.  Solvers defer while they update their state (a
PBIL generation is told, a multistart outcome recorded) or while compiled code runs that calls
back into Python (an IPOPT solve: a `KeyboardInterrupt` raised inside a CasADi callback would be
reported by IPOPT as a failed start instead of ending the run).

Outside the main thread, or when the program has its own SIGINT handler (or ignores SIGINT, as
a shell does for a background job), nothing is installed and these are no-ops.
"""

from __future__ import annotations

import multiprocessing
import signal
import threading
from contextlib import contextmanager

__all__ = ["handling", "deferred", "requested", "check", "last_signal", "signal_name"]

_pending: int | None = None  # the signal received and not yet turned into KeyboardInterrupt
_last: int | None = None  # the last signal received inside handling()
_defer = 0
_installed = 0


def _handler(signum, frame):
    global _pending, _last
    _pending = _last = signum
    if _defer == 0:
        _raise()


def _raise():
    global _pending
    sig = _pending
    _pending = None
    raise KeyboardInterrupt(signal_name(sig))


def signal_name(sig) -> str:
    try:
        return signal.Signals(sig).name
    except (TypeError, ValueError):
        return "interrupt"


def last_signal() -> int | None:
    """The last signal received since the outermost `handling()` began (None: none)."""
    return _last


def requested() -> bool:
    """Whether a signal arrived that has not yet been raised."""
    return _pending is not None


def check() -> None:
    """Raise the pending interrupt, if any (outside `deferred()` blocks)."""
    if _pending is not None and _defer == 0:
        _raise()


@contextmanager
def deferred():
    """Record SIGINT/SIGTERM inside this block; raise `KeyboardInterrupt` at its end."""
    global _defer
    _defer += 1
    try:
        yield
    finally:
        _defer -= 1
    check()


@contextmanager
def handling(sigterm: bool = False):
    """Install the handler for SIGINT (if Python's default one is in place) and, with
    ``sigterm``, for SIGTERM and SIGHUP (if they have their default action).  Nests."""
    global _installed, _pending, _last
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {}
    wanted = [(signal.SIGINT, signal.default_int_handler)]
    if sigterm:  # and SIGHUP (the terminal closed), unless ignored (nohup)
        wanted += [(signal.SIGTERM, signal.SIG_DFL), (signal.SIGHUP, signal.SIG_DFL)]
    for sig, default in wanted:
        if signal.getsignal(sig) is default:
            old[sig] = signal.signal(sig, _handler)
    if _installed == 0:
        _pending = _last = None
    _installed += 1
    try:
        yield
    finally:
        _installed -= 1
        for sig, h in old.items():
            signal.signal(sig, h)


def reset_in_child() -> None:
    """In a forked worker process: forget the parent's state."""
    global _pending, _last, _defer, _installed
    _pending, _last, _defer, _installed = None, None, 0, 0


class NewChildren:
    """The multiprocessing child processes started after this was made (e.g. a process
    pool's workers), found through the public `multiprocessing.active_children` rather than
    an executor's private process table, so that an interrupted run can end them."""

    def __init__(self):
        self._before = {p.pid for p in multiprocessing.active_children()}

    def processes(self) -> list:
        return [p for p in multiprocessing.active_children() if p.pid not in self._before]

    def terminate(self) -> None:
        for proc in self.processes():
            if proc.is_alive():
                proc.terminate()
