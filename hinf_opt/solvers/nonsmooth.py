"""BFGS-SQP for nonsmooth, nonconvex, constrained problems on a box: the engine of `BFGS`.

The method of GRANSO (Curtis, Mitchell and Overton, "A BFGS-SQP method for nonsmooth,
nonconvex, constrained optimization and its evaluation using relative minimization profiles",
2017), itself BFGS with an inexact line search (Lewis and Overton, "Nonsmooth optimization via
quasi-Newton methods", 2013) with an exact penalty and a steering rule for its parameter:

    minimise  f(x)  subject to  c(x) <= 0,  lo <= x <= hi

with f and c locally Lipschitz (and only almost everywhere differentiable).  At an iterate x with
the penalty parameter rho, the inverse-Hessian approximation H (B = H^-1) and the gradients g of
f and J of c, the search direction solves the penalty QP

    min_{d, s}  rho g'd + sum(s) + 1/2 d'B d   s.t.  c + J d <= s,  s >= 0,  lo - x <= d <= hi - x

(the box is kept exactly: it is linear).  Steering: where x is infeasible the direction must
promise at least ``c_viol`` of the linearised violation reduction that the feasibility QP (rho =
0) promises; rho shrinks by ``c_rho`` until it does.  The step is a weak Wolfe line search on
the exact penalty phi = rho f + sum(max(c, 0)) (Armijo on the QP model's predicted reduction,
the curvature condition on phi's directional derivative), by bisection and doubling, capped at
the box, and ended once the bracket left is too short for a decrease to exceed the values'
error (``noise``: at a jump of phi, e.g. a mode entering a damping band, the bisection would
otherwise go on to t = 2^-40); with ``trial_limits`` a trial is asked with the penalty it must
not exceed, and may be answered by a lower bound that already exceeds it (rejected without its
exact value).  H is updated by BFGS on the gradients of phi (skipped when s'y <= 0), scaled at
the first update.  A start ends when the stationarity measure (the smallest norm of a convex
combination of phi's gradients at the last iterates within ``radius`` of x, constraint
gradients entering with weights in [0, 1] where active, bound normals with weights >= 0 where
at a bound) is below ``tol`` at a feasible point; when the line search finds no decrease twice
(after resetting H once: what BFGS does at a nonsmooth minimiser); after ``stall`` iterations
without progress; or at ``max_iter`` / ``max_evaluations``.

The QPs are solved by DAQP (a dual active-set method; exact, microseconds at these sizes).

Nothing here knows about control: ``fun(x)`` returns (f, g, c, J) with f possibly +inf (a
point to avoid, e.g. an unstable closed loop: the line search treats it as too long a step).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field

import numpy as np

from .. import config, interrupts

__all__ = ["Options", "minimise", "stationarity", "penalty_qp"]

BIG = 1e30


@dataclass
class Options:
    max_iter: int = 500
    max_evaluations: int | None = None
    tol: float = 1e-6          # stationarity measure at which a feasible point has converged
    viol_tol: float = 1e-8     # violation (sum of positive rows) counted as feasible
    rho0: float = 1.0
    c_viol: float = 0.1
    c_rho: float = 0.5
    rho_min: float = 1e-8
    steer_feasible: bool = True   # steer also at feasible points (GRANSO steers always)
    viol_fix: float = 1e-6     # below this violation a stuck start does not shrink rho
    scale_h: bool = True       # scale H along when rho shrinks
    lagrangian: bool = False   # True: BFGS on the Lagrangian (QP multipliers), Powell-damped
    max_steer: int = 10
    wolfe1: float = 1e-4
    wolfe2: float = 0.5
    max_ls: int = 40
    n_grad: int | None = None  # gradients kept for the stationarity measure (None: min(2p, p+10))
    radius: float = 1e-4       # of the stationarity measure's sample (unit coordinates)
    stall: int = 50            # iterations without a 1e-7 relative decrease of the best phi
    first_step: float = 0.1    # length of the first step (H = I * first_step / |grad phi|)
    stop: object = None        # stop(point) -> True ends the run at once (e.g. stable enough)
    augment: object = None     # augment(point) -> point: at accepted points (and the first),
    #                            e.g. the objective's local pieces for the next QP
    noise: float = 0.0         # relative accuracy of phi's values: the line search ends
    #                            once its bracket's predicted change of phi (width x the
    #                            model's decrease) is below noise |phi| (it could not tell
    #                            a decrease there from the values' error)
    trial_limits: bool = False  # line-search trials call fun(x, (rho, phi_max)): fun may then
    #                            return a ``bounded`` Iterate when rho f + violation > phi_max
    #                            is certain from a cheap lower bound of f (the trial fails
    #                            Armijo's condition whatever f is)


@dataclass
class Iterate:
    x: np.ndarray
    f: float
    g: np.ndarray
    c: np.ndarray
    J: np.ndarray
    extra: object = None
    # the objective as a max of local pieces (f = max F, gradients G, one row each), when the
    # caller knows them (the H-infinity norm's peaks over models and frequencies): the QP
    # then models f by max_i F_i + G_i d instead of f + g d
    F: np.ndarray | None = None
    G: np.ndarray | None = None
    # a line-search trial that ``fun`` rejected by a lower bound (see Options.trial_limits):
    # f is that bound, g and J are None; never accepted, never a cache point
    bounded: bool = False

    @property
    def n_pieces(self) -> int:
        return 0 if self.F is None else int(self.F.size)

    def model_decrease(self, d) -> float:
        """f minus the QP's model of f at the step d."""
        if self.n_pieces > 1:
            return float(self.f - np.max(self.F + self.G @ d))
        return float(-(self.g @ d))

    def near_active(self, tol: float) -> list:
        """This point once per objective piece within ``tol`` of f (itself without pieces)."""
        if self.n_pieces <= 1 or not math.isfinite(self.f):
            return [self]
        sel = np.flatnonzero(self.F >= self.f - tol * max(1.0, abs(self.f)))
        return [Iterate(self.x, float(self.F[i]), self.G[i], self.c, self.J) for i in sel]

    @property
    def violation(self) -> float:
        return float(np.sum(np.maximum(self.c, 0.0))) if self.c.size else 0.0

    def phi(self, rho) -> float:
        return rho * self.f + self.violation if math.isfinite(self.f) else math.inf

    def grad_phi(self, rho) -> np.ndarray:
        g = rho * self.g
        if self.c.size:
            act = self.c > 0
            if act.any():
                g = g + self.J[act].sum(axis=0)
        return g


