"""An optional compiled kernel for the batched damping path: eigenvalues of a stack of small
real matrices (the extension module ``hinf_opt._native._eigvals``, sources in ``_native/``).

On the thesis loops (10-24 states) numpy's ``eigvals`` spends most of its time in LAPACK's
general-purpose driver; the kernel (permutation + scaling as dgebal, Householder Hessenberg
reduction, Francis double-shift QR on the active window, no Schur vectors) is 1.3-2.7x faster
there, faster up to `MAX_N` = 100 states, and releases the GIL.  The extension is built when
the package is installed (setup.py) and is optional: if it was not built (no C compiler), with
``HINF_OPT_NATIVE=0``, for matrices larger than `MAX_N`, or if its self-test fails,
numpy/LAPACK is used.  Nothing is compiled, written or loaded from a path at run time: the
kernel is an ordinary import.

The kernel is checked against LAPACK by backward error on every size class it serves
(`SELF_TEST_SIZES`; dense, badly scaled, triangular, Hessenberg, defective and companion-block
matrices): the classes up to 64 states at first use, the larger one at its first matrix.  A
failure disables it, with the reason in `status()`.  A matrix whose QR iteration does not
converge, or whose eigenvalues overflow, is recomputed with LAPACK.

`blas_threads_limited` caps the BLAS library's own threads (threadpoolctl) around code that
already runs on several Python threads.
"""

from __future__ import annotations

import importlib
import threading

import numpy as np

from .. import config
from ..blas import blas_threads_limited

__all__ = ["MAX_N", "available", "blas_threads_limited", "eigvals", "status"]

MODULE = "hinf_opt._native._eigvals"
KERNEL_API = 1  # the calling convention of the extension (its KERNEL_API constant)
# Largest matrix served by the kernel; LAPACK above.  benchmarks/bench_native.py: the kernel
# is faster up to 100 states (LAPACK switches to its multishift QR with aggressive early
# deflation at 75, which costs more than it saves until ~130), LAPACK from ~130-150 on.
MAX_N = 100
# One representative (the largest) of every size class the kernel serves: (0, 1], (1, 2], ...
# The classes up to _SMALL_MAX are tested at first use; the larger ones (a third of the cost)
# at the first use of such a matrix.
SELF_TEST_SIZES = (1, 2, 3, 4, 7, 12, 24, 40, 64, MAX_N)
_SMALL_MAX = 64
_GIL_THRESHOLD = 500  # numpy's gufuncs release the GIL only for loops larger than this
_EPS = np.finfo(float).eps
_LOCK = threading.Lock()
_STATE: dict = {}  # "fn": for n <= _SMALL_MAX, "fn_large": above; None: numpy; "status"


class SelfTestError(RuntimeError):
    """The compiled kernel disagrees with LAPACK on a self-test matrix."""


def _import_kernel():
    """The installed extension module (tests replace this to inject a faulty kernel)."""
    return importlib.import_module(MODULE)


def _disabled() -> bool:
    return not config.defaults["native"]  # hinf_opt.config: $HINF_OPT_NATIVE


def _kernel(n: int):
    """The kernel's ``eigvals(a, wr, wi)`` function for matrices of order n (<= MAX_N), or None
    (numpy is used); decided, and self-tested, once."""
    key = "fn" if n <= _SMALL_MAX else "fn_large"
    if key in _STATE:  # the hot path: no lock once decided
        return _STATE[key]
    return _load(large=n > _SMALL_MAX)


def _load(large: bool = False):
    """Import and self-test the kernel (the size classes above _SMALL_MAX too if ``large``);
    returns the function for the classes asked for, or None."""
    with _LOCK:
        if "fn" not in _STATE:
            _STATE["fn"], _STATE["status"] = _decide()
        if large and "fn_large" not in _STATE:
            fn = _STATE["fn"]
            if fn is not None:
                try:
                    _self_test(fn, [m for m in SELF_TEST_SIZES if m > _SMALL_MAX])
                    _STATE["status"] = _passed(_STATE["where"], SELF_TEST_SIZES)
                except Exception as e:  # a kernel wrong anywhere is used nowhere
                    fn = _STATE["fn"] = None
                    _STATE["status"] = f"numpy fallback: compiled kernel self-test failed: {e}"
            _STATE["fn_large"] = fn
        return _STATE["fn_large"] if large else _STATE["fn"]


