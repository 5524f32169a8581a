"""References for the verdict tests that share no code with hinf_opt's closed loop or norms.

* `closed_loop`: the closed loop w -> z of a generalised plant's matrices and numeric
  controllers, interconnected by python-control (`StateSpace.lft`), from the matrices alone.
* `sweep_norm`: the H-infinity norm by a dense log sweep of sigma_max(C (jwI - A)^-1 B + D)
  (numpy solves; 80 points a decade over the poles' range, DC and the poles' frequencies),
  each of the 5 best local maxima refined by a bounded scalar search (scipy) in log w.
* `bisection_norm`: the H-infinity norm by bisection on gamma with the Hamiltonian test of our
  own (gamma < ||G||_inf iff the Hamiltonian matrix has an eigenvalue on the imaginary axis;
  each candidate frequency is confirmed by evaluating sigma_max there), on a balanced
  realisation.
* `hinf_reference`: both, checked against each other (1e-7 relative); infinite when
  python-control's closed-loop poles (`control.poles`) are not all in the open left half-plane.

Neither norm calls slycot's ab13dd, which hinf_opt's reports use.
"""

from __future__ import annotations

import math

import control
import numpy as np
import scipy.linalg
import scipy.optimize


def closed_loop(gp, loops, controllers, inputs=None, outputs=None) -> control.StateSpace:
    """python-control's LFT of ``gp`` (a hinf_opt GeneralizedPlant, read as plain matrices)
    with one controller per loop (u_loop = K y_loop, positive feedback as hinf_opt's
    convention), restricted to ``inputs`` -> ``outputs`` (default all)."""
    ins = list(gp.exogenous) if inputs is None else list(inputs)
    outs = list(gp.performance) if outputs is None else list(outputs)
    A = np.asarray(gp.A)
    nw, nz = gp.n_w, gp.n_z
    B1, B2 = gp.B[:, :nw], gp.B[:, nw:]
    C1, C2 = gp.C[:nz], gp.C[nz:]
    D11, D12 = gp.D[:nz, :nw], gp.D[:nz, nw:]
    D21, D22 = gp.D[nz:, :nw], gp.D[nz:, nw:]
    iw = [list(gp.exogenous).index(x) for x in ins]
    iz = [list(gp.performance).index(x) for x in outs]
    S_y = np.zeros((sum(len(lp.measurements) for lp in loops), C2.shape[0]))
    S_u = np.zeros((B2.shape[1], sum(len(lp.controls) for lp in loops)))
    r = c = 0
    for lp in loops:
        for m in lp.measurements:
            S_y[r, list(gp.measurements).index(m)] = 1
            r += 1
        for u in lp.controls:
            S_u[list(gp.controls).index(u), c] = 1
            c += 1
    P = control.ss(A, np.hstack([B1[:, iw], B2 @ S_u]), np.vstack([C1[iz], S_y @ C2]),
                   np.block([[D11[np.ix_(iz, iw)], D12[iz] @ S_u],
                             [S_y @ D21[:, iw], S_y @ D22 @ S_u]]))
    Ks = [control.ss(K) if not isinstance(K, np.ndarray) else control.ss([], [], [], K)
          for K in controllers]
    K = Ks[0] if len(Ks) == 1 else control.append(*Ks)
    with np.errstate(all="ignore"):
        return P.lft(K, S_u.shape[1], S_y.shape[0])


def _mats(sys):
    return tuple(np.atleast_2d(np.asarray(m, float)) for m in (sys.A, sys.B, sys.C, sys.D))


def sigma(A, B, C, D, w) -> np.ndarray:
    """sigma_max(C (j w I - A)^-1 B + D) for each w (numpy)."""
    n = A.shape[0]
    out = np.empty(len(w))
    for i, wi in enumerate(np.atleast_1d(w)):
        H = D + (C @ np.linalg.solve(1j * wi * np.eye(n) - A, B) if n else 0)
        out[i] = np.linalg.svd(np.atleast_2d(H), compute_uv=False)[0]
    return out


def _balanced(A, B, C):
    if A.shape[0] == 0:
        return A, B, C
    _, (s, _p) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return A / s[:, None] * s[None, :], B / s[:, None], C * s[None, :]


def sweep_norm(A, B, C, D) -> tuple[float, float]:
    """(norm, peak frequency) by a dense log sweep refined around its best local maxima."""
    A, B, C = _balanced(A, B, C)
    lam = np.linalg.eigvals(A) if A.size else np.zeros(0)
    mags = np.abs(lam[np.abs(lam) > 0])
    lo = 1e-3 * (mags.min() if mags.size else 1.0)
    hi = 1e3 * (mags.max() if mags.size else 1.0)
    w = np.unique(np.concatenate([[0.0], np.geomspace(lo, hi, int(80 * np.log10(hi / lo)) + 2),
                                  np.abs(lam.imag)]))
    s = sigma(A, B, C, D, w)
    best, wbest = float(s.max()), float(w[int(np.argmax(s))])
    dinf = float(np.linalg.svd(D, compute_uv=False)[0]) if D.size else 0.0
    if dinf > best:
        best, wbest = dinf, math.inf
    peaks = [i for i in range(1, len(w) - 1) if s[i] >= s[i - 1] and s[i] >= s[i + 1]]
    for i in sorted(peaks, key=lambda i: -s[i])[:5]:
        a, b = np.log(w[i - 1]) if w[i - 1] > 0 else np.log(w[i]) - 5, np.log(w[i + 1])
        res = scipy.optimize.minimize_scalar(lambda x: -sigma(A, B, C, D, [np.exp(x)])[0],
                                             bounds=(a, b), method="bounded",
                                             options={"xatol": 1e-12})
        if -res.fun > best:
            best, wbest = float(-res.fun), float(np.exp(res.x))
    return best, wbest