@dataclass
class Outcome:
    x: np.ndarray
    point: Iterate
    status: str
    iterations: int
    evaluations: int
    rho: float
    stationarity: float
    history: list = field(default_factory=list)


def penalty_qp(L, gr, c, J, lo, hi, pieces=None):
    """The penalty QP  min gr'd + sum(s) + 1/2 d'B d,  c + J d <= s, s >= 0, lo <= d <= hi,
    with B = H^-1 and H = L L' (the BFGS inverse approximation, L its Cholesky factor), solved
    in the coordinates d = L z where its Hessian is the identity (well conditioned however
    ill-conditioned H becomes, as BFGS's H does at nonsmooth points).  Returns d (None if the
    QP solver fails) and the multipliers of the constraint rows.

    ``pieces = (rho, dF, G)``: the objective is a max of pieces F_i = f - dF_i (dF >= 0) with
    gradients G_i; the linear term rho g'd is then rho t with G_i d - t <= dF_i (t: the model's
    change of f), gr is not used."""
    p, m = L.shape[0], c.size
    if pieces is not None:
        return _pieces_qp(L, pieces, c, J, lo, hi)
    Lg = L.T @ gr
    if m == 0:
        H = np.eye(p)
        f = Lg
        A = L
        bu = np.concatenate([np.full(p, BIG), hi])
        bl = np.concatenate([np.full(p, -BIG), lo])
    else:
        H = np.zeros((p + m, p + m))
        H[:p, :p] = np.eye(p)
        f = np.concatenate([Lg, np.ones(m)])
        A = np.vstack([np.hstack([L, np.zeros((p, m))]), np.hstack([J @ L, -np.eye(m)])])
        bu = np.concatenate([np.full(p, BIG), np.full(m, BIG), hi, -c])
        bl = np.concatenate([np.full(p, -BIG), np.zeros(m), lo, np.full(m, -BIG)])
    return _solve(H, f, A, bu, bl, -1 if m else 0, L, m, lo, hi, "QP")