def _passed(where: str, sizes) -> str:
    s = (f"compiled kernel {MODULE} ({where}) for n <= {MAX_N}, self-test passed on "
         f"n = {', '.join(map(str, sizes))}")
    if max(sizes) < MAX_N:
        s += f"; n = {max(sizes) + 1}..{MAX_N} tested at the first such matrix"
    return s


def _decide():
    """(function or None, status) for the size classes up to _SMALL_MAX."""
    if _disabled():
        return None, "disabled by HINF_OPT_NATIVE"
    try:
        mod = _import_kernel()
    except ImportError as e:
        return None, (f"numpy fallback: the optional compiled kernel {MODULE} is not installed "
                      f"(built without a C compiler?): {e}")
    where = getattr(mod, "__file__", MODULE)
    api = getattr(mod, "KERNEL_API", None)
    if api != KERNEL_API:
        return None, (f"numpy fallback: {where} has KERNEL_API {api!r}, this hinf_opt needs "
                      f"{KERNEL_API} (reinstall the package)")
    try:
        _self_test(mod.eigvals, [m for m in SELF_TEST_SIZES if m <= _SMALL_MAX])
    except Exception as e:  # SelfTestError, or a kernel that raises
        return None, f"numpy fallback: compiled kernel self-test failed: {e}"
    _STATE["where"] = where
    return mod.eigvals, _passed(where, [m for m in SELF_TEST_SIZES if m <= _SMALL_MAX])


def _reset() -> None:
    """Forget the decision (tests only): the next use imports and self-tests again."""
    with _LOCK:
        _STATE.clear()


def available() -> bool:
    """Whether the compiled kernel is in use (for n <= 64; above, once that class passed its
    self-test at the first such matrix)."""
    return _kernel(1) is not None


def status() -> str:
    """One line: which backend computes the eigenvalues, and why."""
    _kernel(1)
    return _STATE["status"]


# ---------------------------------------------------------------------------------------------
# self-test

