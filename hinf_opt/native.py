"""An optional compiled kernel for the batched damping path: eigenvalues of a stack of small
real matrices (``_native/eigvals.c``).

On the thesis loops (10-24 states) numpy's ``eigvals`` spends most of its time in LAPACK's
general-purpose driver; the kernel (permutation + scaling as dgebal, Householder Hessenberg
reduction, Francis double-shift QR on the active window, no Schur vectors) is 2-3x faster and
releases the GIL for any stack size.  It is compiled on first use with the system C compiler
into a per-user cache and loaded with ctypes.  Without a compiler, with ``HINF_OPT_NATIVE=0``,
or for matrices larger than 64 x 64, numpy is used; a matrix whose QR iteration does not
converge is recomputed with numpy.  tests/test_native.py checks every eigenvalue against
LAPACK by backward error on the thesis loops and on hostile random stacks.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shlex
import subprocess
import sys
import sysconfig
import tempfile
import threading
from importlib import resources
from pathlib import Path

import numpy as np

__all__ = ["available", "eigvals", "status"]

MAX_N = 64  # the kernel's Householder buffer
_GIL_THRESHOLD = 500  # numpy's gufuncs release the GIL only for loops larger than this
_LOCK = threading.Lock()
_STATE: dict = {}


def _source() -> bytes:
    return resources.files("hinf_opt._native").joinpath("eigvals.c").read_bytes()


def _cache_dirs():
    env = os.environ.get("HINF_OPT_CACHE")
    if env:
        yield Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    yield Path(base) / "hinf_opt"
    yield Path(tempfile.gettempdir()) / f"hinf_opt-{os.getuid() if hasattr(os, 'getuid') else 0}"


def _compiler() -> list[str]:
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    return shlex.split(cc)


def _private(d: Path) -> bool:
    """The directory is ours and nobody else can write to it (we load code from it)."""
    if not hasattr(os, "getuid"):
        return True
    st = d.stat()
    return st.st_uid == os.getuid() and not (st.st_mode & 0o022)


def _build(src: bytes) -> Path:
    tag = hashlib.sha256(src + sys.platform.encode() + platform.machine().encode()).hexdigest()
    name = f"hinf_eigvals_{tag[:16]}.so"
    errors = []
    for d in _cache_dirs():
        lib = d / name
        try:
            d.mkdir(parents=True, exist_ok=True, mode=0o700)
            if not _private(d):
                raise OSError("not a private directory (owner or permissions)")
            if lib.exists():
                return lib
            with tempfile.TemporaryDirectory(dir=d) as tmp:
                c = Path(tmp) / "eigvals.c"
                c.write_bytes(src)
                out = Path(tmp) / name
                cmd = _compiler() + ["-O3", "-shared", "-fPIC", "-o", str(out), str(c), "-lm"]
                r = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
                if r.returncode != 0:
                    raise OSError(f"{' '.join(cmd)} failed: {r.stderr.strip()[:500]}")
                os.replace(out, lib)  # atomic: concurrent builders leave one complete file
            return lib
        except (OSError, subprocess.SubprocessError) as e:
            errors.append(f"{d}: {e}")
    raise OSError("; ".join(errors))


def _load():
    if "lib" in _STATE:  # the hot path: no lock once loaded
        return _STATE["lib"]
    with _LOCK:
        if "lib" in _STATE:
            return _STATE["lib"]
        lib, why = None, ""
        if os.environ.get("HINF_OPT_NATIVE", "1").strip().lower() in ("0", "false", "no", "off"):
            why = "disabled by HINF_OPT_NATIVE"
        else:
            try:
                lib = ctypes.CDLL(str(_build(_source())))
                f = lib.hinf_eigvals
                f.restype = ctypes.c_int
                f.argtypes = [ctypes.c_int, ctypes.c_int] + [ctypes.c_void_p] * 4
                _self_test(f)
                why = "compiled kernel loaded"
            except Exception as e:  # no compiler, read-only file systems, ...: numpy instead
                lib, why = None, f"numpy fallback ({type(e).__name__}: {e})"
        _STATE["lib"], _STATE["status"] = lib, why
        return lib


def _self_test(f) -> None:
    """A miscompiled or stale kernel must not be used: compare with LAPACK once."""
    M = np.random.default_rng(0).standard_normal((4, 7, 7))
    M[1] = np.triu(M[1])
    wr, wi = np.empty((4, 7)), np.empty((4, 7))
    if f(4, 7, M.ctypes.data, wr.ctypes.data, wi.ctypes.data, np.empty(49).ctypes.data):
        raise RuntimeError("self-test: QR did not converge")
    ref = np.linalg.eigvals(M)
    for a, b in zip(wr + 1j * wi, ref):
        if not np.allclose(np.sort_complex(a), np.sort_complex(b), rtol=1e-9, atol=1e-12):
            raise RuntimeError("self-test: eigenvalues differ from LAPACK")


def available() -> bool:
    """Whether the compiled kernel is in use."""
    return _load() is not None


def status() -> str:
    """One line: whether the kernel is loaded, and why not."""
    _load()
    return _STATE["status"]


def _eigvals_releasing_gil(M: np.ndarray) -> np.ndarray:
    """``np.linalg.eigvals`` of a stack, padded with zero matrices (free: balancing isolates
    every eigenvalue) to more than `_GIL_THRESHOLD` eigenvalues, so that numpy releases the GIL
    and two threads really run in parallel; small stacks otherwise serialise on the GIL."""
    m, n = M.shape[0], M.shape[-1]
    pad = _GIL_THRESHOLD // max(n, 1) + 1 - m
    if pad <= 0:
        return np.linalg.eigvals(M)
    return np.linalg.eigvals(np.concatenate([M, np.zeros((pad, n, n))]))[:m]


def eigvals(stack: np.ndarray, *, threaded: bool = False) -> np.ndarray:
    """Eigenvalues of a (N, n, n) real stack (order within a matrix unspecified), like
    ``np.linalg.eigvals``; non-finite matrices give NaN rows.  ``threaded``: the caller runs
    several stacks on threads at once, so the numpy fallback makes numpy release the GIL."""
    stack = np.asarray(stack, dtype=float)
    if stack.ndim != 3 or stack.shape[1] != stack.shape[2]:
        raise ValueError(f"expected a (N, n, n) stack, got shape {stack.shape}")
    N, n = stack.shape[0], stack.shape[1]
    lib = _load() if n <= MAX_N else None
    if lib is None or N == 0 or n == 0:
        out = np.full((N, n), np.nan + 0j)
        ok = np.all(np.isfinite(stack.reshape(N, -1)), axis=1)
        if ok.any():
            out[ok] = (_eigvals_releasing_gil if threaded else np.linalg.eigvals)(stack[ok])
        return out
    a = np.ascontiguousarray(stack)
    wr = np.empty((N, n))
    wi = np.empty((N, n))
    work = np.empty(n * n)
    failed = lib.hinf_eigvals(N, n, a.ctypes.data, wr.ctypes.data, wi.ctypes.data,
                              work.ctypes.data)  # ctypes releases the GIL for the call
    out = wr + 1j * wi
    bad = np.flatnonzero(~np.all(np.isfinite(wr) & np.isfinite(wi), axis=1))
    if failed or bad.size:  # no convergence, or overflow on huge entries: LAPACK for those
        fin = bad[np.all(np.isfinite(a[bad].reshape(bad.size, -1)), axis=1)]
        if fin.size:
            out[fin] = np.linalg.eigvals(a[fin])
    return out
