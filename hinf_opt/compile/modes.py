"""Closed-loop modes: constraints on the ones the loops move (which those are, and the fixed
modes: `fixed_modes`).

* `mode_values`: constraint values ``g = Re(l) + zeta |l| + shift`` per mode (conjugate pairs
  once), optionally only for modes whose |Im(l)| lies in a band, sorted descending, a fixed
  number of rows (the ceil(n/2) largest); with `mode_jacobian` their derivatives with respect to
  vec(A) from left/right eigenvectors, ``dl = v^H dA u / (v^H u)``.
* `ModeBlock`: those values for one model as a CasADi Callback of the parameters, with its exact
  Jacobian, and the eigen-decomposition of the last point cached between the value and the
  Jacobian call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from ..model.terms import FEAS_TOL, damping_of  # noqa: F401  (damping_of: re-exported)
from .callbacks import JacobianCallback, dm_vector

__all__ = ["damping_of", "ModeSpec", "mode_values", "mode_jacobian", "mode_rows_theta",
           "mode_rows_values", "n_mode_rows", "ModeBlock", "ModeRows"]

BAND_TOL = 1e-6  # relative widening of a damping band for the solvers' rows (see _rows)
PAD = -1.0  # value of an unused row (a band holds fewer modes than rows): inactive, constant


# ---------------------------------------------------------------------------------------------
# constraint values on modes
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ModeSpec:
    """``Re(l) + zeta |l| + shift <= 0`` for the modes with |Im l| in ``band`` (None: all);
    ``ratio``: the scale-free form ``(Re(l) + shift)/|l| + zeta``.

    ``continuous`` (with a band): every mode gets the row ``min(g, depth)``, with ``depth``
    the distance of |Im l| inside the band (negative outside it) plus FEAS_TOL, in rad/s as g
    (divided by |l| in the ``ratio`` form), instead of g for the in-band modes only.  The same
    feasible set (to FEAS_TOL, the band widened by BAND_TOL as the discrete rows), but a row
    that does not jump when a mode crosses the band's edge: a mode just outside the band is a
    near-active row, so a solver's linear model sees it before a step brings it in (the
    discrete form jumps by g there, which can stall a line search; `Oracle.band_rows` switches
    the nonsmooth solver's rows to this form, not its default: see its docstring)."""

    zeta: float = 0.0
    shift: float = 0.0
    band: tuple | None = None
    ratio: bool = False
    continuous: bool = False


def n_mode_rows(n: int) -> int:
    """Rows kept for an n x n matrix: one per mode, conjugates once, the ceil(n/2) largest (a
    real n x n matrix always has at least ceil(n/2) eigenvalues with Im >= 0)."""
    return (n + 1) // 2


def _g(lam, spec: ModeSpec, mag=None):
    mag = np.abs(lam) if mag is None else mag
    if spec.ratio:
        return (lam.real + spec.shift) / np.maximum(mag, 1e-12) + spec.zeta
    return lam.real + spec.zeta * mag + spec.shift


def _widened(band):
    """The band as the rows see it: widened by BAND_TOL (relative) at each finite edge."""
    lo, hi = band
    return lo * (1 - BAND_TOL), hi * (1 + BAND_TOL)


def _depth(li, spec: ModeSpec):
    """(depth, edge) of the modes ``li`` in a continuous spec's band: depth = min(|Im| - lo,
    hi - |Im|) + FEAS_TOL against the widened band (a zero lower edge and an infinite upper
    edge bound nothing), edge = -1 where the lower edge is the nearer, +1 the upper, 0 none."""
    lo, hi = _widened(spec.band)
    a = np.abs(li.imag)
    d_lo = a - lo if lo > 0 else np.full(a.shape, np.inf)
    d_hi = hi - a if math.isfinite(hi) else np.full(a.shape, np.inf)
    edge = np.where(d_lo <= d_hi, -1, 1)
    d = np.minimum(d_lo, d_hi)
    edge = np.where(np.isfinite(d), edge, 0)
    return d + FEAS_TOL, edge


def _continuous(spec: ModeSpec) -> bool:
    return spec.continuous and spec.band is not None


def _depth_row(li, spec: ModeSpec, mag):
    """The depth piece of a continuous row in the spec's units: `_depth` (rad/s), divided by
    |l| in the ratio form."""
    depth = _depth(li, spec)[0]
    return depth / np.maximum(mag, 1e-12) if spec.ratio else depth