def _test_matrices(n: int, rng: np.random.Generator) -> tuple[list[str], np.ndarray]:
    """Named matrices of order n that exercise every branch of the kernel: dense, badly scaled,
    eigenvalues isolated by permutation, already Hessenberg, defective, closed-loop-like.
    Above 24 states two: a triangular one and a badly scaled defective one (the self-test
    must stay cheap; the other kinds take no size-dependent branch of the kernel)."""
    out = {}
    big = n > 24
    D = 10.0 ** rng.uniform(-5, 5, size=n)  # undone by the scaling step
    if not big:
        out["dense"] = rng.standard_normal((n, n))
        out["badly scaled"] = D[:, None] * rng.standard_normal((n, n)) / D[None, :]
    if n >= 2:
        out["triangular"] = np.triu(rng.standard_normal((n, n)))  # isolated by permutation
    if n >= 2 and not big:
        P = np.eye(n)[rng.permutation(n)]  # a permuted triangular matrix, with a dense block
        T = np.triu(rng.standard_normal((n, n)))
        k = n // 2
        T[k:, k:] = rng.standard_normal((n - k, n - k))
        out["permuted triangular"] = P @ T @ P.T
    if n >= 3 and not big:
        out["Hessenberg"] = np.triu(rng.standard_normal((n, n)), -1)
    if n >= 3:
        # defective: a Jordan block (eigenvalue -0.5, multiplicity up to 4) beside well
        # separated eigenvalues, in an orthogonal similarity (a Householder reflection)
        m = min(4, n)
        J = np.diag(np.linspace(1.0, 3.0, n) * rng.choice([-1.0, 1.0], size=n))
        J += np.triu(rng.standard_normal((n, n)), 1) / n
        J[:m, :m] = -0.5 * np.eye(m) + np.eye(m, k=1)
        v = rng.standard_normal(n)
        Q = np.eye(n) - (2.0 / (v @ v)) * np.outer(v, v)
        if big:
            out["badly scaled Jordan block"] = D[:, None] * (Q @ J @ Q) / D[None, :]
        else:
            out["Jordan block"] = Q @ J @ Q
    if n >= 3 and not big:
        # closed-loop-like: companion blocks (the first with a double conjugate pair of roots)
        # coupled by a few weak entries, in a random symmetric permutation
        C = np.zeros((n, n))
        C[rng.random((n, n)) < 2.0 / n] = 0.01
        i = 0
        while i < n:
            b = min(6, n - i) if n - i != 7 else 4
            r = -rng.uniform(0.3, 3.0, size=b) + 1j * rng.uniform(0.5, 8.0, size=b)
            r = np.concatenate([r[: b // 2], r[: b // 2].conj(), r.real[: b % 2]])
            if i == 0 and b >= 4:
                r[1], r[b // 2 + 1] = r[0], r[b // 2]  # the double pair
            C[i:i + b, i:i + b] = 0.0
            C[i, i:i + b] = -np.real(np.poly(r))[1:]
            C[i + 1:i + b, i:i + b - 1] += np.eye(b - 1)
            i += b
        P = np.eye(n)[rng.permutation(n)]
        out["companion blocks"] = P @ C @ P.T
    return list(out), np.ascontiguousarray(np.array(list(out.values())))


def _backward_errors(M: np.ndarray, lam: np.ndarray):
    """Upper bounds on the backward errors sigma_min(M - lam I) / ||M||_F of every computed
    eigenvalue lam of every matrix of the stack M, and LAPACK's own (its eigenpair residuals).

    numpy.linalg.eig gives LAPACK's eigenpairs (mu, x), ||x|| = 1, and for any unit x,
    sigma_min(M - lam I) <= ||(M - mu I) x|| + |lam - mu|: cheap, and tight wherever the two
    codes agree to round-off.  Defective eigenvalues, which both codes get only to eps^(1/m),
    need a vector of their own; see `_exact_backward_error`."""
    w, V = np.linalg.eig(M)
    V = V.astype(complex, copy=False)
    w = w.astype(complex, copy=False)
    res = np.linalg.norm(M @ V - V * w[:, None, :], axis=1)  # (k, n): ||M x_j - mu_j x_j||
    norm = np.maximum(np.linalg.norm(M, axis=(1, 2)), np.finfo(float).tiny)[:, None]
    ours = np.min(res[:, None, :] + np.abs(lam[:, :, None] - w[:, None, :]), axis=2) / norm
    return ours, res / norm


def _exact_backward_error(M: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """sigma_min(M_i - lam_i I) / ||M_i||_F for a stack of matrices and one eigenvalue each:
    first bounded from above by inverse iteration (any unit x gives sigma_min <=
    ||(M - lam I) x||), then, where that bound is not below 1e-12, by an SVD."""
    n = M.shape[-1]
    E = M - lam[:, None, None] * np.eye(n)
    norm = np.maximum(np.linalg.norm(M, axis=(1, 2)), np.finfo(float).tiny)
    out = np.full(lam.shape, np.inf)
    try:
        with np.errstate(all="ignore"):
            x = np.ones(E.shape[:2], complex)
            for _ in range(2):  # the smaller residual of the two (near a defective eigenvalue
                x = np.linalg.solve(E, x[..., None])[..., 0]  # the second step can be worse)
                x /= np.linalg.norm(x, axis=1, keepdims=True)
                r = np.linalg.norm(np.einsum("kij,kj->ki", E, x), axis=1) / norm
                out = np.fmin(out, np.where(np.isfinite(r), r, np.inf))
    except np.linalg.LinAlgError:  # exactly singular: lam is exact, the SVD will show it
        pass
    todo = ~(out < 1e-12)
    if todo.any():
        out[todo] = np.linalg.svd(E[todo], compute_uv=False)[:, -1] / norm[todo]
    return out


def _self_test(fn, sizes=SELF_TEST_SIZES) -> None:
    """Run the kernel on `_test_matrices` of every size in ``sizes``; raise
    SelfTestError unless every eigenvalue has a backward error within 10x LAPACK's worst on
    the same matrix (or below 64 n eps) and the eigenvalues' sum and sum of squares match
    trace(M) and trace(M^2) (a repeated or a missing eigenvalue changes them)."""
    # tiny LAPACK and matmul calls: BLAS threads only cost here (x4 on a loaded machine)
    with blas_threads_limited(1):
        for n in sizes:
            names, M = _test_matrices(n, np.random.default_rng([20240611, n]))
            k = M.shape[0]
            wr, wi = np.full((k, n), np.nan), np.full((k, n), np.nan)
            failed = fn(M, wr, wi)
            lam = wr + 1j * wi
            bad = np.flatnonzero(~np.all(np.isfinite(lam), axis=1))
            if failed or bad.size:
                raise SelfTestError(
                    f"n = {n}: no eigenvalues for {bad.size} of {k} test matrices ("
                    f"{', '.join(names[i] for i in bad)}; the kernel reported {failed})")
            ours, ref = _backward_errors(M, lam)
            tol = np.maximum(10 * ref.max(axis=1), 64 * n * _EPS)  # per matrix
            i, j = np.nonzero(~(ours <= tol[:, None]))
            if i.size:
                exact = _exact_backward_error(M[i], lam[i, j])
                worst = np.argmax(exact / tol[i])
                if not exact[worst] <= tol[i[worst]]:
                    a, b = i[worst], j[worst]
                    raise SelfTestError(
                        f"n = {n}, {names[a]} test matrix: eigenvalue {lam[a, b]:.6g} has "
                        f"backward error {exact[worst]:.2e}, LAPACK's worst {ref[a].max():.2e}")
            norm = np.linalg.norm(M, axis=(1, 2))
            e1 = np.abs(lam.sum(1) - np.trace(M, axis1=1, axis2=2)) / norm
            e2 = np.abs((lam * lam).sum(1) - np.einsum("kij,kji->k", M, M)) / norm**2
            bad = np.flatnonzero(~((e1 <= 1e3 * n * _EPS) & (e2 <= 1e3 * n * _EPS)))
            if bad.size:
                a = bad[0]
                raise SelfTestError(
                    f"n = {n}, {names[a]} test matrix: the sum / sum of squares of the "
                    f"eigenvalues differ from trace(M) / trace(M^2) by {e1[a]:.2e} / "
                    f"{e2[a]:.2e} (relative to ||M||_F, ||M||_F^2)")


# ---------------------------------------------------------------------------------------------
# eigenvalues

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
    """Eigenvalues of a (N, n, n) real stack as a (N, n) complex array (order within a matrix
    unspecified), like ``np.linalg.eigvals``; non-finite matrices give NaN rows.  ``threaded``:
    the caller runs several stacks on threads at once, so the numpy fallback makes numpy release
    the GIL (the kernel always does)."""
    stack = np.asarray(stack, dtype=float)
    if stack.ndim != 3 or stack.shape[1] != stack.shape[2]:
        raise ValueError(f"stack: expected a (N, n, n) array, got shape {stack.shape}")
    N, n = stack.shape[0], stack.shape[1]
    fn = _kernel(n) if 0 < n <= MAX_N and N > 0 else None
    if fn is None:
        out = np.full((N, n), np.nan + 0j)
        ok = np.all(np.isfinite(stack.reshape(N, n * n)), axis=1)
        if ok.any():
            out[ok] = (_eigvals_releasing_gil if threaded else np.linalg.eigvals)(stack[ok])
        return out
    a = np.ascontiguousarray(stack)
    wr = np.empty((N, n))
    wi = np.empty((N, n))
    failed = fn(a, wr, wi)  # releases the GIL
    out = wr + 1j * wi
    bad = np.flatnonzero(~np.all(np.isfinite(wr) & np.isfinite(wi), axis=1))
    if failed or bad.size:  # no convergence, or overflow on huge entries: LAPACK for those
        fin = bad[np.all(np.isfinite(a[bad].reshape(bad.size, -1)), axis=1)]
        if fin.size:
            out[fin] = np.linalg.eigvals(a[fin])
    return out