def _solve(H, f, A, bu, bl, eps_prox, L, m, lo, hi, what):
    """DAQP on the QP in z (simple bounds first in bu/bl, then A's rows, the last m of them
    the constraint rows): the step d = L z clipped to the box, and the constraint rows'
    multipliers in [0, 1] (None, None if the QP fails)."""
    import daqp

    p = L.shape[0]
    sense = np.zeros(bu.size, dtype=np.int32)
    try:
        z, _, flag, info = daqp.solve(H, np.ascontiguousarray(f), np.ascontiguousarray(A), bu,
                                      bl, sense, eps_prox=eps_prox)
    except Exception:  # noqa: BLE001 - a failed QP is a failed direction, not a crash
        return None, None
    if flag < 1 or not np.all(np.isfinite(z)):
        if config.defaults["debug_qp"]:
            print(what, "flag", flag, np.linalg.cond(L), file=sys.stderr)
        return None, None
    mu = np.zeros(m)
    if m:
        lam = np.asarray(info.get("lam", np.zeros(bu.size)), float).ravel()
        if lam.size == bu.size:
            mu = np.clip(np.abs(lam[-m:]), 0.0, 1.0)
    return np.clip(L @ np.asarray(z[:p], float), lo, hi), mu


def _pieces_qp(L, pieces, c, J, lo, hi):
    """`penalty_qp` with the objective a max of pieces: variables (z, t, s)."""
    rho, dF, G = pieces
    p, m, k = L.shape[0], c.size, dF.size
    nv = p + 1 + m
    H = np.zeros((nv, nv))
    H[:p, :p] = np.eye(p)
    f = np.zeros(nv)
    f[p] = rho
    f[p + 1:] = 1.0
    GL = G @ L
    rows = [np.hstack([GL, -np.ones((k, 1)), np.zeros((k, m))]),
            np.hstack([L, np.zeros((p, 1 + m))])]
    bu = [dF, hi]
    bl = [np.full(k, -BIG), lo]
    if m:
        rows.append(np.hstack([J @ L, np.zeros((m, 1)), -np.eye(m)]))
        bu.append(-c)
        bl.append(np.full(m, -BIG))
    A = np.vstack(rows)
    # simple bounds: z and t free, s >= 0
    sbu = np.full(nv, BIG)
    sbl = np.concatenate([np.full(p + 1, -BIG), np.zeros(m)])
    bu = np.concatenate([sbu] + bu)
    bl = np.concatenate([sbl] + bl)
    return _solve(H, f, A, bu, bl, -1, L, m, lo, hi, "pieces QP")


