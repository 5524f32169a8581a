"""Objective and constraint building blocks.

* Complex element-wise arithmetic on CasADi rows (one entry per frequency), used to evaluate the
  closed-loop frequency response from the plant's response (computed once) and the controllers'
  (cheap in theta): T = P11 + P12 K (I - P22 K)^-1 P21.
* Squared largest singular values of such matrices, smooth where the channel is a column or a
  row, closed form for a 2-column (or 2-row) channel.
* Eigenvalue constraints ``Re(l) + zeta |l| + shift <= 0`` with exact derivatives from the
  eigenvector sensitivity ``dl = v^H dA u / (v^H u)`` (CasADi cannot differentiate eig of a
  non-symmetric matrix), as a CasADi Callback of the parameters whose Jacobian is another
  Callback.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

__all__ = ["CRow", "cmat_solve", "sigma2_rows", "ModeConstraint", "eig_constraint_values",
           "damping_of", "leverrier"]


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

    def abs2(self):
        return self.re * self.re + self.im * self.im


def cmat_mul(X, Y):
    """Product of two matrices of CRow entries (lists of lists)."""
    n, m, p = len(X), len(Y), len(Y[0]) if Y else 0
    out = []
    for i in range(n):
        row = []
        for j in range(p):
            acc = None
            for k in range(m):
                if X[i][k] is None or Y[k][j] is None:
                    continue
                t = X[i][k] * Y[k][j]
                acc = t if acc is None else acc + t
            row.append(acc)
        out.append(row)
    return out


def cmat_solve(M, R):
    """Solve M X = R per frequency by Gaussian elimination without pivoting (M is I - P22 K,
    close to the identity for the small loop gains of interest; a zero pivot shows up as
    inf/nan, which the caller treats as an ill-posed candidate)."""
    n = len(M)
    M = [list(r) for r in M]
    R = [list(r) for r in R]
    for k in range(n):
        piv = M[k][k]
        for i in range(k + 1, n):
            if M[i][k] is None:
                continue
            f = M[i][k] / piv
            for j in range(k, n):
                if M[k][j] is not None:
                    M[i][j] = (M[i][j] - f * M[k][j]) if M[i][j] is not None else \
                        (CRow(0, 0) - f * M[k][j])
            for j in range(len(R[0])):
                if R[k][j] is not None:
                    R[i][j] = (R[i][j] - f * R[k][j]) if R[i][j] is not None else \
                        (CRow(0, 0) - f * R[k][j])
    X = [[None] * len(R[0]) for _ in range(n)]
    for i in reversed(range(n)):
        for j in range(len(R[0])):
            acc = R[i][j]
            for k in range(i + 1, n):
                if M[i][k] is not None and X[k][j] is not None:
                    t = M[i][k] * X[k][j]
                    acc = (acc - t) if acc is not None else (CRow(0, 0) - t)
            X[i][j] = None if acc is None else acc / M[i][i]
    return X


def sigma2_rows(T):
    """Squared largest singular value of a matrix of CRow entries, per frequency.

    Column or row channels: the squared Euclidean norm (smooth).  Two columns (or two rows): the
    largest eigenvalue of the 2x2 Gram matrix in closed form.  Larger matrix channels are not
    supported by the symbolic path (split them into column channels, whose max is a lower bound,
    or use the exact norm in analysis)."""
    p, m = len(T), len(T[0])
    zero = None

    def a2(x):
        return x.abs2() if x is not None else zero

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
                t = CRow(x.re, -x.im) * y
                acc = t if acc is None else acc + t
            return acc if acc is not None else CRow(0, 0)

        g11 = dot(cols[0], cols[0]).re
        g22 = dot(cols[1], cols[1]).re
        g12 = dot(cols[0], cols[1])
        half = 0.5 * (g11 - g22)
        return 0.5 * (g11 + g22) + ca.sqrt(half * half + g12.abs2() + 1e-300)
    raise NotImplementedError(
        f"a {p}x{m} matrix channel: the symbolic sigma-max handles column, row and 2-wide "
        "channels; give the channel as several column channels")


def leverrier(Ak, Bk, Ck, Dk):
    """K(s) = N(s)/d(s) of a state-space controller by Faddeev-LeVerrier.

    Returns (num, den): ``den`` the coefficients of det(sI - A), lowest power first, and ``num``
    a list (lowest power first) of (nu x ny) coefficient matrices of C adj(sI - A) B + D d(s).
    Works for CasADi SX/MX and numpy inputs of small order.
    """
    n = Ak.shape[0]
    if n == 0:
        return [Dk], [1.0]
    eye = ca.DM.eye(n) if not isinstance(Ak, np.ndarray) else np.eye(n)
    M = eye
    c = [1.0]  # c[k] multiplies s^(n-k)
    Ms = [M]
    for k in range(1, n + 1):
        AM = Ak @ M
        ck = -_trace(AM) / k
        c.append(ck)
        if k < n:
            M = AM + ck * eye
            Ms.append(M)
    # adj(sI - A) = sum_{k=0}^{n-1} s^(n-1-k) Ms[k]; den = sum_k c[k] s^(n-k)
    num_hi = [Ck @ Ms[k] @ Bk for k in range(n)]  # coefficient of s^(n-1-k)
    den_low = [c[n - j] for j in range(n + 1)]     # coefficient of s^j
    num_low = []
    for j in range(n + 1):                        # coefficient of s^j
        term = Dk * den_low[j]
        if j <= n - 1:
            term = term + num_hi[n - 1 - j]
        num_low.append(term)
    return num_low, den_low


def _trace(M):
    return ca.trace(M) if not isinstance(M, np.ndarray) else np.trace(M)


# ---------------------------------------------------------------------------------------------
# eigenvalue constraints
# ---------------------------------------------------------------------------------------------

def damping_of(eigs):
    eigs = np.asarray(eigs)
    mag = np.abs(eigs)
    return np.where(mag > 0, -eigs.real / np.where(mag > 0, mag, 1.0), 0.0)


def n_mode_constraints(n: int) -> int:
    """Constraints kept for an n x n matrix: one per mode, conjugates once, the ceil(n/2) largest
    (a real n x n matrix always has at least ceil(n/2) eigenvalues with Im >= 0)."""
    return (n + 1) // 2


def eig_constraint_values(A, zeta: float, shift: float = 0.0, *, with_jacobian: bool = False,
                          ratio: bool = False):
    """g_i = Re(l_i) + zeta |l_i| + shift per mode of A (conjugate pairs once), sorted
    descending, the ceil(n/2) largest.

    Keeping each pair once keeps the constraint Jacobian free of duplicated rows (which IPOPT
    handles poorly); the dropped values are the most negative, inactive ones.  With
    ``with_jacobian``: also dg/dvec(A) (column-major vec, CasADi's layout), rows in the same
    order, from the left/right eigenvectors."""
    n = A.shape[0]
    m = n_mode_constraints(n)
    if with_jacobian:
        lam, vl, vr = scipy.linalg.eig(A, left=True, right=True)
    else:
        lam = np.linalg.eigvals(A)
    mag = np.abs(lam)
    if ratio:  # zeta_min - zeta(l): scale-free (each mode weighted alike)
        g = (lam.real + shift) / np.maximum(mag, 1e-12) + zeta
    else:
        g = lam.real + zeta * mag + shift
    upper = np.flatnonzero(lam.imag >= 0)
    # a complex pair in the upper half plane is kept once; real eigenvalues each once
    cand = upper if upper.size >= m else np.arange(n)
    order = cand[np.argsort(-g[cand], kind="stable")][:m]
    if not with_jacobian:
        return g[order]
    J = np.zeros((m, n * n))
    for r, i in enumerate(order):
        u = vr[:, i]
        v = vl[:, i]
        s = np.vdot(v, u)  # v^H u
        if abs(s) < 1e-300:
            s = 1e-300
        G = np.outer(np.conj(v), u) / s  # dl/dA[j,k]
        li = lam[i]
        mi = abs(li)
        dmag = (np.conj(li) * G).real / mi if mi > 0 else np.zeros_like(G.real)
        if ratio:
            mi = max(mi, 1e-12)
            dg = G.real / mi - (li.real + shift) * dmag / mi ** 2
        else:
            dg = G.real + zeta * dmag
        J[r] = dg.ravel(order="F")
    return g[order], J


class ModeConstraint(ca.Callback):
    """Mode constraints as a function of the parameters u directly: u -> sorted g (m).

    ``a_fun(u) -> vec(A)`` and ``a_jac(u) -> d vec(A)/du`` are compiled CasADi functions; the
    Jacobian dg/du = dg/dvec(A) dvec(A)/du is exact (eigenvector sensitivity).  The Jacobian
    callback is finite-differenced by CasADi where second derivatives are asked for (an exact
    Lagrangian Hessian for IPOPT): p directions, cheap for fixed-structure controllers.
    """

    def __init__(self, name: str, a_fun: ca.Function, a_jac: ca.Function, n: int, zeta: float,
                 shift: float = 0.0, ratio: bool = False, fd_hessian: bool = True):
        ca.Callback.__init__(self)
        self.a_fun, self.a_jac = a_fun, a_jac
        self.n, self.p = int(n), int(a_fun.size1_in(0))
        self.zeta, self.shift, self.ratio = float(zeta), float(shift), ratio
        self.fd_hessian = fd_hessian
        self.m = n_mode_constraints(self.n)
        self._jac = None
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.p, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.m, 1)

    def _A(self, u):
        return np.asarray(self.a_fun(u)).reshape(self.n, self.n, order="F")

    def eval(self, arg):
        A = self._A(arg[0])
        if not np.all(np.isfinite(A)):
            return [np.full(self.m, np.inf)]
        return [eig_constraint_values(A, self.zeta, self.shift, ratio=self.ratio)]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _ModeJacobian(name, self)
        return self._jac


class _ModeJacobian(ca.Callback):
    def __init__(self, name, parent: ModeConstraint):
        ca.Callback.__init__(self)
        self.parent = parent
        opts = {"enable_fd": parent.fd_hessian}
        if parent.fd_hessian:
            opts.update({"fd_method": "central", "fd_options": {"h": 1e-6}})
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        pr = self.parent
        return ca.Sparsity.dense(pr.p, 1) if i == 0 else ca.Sparsity.dense(pr.m, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.parent.m, self.parent.p)

    def eval(self, arg):
        pr = self.parent
        A = pr._A(arg[0])
        if not np.all(np.isfinite(A)):
            return [np.zeros((pr.m, pr.p))]
        _, J = eig_constraint_values(A, pr.zeta, pr.shift, with_jacobian=True, ratio=pr.ratio)
        return [J @ np.asarray(pr.a_jac(arg[0]))]