def _rows(lam, spec: ModeSpec, m: int, mag=None, upper=None):
    """Row values per mode and the indices of the modes that fill the ``m`` rows (descending
    value), -1 for padding.  ``mag``, ``upper``: |lam| and the indices with Im >= 0, when the
    caller has them."""
    n = lam.size
    g = _g(lam, spec, mag)
    upper = np.flatnonzero(lam.imag >= 0) if upper is None else upper
    cand = upper if upper.size >= m else np.arange(n)
    if _continuous(spec):  # every mode a row: min(g, depth in the band)
        g = np.minimum(g, _depth_row(lam, spec, np.abs(lam) if mag is None else mag))
    elif spec.band is not None:
        # a mode on the band's edge (to BAND_TOL, relative) counts as in the band: the rows
        # the solvers meet are then never weaker than the verdict's test (hinf_opt.compile.batch),
        # which a mode pushed onto the edge would otherwise pass or fail by rounding
        lo, hi = _widened(spec.band)
        a = np.abs(lam.imag[cand])
        cand = cand[(a >= lo) & (a <= hi)]
    order = cand[np.argsort(-g[cand], kind="stable")][:m]
    return g, np.concatenate([order, -np.ones(m - order.size, int)])


def mode_values(lam, spec: ModeSpec, m: int | None = None) -> np.ndarray:
    """The ``m`` (default ceil(n/2)) largest constraint values of the eigenvalues ``lam``."""
    lam = np.asarray(lam, complex)
    m = n_mode_rows(lam.size) if m is None else m
    g, idx = _rows(lam, spec, m)
    return np.where(idx >= 0, g[np.maximum(idx, 0)], PAD) if idx.size else np.zeros(0)


def mode_jacobian(lam, vl, vr, spec: ModeSpec, m: int | None = None):
    """Values and d(values)/d vec(A) (column-major vec, CasADi's layout), rows as
    `mode_values`."""
    n = lam.size
    m = n_mode_rows(n) if m is None else m
    g, idx = _rows(lam, spec, m)
    vals = np.where(idx >= 0, g[np.maximum(idx, 0)], PAD) if idx.size else np.zeros(0)
    J = np.zeros((m, n * n))
    sel = np.flatnonzero(idx >= 0)
    if sel.size == 0:
        return vals, J
    ii = idx[sel]  # all rows at once: G[j, k, r] = conj(v_j) u_k / (v^H u) = dl_r / dA[j, k]
    u = vr[:, ii]
    v = vl[:, ii]
    s = np.sum(np.conj(v) * u, axis=0)  # v^H u
    s = np.where(np.abs(s) < 1e-300, 1e-300, s)
    G = np.conj(v)[:, None, :] * (u / s)[None, :, :]
    dg = _row_derivative(lam[ii], G, spec)
    J[sel] = dg.reshape(n * n, sel.size, order="F").T  # column-major vec(A), CasADi's layout
    return vals, J


def _row_derivative(li, dl, spec: ModeSpec):
    """The derivative of each mode's row value g(l) (see `_g`) from its eigenvalue's (complex)
    derivative ``dl``, the modes ``li`` along dl's last axis."""
    mi = np.abs(li)
    with np.errstate(invalid="ignore", divide="ignore"):
        dmag = np.where(mi > 0, (np.conj(li) * dl).real / np.where(mi > 0, mi, 1.0), 0.0)
    if spec.ratio:
        m_ = np.maximum(mi, 1e-12)
        dg = dl.real / m_ - (li.real + spec.shift) * dmag / m_ ** 2
    else:
        dg = dl.real + spec.zeta * dmag
    if _continuous(spec):  # where the depth is the smaller: d|Im l| (times -1 at the top)
        depth, edge = _depth(li, spec)
        dd = -edge * np.sign(li.imag) * dl.imag
        if spec.ratio:
            dd = dd / m_ - depth * dmag / m_ ** 2
            depth = depth / m_
        dg = np.where(depth < _g(li, spec, mi), dd, dg)
    return dg


