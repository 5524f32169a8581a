"""The sampled frequency-domain objective: complex arithmetic on rows over a frequency grid.

* `CRow`: a complex row (one value per grid frequency) as a pair of real CasADi rows; a matrix is
  a list of lists of CRow, ``None`` standing for an identically zero entry.  Every operation is
  one CasADi (MX) element-wise operation over the whole grid.
* `CROW_OPS`: those matrices as `closed_loop.Ops`, so the closed-loop response
  ``T = Fl(P(jw), K(jw))`` is the package's one LFT; the linear solve is a complex Householder QR
  per frequency (backward stable, no pivoting needed).
* `sigma2_rows`: the squared largest singular value of a channel per frequency: the squared
  Euclidean norm for a row or column channel, a closed form for two rows or columns, and a
  compiled SVD (`SigmaMax2`, a CasADi Callback with the exact derivative
  d sigma^2 = 2 sigma Re(u^H dT v)) for wider channels.
* `controller_response`: K(jw) of a structure: its polynomials for transfer-function structures,
  a per-frequency real solve ``Ck (jwI - Ak)^-1 Bk + Dk`` for state-space ones.
"""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .callbacks import JacobianCallback
from ..model.closed_loop import Ops

__all__ = ["CRow", "CROW_OPS", "cmat_mul", "crow_solve", "sigma2_rows", "SigmaMax2",
           "controller_response"]


@dataclass
class CRow:
    """A complex row (one value per frequency) as a pair of real CasADi (or numpy) rows."""

    re: object
    im: object

    def __add__(self, o):
        return CRow(self.re + o.re, self.im + o.im)

    def __sub__(self, o):
        return CRow(self.re - o.re, self.im - o.im)

    def __mul__(self, o):
        return CRow(self.re * o.re - self.im * o.im, self.re * o.im + self.im * o.re)

    def __truediv__(self, o):
        d = o.re * o.re + o.im * o.im
        return CRow((self.re * o.re + self.im * o.im) / d, (self.im * o.re - self.re * o.im) / d)

    def conj(self):
        return CRow(self.re, -self.im)

    def scale(self, a):
        """times a real row or scalar"""
        return CRow(self.re * a, self.im * a)

    def abs2(self):
        return self.re * self.re + self.im * self.im


_ONE = CRow(1.0, 0.0)


def _add(x, y):
    if x is None:
        return y
    if y is None:
        return x
    return x + y


def _neg(x):
    return None if x is None else CRow(-x.re, -x.im)


def cmat_mul(X, Y):
    """Product of two matrices of CRow entries (lists of lists, None = 0)."""
    n, m, p = len(X), len(Y), len(Y[0]) if Y else 0
    out = []
    for i in range(n):
        row = []
        for j in range(p):
            acc = None
            for k in range(m):
                if X[i][k] is None or Y[k][j] is None:
                    continue
                acc = _add(acc, X[i][k] * Y[k][j])
            row.append(acc)
        out.append(row)
    return out


def cmat_add(X, Y):
    return [[_add(x, y) for x, y in zip(rx, ry)] for rx, ry in zip(X, Y)]


def cmat_sub(X, Y):
    return [[_add(x, _neg(y)) for x, y in zip(rx, ry)] for rx, ry in zip(X, Y)]


def cmat_eye(n):
    return [[_ONE if i == j else None for j in range(n)] for i in range(n)]


