"""Closed-loop modes: which modes the loops can move, and constraints on the ones they do.

* `loop_plant`: the part of a model the loops move.  States that cannot reach the loops'
  measurements, or cannot be reached from their controls, through the sparsity of (A, B2, C2)
  (e.g. the states of augw's weights W1, W2, W3) keep their open-loop eigenvalues for every
  controller: they are removed structurally, exactly.  On the rest, a PBH test finds modes that
  are (numerically) uncontrollable from the loops' controls or unobservable from their
  measurements: after balancing, ``||v^H B2|| / (||v|| ||B2||)`` or ``||C2 u|| / (||C2|| ||u||)``
  (u, v the right and left eigenvectors) at most ``tol`` (default 1e-6); the rank form
  ``sigma_min([A - l I, B2])`` for repeated eigenvalues.  Those too are *fixed modes*; on request they are
  deflated (an orthogonal change of coordinates that splits off their invariant subspace, exact
  to the tolerance), so a damping floor or a stability margin can leave them out.  Fixed modes
  are constant, so constraints check them once, when the problem is built.
* `mode_values`: constraint values ``g = Re(l) + zeta |l| + shift`` per mode (conjugate pairs
  once), optionally only for modes whose |Im(l)| lies in a band, sorted descending, a fixed
  number of rows (the ceil(n/2) largest); with `mode_jacobian` their derivatives with respect to
  vec(A) from left/right eigenvectors, ``dl = v^H dA u / (v^H u)``.
* `ModeBlock`: those values for one model as a CasADi Callback of the parameters, with its exact
  Jacobian, and the eigen-decomposition of the last point cached between the value and the
  Jacobian call.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg

from .callbacks import JacobianCallback, dm_vector

__all__ = ["FixedMode", "LoopPlant", "loop_plant", "damping_of", "ModeSpec", "mode_values",
           "mode_jacobian", "n_mode_rows", "ModeBlock", "ModeRows"]

PAD = -1.0  # value of an unused row (a band holds fewer modes than rows): inactive, constant


def damping_of(eigs):
    """zeta = -Re(l)/|l| (MATLAB damp); an eigenvalue at the origin has zeta = 0."""
    eigs = np.asarray(eigs)
    mag = np.abs(eigs)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mag > 0, -eigs.real / np.where(mag > 0, mag, 1.0), 0.0)


# ---------------------------------------------------------------------------------------------
# fixed modes and the loop plant
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FixedMode:
    """An open-loop mode no loop can move."""

    eigenvalue: complex
    kind: str          # "structural", "uncontrollable", "unobservable", "uncontrollable+unobservable"
    measure: float     # the PBH measure (0 for structural)
    states: tuple = ()  # the states it lives on, for structural modes

    def as_dict(self) -> dict:
        return {"eigenvalue": [float(self.eigenvalue.real), float(self.eigenvalue.imag)],
                "kind": self.kind, "measure": float(self.measure), "damping":
                float(damping_of(self.eigenvalue)), "states": list(self.states)}


@dataclass
class LoopPlant:
    """(A, B2, C2, D22) of the states the loops move, with what was split off."""

    A: np.ndarray
    B2: np.ndarray
    C2: np.ndarray
    D22: np.ndarray
    keep: np.ndarray                      # structural: which plant states are loop states
    fixed: list = field(default_factory=list)   # every fixed mode found
    deflated: bool = False                # numerically fixed modes split off
    tol: float = 1e-6

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def fixed_eigenvalues(self, *, numeric: bool = True) -> np.ndarray:
        """Eigenvalues of the fixed modes (structural ones always; numerical ones if
        ``numeric``)."""
        return np.array([f.eigenvalue for f in self.fixed
                         if numeric or f.kind == "structural"], complex)

    def moving_includes_numeric_fixed(self) -> bool:
        return not self.deflated and any(f.kind != "structural" for f in self.fixed)


def _reach(adj: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Nodes reachable from ``start`` along edges adj[i, j] != 0 meaning j -> i."""
    seen = start.copy()
    frontier = start.copy()
    while frontier.any():
        nxt = np.any(adj[:, frontier], axis=1) & ~seen
        seen |= nxt
        frontier = nxt
    return seen