def mode_rows_values(lam, specs, m: int):
    """The rows of `mode_rows_theta` without their derivatives: (values, picks) with picks
    [(g, idx)] per spec, to be given to `mode_rows_theta` for the derivatives at the same
    point (the same numbers as computing both at once)."""
    mag = np.abs(lam)
    upper = np.flatnonzero(lam.imag >= 0)
    picks = [_rows(lam, spec, m, mag, upper) for spec in specs]
    vals = [np.where(idx >= 0, g[np.maximum(idx, 0)], PAD) if idx.size else np.zeros(0)
            for g, idx in picks]
    return vals, picks


def mode_rows_theta(lam, vl, vr, specs, m: int, Ja: np.ndarray, values=None):
    """`mode_jacobian` for several specs at once, chained with ``Ja`` = d vec(A) / d theta
    (column-major, n*n x p): [(values, d values / d theta)] per spec.  The eigenvalue
    derivatives d lambda / d theta = v^H (dA/dtheta) u / (v^H u) are formed once for every
    mode any spec uses (the same numbers as `mode_jacobian(...) @ Ja` to rounding).
    ``values``: `mode_rows_values`' (values, picks) at this point (computed here when None)."""
    n = lam.size
    p = Ja.shape[1]
    vals, picks = mode_rows_values(lam, specs, m) if values is None else values
    every = np.concatenate([idx for _, idx in picks]) if picks else np.zeros(0, int)
    ii = np.unique(every[every >= 0])
    if ii.size:
        u = vr[:, ii]
        v = vl[:, ii]
        s = np.sum(np.conj(v) * u, axis=0)
        s = np.where(np.abs(s) < 1e-300, 1e-300, s)
        G = (np.conj(v)[:, None, :] * (u / s)[None, :, :]).reshape(n * n, ii.size, order="F")
        dl = G.T @ Ja  # d lambda / d theta, one row per used mode (complex)
        where = np.zeros(n, int)
        where[ii] = np.arange(ii.size)
    out = []
    for spec, (g, idx), v_ in zip(specs, picks, vals):
        J = np.zeros((m, p))
        sel = np.flatnonzero(idx >= 0)
        if sel.size:
            J[sel] = _row_derivative(lam[idx[sel]], dl[where[idx[sel]]].T, spec).T
        out.append((v_, J))
    return out


def eig_left_right(A: np.ndarray):
    """``scipy.linalg.eig(A, left=True, right=True)`` (the same LAPACK dgeev and the same
    complex eigenvectors) without its per-call checks, for the IPOPT callbacks."""
    n = A.shape[0]
    if n == 0 or A.dtype != np.float64 or not A.flags.c_contiguous and not A.flags.f_contiguous:
        return scipy.linalg.eig(A, left=True, right=True)
    if n not in _GEEV:  # scipy's own workspace query (the same blocking, the same bits)
        import scipy.linalg.lapack as lapack

        geev, geev_lwork = lapack.get_lapack_funcs(("geev", "geev_lwork"), (A,))
        work, info = geev_lwork(n, compute_vl=1, compute_vr=1)
        if info != 0:
            return scipy.linalg.eig(A, left=True, right=True)
        _GEEV[n] = (geev, int(work.real))  # as scipy's own query (float64: int(work))
    geev, lwork = _GEEV[n]
    wr, wi, vl, vr, info = geev(A, lwork=lwork, compute_vl=1, compute_vr=1, overwrite_a=0)
    if info != 0:
        return scipy.linalg.eig(A, left=True, right=True)
    lam = wr + 1j * wi
    if np.all(wi == 0.0):
        return lam, vl, vr
    return lam, _complex_vectors(vl, wi), _complex_vectors(vr, wi)


_GEEV: dict = {}