def crow_solve(M, R):
    """Solve ``M X = R`` per frequency by complex Householder QR (backward stable without
    pivoting).  A 1x1 system is one division.  A singular M shows up as inf/NaN entries, which
    callers treat as an ill-posed candidate."""
    n = len(M)
    if n == 1:
        return [[None if r is None else r / M[0][0] for r in R[0]]]
    M = [list(r) for r in M]
    R = [list(r) for r in R]
    for k in range(n - 1):
        below = [M[i][k] for i in range(k + 1, n)]
        if all(x is None for x in below):
            continue  # this column is already triangular
        x0 = M[k][k] if M[k][k] is not None else CRow(0.0, 0.0)
        norm2 = x0.abs2()
        for x in below:
            if x is not None:
                norm2 = norm2 + x.abs2()
        norm = ca.sqrt(norm2)
        a0 = ca.sqrt(x0.abs2())
        zero = a0 == 0
        a0s = a0 + zero
        phase = CRow(x0.re / a0s + zero, x0.im / a0s)  # x0/|x0|, or 1 where x0 = 0
        v = [x0 + phase.scale(norm)] + below
        two_over_vhv = 2.0 / (2.0 * norm * (norm + a0))
        cols_M = [[M[i][j] for i in range(k, n)] for j in range(k + 1, n)]
        cols_R = [[R[i][j] for i in range(k, n)] for j in range(len(R[0]))]
        new_M = [_reflect(v, c, two_over_vhv) for c in cols_M]
        new_R = [_reflect(v, c, two_over_vhv) for c in cols_R]
        for jj, c in enumerate(new_M):
            for ii, x in enumerate(c):
                M[k + ii][k + 1 + jj] = x
        for jj, c in enumerate(new_R):
            for ii, x in enumerate(c):
                R[k + ii][jj] = x
        M[k][k] = CRow(-phase.re * norm, -phase.im * norm)
        for i in range(k + 1, n):
            M[i][k] = None
    X = [[None] * len(R[0]) for _ in range(n)]
    for i in reversed(range(n)):
        for j in range(len(R[0])):
            acc = R[i][j]
            for k in range(i + 1, n):
                if M[i][k] is not None and X[k][j] is not None:
                    acc = _add(acc, _neg(M[i][k] * X[k][j]))
            X[i][j] = None if acc is None else acc / M[i][i]
    return X


def _reflect(v, c, two_over_vhv):
    """``c - v (2 v^H c / v^H v)`` for a column c (None entries are zero)."""
    s = None
    for vi, ci in zip(v, c):
        if vi is not None and ci is not None:
            s = _add(s, vi.conj() * ci)
    if s is None:
        return list(c)
    t = s.scale(two_over_vhv)
    return [_add(ci, None if vi is None else _neg(vi * t)) for vi, ci in zip(v, c)]


CROW_OPS = Ops(mul=cmat_mul, add=cmat_add, sub=cmat_sub, solve=crow_solve, eye=cmat_eye,
               blocks=None, part=None)


# ---------------------------------------------------------------------------------------------
# the largest singular value per frequency
# ---------------------------------------------------------------------------------------------

def sigma2_rows(T, *, nw: int | None = None, callbacks: list | None = None,
                fd_hessian: bool = False):
    """Squared largest singular value of a matrix of CRow entries, per frequency (one row).

    Column or row channels: the squared Euclidean norm (smooth).  Two columns (or two rows): the
    largest eigenvalue of the 2x2 Gram matrix in closed form.  Wider channels: `SigmaMax2`, a
    compiled SVD per frequency with its exact derivative (kept alive in ``callbacks``)."""
    p, m = len(T), len(T[0])
    entries = [x for r in T for x in r if x is not None]
    if not entries:
        raise ValueError("the channel is structurally zero")
    if p == 1 or m == 1:
        acc = None
        for x in entries:
            acc = x.abs2() if acc is None else acc + x.abs2()
        return acc
    if min(p, m) == 2:
        if m != 2:  # use the 2x2 Gram matrix of the smaller side
            T = [list(c) for c in zip(*T)]
        cols = [[r[j] for r in T] for j in range(2)]

        def dot(u, v):  # u^H v
            acc = None
            for x, y in zip(u, v):
                if x is None or y is None:
                    continue
                acc = _add(acc, x.conj() * y)
            return acc if acc is not None else CRow(0, 0)

        g11 = dot(cols[0], cols[0]).re
        g22 = dot(cols[1], cols[1]).re
        g12 = dot(cols[0], cols[1])
        half = 0.5 * (g11 - g22)
        return 0.5 * (g11 + g22) + ca.sqrt(half * half + g12.abs2() + 1e-300)
    if nw is None:
        raise ValueError("a channel wider than 2 needs the grid size nw")
    width = int(nw)
    zero = ca.DM.zeros(1, width)
    re = ca.vertcat(*[(x.re if x is not None else zero) + zero for r in T for x in r])
    im = ca.vertcat(*[(x.im if x is not None else zero) + zero for r in T for x in r])
    cb = SigmaMax2(f"sigma2_{p}x{m}_{len(callbacks or [])}", p, m, width, fd_hessian=fd_hessian)
    if callbacks is not None:
        callbacks.append(cb)
    return cb(ca.vertcat(re, im))