def stationarity(cache, rho, x, lo, hi, *, act_tol: float = 1e-6,
                 piece_tol: float = 1e-4) -> float:
    """The norm of the smallest convex combination of the penalty's (sub)gradients at the
    cached iterates: sum_i l_i (rho g_i + sum_j n_ij J_ij) + bound normals, l in the simplex,
    n_ij in [0, l_i] for rows within ``act_tol`` of 0, = l_i for violated rows, 0 otherwise;
    outward bound normals at x with weights >= 0."""
    import daqp

    if not cache:
        return math.inf
    # an iterate whose objective is a max of pieces counts once per near-active piece
    cache = [q for it in cache for q in it.near_active(piece_tol)]
    cols, kinds = [], []  # kinds: ("l", i) | ("a", i) | ("v", i) | ("b",)
    for i, it in enumerate(cache):
        cols.append(rho * it.g)
        kinds.append(("l", i))
        for j in range(it.c.size):
            cj = it.c[j]
            if cj > act_tol:
                cols.append(it.J[j])
                kinds.append(("v", i))
            elif cj >= -act_tol:
                cols.append(it.J[j])
                kinds.append(("a", i))
    p = x.size
    at_lo = np.flatnonzero(x <= lo + 1e-9)
    at_hi = np.flatnonzero(x >= hi - 1e-9)
    for k in at_lo:  # outward normal of x >= lo is -e_k
        e = np.zeros(p)
        e[k] = -1.0
        cols.append(e)
        kinds.append(("b",))
    for k in at_hi:
        e = np.zeros(p)
        e[k] = 1.0
        cols.append(e)
        kinds.append(("b",))
    G = np.array(cols).T  # p x q
    q = G.shape[1]
    L = len(cache)
    lam_idx = [k for k, kd in enumerate(kinds) if kd[0] == "l"]
    if q == L and L == 1:
        return float(np.linalg.norm(G[:, 0]))
    H = G.T @ G
    f = np.zeros(q)
    rows, bu, bl, sense = [], [], [], []
    # simple bounds on every variable first
    sb_u = np.full(q, BIG)
    sb_l = np.zeros(q)
    for k, kd in enumerate(kinds):
        if kd[0] == "l":
            sb_u[k] = 1.0
    # sum of lambda = 1
    r = np.zeros(q)
    r[lam_idx] = 1.0
    rows.append(r)
    bu.append(1.0)
    bl.append(1.0)
    sense.append(5)
    for k, kd in enumerate(kinds):
        if kd[0] in ("a", "v"):
            li = lam_idx[kd[1]]
            r = np.zeros(q)
            r[k] = 1.0
            r[li] = -1.0
            rows.append(r)
            if kd[0] == "a":  # n - l <= 0
                bu.append(0.0)
                bl.append(-BIG)
                sense.append(0)
            else:  # n - l = 0
                bu.append(0.0)
                bl.append(0.0)
                sense.append(5)
    A = np.array(rows)
    try:
        z, _, flag, _ = daqp.solve(np.ascontiguousarray(H), f, np.ascontiguousarray(A),
                                   np.concatenate([sb_u, bu]), np.concatenate([sb_l, bl]),
                                   np.array([0] * q + sense, dtype=np.int32), eps_prox=-1)
    except Exception:  # noqa: BLE001
        return math.inf
    if flag < 1:
        return math.inf
    return float(np.linalg.norm(G @ z))


def _chol(H):
    """The Cholesky factor of a symmetric positive definite H (None if it is not)."""
    try:
        return np.linalg.cholesky(0.5 * (H + H.T))
    except np.linalg.LinAlgError:
        return None


