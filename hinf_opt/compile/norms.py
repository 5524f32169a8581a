"""The H-infinity norm of a state-space system and its derivatives at the peak: the value by
slycot's ab13dd (started at a hint of the peak frequency) or an own level-set iteration, sigma_max
and its top singular vectors at a frequency, a peak refined by secant steps, and the gradient of
sigma_max(C (jw - A)^-1 B + D) with respect to A, B, C and D (through the resolvent)."""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.linalg.lapack import zgetrf as _zgetrf, zgetrs as _zgetrs

__all__ = ["exact_norm", "level_set_norm", "sigma_at", "top_singular", "refine_peak",
           "channel_norm_gradient", "peak_gradients", "level_crossings", "ab13dd_with_start"]


def exact_norm(A, B, C, D, *, tol: float = 1e-10, hint: float | None = None
               ) -> tuple[float, float]:
    """H-infinity (L-infinity) norm and peak frequency of (A, B, C, D) by slycot's ab13dd (no
    stability check: the caller knows). A peak at infinity is reported as ``inf``.

    ``hint``: an estimate of the peak frequency (e.g. the peak at a nearby point of an
    optimisation), given to ab13dd as its starting frequency (its FPEAK argument, which
    slycot's public wrapper fixes at 0): the first level is then close to the norm and the
    Hamiltonian iterations fewer (SMIB: 0.44 -> 0.34 ms per norm); the norm is the same to
    ab13dd's tolerance."""
    n = A.shape[0]
    if n == 0 or B.shape[1] == 0 or C.shape[0] == 0:
        s = np.linalg.svd(D, compute_uv=False) if D.size else np.zeros(1)
        return float(s[0]) if s.size else 0.0, math.inf
    ab = ab13dd_with_start() if hint is not None else None
    if ab is not None:
        fp = [1.0, 0.0] if not math.isfinite(hint) else [max(float(hint), 0.0), 1.0]
        try:
            out = ab("C", "I", "S", "D", n, B.shape[1], C.shape[0], fp, A, np.eye(n), B,
                          C, D, tol)
            if out[-1] == 0:
                w = out[0][0] if out[0][1] > 0 else math.inf
                g = out[1][0] if out[1][1] > 0 else math.inf
                return float(g), float(w)
        except Exception:  # noqa: BLE001 - the public call below reports the error properly
            pass
    import slycot

    g, w = slycot.ab13dd("C", "I", "S", "D", n, B.shape[1], C.shape[0], A, np.eye(n), B, C, D,
                         tol)
    return float(g), float(w)


@functools.cache
def ab13dd_with_start():
    """slycot's compiled ab13dd with its FPEAK input (the public ``slycot.ab13dd`` passes a
    fixed start); None if this slycot does not have it in the expected form (then every norm
    is computed from ab13dd's own start, the same value)."""
    try:
        from slycot import _wrapper

        f = _wrapper.ab13dd
        A = np.array([[-1.0]])
        out = f("C", "I", "S", "D", 1, 1, 1, [1.0, 1.0], A, np.eye(1), A * 0 + 1, A * 0 + 1,
                A * 0, 1e-10)
        return f if out[-1] == 0 and abs(out[1][0] - 1.0) < 1e-8 else None
    except Exception:  # noqa: BLE001
        return None




def level_crossings(A, B, C, D, gamma):
    """Frequencies w >= 0 at which ``gamma`` is a singular value of T(jw) = C (jw - A)^-1 B + D:
    the imaginary-axis eigenvalues of the Hamiltonian of the level ``gamma`` (which must exceed
    sigma_max(D)); None if the Hamiltonian cannot be formed."""
    m, q = B.shape[1], C.shape[0]
    R = D.T @ D - gamma * gamma * np.eye(m)
    S = D @ D.T - gamma * gamma * np.eye(q)
    try:
        RiDt = np.linalg.solve(R, D.T)
        RiBt = np.linalg.solve(R, B.T)
        Si = np.linalg.inv(S)
    except np.linalg.LinAlgError:
        return None
    H = np.block([[A - B @ (RiDt @ C), -gamma * (B @ RiBt)],
                  [gamma * (C.T @ Si @ C), -A.T + C.T @ (D @ RiBt)]])
    ev = np.linalg.eigvals(H)
    if not np.all(np.isfinite(ev)):
        return None
    tol = np.maximum(1e-8 * np.abs(ev), 1e-12 * np.linalg.norm(H, 1))
    on = ev[(np.abs(ev.real) <= tol) & (ev.imag >= 0)]
    return np.sort(on.imag)


