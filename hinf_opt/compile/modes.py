"""Closed-loop modes: which modes the loops can move, and constraints on the ones they do.

* `loop_plant`: the part of a model the loops move.  States that cannot reach the loops'
  measurements, or cannot be reached from their controls, through the sparsity of (A, B2, C2)
  (e.g. the states of augw's weights W1, W2, W3) keep their open-loop eigenvalues for every
  controller: they are removed structurally, exactly.  On the rest, a scale-free PBH test
  (`pbh_test`) finds modes that are (numerically) uncontrollable from the loops' controls or
  unobservable from their measurements: A balanced by a diagonal similarity, B's columns and
  C's rows scaled to unit length (so the states', controls' and measurements' units drop out),
  a simple eigenvalue has the measures ``||v^H B|| / ||v||`` and ``||C u|| / ||u||`` (u, v its
  right and left eigenvectors); the copies of a multiple eigenvalue (semisimple or a Jordan
  block) the rank test ``[A - l I; C]`` restricted to their invariant subspace, relative to
  ||A||, one measure per copy.  A measure at most ``tol`` (default 1e-6) is 0: those modes too
  are *fixed modes*, listed once per eigenvalue with their number of fixed copies.  On request
  they are split off (`split_hidden`: an orthogonal change of coordinates that removes their
  invariant subspace, exact to the tolerance), so a damping floor or a stability margin can
  leave them out.  Fixed modes are constant, so constraints check them once, when the problem
  is built.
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

from ..model.terms import damping_of  # noqa: F401  (used here, and re-exported)
from .callbacks import JacobianCallback, dm_vector

__all__ = ["FixedMode", "LoopPlant", "loop_plant", "damping_of", "ModeSpec", "mode_values",
           "mode_jacobian", "mode_rows_theta", "n_mode_rows", "ModeBlock", "ModeRows"]

BAND_TOL = 1e-6  # relative widening of a damping band for the solvers' rows (see _rows)
PAD = -1.0  # value of an unused row (a band holds fewer modes than rows): inactive, constant


# ---------------------------------------------------------------------------------------------
# fixed modes and the loop plant
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class FixedMode:
    """An open-loop mode no loop can move."""

    eigenvalue: complex
    kind: str          # "structural", "uncontrollable", "unobservable", "uncontrollable+unobservable"
    measure: float     # the PBH measure (0 for structural; the largest of its copies')
    states: tuple = ()  # the states it lives on, for structural modes
    multiplicity: int = 1  # fixed copies of this eigenvalue (a multiple one is listed once)

    def as_dict(self) -> dict:
        return {"eigenvalue": [float(self.eigenvalue.real), float(self.eigenvalue.imag)],
                "kind": self.kind, "measure": float(self.measure), "damping":
                float(damping_of(self.eigenvalue)), "states": list(self.states),
                "multiplicity": int(self.multiplicity)}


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


def balance(A, B, C):
    """A diagonal similarity (powers of 2, so exact) that balances A, applied to B and C:
    ``(D^-1 A D, D^-1 B, C D)``."""
    if A.shape[0] == 0:
        return A, B, C
    _, (sc, _perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return A * (1.0 / sc)[:, None] * sc[None, :], B / sc[:, None], C * sc[None, :]


def _unit_rows(M):
    """Each row scaled to unit length (a zero row stays zero), then the whole to unit 2-norm:
    the measurements' (or, for B^T, the controls') units and their number drop out."""
    M = np.asarray(M, float)
    if M.size == 0:
        return M
    r = np.linalg.norm(M, axis=1)
    M = M / np.where(r > 0, r, 1.0)[:, None]
    s = np.linalg.norm(M, 2)
    return M / s if s > 0 else M


@dataclass(frozen=True)
class _Cluster:
    """One eigenvalue of a PBH test (numerically equal eigenvalues counted once)."""

    value: complex          # the mean of the cluster's computed eigenvalues
    k: int                  # algebraic multiplicity
    measures: np.ndarray    # k PBH measures, ascending
    vectors: np.ndarray     # n x k: the directions the measures belong to (columns)


def _cluster_labels(lam, kappa, dist, spread):
    """Group eigenvalues at most ``spread`` apart that a perturbation of at most ``dist``
    could make equal (to first order |l_i - l_j| / (kappa_i + kappa_j), kappa the eigenvalue
    condition numbers): the copies of a multiple eigenvalue, semisimple or defective (a
    Jordan block's computed eigenvalues spread by eps^(1/k) ||A||, but have huge condition
    numbers)."""
    n = lam.size
    lab = np.arange(n)

    def root(i):
        while lab[i] != i:
            lab[i] = lab[lab[i]]
            i = lab[i]
        return i

    for i in range(n):
        d = np.abs(lam[i + 1:] - lam[i])
        for j in np.flatnonzero((d <= dist * (kappa[i] + kappa[i + 1:])) & (d <= spread)) + i + 1:
            a, b = root(i), root(j)
            if a != b:
                lab[max(a, b)] = min(a, b)
    return np.array([root(i) for i in range(n)])


def _pbh_clusters(A, M, s, tol, _reorder=True):
    """The observability PBH test of the pair (A, M) (M: output rows, already normalised;
    for controllability call it with (A^T, B^T)), per cluster of numerically equal
    eigenvalues.

    A simple eigenvalue with unit right eigenvector u has the measure ``||M u||`` (the
    cosine of the angle between u and M's row space when M has one row).  A cluster of k
    eigenvalues with mean l is reordered to the top of the complex Schur form
    (``A Q1 = Q1 T11``, Q1 an orthonormal basis of its invariant subspace) and has the k
    singular values of ``[(T11 - l I) / s; M Q1]``, the rank test ``[A - l I; C]`` restricted
    to the cluster, ``s`` the problem's scale (||A||): as many of them vanish as the
    eigenvalue has unobservable copies among its eigenvectors (semisimple or Jordan); for
    k = 1 this is the eigenvector measure.  Where the Schur reordering fails (LAPACK cannot
    swap clusters that close), the rank test on the whole matrix, ``[(A - l I) / s; M]``, its
    k smallest singular values, is the fallback."""
    n = A.shape[0]
    if n == 0:
        return []
    lam, vl, vr = scipy.linalg.eig(A, left=True, right=True)
    nr = np.linalg.norm(vr, axis=0)
    vr = vr / np.where(nr > 0, nr, 1.0)
    nl = np.linalg.norm(vl, axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = nl / np.maximum(np.abs(np.sum(np.conj(vl) * vr, axis=0)), 1e-300 * nl)
    kappa = np.where(np.isfinite(kappa), kappa, 1e300)
    labels = _cluster_labels(lam, kappa, 1e-2 * tol * s, 1e-3 * s)
    schur = None
    out = []
    for lab in np.unique(labels):
        idx = np.flatnonzero(labels == lab)
        k = idx.size
        mean = complex(np.mean(lam[idx]))
        if k == 1:
            u = vr[:, idx[0]]
            out.append(_Cluster(complex(lam[idx[0]]), 1,
                                np.array([np.linalg.norm(M @ u) if M.size else 0.0]),
                                u[:, None]))
            continue
        sig = V = None
        if _reorder:
            if schur is None:
                T, Z = scipy.linalg.schur(A.astype(complex), output="complex")
                # the Schur form's eigenvalues matched one to one to eig's (and their labels)
                from scipy.optimize import linear_sum_assignment

                rows, cols = linear_sum_assignment(np.abs(np.diag(T)[:, None] - lam[None, :]))
                pos_label = np.empty(n, int)
                pos_label[rows] = labels[cols]
                schur = (T, Z, pos_label)
            T, Z, pos_label = schur
            ts, qs, _w, m, _s, _sep, info = scipy.linalg.lapack.ztrsen(
                (pos_label == lab).astype(np.int32), T, Z, job="N")
            if info == 0 and m == k:
                Q1 = qs[:, :k]
                R = np.vstack([(ts[:k, :k] - mean * np.eye(k)) / s,
                               M @ Q1 if M.size else np.zeros((0, k))])
                _, sig, vh = np.linalg.svd(R, full_matrices=False)
                sig, V = sig[::-1], Q1 @ np.conj(vh[::-1]).T
        if sig is None:  # the fallback: the rank test on the whole matrix
            R = np.vstack([(A - mean * np.eye(n)) / s, M if M.size else np.zeros((0, n))])
            _, sg, vh = np.linalg.svd(R, full_matrices=False)
            sig, V = sg[::-1][:k], np.conj(vh[::-1][:k]).T
        out.append(_Cluster(mean, k, np.minimum(np.asarray(sig, float), 1.0), V))
    return out


def _scale(A):
    s = np.linalg.norm(A, 2) if A.size else 0.0
    return s if s > 0 else 1.0


def pbh_test(A, B, C, tol: float = 1e-6) -> list[dict]:
    """Scale-free PBH test of every eigenvalue of A: after balancing A (a diagonal
    similarity) and scaling B's columns and C's rows to unit length (the states', controls'
    and measurements' units drop out), per distinct eigenvalue (numerically equal ones, the
    copies of a multiple eigenvalue, counted once) ``{"eigenvalue", "multiplicity",
    "controllability", "observability"}``: each a list of ``multiplicity`` measures in [0, 1],
    ascending, as many of them 0 as the eigenvalue has uncontrollable / unobservable copies
    (see `_pbh_clusters`); a measure at most ``tol`` counts as 0.  For a simple eigenvalue
    with right and left eigenvectors u, v: ``||C u|| / ||u||`` and ``||v^H B|| / ||v||`` with
    the scaled C and B."""
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    C = np.asarray(C, float).reshape(-1, A.shape[0])
    Ab, Bb, Cb = balance(A, B, C)
    s = _scale(Ab)
    obs = _pbh_clusters(Ab, _unit_rows(Cb), s, tol)
    ctl = _pbh_clusters(Ab.T, _unit_rows(Bb.T), s, tol)
    out = []
    used = np.zeros(len(ctl), bool)
    for o in obs:
        d = np.array([abs(c.value - o.value) if not u else np.inf for c, u in zip(ctl, used)])
        j = int(np.argmin(d)) if d.size else -1
        cm = np.ones(o.k)
        if j >= 0 and np.isfinite(d[j]):
            used[j] = True
            cm = np.concatenate([ctl[j].measures, np.ones(max(0, o.k - ctl[j].k))])[:o.k]
        out.append({"eigenvalue": o.value, "multiplicity": o.k,
                    "controllability": [float(x) for x in np.sort(cm)],
                    "observability": [float(x) for x in o.measures]})
    return out


def pbh_measures(A, B, C, lam):
    """Controllability and observability measures of the eigenvalues ``lam`` of A, one
    ``(c, o)`` pair per entry (the form older callers use; see `pbh_test`).  The copies of a
    multiple eigenvalue in ``lam`` get the measures of its copies in ascending order, so that
    exactly as many of them as are uncontrollable / unobservable come out 0."""
    A = np.asarray(A, float)
    if A.shape[0] == 0:
        return [(1.0, 1.0) for _ in lam]
    tests = pbh_test(A, B, C)
    seen = [0] * len(tests)
    out = []
    for mu in lam:
        j = int(np.argmin([abs(t["eigenvalue"] - mu) for t in tests]))
        t, i = tests[j], seen[j]
        seen[j] += 1
        c = t["controllability"][min(i, t["multiplicity"] - 1)]
        o = t["observability"][min(i, t["multiplicity"] - 1)]
        out.append((float(c), float(o)))
    return out


def _real_basis(X, d=None):
    """An orthonormal real basis of span(X, conj X) (X complex, n x k)."""
    if X.shape[1] == 0:
        return np.zeros((X.shape[0], 0))
    Y = np.hstack([X.real, X.imag])
    U, sg, _ = np.linalg.svd(Y, full_matrices=False)
    if d is None:
        d = int(np.sum(sg > 1e-6 * sg[0]))
    return U[:, :d]


def _complement(X, n):
    """An orthonormal basis of the orthogonal complement of X's columns (X orthonormal)."""
    if X.shape[1] == 0:
        return np.eye(n)
    Q, _ = np.linalg.qr(np.hstack([X, np.eye(n)]))
    return Q[:, X.shape[1]:n]


def split_hidden(A, B, C, tol: float = 1e-6, *, balanced: bool = False):
    """Split off the modes of (A, B, C) that are unobservable (at ``tol``, see `pbh_test`)
    and then those of the rest that are uncontrollable: the part of the system a feedback
    from C to B moves, ``(W^T A W, W^T B, C W)`` with W orthonormal (in balanced
    coordinates), and the modes split off, ``[(eigenvalue, kind, copies, measure), ...]``.

    Unobservable subspaces are found cluster by cluster and split off; the test is repeated
    on the rest (a Jordan chain hides more copies than it has eigenvectors), until no measure
    is at most ``tol``; then the same for controllability on the observable rest (A^T, B^T).
    Transfer function and the moved modes are unchanged (to ``tol``)."""
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    C = np.asarray(C, float).reshape(-1, A.shape[0])
    if not balanced:
        A, B, C = balance(A, B, C)
    s = _scale(A)
    split = []
    for kind in ("unobservable", "uncontrollable"):
        while A.shape[0]:
            if kind == "unobservable":
                clusters = _pbh_clusters(A, _unit_rows(C), s, tol)
            else:  # the left eigenvectors / invariant subspaces: the same test on (A^T, B^T)
                clusters = _pbh_clusters(A.T, _unit_rows(B.T), s, tol)
            parts = []
            for c in clusters:
                d = int(np.sum(c.measures <= tol))
                im = c.value.imag
                if not d or im < -1e-12 * max(s, abs(c.value)):
                    continue  # nothing hidden, or the conjugate of a cluster taken with it
                X = c.vectors[:, :d]
                m = float(np.max(c.measures[:d]))
                if abs(im) <= 1e-12 * max(s, abs(c.value)):  # a real (self-conjugate) cluster
                    parts.append(_real_basis(X, d))
                    split.append((complex(c.value.real, 0.0), kind, d, m))
                else:
                    parts.append(_real_basis(X, 2 * d))
                    split += [(c.value, kind, d, m), (np.conj(c.value), kind, d, m)]
            if not parts:
                break
            X = _real_basis(np.hstack(parts), sum(p.shape[1] for p in parts))
            W = _complement(X, A.shape[0])
            A, B, C = W.T @ A @ W, W.T @ B, C @ W
    merged = []  # one entry per eigenvalue and kind (a Jordan chain is split in several passes)
    for mu, kind, d, m in split:
        for i, (mu2, kind2, d2, m2) in enumerate(merged):
            if kind2 == kind and abs(mu2 - mu) <= 1e-6 * s:
                merged[i] = (mu2, kind, d2 + d, max(m, m2))
                break
        else:
            merged.append((mu, kind, d, m))
    return A, B, C, merged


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
    Ad, Bd, Cd, split = split_hidden(Ak, Bk, Ck, tol)
    if split:
        tests = pbh_test(Ak, Bk, Ck, tol)
        for mu, kind, copies, measure in split:
            if kind == "unobservable" and tests:
                t = min(tests, key=lambda t: abs(t["eigenvalue"] - mu))
                if t["controllability"][0] <= tol:
                    kind = "uncontrollable+unobservable"
            fixed.append(FixedMode(complex(mu), kind, float(measure), multiplicity=copies))
    if deflate and split:
        return LoopPlant(Ad, Bd, Cd, D22, keep, fixed, True, tol)
    return LoopPlant(Ak, Bk, Ck, D22, keep, fixed, False, tol)


def deflate_modes(A, B, C, lams, *, left: bool):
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
        # a mode on the band's edge (to BAND_TOL, relative) counts as in the band: the rows
        # the solvers meet are then never weaker than the verdict's test (hinf_opt.compile.batch),
        # which a mode pushed onto the edge would otherwise pass or fail by rounding
        lo, hi = spec.band
        a = np.abs(lam.imag[cand])
        cand = cand[(a >= lo * (1 - BAND_TOL)) & (a <= hi * (1 + BAND_TOL))]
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
        mi = np.maximum(mi, 1e-12)
        return dl.real / mi - (li.real + spec.shift) * dmag / mi ** 2
    return dl.real + spec.zeta * dmag


def mode_rows_theta(lam, vl, vr, specs, m: int, Ja: np.ndarray):
    """`mode_jacobian` for several specs at once, chained with ``Ja`` = d vec(A) / d theta
    (column-major, n*n x p): [(values, d values / d theta)] per spec.  The eigenvalue
    derivatives d lambda / d theta = v^H (dA/dtheta) u / (v^H u) are formed once for every
    mode any spec uses (the same numbers as `mode_jacobian(...) @ Ja` to rounding)."""
    n = lam.size
    p = Ja.shape[1]
    picks = [_rows(lam, spec, m) for spec in specs]
    used = sorted({int(i) for _, idx in picks for i in idx if i >= 0})
    out = []
    if used:
        ii = np.array(used)
        u = vr[:, ii]
        v = vl[:, ii]
        s = np.sum(np.conj(v) * u, axis=0)
        s = np.where(np.abs(s) < 1e-300, 1e-300, s)
        G = (np.conj(v)[:, None, :] * (u / s)[None, :, :]).reshape(n * n, ii.size, order="F")
        dl = G.T @ Ja  # d lambda / d theta, one row per used mode (complex)
        where = {k: r for r, k in enumerate(used)}
    for spec, (g, idx) in zip(specs, picks):
        vals = np.where(idx >= 0, g[np.maximum(idx, 0)], PAD) if idx.size else np.zeros(0)
        J = np.zeros((m, p))
        sel = np.flatnonzero(idx >= 0)
        if sel.size:
            rows = np.array([where[int(i)] for i in idx[sel]])
            J[sel] = _row_derivative(lam[idx[sel]], dl[rows].T, spec).T
        out.append((vals, J))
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