def minimise(fun, x0, lo, hi, opts: Options, *, first: Iterate | None = None,
             counter=None) -> Outcome:
    """BFGS-SQP from x0 (see the module docstring).  ``fun(x) -> Iterate``; ``counter()``: the
    evaluations so far (for ``max_evaluations``)."""
    p = x0.size
    evals = [0]

    def spent():  # against max_evaluations: the caller's count when it gives one
        return counter() if counter is not None else evals[0]

    def ev(x, limit=None):
        evals[0] += 1
        if limit is None:
            return fun(np.clip(x, lo, hi))
        return fun(np.clip(x, lo, hi), limit)

    it = first if first is not None else ev(x0)
    if opts.augment is not None and math.isfinite(it.f):
        it = opts.augment(it)
    rho = opts.rho0
    H = np.eye(p) * _first_scale(it, rho, opts.first_step)
    fresh = True  # H not updated since the last reset
    n_grad = opts.n_grad or min(2 * p, p + 10)
    cache: list[Iterate] = [it]
    best_phi, best_k, best_rho = it.phi(rho), 0, rho
    status = "iteration_limit"
    history = []
    k = 0
    stat = math.inf
    failures = infeasible_failures = 0

    def set_rho(new_rho):
        """A smaller penalty parameter; H approximates the Hessian of rho f + (constraints),
        i.e. rho times the Lagrangian's: scale it along so the steps stay the same size."""
        nonlocal rho, H
        if opts.scale_h and new_rho > 0:
            H = H * (rho / new_rho)
        rho = new_rho

    while k < opts.max_iter:
        if interrupts.requested():  # Ctrl+C / SIGTERM: the caller ends the run
            status = "interrupted"
            break
        if opts.stop is not None and opts.stop(it):
            status = "stopped"
            break
        if opts.max_evaluations is not None and spent() >= opts.max_evaluations:
            status = "evaluation_limit"
            break
        Lh = _chol(H)
        if Lh is None:
            H, fresh = np.eye(p) * _scale_of(H), True
            Lh = _chol(H)
        dlo, dhi = lo - it.x, hi - it.x
        viol = it.violation
        d, mu = _direction(Lh, rho, it, dlo, dhi)
        if d is None:
            status = "qp_failed"
            break
        if it.c.size and (viol > opts.viol_tol or opts.steer_feasible):
            # steering: the step must promise at least c_viol of the violation reduction the
            # feasibility QP promises
            dfeas = penalty_qp(Lh, 0.0 * it.g, it.c, it.J, dlo, dhi)[0] if viol > 0 else \
                np.zeros(p)
            if dfeas is not None:
                red_f = viol - np.sum(np.maximum(it.c + it.J @ dfeas, 0.0))
                for _ in range(opts.max_steer):
                    red = viol - np.sum(np.maximum(it.c + it.J @ d, 0.0))
                    if red >= opts.c_viol * red_f - 1e-15:
                        break
                    set_rho(rho * opts.c_rho)
                    Lh = _chol(H)
                    if Lh is None:
                        H, fresh = np.eye(p) * _scale_of(H), True
                        Lh = _chol(H)
                    dn, mn = _direction(Lh, rho, it, dlo, dhi)
                    if dn is None:
                        break
                    d, mu = dn, mn
        # the model's predicted reduction of phi
        lin = np.maximum(it.c + it.J @ d, 0.0).sum() if it.c.size else 0.0
        delta = rho * it.model_decrease(d) + viol - lin
        stuck_infeasible = viol > opts.viol_fix and rho > opts.rho_min
        if not (delta > 1e-16 * max(1.0, abs(it.phi(rho)))) or np.linalg.norm(d) < 1e-14:
            if stuck_infeasible:
                set_rho(rho * opts.c_rho)  # stationary for the penalty, infeasible: weigh f less
                continue
            stat = stationarity(cache, rho, it.x, lo, hi)
            if viol > opts.viol_fix:
                status = "infeasible_stationary"
                break
            status = "converged"  # the QP finds no descent (in H's metric)
            break
        phi0 = it.phi(rho)
        gphi0 = it.grad_phi(rho)
        # weak Wolfe line search (bisection / doubling), capped at the box
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(d > 0, (hi - it.x) / d, np.where(d < 0, (lo - it.x) / d, np.inf))
        tmax = max(1.0, float(np.min(room))) if room.size else 1.0
        t, tlo, thi = 1.0, 0.0, math.inf
        accepted = armijo_pt = None
        for _ in range(opts.max_ls):
            armijo = phi0 - opts.wolfe1 * t * delta
            trial = ev(it.x + t * d, (rho, armijo) if opts.trial_limits else None)
            ph = trial.phi(rho)
            if trial.bounded or not (ph <= armijo):
                thi = t
            else:
                armijo_pt = (t, trial)
                if trial.grad_phi(rho) @ d < -opts.wolfe2 * delta and t < tmax:
                    tlo = t
                else:
                    accepted = (t, trial)
                    break
            if opts.max_evaluations is not None and spent() >= opts.max_evaluations:
                break
            t = 0.5 * (tlo + thi) if math.isfinite(thi) else min(2.0 * t, tmax)
            if math.isfinite(thi) and (thi - tlo < 1e-14 * max(1.0, thi) or
                                       (thi - tlo) * delta <= opts.noise * abs(phi0)):
                break  # nothing left to resolve: the bracket's predicted change is noise
        if accepted is None and armijo_pt is not None:
            accepted = armijo_pt
        if accepted is None:
            if stuck_infeasible and infeasible_failures < opts.max_steer:
                # no decrease of the penalty at an infeasible point: a local minimiser of the
                # penalty that is not feasible, so the objective weighs too much (its gradient
                # may not show it, e.g. at a kink): weigh it less, forget the curvature learnt
                # and go on; a line search costs up to max_ls evaluations, so this is tried at
                # most max_steer times in a row (a discontinuous row, e.g. a mode at a damping
                # band's edge, fails every time)
                infeasible_failures += 1
                set_rho(rho * opts.c_rho)
                if not fresh:
                    H, fresh = np.eye(p) * _scale_of(H), True
                continue
            failures += 1
            if fresh or failures >= 2:
                stat = stationarity(cache, rho, it.x, lo, hi)
                status = ("converged" if stat <= opts.tol * rho and viol <= opts.viol_fix else
                          "line_search_failed")
                break
            H, fresh = np.eye(p) * _scale_of(H), True
            continue
        failures = infeasible_failures = 0
        t, new = accepted
        s = new.x - it.x
        if opts.lagrangian and it.c.size:
            # the Lagrangian's gradient with the QP's multipliers, at both points
            y = (rho * (new.g - it.g) + (new.J - it.J).T @ mu)
        else:
            y = new.grad_phi(rho) - gphi0
        sy = float(s @ y)
        if opts.lagrangian and Lh is not None:  # Powell's damping keeps B positive definite
            Bs = np.linalg.solve(Lh.T, np.linalg.solve(Lh, s))
            sBs = float(s @ Bs)
            if sy < 0.2 * sBs:
                th = 0.8 * sBs / (sBs - sy)
                y = th * y + (1 - th) * Bs
                sy = float(s @ y)
        if sy > 1e-12 * np.linalg.norm(s) * np.linalg.norm(y):
            if fresh:
                H = np.eye(p) * (sy / float(y @ y))
            r = 1.0 / sy
            Hy = H @ y
            H = H - r * (np.outer(s, Hy) + np.outer(Hy, s)) + (r * r * float(y @ Hy) + r) * \
                np.outer(s, s)
            fresh = False
        if opts.augment is not None:
            new = opts.augment(new)
        it = new
        k += 1
        cache.append(it)
        cache = [c for c in cache[-n_grad:] if np.linalg.norm(c.x - it.x) <= opts.radius]
        ph = it.phi(rho)
        history.append((k, evals[0], it.f, it.violation, rho, t))
        if rho != best_rho:  # phi changed with rho: progress is counted afresh
            best_phi, best_k, best_rho = ph, k, rho
        elif ph < best_phi - 1e-7 * max(1.0, abs(best_phi)):
            best_phi, best_k = ph, k
        elif k - best_k >= opts.stall:
            stat = stationarity(cache, rho, it.x, lo, hi)
            status = "stalled"
            break
        if it.violation <= opts.viol_tol and len(cache) > 1:
            stat = stationarity(cache, rho, it.x, lo, hi)
            if stat <= opts.tol * rho:
                status = "converged"
                break
    else:
        stat = stationarity(cache, rho, it.x, lo, hi)
    if status in ("iteration_limit", "evaluation_limit", "stopped", "qp_failed"):
        stat = stationarity(cache, rho, it.x, lo, hi)
    return Outcome(it.x.copy(), it, status, k, evals[0], rho, stat, history)


def _direction(Lh, rho, it, dlo, dhi):
    """The penalty QP's step at ``it`` (its objective pieces when it has several)."""
    if it.n_pieces > 1 and math.isfinite(it.f):
        return penalty_qp(Lh, None, it.c, it.J, dlo, dhi,
                          pieces=(rho, it.f - it.F, it.G))
    return penalty_qp(Lh, rho * it.g, it.c, it.J, dlo, dhi)


def _first_scale(it, rho, step) -> float:
    g = np.linalg.norm(it.grad_phi(rho)) if math.isfinite(it.f) else 0.0
    return step / g if g > 0 and math.isfinite(g) else 1.0


def _scale_of(H) -> float:
    d = np.diag(H)
    s = float(np.mean(d)) if d.size else 1.0
    return s if s > 0 and math.isfinite(s) else 1.0