def level_set_norm(A, B, C, D, hints=(), *, tol: float = 1e-10, max_iter: int = 30):
    """The H-infinity norm of a stable (A, B, C, D) and its peak frequency by the level-set
    (Boyd-Balakrishnan, Bruinsma-Steinbuch) iteration, warm-started at the frequencies
    ``hints`` (e.g. the peak at a nearby point: then one Hamiltonian eigenvalue problem usually
    confirms it): the largest sigma_max(T(jw)) at w = 0, inf and the hints (each polished to its
    local peak) is a lower bound gamma; while the Hamiltonian at (1 + 2 tol) gamma has
    imaginary-axis eigenvalues, gamma rises to the largest value at the midpoints of the
    intervals they bound.  Returns (value, frequency, (u1, v1, lu, x) at the peak or None);
    None when it does not converge (the caller then uses ab13dd)."""
    sD = float(np.linalg.svd(D, compute_uv=False)[0]) if D.size else 0.0
    best, wbest, at = sD, math.inf, None
    tried = set()

    def candidates(ws):
        nonlocal best, wbest, at
        for w in ws:
            if w is None or not math.isfinite(w) or w < 0 or w in tried:
                continue
            tried.add(w)
            if w > 0:
                w, r = refine_peak(A, B, C, D, w)
            else:
                r = sigma_at(A, B, C, D, 0.0)
            if not math.isfinite(r[0]):
                return False
            if r[0] > best:
                best, wbest, at = r[0], w, r
        return True

    if not candidates(list(hints) + [0.0]):
        return None
    if best <= sD * (1 + 1e-6) or not hints:  # no peak seen yet: the poles' frequencies
        lam = np.linalg.eigvals(A)
        if not candidates(np.unique(np.abs(lam))):
            return None
    for _ in range(max_iter):
        if best <= 0:
            return 0.0, wbest, at
        gamma = max(best, sD * (1 + 1e-6)) * (1 + 2 * tol)
        cross = level_crossings(A, B, C, D, gamma)
        if cross is None:
            return None
        if cross.size == 0:
            return best, wbest, at
        pts = np.unique(np.concatenate([[0.0], cross]))
        mids = 0.5 * (pts[:-1] + pts[1:]) if pts.size > 1 else pts
        mids = np.concatenate([mids, [pts[-1] * 1.5 + 1e-12]])
        up = None
        for w in mids:
            r = sigma_at(A, B, C, D, float(w))
            if r[0] > gamma and (up is None or r[0] > up[1][0]):
                up = (float(w), r)
        if up is None:  # no interval above the level: the crossings were tangencies
            return best, wbest, at
        w, r = refine_peak(A, B, C, D, up[0]) if up[0] > 0 else up
        best, wbest, at = r[0], w, r
    return None


def top_singular(T):
    """sigma_max(T) and its singular vectors u1, v1 (T v1 = sigma u1); a single column or row
    directly (the thesis' channels are SISO or SIMO), else by the SVD."""
    if T.shape[1] == 1:
        s = float(np.linalg.norm(T[:, 0]))
        return s, (T[:, 0] / s if s > 0 else np.eye(T.shape[0], 1, dtype=complex)[:, 0]), \
            np.ones(1, complex)
    if T.shape[0] == 1:
        s = float(np.linalg.norm(T[0]))
        return s, np.ones(1, complex), (np.conj(T[0]) / s if s > 0 else
                                        np.eye(T.shape[1], 1, dtype=complex)[:, 0])
    U, sv, Vh = np.linalg.svd(T)
    return float(sv[0]), U[:, 0], np.conj(Vh[0])


def sigma_at(A, B, C, D, w, *, deriv: bool = True):
    """sigma_max(T(j w)), its singular vectors, the LU of (j w - A), x = (j w - A)^-1 B v1, and
    d sigma / d w (0 when not ``deriv``)."""
    n = A.shape[0]
    M = -A.astype(complex)
    M[np.diag_indices(n)] += 1j * w
    lu, piv, info = _zgetrf(M)
    if info != 0:  # j w is an eigenvalue: the response is infinite there
        return math.inf, None, None, (lu, piv), None, 0.0
    X, _ = _zgetrs(lu, piv, B.astype(complex))
    T = C @ X + D
    s, u1, v1 = top_singular(T)
    x = X @ v1
    ds = 0.0
    if deriv:
        # dT/dw = -j C (jw - A)^-2 B, so dsigma/dw = Re(u1^H dT/dw v1)
        dx, _ = _zgetrs(lu, piv, x)
        ds = float(np.real(np.conj(u1) @ (-1j * (C @ dx))))
    return s, u1, v1, (lu, piv), x, ds


def refine_peak(A, B, C, D, w, *, steps: int = 4):
    """Polish a peak frequency ``w`` (0 < w < inf) of sigma_max(T(jw)) by secant steps on
    d sigma / d w = 0, staying within 1 % of ``w`` and keeping the largest value found: the
    value of the norm to rounding instead of the level-set tolerance."""
    best = sigma_at(A, B, C, D, w)
    wb = w
    w0, d0 = w, best[5]
    w1 = w * (1 + 1e-7 * (1 if d0 >= 0 else -1))
    lo, hi = w / 1.01, w * 1.01
    for _ in range(steps):
        r = sigma_at(A, B, C, D, w1)
        if r[0] > best[0]:
            best, wb = r, w1
        d1 = r[5]
        if d1 == d0 or not math.isfinite(d1):
            break
        w2 = w1 - d1 * (w1 - w0) / (d1 - d0)
        if not (lo <= w2 <= hi) or abs(w2 - w1) <= 1e-15 * w1:
            break
        w0, d0, w1 = w1, d1, w2
    return wb, best


def channel_norm_gradient(A, B, C, D, w):
    """sigma_max(T(j w)) and its gradients with respect to A, B, C, D (see module docstring);
    ``w = inf`` means T = D."""
    if not math.isfinite(w) or A.shape[0] == 0:
        T = D.astype(complex)
        U, s, Vh = np.linalg.svd(T)
        u1, v1 = U[:, 0], np.conj(Vh[0])
        GD = np.real(np.conj(u1)[:, None] * v1[None, :])
        return float(s[0]), np.zeros_like(A), np.zeros_like(B), np.zeros_like(C), GD
    return peak_gradients(C, sigma_at(A, B, C, D, w, deriv=False))


def peak_gradients(C, at):
    s, u1, v1, (lu, piv), x, _ = at
    y, _ = _zgetrs(lu, piv, C.conj().T @ u1, trans=2)
    cy, cu = np.conj(y), np.conj(u1)
    return (s, np.real(cy[:, None] * x[None, :]), np.real(cy[:, None] * v1[None, :]),
            np.real(cu[:, None] * x[None, :]), np.real(cu[:, None] * v1[None, :]))