class SigmaMax2(ca.Callback):
    """x (2 p m rows: Re T row-major, then Im T; one column per frequency) -> sigma_max(T)^2
    per frequency, with the exact Jacobian from the top singular vectors:
    d sigma^2 / d Re T_ij = 2 sigma Re(conj(u_i) v_j), d / d Im T_ij = -2 sigma Im(conj(u_i) v_j).
    (Exact where the largest singular value is simple, the usual caveat of a max.)"""

    def __init__(self, name, p, m, nw, fd_hessian=False):
        ca.Callback.__init__(self)
        self.p, self.m, self.nw = int(p), int(m), int(nw)
        self.fd_hessian = fd_hessian
        self._jac = None
        self._local = threading.local()
        self.construct(name, {"enable_fd": False})

    @contextlib.contextmanager
    def only(self, freqs):
        """Within this context (in this thread), evaluate the frequencies ``freqs`` only (an
        index array; None: all): the other outputs are 0 and their Jacobian rows zero.  For
        IPOPT's active set, which keeps a few rows of the grid: each frequency's SVD is the
        same LAPACK call either way, so the kept values are those of a full evaluation."""
        mask = None
        if freqs is not None:
            mask = np.zeros(self.nw, bool)
            mask[np.asarray(freqs, np.intp)] = True
        old = getattr(self._local, "mask", None)
        self._local.mask = mask
        try:
            yield
        finally:
            self._local.mask = old

    def _selected(self, ok):
        mask = getattr(self._local, "mask", None)
        return ok if mask is None else ok & mask

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(2 * self.p * self.m, self.nw)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.nw)

    def _T(self, x):
        x = np.asarray(x)
        pm = self.p * self.m
        T = (x[:pm] + 1j * x[pm:]).T.reshape(self.nw, self.p, self.m)
        return T

    def eval(self, arg):
        T = self._T(arg[0])
        with np.errstate(all="ignore"):
            ok = np.all(np.isfinite(T.reshape(self.nw, -1)), axis=1)
            out = np.full(self.nw, np.inf)
            sel = self._selected(ok)
            if sel is not ok:
                out[~sel & ok] = 0.0  # not asked for
            if sel.any():
                out[sel] = np.linalg.svd(T[sel], compute_uv=False)[:, 0] ** 2
        return [out.reshape(1, -1)]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _SigmaMax2Jacobian(name, self, 1e-7 if self.fd_hessian else None)
        return self._jac


class _SigmaMax2Jacobian(JacobianCallback):
    def _setup(self):
        pr = self.parent
        k = 2 * pr.p * pr.m
        rows = np.repeat(np.arange(pr.nw), k)
        cols = (np.arange(k)[None, :] + k * np.arange(pr.nw)[:, None]).ravel()
        self._sp = ca.Sparsity.triplet(pr.nw, k * pr.nw, rows.tolist(), cols.tolist())

    def get_sparsity_out(self, i):
        return self._sp

    def eval(self, arg):
        pr = self.parent
        T = pr._T(arg[0])
        vals = np.zeros((pr.nw, 2 * pr.p * pr.m))
        ok = pr._selected(np.all(np.isfinite(T.reshape(pr.nw, -1)), axis=1))
        if ok.any():
            U, s, Vh = np.linalg.svd(T[ok])
            u = U[:, :, 0]
            v = np.conj(Vh[:, 0, :])
            G = np.conj(u)[:, :, None] * v[:, None, :]  # (nw, p, m)
            two_s = 2.0 * s[:, 0, None, None]
            vals[ok] = np.concatenate([(two_s * G.real).reshape(-1, pr.p * pr.m),
                                       (-two_s * G.imag).reshape(-1, pr.p * pr.m)], axis=1)
        return [ca.DM(self._sp, vals.ravel())]


