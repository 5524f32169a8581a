"""`BFGS`: the nonsmooth local solver on the exact H-infinity norm, multistart.

From each start (the problem's x0 and seeded Sobol/LHS points, in worker processes):

1. **Reach the constraints** (if the start does not meet them): BFGS with a weak Wolfe line
   search on the largest scaled constraint row (the damping and spectral abscissae first), until
   every row is met; where that ends at a stationary point short of them, on the spectral
   abscissa from the start point until the loop is stable, as HIFOO does (``reach=``);
2. **Minimise** the objective (the exact norm of every exact term, see `hinf_opt.compile.exact`; +inf
   where the loop is unstable, which the line search avoids) subject to the damping floors,
   stability margins, controller pole conditions and norm bounds, by BFGS-SQP with steering
   (`hinf_opt.solvers.nonsmooth`, the GRANSO method), the parameters kept in their bounds;
   without active constraints this is plain BFGS with a weak Wolfe line search (Lewis-Overton);
   each step's QP models the objective by its local pieces, the peaks over models and
   frequencies (``pieces``, see `hinf_opt.compile.exact`), not by one linearisation of their max;
3. **Restart** (``restarts``) a start that stalled or whose line search failed without a small
   stationarity measure, from its end with a fresh Hessian approximation;
4. optionally (``perturbed``) **more starts near the best ending**: seeded perturbations of it,
   run as further starts (iterated local search);
5. optionally **sample gradients** (``gradient_sampling``: rounds of 2p + 1 gradients in a
   ball around the end, radii 1e-4, 1e-5, 1e-6 in unit coordinates; a gradient-sampling step when
   the measure is not small), which gives each start a stationarity certificate.

Each start reports ``stationarity``: the norm of the smallest convex combination of the exact
penalty's gradients at the last iterates within 1e-4 of its end (and, with sampling, of the
sampled gradients): near 0 at a (Clarke) stationary point of the penalty, the measure HIFOO and
GRANSO use.  The objective is the exact norm, so a feasible ending is certified by
construction (the result's exact norm is computed again, independently).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ..errors import ModelError
from ..blas import blas_threads_limited
from ..compile.exact import NORM_TOL
from ..model.terms import FEAS_TOL
from ..io.validation import check_choice, check_int, check_real
from . import nonsmooth
from .multistart import Multistart, PerturbedRounds

__all__ = ["BFGS"]

_NO_RESTART = ("converged", "iteration_limit", "evaluation_limit", "interrupted")

@dataclass
class BFGS(PerturbedRounds, Multistart):
    """Multistart BFGS / BFGS-SQP on the exact norm (see the module docstring).

    Parameters
    ----------
    starts
        random starts besides x0 (when ``include_x0``)
    seed
        seed of the numpy Generator that draws the start points
    sampler
        "sobol" (scrambled), "log" (the Sobol points log-uniform over [max(lo, 1e-3 hi),
        hi] for nonnegative linearly scaled parameters: for time constants and gains whose good
        values lie decades below their upper bounds), "lhs" or "uniform"
    include_x0
        start from the problem's x0 too (first)
    processes
        worker processes (default: the machine's cores, at most 2, at most the starts)
    max_iter
        BFGS iterations per start (over its phases and restarts; 1000 as HANSO's
        BFGS: on nonsmooth problems with tens of parameters BFGS converges slowly, e.g. a
        20-parameter 4-machine PSS problem reaches 0.02206 at 400 iterations, 0.02118 at 1200)
    max_evaluations
        evaluations per start (each is the objective, the constraints and their
        gradients at one point)
    tol
        stationarity measure below which a feasible start has converged (gradients in unit
        coordinates of the objective divided by its value where the phase began, so 1e-4 is
        scale-free; HANSO's and HIFOO's ``normtol`` play this part)
    restarts
        restarts of a start that stalled or failed its line search while not stationary
    gradient_sampling
        gradient-sampling rounds at the end of each start (0: the measure from
        the BFGS iterates only)
    stall
        end a start after this many iterations without a 1e-7 relative decrease of its penalty
        function
    exact
        solve ``problem.exact()`` (every Hinf term the exact norm); False: the problem as
        given (a sampled term is then the maximum over its grid, also a nonsmooth function)
    reach
        the first phase from a start that does not meet the constraints: "constraints"
        (minimise the largest constraint row until all are met; where that ends at a stationary
        point short of them, "stability" from the start point) or "stability" (minimise the
        spectral abscissa until the loop is stable, as HIFOO; the penalty phase does the rest)
    pieces
        model the objective in each step's QP as the max of its local pieces (every
        (term, model) peak and the other local peaks of sigma_max(T(jw)) within 70 % of it,
        tracked from point to point: the "peak set" of Apkarian and Noll's nonsmooth
        H-infinity methods) instead of one linearisation of the max: the step then sees a
        switch of the peak between models or frequencies before it happens
    coordinates
        the coordinates BFGS works in: "log" (default): every parameter with lo >= 0
        that the problem scales linearly is spread over its decades, u = (exp(a x) - 1) /
        (exp(a) - 1) with a = 3 ln 10 (the same box and feasible set; a time constant's or a
        gain's steps are then relative, as their effect is), the others as the problem scales
        them; "linear": the problem's unit coordinates.  Measured on the thesis cases with the
        same starts: 3M9B (zeta >= 0.202) best 1.0136 in 3 of 3 seeds ("linear": 1.079-1.092),
        SMIB 13-16 of 25 starts within 1 % of the best known (linear: 5-9); no change on the
        4-machine PSS problems (best of 5 starts); ch. 3 (x0 + 8 starts, seeds 1-3) 0.8273,
        0.8237, 0.8174 ("linear": 0.8223, 0.8742, 0.8252)
    continuation
        None (default), or a factor f in (0, 1): each start first meets f times every
        damping floor (looser tolerance, half the iterations), then the problem's own floors
        from its end (for high or band-limited floors, at about twice the time per start)
    perturbed
        after the starts, this many more starts at random perturbations of the best ending
        (iterated local search: the local optima of these problems often lie near each other,
        and a start near a good one tends to end in a better one than a fresh start does);
        0: none
    perturb_radius
        the perturbations' standard deviation in BFGS's coordinates (each in [0, 1]; with the
        "log" coordinates 0.15 is about half a decade of a time constant or gain)
    perturb_rounds
        at most this many rounds of ``perturbed`` starts, each around the best ending so far
        (monotone basin hopping): a round after the first runs only if the one before it
        improved the best ending by at least ``perturb_gain`` (relative; a first feasible
        ending counts), so where the perturbed starts find nothing better (the thesis cases,
        small SOF problems) only one round runs; a run never ends worse than with fewer rounds
    perturb_gain
        the relative improvement of the best ending a perturbed round must make for the next
        one to run
    trial_bounds
        reject a line-search trial by a lower bound of its objective where that suffices
        (sigma_max at each piece's last peak frequency: one complex solve instead of the exact
        norm and the gradients); False: every trial's exact norm and gradients.  On a
        4-machine PSS problem the bound answers about half of the evaluations and an
        evaluation costs 0.78x; on SMIB 20 % and 0.93x; on 8 machines and where the line
        search seldom rejects (random SOF, 3M9B) it changes little (0.99-1.08x, within the
        measurement's noise).  The same steps
        either way, except that a trial rejected by the bound does not move the next norm's
        starting frequency, which changes the norms within their 1e-9 tolerance (and so the
        path, as any rounding does)
    verbose
        one line per start on stderr
    """

    starts: int = 20
    seed: int | None = 0
    sampler: str = "sobol"
    include_x0: bool = True
    processes: int | None = None
    max_iter: int = 1000
    max_evaluations: int | None = None
    tol: float = 1e-4
    restarts: int = 1
    gradient_sampling: int = 0
    exact: bool = True
    stall: int = 40
    reach: str = "constraints"
    pieces: bool = True
    coordinates: str = "log"
    continuation: float | None = None
    perturbed: int = 8
    perturb_radius: float = 0.15
    perturb_rounds: int = 3
    perturb_gain: float = 1e-3
    trial_bounds: bool = True
    verbose: bool = False

    name = "bfgs"
    kind = "bfgs"
    converged_statuses = ("converged",)

    def check(self):  # (run when the solver is made: `Solver.__post_init__`)
        self._check_common()
        self.max_iter = check_int("max_iter", self.max_iter, 1)
        if self.max_evaluations is not None:
            self.max_evaluations = check_int("max_evaluations", self.max_evaluations, 1)
        self.tol = check_real("tol", self.tol, lo=0, lo_open=True)
        self.restarts = check_int("restarts", self.restarts, 0)
        self.gradient_sampling = check_int("gradient_sampling", self.gradient_sampling, 0)
        self.stall = check_int("stall", self.stall, 1)
        check_choice("reach", self.reach, ("constraints", "stability"))
        check_choice("coordinates", self.coordinates, ("linear", "log"))
        if self.continuation is not None:
            self.continuation = check_real("continuation", self.continuation, lo=0, hi=1,
                                           hi_open=True)
        self.check_perturbed()
        if not isinstance(self.pieces, bool):
            raise ModelError(f"pieces must be True or False, got {self.pieces!r}")
        if not isinstance(self.trial_bounds, bool):
            raise ModelError(f"trial_bounds must be True or False, got {self.trial_bounds!r}")
        if not isinstance(self.exact, bool):
            raise ModelError(f"exact must be True or False, got {self.exact!r}")

    def settings(self) -> dict:
        return {"starts": self.starts, "seed": self.seed, "sampler": self.sampler,
                "include_x0": self.include_x0, "processes": self.processes,
                "max_iter": self.max_iter, "max_evaluations": self.max_evaluations,
                "tol": self.tol, "restarts": self.restarts,
                "gradient_sampling": self.gradient_sampling, "exact": self.exact,
                "stall": self.stall, "reach": self.reach, "pieces": self.pieces,
                "coordinates": self.coordinates, "continuation": self.continuation,
                "perturbed": self.perturbed, "perturb_radius": self.perturb_radius,
                "perturb_rounds": self.perturb_rounds, "perturb_gain": self.perturb_gain,
                "trial_bounds": self.trial_bounds}

    def prepare(self, problem):
        return problem.exact() if self.exact else problem

    def warm_up(self, problem):
        from ..compile.exact import oracle

        oracle(problem)

    def perturb_coordinates(self, problem):
        """The perturbed starts are drawn in BFGS's coordinates."""
        from ..compile.exact import oracle

        return _coordinates(problem, oracle(problem), self.coordinates)

    # ---------------------------------------------------------------------------------------
    def run_start(self, problem, u0, index: int) -> dict:
        # the starts run in parallel processes; the small dense linear algebra of one start
        # runs fastest on one BLAS thread (two threads contend on a loaded machine: 15 ms
        # instead of 0.1 ms for a 40-state LU)
        with blas_threads_limited(1):  # (its BLAS controllers found once per process)
            return self._run_start(problem, u0, index)

    def _run_start(self, problem, u0, index: int) -> dict:
        factor = self.continuation
        if factor is None or not any(c.zeta > 0 for c in problem.constraints.damping):
            return self._solve_start(problem, u0, index)
        # first the damping floors scaled by ``factor``, then the problem's own from its end
        from ..compile.exact import oracle

        orc = oracle(problem)
        try:
            orc.relax(factor)
            first = self._solve_start(problem, u0, index, final=False,
                                      max_iter=max(1, self.max_iter // 2),
                                      tol=max(self.tol, CONTINUATION_TOL))
        finally:
            orc.relax(1.0)
        if first.get("status") == "interrupted":
            return first
        u1 = first["u_end"]
        budget = None if self.max_evaluations is None else \
            max(1, self.max_evaluations - first["evaluations"])
        out = self._solve_start(problem, u1, index, max_iter=max(
            1, self.max_iter - first["iterations"]), max_evaluations=budget)
        if out.get("status") == "interrupted":
            return out
        out["phases"] = [{**ph, "floors": factor} for ph in first["phases"]] + out["phases"]
        out["iterations"] += first["iterations"]
        out["evaluations"] += first["evaluations"]
        out["cpu_seconds"] += first["cpu_seconds"]
        out["seconds"] += first["seconds"]
        out["theta0"] = first["theta0"]
        return out

    def _solve_start(self, problem, u0, index: int, *, final: bool = True,
                     max_iter: int | None = None, max_evaluations: int | None = None,
                     tol: float | None = None) -> dict:
        from ..compile.exact import oracle

        orc = _coordinates(problem, oracle(problem), self.coordinates)
        orc.reset()
        t0 = time.perf_counter()
        c0 = time.process_time()
        p = problem.n_params
        lo, hi = np.zeros(p), np.ones(p)
        u0 = orc.to_x(np.clip(np.asarray(u0, float), 0.0, 1.0))
        e0 = orc.evaluations
        budget = self.max_evaluations if max_evaluations is None else max_evaluations
        left = [self.max_iter if max_iter is None else max_iter]

        def used():
            return orc.evaluations - e0

        # the evaluation budget counts every oracle call of the start, the ending's check
        # (up to 2) included; the caps are absolute (nonsmooth.minimise checks the start's own
        # count, ``used``); phase 1 leaves one more for the objective where it ends
        cap2 = None if budget is None else max(1, budget - 2)
        cap1 = None if budget is None else max(1, budget - 3)

        scale = orc.row_scale
        pt = orc.evaluate(u0)
        phases = []
        x = u0
        status = "feasible_start"
        # ---- phase 1: reach the constraints (and with them stability) ----------------------
        # "constraints": minimise the largest constraint row (the damping and spectral
        # abscissae, the controller pole conditions, the norm bounds; scaled) until every row
        # is negative; "stability": minimise the spectral abscissa until the loop is stable, as
        # HIFOO does (the penalty phase then meets the other rows).  A "constraints" phase that
        # ends at a stationary point of the largest row without meeting it (e.g. a zero gain on
        # the box's face, where the open loop is stable but under-damped) is done again from the
        # start point in the "stability" form.
        margin = max([c.margin for c in problem.constraints.stable], default=0.0)

        def reached(q, mode):
            if not (q.stable and math.isfinite(q.f)):
                return False
            return mode == "stability" or not q.c.size or float(np.max(q.c * scale)) < 0

        def phase1(xs, mode, q0):
            def wrap1(xx, q):
                if mode == "stability":
                    return nonsmooth.Iterate(xx, q.max_real + 2 * margin + 1e-9, q.g_max_real,
                                             np.zeros(0), np.zeros((0, p)), q)
                return _worst_row(xx, q, scale)

            o1 = nonsmooth.minimise(
                lambda xx: wrap1(xx, orc.evaluate(xx, objective=False)), xs, lo, hi,
                nonsmooth.Options(max_iter=max(1, left[0]), max_evaluations=cap1,
                                  stall=self.stall, stop=lambda it: it.f < 0),
                first=wrap1(xs, q0), counter=used)
            left[0] -= o1.iterations
            phases.append({"phase": "reach_" + mode, "status": o1.status,
                           "iterations": o1.iterations, "worst_row": float(o1.point.f)})
            return o1

        if not reached(pt, self.reach):
            pt0 = pt
            o1 = phase1(x, self.reach, pt0)
            x = o1.x
            pt = orc.evaluate(x)
            if (self.reach == "constraints" and o1.point.f >= 0 and left[0] > 0 and
                    o1.status in ("converged", "stalled", "line_search_failed") and
                    (budget is None or used() < cap1)):
                o1 = phase1(u0, "stability", pt0)
                x = o1.x
                pt = orc.evaluate(x)
            if not (pt.stable and math.isfinite(pt.f)):
                status = "not_stabilised"
            elif budget is not None and used() >= cap2:
                status = "evaluation_limit"
        # ---- phase 2: the objective under the constraints ------------------------------------
        best = {"f": math.inf, "x": None}
        stat = math.inf
        if status not in ("not_stabilised", "evaluation_limit"):
            rho = 1.0
            restarts = self.restarts
            while True:
                # the objective in units of its value where this phase starts
                fref = pt.f if pt.f > 0 and math.isfinite(pt.f) else 1.0

                def wrap2(xx, q, fref=fref):
                    if q.bounded:  # a trial the line search rejects by a lower bound
                        return nonsmooth.Iterate(xx, q.f / fref, None, q.c * scale, None, q,
                                                 bounded=True)
                    if q.stable and math.isfinite(q.f) and q.max_violation <= FEAS_TOL and \
                            q.f < best["f"]:
                        best["f"], best["x"] = q.f, xx.copy()
                    return nonsmooth.Iterate(xx, q.f / fref, q.g / fref, q.c * scale,
                                             q.J * scale[:, None], q)

                def cutoff(limit, fref=fref):
                    """The oracle's cutoff for a trial whose penalty must not exceed
                    ``limit = (rho, phi_max)``: its lower bound already exceeds it (the same
                    arithmetic as `nonsmooth.Iterate.phi`), and it cannot be the best
                    feasible point seen (which `wrap2` records)."""
                    rho_, phi_max = limit

                    def reject(low, c):
                        cs = c * scale
                        viol = float(np.sum(np.maximum(cs, 0.0))) if cs.size else 0.0
                        if not (rho_ * (low / fref) + viol > phi_max):
                            return False
                        feasible = np.max(c, initial=-np.inf) <= FEAS_TOL  # (Point.max_violation)
                        return not (feasible and low < best["f"])
                    return reject

                def augment(it, fref=fref):
                    # an accepted point: the objective's local pieces for the next QP
                    q = orc.pieces_at(it.extra)
                    if q.F is not None:
                        it.F, it.G = q.F / fref, q.G / fref
                    return it

                first = wrap2(x, pt)  # pt: the oracle's point at x (no evaluation again)
                opts = nonsmooth.Options(max_iter=max(1, left[0]), max_evaluations=cap2,
                                         tol=self.tol if tol is None else tol,
                                         stall=self.stall, rho0=rho,
                                         augment=augment if self.pieces else None,
                                         trial_limits=self.trial_bounds,
                                         noise=2 * NORM_TOL)

                def fun2(xx, limit=None):
                    return wrap2(xx, orc.evaluate(
                        xx, cutoff=None if limit is None else cutoff(limit)))

                o2 = nonsmooth.minimise(fun2, x, lo, hi, opts, first=first, counter=used)
                left[0] -= o2.iterations
                x, pt, rho, stat = o2.x, o2.point.extra, o2.rho, o2.stationarity
                status = o2.status
                phases.append({"phase": "minimise", "status": o2.status,
                               "iterations": o2.iterations, "objective": float(pt.f),
                               "violation": float(o2.point.violation), "rho": float(rho),
                               "stationarity": float(stat)})
                if (status in _NO_RESTART or
                        restarts <= 0 or left[0] <= 0 or (budget is not None and
                                                          used() >= cap2)):
                    break
                restarts -= 1
            if self.gradient_sampling and status != "evaluation_limit":
                x, pt, stat, gs = self._sample(orc, problem, x, pt, stat, best)
                phases.append(gs)
        if any(ph.get("status") == "interrupted" for ph in phases):
            return {"start": index, "status": "interrupted"}
        # ---- the ending ------------------------------------------------------------------
        if not final:  # a first stage (relaxed floors): its end is the next stage's start
            iters = sum(ph["iterations"] for ph in phases if "iterations" in ph)
            return {"start": index, "status": status, "u_end": orc.to_u(np.clip(x, 0, 1)),
                    "iterations": int(iters), "evaluations": int(used()),
                    "seconds": time.perf_counter() - t0,
                    "cpu_seconds": time.process_time() - c0, "phases": phases,
                    "theta0": problem.from_unit(orc.to_u(u0)).tolist()}
        theta = problem.from_unit(orc.to_u(np.clip(x, 0, 1)))
        ev = problem.evaluate(theta)
        tracked = False
        if best["x"] is not None and (not ev.feasible or best["f"] < ev.objective):
            th2 = problem.from_unit(orc.to_u(np.clip(best["x"], 0, 1)))
            ev2 = problem.evaluate(th2)
            if (ev2.feasible, -ev2.objective) > (ev.feasible, -ev.objective):
                theta, ev, tracked = th2, ev2, True
        iters = sum(ph["iterations"] for ph in phases if "iterations" in ph)
        return {"start": index, "status": status, "objective": float(ev.objective),
                "min_damping": float(ev.min_damping), "violation": float(ev.violation),
                "feasible": bool(ev.feasible),
                "controller_max_real": float(ev.controller_max_real),
                "stationarity": float(stat), "iterations": int(iters),
                "evaluations": int(used()), "seconds": time.perf_counter() - t0,
                "cpu_seconds": time.process_time() - c0, "theta": theta.tolist(),
                "best_iterate": tracked, "phases": phases,
                "theta0": problem.from_unit(orc.to_u(u0)).tolist()}

    def _sample(self, orc, problem, x, pt, stat, best):
        """Gradient-sampling rounds at the end of a start (see the module docstring)."""
        rng = np.random.default_rng([0 if self.seed is None else int(self.seed), 7])
        p = x.size
        scale = orc.row_scale
        fref = pt.f if pt.f > 0 and math.isfinite(pt.f) else 1.0
        lo, hi = np.zeros(p), np.ones(p)
        rounds = 0
        measure = stat

        def mk(xx):
            q = orc.evaluate(xx)
            if q.stable and math.isfinite(q.f) and q.max_violation <= FEAS_TOL and q.f < best["f"]:
                best["f"], best["x"] = q.f, xx.copy()
            return nonsmooth.Iterate(xx, q.f / fref, q.g / fref, q.c * scale,
                                     q.J * scale[:, None], q)

        cur = mk(x)
        for radius in (1e-4, 1e-5, 1e-6):
            for _ in range(self.gradient_sampling):
                rounds += 1
                pts = [cur]
                for _ in range(2 * p):
                    z = rng.normal(size=p)
                    z *= radius * rng.uniform() ** (1.0 / p) / max(np.linalg.norm(z), 1e-300)
                    pts.append(mk(np.clip(cur.x + z, lo, hi)))
                pts = [q for q in pts if math.isfinite(q.f)]
                measure = nonsmooth.stationarity(pts, 1.0, cur.x, lo, hi)
                if measure <= self.tol:
                    break
                # a step along minus the smallest combination, Armijo backtracking
                d = -_min_norm_combination(pts, cur.x, lo, hi)
                phi0 = cur.phi(1.0)
                t, moved = 1.0, False
                for _ in range(30):
                    trial = mk(np.clip(cur.x + t * d, lo, hi))
                    if trial.phi(1.0) < phi0 - 1e-6 * t * float(d @ d):
                        cur, moved = trial, True
                        break
                    t *= 0.5
                if not moved:
                    break
            if measure <= self.tol:
                break
        return cur.x, cur.extra, measure, {"phase": "gradient_sampling", "rounds": rounds,
                                           "stationarity": float(measure)}


CONTINUATION_TOL = 1e-2  # stationarity at which a continuation's first stage ends
LOG_DECADES = 3.0  # the "log" coordinates' range: u from 10^-3 to 1 over most of [0, 1]


def _evaluate(orc, u, objective, cutoff):
    """``orc.evaluate`` (the cutoff passed only when there is one)."""
    if cutoff is None:
        return orc.evaluate(u, objective=objective)
    return orc.evaluate(u, objective=objective, cutoff=cutoff)


class _Identity:
    """The oracle in the solver's coordinates when they are the problem's unit coordinates."""

    def __init__(self, orc):
        self.orc = orc
        self.row_scale = None if orc is None else orc.row_scale  # (None: a map alone)

    @property
    def evaluations(self):
        return self.orc.evaluations

    def reset(self):
        self.orc.reset()

    def to_x(self, u):
        return np.asarray(u, float)

    def to_u(self, x):
        return np.asarray(x, float)

    def evaluate(self, x, objective=True, cutoff=None):
        return _evaluate(self.orc, x, objective, cutoff)

    def pieces_at(self, q):
        return self.orc.pieces_at(q)


class _LogCoordinates(_Identity):
    """The oracle in coordinates x in which the nonnegative, linearly scaled parameters are
    spread over their decades: u = (exp(a x) - 1) / (exp(a) - 1) with a = ``decades`` ln 10
    per parameter (u = 0 and 1 at x = 0 and 1: the same box and the same feasible set, nothing
    cut off at a floor), the others unchanged; gradients chained by du/dx."""

    def __init__(self, orc, idx, decades):
        super().__init__(orc)
        self.idx = idx
        self.a = np.asarray(decades, float) * math.log(10.0)
        self.em = np.expm1(self.a)

    def to_u(self, x):
        u = np.array(x, float)
        u[..., self.idx] = np.expm1(self.a * u[..., self.idx]) / self.em
        return u

    def to_x(self, u):
        x = np.array(u, float)
        x[..., self.idx] = np.log1p(np.clip(x[..., self.idx], 0, 1) * self.em) / self.a
        return x

    def evaluate(self, x, objective=True, cutoff=None):
        q = _evaluate(self.orc, self.to_u(x), objective, cutoff)
        if getattr(q, "bounded", False):  # no gradients to chain
            return q
        d = np.ones(x.size)
        d[self.idx] = self.a * np.exp(self.a * x[self.idx]) / self.em
        q.g = q.g * d
        q.J = q.J * d[None, :]
        q.g_max_real = q.g_max_real * d
        q._dudx = d
        return q

    def pieces_at(self, q):
        # the oracle sets F and G afresh (gradients in u) or leaves them: clear them first,
        # so that G is chained exactly once however often a point is asked (a restart asks
        # its first point again; before, that G kept the oracle's u-gradients)
        q.F = q.G = None
        q = self.orc.pieces_at(q)
        if q.G is not None:
            q.G = q.G * q._dudx[None, :]
        return q


def _log_decades(lo, hi):
    """Each log coordinate's range in decades (the "log" coordinates)."""
    return np.full(lo.shape, LOG_DECADES)


def spread_coordinates(problem):
    """BFGS's default ("log") coordinates as a map alone (``to_x``, ``to_u`` from/to unit
    coordinates; no oracle): where IPOPT draws its perturbed starts."""
    return _coordinates(problem, None, "log")


def _coordinates(problem, orc, kind):
    if kind == "linear":
        return _Identity(orc)
    lo, hi = np.asarray(problem.lower, float), np.asarray(problem.upper, float)
    idx = np.flatnonzero((lo >= 0) & (hi > lo) & ~np.asarray(problem.log_scale, bool))
    if not idx.size:
        return _Identity(orc)
    return _LogCoordinates(orc, idx, _log_decades(lo[idx], hi[idx]))


def _worst_row(x, q, scale) -> nonsmooth.Iterate:
    """The largest scaled constraint row at a point, with its gradient, as an objective."""
    p = x.size
    if q.c.size == 0:
        return nonsmooth.Iterate(x, -1.0, np.zeros(p), np.zeros(0), np.zeros((0, p)), q)
    r = q.c * scale
    j = int(np.argmax(r))
    f = float(r[j]) if np.all(np.isfinite(r)) else math.inf
    return nonsmooth.Iterate(x, f, q.J[j] * scale[j], np.zeros(0), np.zeros((0, p)), q)


def _min_norm_combination(pts, x, lo, hi):
    """The smallest convex combination of the penalty gradients (rho = 1) at ``pts``."""
    import daqp

    G = np.array([q.grad_phi(1.0) for q in pts]).T
    q = G.shape[1]
    H = G.T @ G
    A = np.ones((1, q))
    x_, _, flag, _ = daqp.solve(H, np.zeros(q), A, np.concatenate([np.ones(q), [1.0]]),
                                np.concatenate([np.zeros(q), [1.0]]),
                                np.array([0] * q + [5], dtype=np.int32), eps_prox=-1)
    if flag < 1:
        return G[:, 0]
    return G @ x_