def _complex_vectors(v: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """LAPACK's real eigenvector storage (a conjugate pair as the real and imaginary parts in
    consecutive columns) as complex columns, as scipy's _make_complex_eigvecs."""
    out = v.astype(complex)
    j = np.flatnonzero(wi > 0)
    if j.size:
        out[:, j] = v[:, j] + 1j * v[:, j + 1]
        out[:, j + 1] = np.conj(out[:, j])
    return out


class EigCache:
    """The eigen-decomposition of the last few matrices (value and Jacobian calls of IPOPT
    come at the same point)."""

    def __init__(self, size: int = 2):
        self.size = size
        self.items: list = []
        self.hits = self.misses = 0

    def get(self, A: np.ndarray):
        key = A.tobytes()
        for k, v in self.items:
            if k == key:
                self.hits += 1
                return v
        self.misses += 1
        v = eig_left_right(A)
        self.items.insert(0, (key, v))
        del self.items[self.size:]
        return v


class ModeBlock(ca.Callback):
    """u -> the mode constraint rows of one model for several `ModeSpec` (concatenated).

    ``a_fun(u) -> vec(A)`` and ``a_jac(u) -> d vec(A)/du`` are compiled CasADi functions of the
    loop matrix; the Jacobian is exact (eigenvector sensitivity).  Where second derivatives are
    asked for (an exact Lagrangian Hessian), the Jacobian callback is finite-differenced.
    """

    def __init__(self, name: str, a_fun: ca.Function, a_jac: ca.Function, n: int, specs,
                 fd_hessian: bool = True):
        ca.Callback.__init__(self)
        self.a_fun, self.a_jac = a_fun, a_jac
        self.n, self.p = int(n), int(a_fun.size1_in(0))
        self.specs = list(specs)
        self.m = n_mode_rows(self.n)
        self.fd_hessian = fd_hessian
        self.cache = EigCache()
        self._jac = None
        self.construct(name, {"enable_fd": False})

    @property
    def n_rows(self) -> int:
        return self.m * len(self.specs)

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.p, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.n_rows, 1)

    def _A(self, u):
        return np.asarray(self.a_fun(u)).reshape(self.n, self.n, order="F")

    def eval(self, arg):
        A = self._A(arg[0])
        if not np.all(np.isfinite(A)):
            return [np.full(self.n_rows, np.inf)]
        lam, _, _ = self.cache.get(A)
        return [np.concatenate([mode_values(lam, s, self.m) for s in self.specs])]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _ModeBlockJacobian(name, self, 1e-6 if self.fd_hessian else None)
        return self._jac


class _ModeBlockJacobian(JacobianCallback):
    def eval(self, arg):
        pr = self.parent
        A = pr._A(arg[0])
        if not np.all(np.isfinite(A)):
            return [np.zeros((pr.n_rows, pr.p))]
        lam, vl, vr = pr.cache.get(A)
        J = np.vstack([mode_jacobian(lam, vl, vr, s, pr.m)[1] for s in pr.specs])
        return [J @ np.asarray(pr.a_jac(arg[0]))]


class ModeRows(ca.Callback):
    """vec(A) (column-major) -> the mode constraint rows of one model for several `ModeSpec`,
    with the exact Jacobian with respect to vec(A): `ModeBlock` without its own calls of the
    loop-matrix functions (CasADi evaluates A(u) and chains dA/du in the NLP's graph)."""

    def __init__(self, name: str, n: int, specs, fd_hessian: bool = True):
        ca.Callback.__init__(self)
        self.n = int(n)
        self.specs = list(specs)
        self.m = n_mode_rows(self.n)
        self.fd_hessian = fd_hessian
        self.cache = EigCache()
        self._last = None
        self._jac = None
        self.construct(name, {"enable_fd": False})

    @property
    def n_rows(self) -> int:
        return self.m * len(self.specs)

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.n * self.n, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.n_rows, 1)

    def _A(self, a):
        return np.asarray(a).reshape(self.n, self.n, order="F")

    def eval(self, arg):
        a = dm_vector(arg[0])
        key = a.tobytes()
        if self._last is not None and self._last[0] == key:  # g again at the same point
            return [self._last[1]]
        A = self._A(a)
        if not np.all(np.isfinite(A)):
            return [np.full(self.n_rows, np.inf)]
        lam, _, _ = self.cache.get(A)
        vals = np.concatenate([mode_values(lam, s, self.m) for s in self.specs])
        self._last = (key, vals)
        return [vals]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _ModeRowsJacobian(name, self, 1e-6 if self.fd_hessian else None)
        return self._jac


class _ModeRowsJacobian(JacobianCallback):
    def eval(self, arg):
        pr = self.parent
        A = pr._A(dm_vector(arg[0]))
        if not np.all(np.isfinite(A)):
            return [np.zeros((pr.n_rows, pr.n * pr.n))]
        lam, vl, vr = pr.cache.get(A)
        return [np.vstack([mode_jacobian(lam, vl, vr, s, pr.m)[1] for s in pr.specs])]