# ---------------------------------------------------------------------------------------------
# the controllers' frequency responses
# ---------------------------------------------------------------------------------------------

def controller_response(structures, parts, grid):
    """K(j w) of every loop as a block-diagonal matrix of CRow entries (None = 0).

    ``structures`` in loop order, ``parts`` their symbolic parameter columns (MX)."""
    w = np.asarray(grid, float)
    nu = sum(s.n_outputs for s in structures)
    ny = sum(s.n_inputs for s in structures)
    K = [[None] * ny for _ in range(nu)]
    r0 = c0 = 0
    for s, th in zip(structures, parts):
        blk = _structure_response(s, th, w)
        for a in range(s.n_outputs):
            for b in range(s.n_inputs):
                K[r0 + a][c0 + b] = blk[a][b]
        r0 += s.n_outputs
        c0 += s.n_inputs
    return K


def _powers(w, deg):
    jw = 1j * w
    pw = np.vstack([jw ** k for k in range(deg + 1)])  # lowest power first
    return ca.DM(pw.real), ca.DM(pw.imag)


def _structure_response(s, th, w):
    nw = w.size
    if getattr(s, "is_fixed", False):  # a given controller: numbers
        from ..model.systems import freqresp

        A, B, C, D = s.ss(np.zeros(0))
        H = freqresp(A, B, C, D, w)
        return [[None if not np.any(H[:, a, b]) else
                 CRow(ca.DM(H[:, a, b].real.reshape(1, -1)), ca.DM(H[:, a, b].imag.reshape(1, -1)))
                 for b in range(s.n_inputs)] for a in range(s.n_outputs)]
    if hasattr(s, "num_den_function"):
        num, den = s.num_den_function(th)
        R, I = _powers(w, max(num.shape[1], den.shape[1]) - 1)

        def peval(c):  # coefficients highest power first -> CRow
            k = c.shape[1]
            low = c[:, list(range(k - 1, -1, -1))]
            return CRow(ca.mtimes(low, R[:k, :]), ca.mtimes(low, I[:k, :]))

        return [[peval(num) / peval(den)]]
    Ak, Bk, Ck, Dk = s.ss_symbolic(th)
    if s.n_states == 0:
        return [[CRow(Dk[a, b] * ca.DM.ones(1, nw), ca.DM.zeros(1, nw))
                 for b in range(s.n_inputs)] for a in range(s.n_outputs)]
    F = ss_response_function(s.n_states, s.n_inputs, s.n_outputs)
    re, im = F.map(nw)(Ak, Bk, Ck, Dk, ca.DM(w.reshape(1, -1)))
    m = s.n_inputs
    return [[CRow(re[a * m + b, :], im[a * m + b, :]) for b in range(m)]
            for a in range(s.n_outputs)]


_SS_CACHE: dict = {}


def ss_response_function(n, m, p):
    """(Ak, Bk, Ck, Dk, w) -> Re, Im of Ck (jwI - Ak)^-1 Bk + Dk (p*m rows, row-major), by the
    real 2n x 2n system [[-Ak, -wI], [wI, -Ak]] [Xr; Xi] = [Bk; 0] (symbolic QR solve)."""
    key = (n, m, p)
    if key not in _SS_CACHE:
        A = ca.SX.sym("A", n, n)
        B = ca.SX.sym("B", n, m)
        C = ca.SX.sym("C", p, n)
        D = ca.SX.sym("D", p, m)
        w = ca.SX.sym("w")
        eye = ca.SX.eye(n)
        M = ca.vertcat(ca.horzcat(-A, -w * eye), ca.horzcat(w * eye, -A))
        X = ca.solve(M, ca.vertcat(B, ca.SX.zeros(n, m)))
        Kr = ca.mtimes(C, X[:n, :]) + D
        Ki = ca.mtimes(C, X[n:, :])
        _SS_CACHE[key] = ca.Function("ss_response", [A, B, C, D, w],
                                     [ca.reshape(Kr.T, p * m, 1), ca.reshape(Ki.T, p * m, 1)])
    return _SS_CACHE[key]
