"""Fixed modes and the loop plant.

`loop_plant`: the part of a model the loops move.  States that cannot reach the loops'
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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..model.terms import damping_of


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


def reach_from(adj: np.ndarray, start: np.ndarray) -> np.ndarray:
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
    ctrl = reach_from(nz, np.any(np.asarray(B2) != 0, axis=1))
    obs = reach_from(nz.T, np.any(np.asarray(C2) != 0, axis=0))
    return ctrl & obs


def balance(A, B, C):
    """A diagonal similarity (powers of 2, so exact) that balances A, applied to B and C:
    ``(D^-1 A D, D^-1 B, C D)``."""
    if A.shape[0] == 0:
        return A, B, C
    _, (sc, _perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return A * (1.0 / sc)[:, None] * sc[None, :], B / sc[:, None], C * sc[None, :]


def unit_rows(M, like=None):
    """Each row scaled to unit length (a zero row stays zero), then the whole to unit 2-norm:
    the measurements' (or, for B^T, the controls') units and their number drop out.  With
    ``like`` (a matrix with M's rows), M is scaled as ``like`` would be."""
    M = np.asarray(M, float)
    if M.size == 0:
        return M
    ref = M if like is None else np.asarray(like, float)
    r = np.linalg.norm(ref, axis=1)
    d = np.where(r > 0, r, 1.0)[:, None]
    M = M / d
    s = np.linalg.norm(M if like is None else ref / d, 2)
    return M / s if s > 0 else M


@dataclass(frozen=True)
class Cluster:
    """One eigenvalue of a PBH test (numerically equal eigenvalues counted once)."""

    value: complex          # the mean of the cluster's computed eigenvalues
    k: int                  # algebraic multiplicity
    measures: np.ndarray    # k PBH measures, ascending
    vectors: np.ndarray     # n x k: the directions the measures belong to (columns)


def cluster_labels(lam, kappa, dist, spread):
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


def pbh_clusters(A, M, s, tol, _reorder=True):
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
    labels = cluster_labels(lam, kappa, 1e-2 * tol * s, 1e-3 * s)
    schur = None
    out = []
    for lab in np.unique(labels):
        idx = np.flatnonzero(labels == lab)
        k = idx.size
        mean = complex(np.mean(lam[idx]))
        if k == 1:
            u = vr[:, idx[0]]
            out.append(Cluster(complex(lam[idx[0]]), 1,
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
        out.append(Cluster(mean, k, np.minimum(np.asarray(sig, float), 1.0), V))
    return out


def scale_of(A):
    s = np.linalg.norm(A, 2) if A.size else 0.0
    return s if s > 0 else 1.0


def pbh_test(A, B, C, tol: float = 1e-6) -> list[dict]:
    """Scale-free PBH test of every eigenvalue of A: after balancing A (a diagonal
    similarity) and scaling B's columns and C's rows to unit length (the states', controls'
    and measurements' units drop out), per distinct eigenvalue (numerically equal ones, the
    copies of a multiple eigenvalue, counted once) ``{"eigenvalue", "multiplicity",
    "controllability", "observability"}``: each a list of ``multiplicity`` measures in [0, 1],
    ascending, as many of them 0 as the eigenvalue has uncontrollable / unobservable copies
    (see `pbh_clusters`); a measure at most ``tol`` counts as 0.  For a simple eigenvalue
    with right and left eigenvectors u, v: ``||C u|| / ||u||`` and ``||v^H B|| / ||v||`` with
    the scaled C and B."""
    A = np.asarray(A, float)
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    C = np.asarray(C, float).reshape(-1, A.shape[0])
    Ab, Bb, Cb = balance(A, B, C)
    s = scale_of(Ab)
    obs = pbh_clusters(Ab, unit_rows(Cb), s, tol)
    ctl = pbh_clusters(Ab.T, unit_rows(Bb.T), s, tol)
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


def real_basis(X, d=None):
    """An orthonormal real basis of span(X, conj X) (X complex, n x k)."""
    if X.shape[1] == 0:
        return np.zeros((X.shape[0], 0))
    Y = np.hstack([X.real, X.imag])
    U, sg, _ = np.linalg.svd(Y, full_matrices=False)
    if d is None:
        d = int(np.sum(sg > 1e-6 * sg[0]))
    return U[:, :d]


def complement(X, n):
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
    s = scale_of(A)
    split = []
    for kind in ("unobservable", "uncontrollable"):
        while A.shape[0]:
            if kind == "unobservable":
                clusters = pbh_clusters(A, unit_rows(C), s, tol)
            else:  # the left eigenvectors / invariant subspaces: the same test on (A^T, B^T)
                clusters = pbh_clusters(A.T, unit_rows(B.T), s, tol)
            parts = []
            for c in clusters:
                d = int(np.sum(c.measures <= tol))
                im = c.value.imag
                if not d or im < -1e-12 * max(s, abs(c.value)):
                    continue  # nothing hidden, or the conjugate of a cluster taken with it
                X = c.vectors[:, :d]
                m = float(np.max(c.measures[:d]))
                if abs(im) <= 1e-12 * max(s, abs(c.value)):  # a real (self-conjugate) cluster
                    parts.append(real_basis(X, d))
                    split.append((complex(c.value.real, 0.0), kind, d, m))
                else:
                    parts.append(real_basis(X, 2 * d))
                    split += [(c.value, kind, d, m), (np.conj(c.value), kind, d, m)]
            if not parts:
                break
            X = real_basis(np.hstack(parts), sum(p.shape[1] for p in parts))
            W = complement(X, A.shape[0])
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