def _crossing(A, B, C, D, gamma) -> float:
    """max sigma_max at the imaginary-axis eigenvalues of the Hamiltonian at ``gamma`` (0 when
    it has none): >= gamma exactly when gamma <= the norm."""
    m, p = B.shape[1], C.shape[0]
    R = gamma ** 2 * np.eye(m) - D.T @ D
    Ri = np.linalg.inv(R)
    Ah = A + B @ Ri @ D.T @ C
    H = np.block([[Ah, B @ Ri @ B.T],
                  [-C.T @ (np.eye(p) + D @ Ri @ D.T) @ C, -Ah.T]])
    ev = np.linalg.eigvals(H)
    cand = ev[np.abs(ev.real) <= 1e-6 * np.maximum(1.0, np.abs(ev))]
    if not cand.size:
        return 0.0
    return float(np.max(sigma(A, B, C, D, np.abs(cand.imag))))


def bisection_norm(A, B, C, D, lower: float, rtol: float = 1e-9) -> float:
    """The norm by bisection between ``lower`` (a value the system reaches) and an upper
    level found by doubling."""
    A, B, C = _balanced(A, B, C)
    dinf = float(np.linalg.svd(D, compute_uv=False)[0]) if D.size else 0.0
    lo = max(lower, dinf)
    hi = 2.0 * lo if lo > 0 else 1.0
    while _crossing(A, B, C, D, hi) >= hi * (1 - 1e-12):
        lo, hi = hi, 2.0 * hi
    while hi - lo > rtol * hi:
        g = 0.5 * (lo + hi)
        v = _crossing(A, B, C, D, g)
        if v >= g * (1 - 1e-12):
            lo = max(g, v)
        else:
            hi = g
    return lo


def poles(sys) -> np.ndarray:
    return np.asarray(control.poles(sys)) if sys.nstates else np.zeros(0, complex)


def hinf_reference(sys) -> tuple[float, float | None]:
    """(H-infinity norm, peak frequency) of a python-control system: infinite (peak None)
    unless every pole has a negative real part; else the sweep and the bisection, which must
    agree to 1e-7 relative."""
    lam = poles(sys)
    if lam.size and np.max(lam.real) >= 0:
        return math.inf, None
    A, B, C, D = _mats(sys)
    if A.shape[0] == 0:
        return float(np.linalg.svd(D, compute_uv=False)[0]), math.inf
    v, wpk = sweep_norm(A, B, C, D)
    b = bisection_norm(A, B, C, D, lower=v)
    assert abs(b - v) <= 1e-7 * b, (v, b)
    return max(v, b), wpk


def band_norm(A, B, C, D, lo, hi) -> tuple[float, float]:
    """max of sigma_max over lo <= w <= hi: a dense log sweep (80 a decade, the ends and the
    poles' frequencies in the band) refined around its best local maxima."""
    A, B, C = _balanced(A, B, C)
    lam = np.linalg.eigvals(A) if A.size else np.zeros(0)
    f = np.abs(lam.imag)
    w = np.unique(np.concatenate([np.geomspace(lo, hi, int(80 * np.log10(hi / lo)) + 2),
                                  f[(f > lo) & (f < hi)]]))
    s = sigma(A, B, C, D, w)
    k = int(np.argmax(s))
    best, wbest = float(s[k]), float(w[k])
    peaks = [i for i in range(1, len(w) - 1) if s[i] >= s[i - 1] and s[i] >= s[i + 1]]
    for i in sorted(peaks, key=lambda i: -s[i])[:5]:
        res = scipy.optimize.minimize_scalar(lambda x: -sigma(A, B, C, D, [np.exp(x)])[0],
                                             bounds=(np.log(w[i - 1]), np.log(w[i + 1])),
                                             method="bounded", options={"xatol": 1e-12})
        if -res.fun > best:
            best, wbest = float(-res.fun), float(np.exp(res.x))
    return best, wbest


def channel_norms(gp, loops, controllers, channels, grid=None) -> dict:
    """Max over the channels of: the exact norm (`hinf_reference`) with its peak, sigma_max
    sampled on ``grid`` and the norm on the grid's band; from python-control's closed loops."""
    out = {"exact": -1.0, "peak": None, "sampled": -1.0, "band": -1.0}
    for ch in channels:
        T = closed_loop(gp, loops, controllers, ch.inputs, ch.outputs)
        v, pk = hinf_reference(T)
        if v > out["exact"]:
            out["exact"], out["peak"] = v, pk
        if grid is not None and math.isfinite(v):
            A, B, C, D = _mats(T)
            out["sampled"] = max(out["sampled"], float(sigma(A, B, C, D, grid).max()))
            out["band"] = max(out["band"], band_norm(A, B, C, D, grid[0], grid[-1])[0])
    return out


def loop_min_damping(gp, loops, controllers) -> float:
    """The smallest damping ratio of python-control's closed loop (all channels) without the
    weights' modes: the eigenvalues of A on the states outside ``gp.damping_states``
    (cascaded weights: block triangular, so they are closed-loop eigenvalues too) removed by
    nearest match."""
    lam = list(poles(closed_loop(gp, loops, controllers)))
    if gp.damping_states is not None:
        keep = set(gp.damping_states)
        wmask = np.array([s not in keep for s in gp.state_names])
        if wmask.any():
            for mu in np.linalg.eigvals(np.asarray(gp.A)[np.ix_(wmask, wmask)]):
                lam.pop(int(np.argmin(np.abs(np.array(lam) - mu))))
    lam = np.array(lam)
    return float(np.min(-lam.real / np.abs(lam)))