def structural_loop_states(A, B2, C2) -> np.ndarray:
    """Mask of the states reachable from the controls and reaching the measurements."""
    nz = np.asarray(A) != 0
    ctrl = _reach(nz, np.any(np.asarray(B2) != 0, axis=1))
    obs = _reach(nz.T, np.any(np.asarray(C2) != 0, axis=0))
    return ctrl & obs


def _pbh(A, B, C, lam):
    """Controllability and observability measures of the eigenvalues ``lam`` of A (a PBH test
    in a form that does not depend on the states' units): after balancing A (a diagonal
    similarity), for a simple eigenvalue with right/left eigenvectors u, v the measures are
    ``||v^H B|| / (||v|| ||B||)`` and ``||C u|| / (||C|| ||u||)`` (zero exactly when the mode is
    uncontrollable / unobservable); for a repeated eigenvalue, whose eigenvectors are not unique,
    ``sigma_min([A - l I, B]) / ||[A - l I, B]||`` and its dual."""
    n = A.shape[0]
    if n == 0:
        return [(1.0, 1.0) for _ in lam]
    _, (sc, _perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    Ab = A * (1.0 / sc)[:, None] * sc[None, :]
    Bb = B / sc[:, None]
    Cb = C * sc[None, :]
    nb = max(np.linalg.norm(Bb), 1e-300)
    nc = max(np.linalg.norm(Cb), 1e-300)
    ev, vl, vr = scipy.linalg.eig(Ab, left=True, right=True)
    out = []
    for mu in lam:
        d = np.abs(ev - mu)
        j = int(np.argmin(d))
        scale = max(1.0, abs(mu))
        repeated = np.sum(d <= 1e-6 * scale) > 1
        if not repeated:
            v, u = vl[:, j], vr[:, j]
            c = np.linalg.norm(np.conj(v) @ Bb) / (np.linalg.norm(v) * nb)
            o = np.linalg.norm(Cb @ u) / (np.linalg.norm(u) * nc)
        else:
            M = Ab - mu * np.eye(n)
            Mc, Mo = np.hstack([M, Bb]), np.vstack([M, Cb])
            c = np.linalg.svd(Mc, compute_uv=False)[-1] / max(np.linalg.norm(Mc, 2), 1e-300)
            o = np.linalg.svd(Mo, compute_uv=False)[-1] / max(np.linalg.norm(Mo, 2), 1e-300)
        out.append((float(c), float(o)))
    return out


def loop_plant(P, state_names=(), *, deflate: bool = False, tol: float = 1e-6) -> LoopPlant:
    """The loop plant of the reduced blocks ``P`` (see module docstring)."""
    A, _, B2, _, C2, _, _, _, D22 = (np.asarray(m, float) for m in P)
    keep = structural_loop_states(A, B2, C2)
    names = list(state_names) if len(state_names) == A.shape[0] else \
        [f"x{i + 1}" for i in range(A.shape[0])]
    fixed = []
    rem = ~keep
    if rem.any():
        for mu in np.linalg.eigvals(A[np.ix_(rem, rem)]):
            fixed.append(FixedMode(complex(mu), "structural", 0.0,
                                   tuple(n for n, r in zip(names, rem) if r)))
    Ak, Bk, Ck = A[np.ix_(keep, keep)], B2[keep], C2[:, keep]
    lam = np.linalg.eigvals(Ak) if Ak.size else np.zeros(0, complex)
    unobs, unctrl = [], []
    for mu, (c, o) in zip(lam, _pbh(Ak, Bk, Ck, lam)):
        if min(c, o) <= tol:
            kind = ("uncontrollable+unobservable" if c <= tol and o <= tol else
                    "uncontrollable" if c <= tol else "unobservable")
            fixed.append(FixedMode(complex(mu), kind, float(min(c, o))))
            (unobs if o <= tol else unctrl).append(complex(mu))
    deflated = False
    if deflate and (unobs or unctrl):
        Ak, Bk, Ck = _deflate(Ak, Bk, Ck, unobs, left=False)
        if unctrl:
            Ak, Bk, Ck = _deflate(Ak, Bk, Ck, unctrl, left=True)
        deflated = True
    return LoopPlant(Ak, Bk, Ck, D22, keep, fixed, deflated, tol)


def _deflate(A, B, C, lams, *, left: bool):
    """Split off the (right, or with ``left`` left) invariant subspace of the eigenvalues
    ``lams`` by an orthogonal change of coordinates; returns the complement's (A, B, C)."""
    if not lams:
        return A, B, C
    targets = np.array(lams, complex)

    def pick(re, im):
        mu = re + 1j * im
        return bool(np.any(np.abs(targets - mu) <= 1e-6 * np.maximum(1.0, np.abs(targets))))

    M = A.T if left else A
    T, Z, sdim = scipy.linalg.schur(M, output="real", sort=pick)
    want = int(sum(1 for mu in np.linalg.eigvals(M) if pick(mu.real, mu.imag)))
    if sdim != want or sdim == 0:
        return A, B, C  # a cluster the sort could not separate: keep everything
    W = Z[:, sdim:]
    return W.T @ A @ W, W.T @ B, C @ W


# ---------------------------------------------------------------------------------------------
# constraint values on modes
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ModeSpec:
    """``Re(l) + zeta |l| + shift <= 0`` for the modes with |Im l| in ``band`` (None: all);
    ``ratio``: the scale-free form ``(Re(l) + shift)/|l| + zeta``."""

    zeta: float = 0.0
    shift: float = 0.0
    band: tuple | None = None
    ratio: bool = False


def n_mode_rows(n: int) -> int:
    """Rows kept for an n x n matrix: one per mode, conjugates once, the ceil(n/2) largest (a
    real n x n matrix always has at least ceil(n/2) eigenvalues with Im >= 0)."""
    return (n + 1) // 2


def _g(lam, spec: ModeSpec):
    mag = np.abs(lam)
    if spec.ratio:
        return (lam.real + spec.shift) / np.maximum(mag, 1e-12) + spec.zeta
    return lam.real + spec.zeta * mag + spec.shift


def _rows(lam, spec: ModeSpec, m: int):
    """Indices of the modes that fill the ``m`` rows (descending g), -1 for padding."""
    n = lam.size
    g = _g(lam, spec)
    upper = np.flatnonzero(lam.imag >= 0)
    cand = upper if upper.size >= m else np.arange(n)
    if spec.band is not None:
        lo, hi = spec.band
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
    li = lam[ii]
    mi = np.abs(li)
    with np.errstate(invalid="ignore", divide="ignore"):
        dmag = np.where(mi > 0, (np.conj(li) * G).real / np.where(mi > 0, mi, 1.0), 0.0)
    if spec.ratio:
        mi = np.maximum(mi, 1e-12)
        dg = G.real / mi - (li.real + spec.shift) * dmag / mi ** 2
    else:
        dg = G.real + spec.zeta * dmag
    J[sel] = dg.reshape(n * n, sel.size, order="F").T  # column-major vec(A), CasADi's layout
    return vals, J


def _eig_left_right(A: np.ndarray):
    """``scipy.linalg.eig(A, left=True, right=True)`` (the same LAPACK dgeev and the same
    complex eigenvectors) without its per-call checks, for the IPOPT callbacks."""
    n = A.shape[0]
    if n == 0 or A.dtype != np.float64 or not A.flags.c_contiguous and not A.flags.f_contiguous:
        return scipy.linalg.eig(A, left=True, right=True)
    if n not in _GEEV:  # scipy's own workspace query (the same blocking, the same bits)
        import scipy.linalg.lapack as lapack
        from scipy.linalg._decomp import _compute_lwork

        geev, geev_lwork = lapack.get_lapack_funcs(("geev", "geev_lwork"), (A,))
        _GEEV[n] = (geev, _compute_lwork(geev_lwork, n, compute_vl=1, compute_vr=1))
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


class _EigCache:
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
        v = _eig_left_right(A)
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
        self.cache = _EigCache()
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
        self.cache = _EigCache()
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
