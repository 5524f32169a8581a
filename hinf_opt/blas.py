"""BLAS threads: `blas_threads_limited` caps the BLAS library's own threads (threadpoolctl)
around code that already runs on several Python threads (the batched evaluation, worker
starts), where they would compete with those threads for the cores."""

from __future__ import annotations

import importlib
import sys
import threading

import numpy as np

__all__ = ["blas_threads_limited"]


_BLAS_LOCK = threading.Lock()
_BLAS: dict = {"depth": 0, "saved": None, "libs": None, "modules": -1}


def _blas_libs(rescan: bool = False):
    """threadpoolctl's controllers of the BLAS libraries loaded now (numpy's and scipy's, as
    hinf_opt imports both, and any an imported extension brought since, e.g. slycot's own
    OpenBLAS): found on first use, and again (``rescan``) when modules were imported since the
    last search (a cheap sign that a new shared library may have been loaded)."""
    n_modules = len(sys.modules)
    if _BLAS["libs"] is None or (rescan and n_modules != _BLAS["modules"]):
        from threadpoolctl import ThreadpoolController

        if _BLAS["libs"] is None:
            _load_lazy_blas()

        _BLAS["libs"] = ThreadpoolController().select(user_api="blas").lib_controllers
        _BLAS["modules"] = len(sys.modules)
    return _BLAS["libs"]


def _load_lazy_blas() -> None:
    """Load the extensions hinf_opt imports lazily that bring their own BLAS (slycot's
    OpenBLAS, loaded by the first exact norm), so that the first limit already covers them: a
    library loaded inside a limit keeps its own thread count until the next entry, and the
    first BFGS start of a process (all of it inside one limit) ran slycot's ab13dd on two
    threads (8 machines: 113 s of CPU against 34 s for the same start again)."""
    try:
        importlib.import_module("slycot")  # (about 0.15 s, once per process)
    except Exception:  # noqa: BLE001 - no slycot: nothing to cap (its users report that)
        pass


class blas_threads_limited:
    """Context manager: at most ``n`` BLAS threads inside (OpenBLAS, MKL, BLIS via
    threadpoolctl), restored on exit.  For code that already runs on several Python threads,
    where the BLAS library's own threads would compete with them for the cores.

    The setting is process-wide, so entries from several threads share it: the first entry
    saves the thread counts, every entry may lower them (never raise), and the last exit
    restores them.  Re-entrant and reusable; a no-op where threadpoolctl finds no BLAS.
    """

    __slots__ = ("n",)

    def __init__(self, n: int = 1):
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n: expected a positive integer number of threads, got {n!r}")
        self.n = int(n)

    def __enter__(self):
        with _BLAS_LOCK:
            libs = _blas_libs(rescan=_BLAS["depth"] == 0)  # the same list until the last exit
            now = [lib.get_num_threads() for lib in libs]
            if _BLAS["depth"] == 0:
                _BLAS["saved"] = now
            _BLAS["depth"] += 1
            for lib, k in zip(libs, now):
                if k is not None and k > self.n:
                    _set_blas_threads(lib, self.n)
        return self

    def __exit__(self, *exc):
        with _BLAS_LOCK:
            _BLAS["depth"] -= 1
            if _BLAS["depth"] == 0:
                for lib, k in zip(_BLAS["libs"], _BLAS["saved"]):
                    if k is not None and lib.get_num_threads() != k:
                        _set_blas_threads(lib, k)
                _BLAS["saved"] = None
        return False


def _set_blas_threads(lib, k: int) -> None:
    """Set a library's thread count (under _BLAS_LOCK).  threadpoolctl >= 3.6 lets only one
    'controlling' Python thread change a process-wide OpenBLAS pool; our own entries are
    serialised by the lock, so the thread that just set it releases that role at once."""
    lib.set_num_threads(k)
    clear = getattr(type(lib), "clear_controlling_thread", None)
    if clear is not None:
        clear()
