"""Multistart IPOPT on the epigraph NLP (the local, "SQP" baseline).

    min_{u, s}  s
    s.t.        c * sigma_k(u)^2 - s <= 0          for every grid frequency and channel
                Re(l_i) + zeta_min |l_i| <= 0      for every plant + controller mode
                Re(l_j(Ak)) + eps <= 0             for every controller pole
                0 <= u <= 1                        (unit coordinates of the bounds)

``c`` scales the squared objective to about 1 at the problem's x0.  The eigenvalue constraints
come with exact derivatives (eigenvector sensitivity).  Starts: the user's x0 and seeded Sobol
or Latin-hypercube points inside the bounds, solved in parallel processes; every start's outcome
is kept.
"""

from __future__ import annotations

import contextlib
import numbers
import os
import time
import dataclasses
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .. import interrupts
from ..libwarn import casadi_warnings, merge_counts
from ..io.validation import check_choice, check_int, check_real
from ..compile.callbacks import BufferedFunction, JacobianCallback, dm_vector
from .refine import refinable
from .multistart import MAX_STARTS, Multistart, PerturbedRounds, WorkerDiedError


__all__ = ["IpoptMultistart", "WorkerDiedError"]

STATUS = {"Solve_Succeeded": "success", "Solved_To_Acceptable_Level": "acceptable",
          "Maximum_Iterations_Exceeded": "iteration_limit",
          "Maximum_CpuTime_Exceeded": "time_limit",
          "Infeasible_Problem_Detected": "infeasible",
          "Restoration_Failed": "restoration_failed",
          "Search_Direction_Becomes_Too_Small": "step_too_small",
          "Error_In_Step_Computation": "step_error",
          "Invalid_Number_Detected": "invalid_number",
          "User_Requested_Stop": "interrupted"}


@refinable
@dataclass
class IpoptMultistart(PerturbedRounds, Multistart):
    """Multistart IPOPT.

    Parameters
    ----------
    starts
        number of random starts (besides x0 when ``include_x0``)
    seed
        seed of the numpy Generator that draws the start points
    include_x0
        start from the problem's x0 too (first)
    sampler
        "sobol" (scrambled) or "lhs"
    processes
        worker processes (default: the machine's cores, at most 2, at most the starts)
    max_iter, tol
        IPOPT settings (``max_iter`` counts the iterations of a whole start, over
        the solves of its active set); ``hessian`` "limited-memory" (the eigenvalue constraints
        have no second derivatives)
    constr_viol_tol
        IPOPT's constraint violation tolerance
    max_evaluations
        stop a start before it has evaluated the model this many times (every
        evaluation of the objective rows, their Jacobian or all rows counts, as reported in
        ``evaluations``); the start ends at its best feasible iterate, status
        ``evaluation_limit``.  IPOPT is stopped between iterations, keeping a margin of twice
        the largest number of evaluations one iteration took so far (None: no limit)
    polish
        re-solve the best ``polish`` endings with tighter tolerances
    stall_iterations
        stop a start after this many iterations without a 1e-6 relative
        improvement of its best feasible objective (None: never)
    active_rows
        IPOPT sees the objective rows near the current peaks only (every row is
        checked at every iterate; the set grows when a dropped row rises above it), which gives
        the full problem's answer at a fraction of the cost of all rows
    damping_form
        "linear" (zeta |lambda| + Re lambda <= 0) or "ratio" (-Re lambda / |lambda| >= zeta)
        for the damping rows
    band_rows
        "discrete" (default: a damping band's rows are its in-band modes' only) or
        "continuous" (`ModeSpec`'s continuous form: every mode gets min(g, its depth in the
        band), the same feasible set without a jump where a mode crosses the band's edge;
        measured on the 4-machine PSS problems, refined: within 1 % of the best known design
        on 8 of 10 seeds against 7 of 10, but one seed then ends on a design that is not
        certified, exact norm 358 against 0.0227; 1532 s against 2038 s in sum, at different
        machine loads)
    ipopt_options
        further IPOPT options, passed as given
    refine
        rounds of grid refinement (each adds the peaks found between and outside the
        grid points and solves again; True: 3)
    perturbed, perturb_radius, perturb_rounds, perturb_gain
        after the starts, rounds of ``perturbed`` more starts at seeded perturbations of the
        best ending so far, as `BFGS`'s (the same rule and random stream, in the same
        coordinates: nonnegative linearly scaled parameters spread over their decades); a
        round after the first runs only if the one before improved the best ending by
        ``perturb_gain`` (relative).  Default 0: none (BFGS's default is 8)
    verbose
        print one line per start on stderr
    """

    starts: int = 20
    seed: int | None = 0
    sampler: str = "sobol"
    include_x0: bool = True
    processes: int | None = None
    max_iter: int = 500
    max_evaluations: int | None = None
    tol: float = 1e-8
    constr_viol_tol: float = 1e-8
    hessian: str = "limited-memory"
    polish: int = 0
    stall_iterations: int | None = 60
    active_rows: bool = True
    damping_form: str = "linear"
    band_rows: str = "discrete"
    verbose: bool = False
    ipopt_options: dict = field(default_factory=dict)
    refine: int | bool = 0
    perturbed: int = 0
    perturb_radius: float = 0.15
    perturb_rounds: int = 3
    perturb_gain: float = 1e-3

    name = "ipopt"
    label = "IPOPT"
    kind = "ipopt"
    converged_statuses = ("success", "acceptable")
    feasible_by = "the sampled constraints"

    def settings(self) -> dict:
        return {"starts": self.starts, "seed": self.seed, "sampler": self.sampler,
                "include_x0": self.include_x0, "processes": self.processes,
                "max_iter": self.max_iter, "max_evaluations": self.max_evaluations,
                "tol": self.tol, "constr_viol_tol": self.constr_viol_tol, "hessian": self.hessian,
                "polish": self.polish, "stall_iterations": self.stall_iterations,
                "active_rows": self.active_rows,
                "damping_form": self.damping_form, "ipopt_options": dict(self.ipopt_options),
                "refine": self.refine,
                **({"band_rows": self.band_rows} if self.band_rows != "discrete" else {}),
                # (only when used: a run without them keeps the settings, and the
                # checkpoints, of the versions before them)
                **({"perturbed": self.perturbed, "perturb_radius": self.perturb_radius,
                    "perturb_rounds": self.perturb_rounds, "perturb_gain": self.perturb_gain}
                   if self.perturbed else {})}

    def check(self):  # (run when the solver is made: `Solver.__post_init__`)
        self.starts = check_int("starts", self.starts, 0, hi=MAX_STARTS)
        self.processes = check_int("processes", self.processes, 1, allow_none=True)
        self.max_iter = check_int("max_iter", self.max_iter, 1)
        if self.max_evaluations is not None:
            self.max_evaluations = check_int("max_evaluations", self.max_evaluations, 1)
        self.polish = check_int("polish", self.polish, 0)
        self.stall_iterations = check_int("stall_iterations", self.stall_iterations, 1,
                                          allow_none=True)
        self.tol = check_real("tol", self.tol, lo=0, lo_open=True)
        self.constr_viol_tol = check_real("constr_viol_tol", self.constr_viol_tol, lo=0,
                                          lo_open=True)
        check_choice("sampler", self.sampler, ("sobol", "lhs", "uniform"))
        check_choice("hessian", self.hessian, ("limited-memory", "exact"))
        check_choice("damping_form", self.damping_form, ("linear", "ratio"))
        check_choice("band_rows", self.band_rows, ("discrete", "continuous"))
        self.check_perturbed()
        if isinstance(self.seed, (numbers.Real, bool)):
            self.seed = check_int("seed", self.seed, 0)

    # ----- the multistart driver's hooks (solve, solve_from, workers, checkpoints, resume and
    # the Result are `Multistart`'s) --------------------------------------------------------
    def start_runner(self, problem):
        return _Solver(problem, self).run

    def finished(self, outcome) -> bool:
        return not interrupts.requested()  # the iteration callback stops IPOPT instead

    def run_start(self, problem, u0, index: int) -> dict:
        """One start in a worker process: its `_Solver` built once per process."""
        key = (id(problem), id(self), os.getpid())
        if key not in _SOLVER_CACHE:
            _SOLVER_CACHE[key] = _Solver(problem, self)
        return _SOLVER_CACHE[key].run(u0, index)

    def perturb_coordinates(self, problem):
        """The perturbed starts are drawn in the coordinates BFGS perturbs in by default."""
        from .bfgs import spread_coordinates

        return spread_coordinates(problem)

    def status_of(self, best) -> str:
        return best["status"] if best["status"] in self.converged_statuses else \
            "feasible_" + best["status"]

    def progress_detail(self, outcome) -> str:
        return f" min damping {outcome['min_damping']:.4f}"

    def after_starts(self, problem, outcomes):
        """The polish: the best ``polish`` endings solved again with tighter tolerances."""
        if not self.polish:
            return outcomes
        return self._polish(problem, [dict(o) for o in outcomes])

    def _polish(self, problem, outcomes):
        """Re-solve the best endings with tighter tolerances; None when interrupted."""
        good = sorted([o for o in outcomes if "theta" in o],
                      key=lambda o: (not o["feasible"], o["objective"]))[: self.polish]
        tight = dataclasses.replace(self, tol=self.tol * 1e-2, stall_iterations=None)
        try:
            solver = _Solver(problem, tight)
            for o in good:
                with interrupts.deferred():
                    r = solver.run(problem.to_unit(np.asarray(o["theta"])), o["start"])
                    if interrupts.requested():
                        return None
                r["polished_from"] = o["objective"]
                if (r["feasible"], -r["objective"]) > (o["feasible"], -o["objective"]):
                    outcomes[outcomes.index(o)] = r
                else:
                    o["polish_attempt"] = {k: r[k] for k in ("status", "objective", "feasible")}
        except KeyboardInterrupt:
            return None
        return outcomes


_SOLVER_CACHE: dict = {}  # (problem, solver, process) -> _Solver, in worker processes


class _RowBlock(ca.Callback):
    """u -> M squared objective rows (an index set the solver sets before each solve), with
    their exact Jacobian: the compiled fused kernel (`hinf_opt.compile.fused`) or, without it, the
    problem's MX functions (all rows computed, M kept)."""

    def __init__(self, name, solver: "_Solver", M: int):
        ca.Callback.__init__(self)
        self.solver, self.fz, self.M = solver, solver.fz, int(M)
        self.p = solver.problem.n_params
        self.fd_hessian = solver.opts.hessian == "exact"  # central differences of the Jacobian
        self.svd_ranges = solver.svd_ranges  # (first row, end row, SigmaMax2) of wide channels
        self.idx = np.arange(self.M)
        self._jac = None
        self.calls = 0
        self.construct(name, {"enable_fd": False})

    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.p, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(self.M, 1)

    @property
    def idx(self) -> np.ndarray:
        return self._idx

    @idx.setter
    def idx(self, idx):
        """The rows IPOPT sees; the wide channels' SVDs are then done at these only."""
        self._idx = idx = np.asarray(idx, np.intp)
        self._only = [(cb, idx[(idx >= a) & (idx < b)] - a) for a, b, cb in self.svd_ranges]

    def _restricted(self):
        stack = contextlib.ExitStack()
        for cb, freqs in self._only:
            stack.enter_context(cb.only(freqs))
        return stack

    def values(self, u):
        self.calls += 1
        if self.fz is not None:
            return self.fz.rows(u, self.idx)
        with self._restricted():
            return self.solver.sigma2_fn(u).ravel()[self.idx]

    def values_jac(self, u):
        self.calls += 1
        if self.fz is not None:
            return self.fz.rows_jac(u, self.idx)
        with self._restricted():
            r, J = self.solver.rows_jac_fn()(u)
        return r.ravel()[self.idx], J[self.idx]

    def eval(self, arg):
        return [self.values(dm_vector(arg[0]))]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jac = _RowBlockJacobian(name, self, 1e-6 if self.fd_hessian else None)
        return self._jac


class _RowBlockJacobian(JacobianCallback):
    def eval(self, arg):
        return [self.parent.values_jac(dm_vector(arg[0]))[1]]


class _Solver:
    """The epigraph NLP for one problem, built once per process.

    IPOPT sees the objective rows of an *active set* of frequencies only (`active_rows`): the
    windows around every local peak of each row curve and a coarse cover of the grid.  At every
    iterate all rows are checked (the compiled kernel makes that cheap); when a row outside the
    set rises above the active rows' maximum the solve stops there, the set grows (the new
    peaks' windows) and IPOPT continues from that iterate.  A start is accepted only when no
    row outside the set is above the accepted level, so the answer is the full problem's."""

    WINDOW = 3        # rows either side of a local peak
    COVER = 16        # a coarse cover of about this many rows per row curve
    BUCKET = 8        # active-set sizes are rounded up to multiples of this (few NLPs to build)
    GROW_TOL = 1e-6   # a dropped row this much (relative) above the accepted level regrows
    INTERRUPT_TOL = 0.02  # during a solve: a dropped row this much above stops it and regrows
    MAX_SOLVES = 8    # the last one (if reached) sees every row
    RESET_STALL = False  # measured: resetting costs iterations for no better endings
    WARM = {"warm_start_init_point": "yes", "warm_start_bound_push": 1e-6,
            "warm_start_mult_bound_push": 1e-6, "mu_init": 1e-4}

    def __init__(self, problem, opts: IpoptMultistart):
        from ..compile import fused

        self.problem = problem
        self.opts = opts
        p = problem.n_params
        self.fz = fused.get(problem)
        self.sigma2_fn = BufferedFunction(problem.sigma2)  # the MX rows (without the kernel)
        self._rows_jac = None
        self.n_all_rows = 0
        self.u = ca.MX.sym("u", p)
        self.s = ca.MX.sym("s")
        exact = opts.hessian == "exact"
        parts = problem.nlp(self.u, ratio=opts.damping_form == "ratio", fd_hessian=exact,
                            continuous=opts.band_rows == "continuous")
        self._callbacks = list(parts.callbacks)  # CasADi callbacks must outlive the solver
        self.parts = parts
        self.n_all = int(parts.rows.numel())
        f0 = float(np.max(self.all_rows(problem.to_unit(problem.x0))))
        self.scale = 1.0 / max(f0, 1e-12) if np.isfinite(f0) else 1.0
        # where each objective row curve starts (term, model order, as Problem.sigma2)
        sym = problem.symbolic
        obj = [any(problem.terms[ti] is t for t in problem.objective_terms)
               for (ti, m, r) in sym.rows]
        sizes = [problem.terms[ti].grid.size for (ti, m, r), o in zip(sym.rows, obj) if o]
        self.curves = np.cumsum([0] + sizes)
        # the wide-channel SVD callbacks of the objective rows, with their row ranges
        cbs = [cb for cb, o in zip(getattr(sym, "row_callbacks", [None] * len(obj)), obj) if o]
        self.svd_ranges = [(int(a), int(b), cb) for a, b, cb in
                           zip(self.curves[:-1], self.curves[1:], cbs) if cb is not None]
        self.use_active = opts.active_rows and self.n_all > 2 * self.BUCKET
        self._nlps: dict = {}
        self.lbx = np.concatenate([np.zeros(p), [0.0]])
        self.ubx = np.concatenate([np.ones(p), [np.inf]])
        self.ipopt = {"print_level": 0, "sb": "yes", "max_iter": opts.max_iter, "tol": opts.tol,
                      "constr_viol_tol": opts.constr_viol_tol,
                      "hessian_approximation": opts.hessian, "mu_strategy": "adaptive",
                      "acceptable_tol": 1e-6, "acceptable_constr_viol_tol": 1e-7,
                      "acceptable_iter": 10}
        self.ipopt.update(opts.ipopt_options)

    # ----- rows ---------------------------------------------------------------------------------
    def model_evaluations(self) -> int:
        """Every evaluation of the model so far in this process: objective rows (active set),
        their Jacobian, all rows."""
        return self.n_all_rows + sum(b.calls for (_, b, _) in self._nlps.values())

    def all_rows(self, u) -> np.ndarray:
        self.n_all_rows += 1
        if self.fz is not None:
            return self.fz.rows(u)
        return self.sigma2_fn(u).ravel()

    def rows_jac_fn(self) -> BufferedFunction:
        """u -> (all MX rows, their Jacobian), built once per solver for every row block."""
        if self._rows_jac is None:
            u = ca.MX.sym("u", self.problem.n_params)
            rows = ca.vec(self.problem.sigma2(u))
            self._rows_jac = BufferedFunction(
                ca.Function("rows_jac", [u], [rows, ca.jacobian(rows, u)]))
        return self._rows_jac

    def _peaks(self, s2: np.ndarray) -> np.ndarray:
        """Rows around every local maximum of each row curve, and a coarse cover."""
        keep = []
        for a, b in zip(self.curves[:-1], self.curves[1:]):
            c = s2[a:b]
            n = c.size
            if n == 0:
                continue
            with np.errstate(invalid="ignore"):
                left = np.r_[True, c[1:] >= c[:-1]]
                right = np.r_[c[:-1] >= c[1:], True]
            pk = np.flatnonzero(left & right)
            if pk.size > 8:  # a flat or noisy curve: its largest peaks
                pk = pk[np.argsort(-np.nan_to_num(c[pk], nan=-np.inf))[:8]]
            win = (pk[:, None] + np.arange(-self.WINDOW, self.WINDOW + 1)[None, :]).ravel()
            cover = np.linspace(0, n - 1, min(n, self.COVER)).round().astype(int)
            keep.append(a + np.unique(np.clip(np.r_[win, cover], 0, n - 1)))
        return np.unique(np.concatenate(keep)) if keep else np.arange(self.n_all)

    def _pad(self, idx: np.ndarray, s2: np.ndarray) -> np.ndarray:
        M = min(self.n_all, -(-idx.size // self.BUCKET) * self.BUCKET)
        if M > idx.size:  # fill the bucket with the largest rows left out
            rest = np.setdiff1d(np.arange(self.n_all), idx)
            order = rest[np.argsort(-np.nan_to_num(s2[rest], nan=-np.inf), kind="stable")]
            idx = np.union1d(idx, order[:M - idx.size])
        return idx

    def _nlp(self, M: int, warm: bool = False):
        if (M, warm) not in self._nlps:
            block = _RowBlock(f"rows{M}", self, M)
            g = [block(self.u) * self.scale - self.s]
            for expr, _label, scaled in self.parts.constraints:
                g.append(expr * self.scale if scaled else expr)
            G = ca.vertcat(*g)
            tracker = _Tracker(self, M, int(G.numel()))
            nlp = {"x": ca.vertcat(self.u, self.s), "f": self.s, "g": G}
            ipopt = dict(self.ipopt)
            if warm:  # continuing a start on a grown set, from its iterate and multipliers
                ipopt.update(self.WARM)
            solver = ca.nlpsol(f"epigraph{M}", "ipopt", nlp,
                               {"ipopt": ipopt, "print_time": False,
                                "error_on_fail": False, "iteration_callback": tracker})
            self._nlps[M, warm] = (solver, block, tracker)
        return self._nlps[M, warm]

    # ----- one start ----------------------------------------------------------------------------
    def run(self, u0, index: int) -> dict:
        pr = self.problem
        t0 = time.perf_counter()
        u0 = np.clip(np.asarray(u0, float), 0, 1)
        ev0 = self.model_evaluations()
        s2 = self.all_rows(u0)
        idx = self._pad(self._peaks(s2), s2) if self.use_active else np.arange(self.n_all)
        state = _StartState(self.opts.stall_iterations, self.opts.max_iter)
        if self.opts.max_evaluations is not None:
            state.eval_cap = self.opts.max_evaluations
            state.counter = lambda: self.model_evaluations() - ev0
        x_start = u0
        iters = evals = solves = 0
        raw, stats = "unknown", {}
        cands = []
        warm = None  # (lam_x, {row: lam}, lam of the other constraints) to continue from
        warned: dict = {}
        for _ in range(self.MAX_SOLVES):
            last = idx.size == self.n_all or _ == self.MAX_SOLVES - 1
            solver, block, tracker = self._nlp(idx.size, warm is not None)
            block.idx = idx
            tracker.begin(state, idx, None if last or not self.use_active else self)
            act = block.values(x_start)
            s0 = float(np.max(act)) * self.scale if act.size else 0.0
            if not np.isfinite(s0):
                s0 = 1e3
            kw = {}
            if warm is not None:
                lam_x, rowlam, other = warm
                kw = {"lam_x0": lam_x, "lam_g0": np.concatenate(
                    [[rowlam.get(int(i), 0.0) for i in idx], other])}
            try:
                with casadi_warnings() as caught:  # counted, not printed (libwarn)
                    sol = solver(x0=np.concatenate([x_start, [1.01 * s0 + 1e-9]]),
                                 lbx=self.lbx, ubx=self.ubx, lbg=-np.inf, ubg=0.0, **kw)
                warned = merge_counts(warned, caught)
                stats = solver.stats()
                x = np.asarray(sol["x"]).ravel()
                lam_g = np.asarray(sol["lam_g"]).ravel()
                lam_x = np.asarray(sol["lam_x"]).ravel()
                raw = stats.get("return_status", "unknown")
            except RuntimeError as exc:  # a start that crashes IPOPT is reported, not fatal
                x = np.concatenate([x_start, [s0]])
                stats, raw, lam_g, lam_x = {}, f"error: {exc}", None, None
            solves += 1
            iters += int(stats.get("iter_count", 0))
            cands.append(np.clip(x[:-1], 0, 1))
            if last or state.iter_limited or state.eval_limited:
                break
            if tracker.grow is not None:  # a dropped row rose well above the active ones
                new, full, xg = tracker.grow, tracker.grow_rows, tracker.grow_x
                x_start = np.clip(xg[:-1], 0, 1)
                lam_g, lam_x = tracker.grow_lam_g, tracker.grow_lam_x
            else:  # the accepted point must have no dropped row above the active level
                x_start = self._choose(cands, state)
                full = self.all_rows(x_start)
                lvl = np.max(full[idx]) if idx.size else -np.inf
                over = np.flatnonzero(full > lvl * (1 + self.GROW_TOL))
                if over.size == 0:
                    break
                new = np.union1d(over, self._peaks(full))
            warm = None
            if lam_g is not None and self.WARM:
                warm = (lam_x, dict(zip(idx.tolist(), lam_g[:idx.size])), lam_g[idx.size:])
            idx = self._pad(np.union1d(idx, new), full)
            if self.RESET_STALL:  # the grown problem gets its own stall window
                state.last_improvement = state.iter
        theta, ev, tracked = self._final(cands, state)
        # every evaluation of the model counts: the objective rows and their Jacobian (IPOPT's
        # g and jac_g), the full-row checks of the active-set scheme, the final evaluation(s)
        evals = self.model_evaluations() - ev0 + (1 if state.best is None else 2)
        status = STATUS.get(raw, raw)
        it = stats.get("iterations") or {}
        kkt = {k: float(it[k][-1]) for k in ("inf_pr", "inf_du") if it.get(k)}
        if state.eval_limited:
            status = "evaluation_limit"
        elif state.iter_limited:
            status = "iteration_limit"
        elif status == "interrupted" and state.stalled:
            status = "stalled"  # stopped by us: no progress in stall_iterations at a feasible point
        return {"start": index, "status": status, "ipopt_status": raw,
                "objective": ev.objective, "min_damping": ev.min_damping,
                "violation": ev.violation, "feasible": ev.feasible,
                "controller_max_real": ev.controller_max_real,
                "iterations": iters, "evaluations": evals,
                "seconds": time.perf_counter() - t0, "theta": theta.tolist(),
                "best_iterate": tracked, "solves": solves, "active_rows": int(idx.size),
                "kkt": kkt,  # IPOPT's last primal / dual infeasibility (scaled NLP)
                "theta0": pr.from_unit(u0).tolist(),
                **({"casadi_warnings": merge_counts(warned)} if warned else {})}

    def _choose(self, cands, state):
        """The point a start would return: its last iterate or the best feasible one seen."""
        theta, _, _ = self._final(cands[-1:], state)
        return self.problem.to_unit(theta)

    def _final(self, cands, state):
        pr = self.problem
        theta = pr.from_unit(cands[-1])
        ev = pr.evaluate(theta)
        tracked = False
        if state.best is not None:
            th2 = pr.from_unit(np.clip(state.best[:-1], 0, 1))
            ev2 = pr.evaluate(th2)
            if (ev2.feasible, -ev2.objective) > (ev.feasible, -ev.objective):
                theta, ev, tracked = th2, ev2, True
        return theta, ev, tracked


class _StartState:
    """What the iteration callback keeps across the solves of one start: the best feasible
    iterate (by the full objective) and the stall counter."""

    def __init__(self, stall, max_iter=None):
        self.stall = stall
        self.max_iter = max_iter
        self.iter_limited = False
        self.eval_cap = None
        self.counter = None
        self.eval_limited = False
        self._last_used = 0
        self._max_step = 0
        self.best = None
        self.best_f = np.inf
        self.iter = 0
        self.last_improvement = 0
        self.stalled = False


class _Tracker(ca.Callback):
    """IPOPT iteration callback: remembers the best feasible iterate, stops a solve that has
    stalled, and (active set) one where a row outside the set rose above the active rows."""

    def __init__(self, solver: "_Solver", n_sigma: int, ng: int):
        ca.Callback.__init__(self)
        self.nx = solver.problem.n_params + 1
        self.ng = ng
        self.n_sigma = n_sigma
        self.solver = solver
        self.state = _StartState(None)
        self.check = None
        self.grow = None
        names = ca.nlpsol_out()
        self._ix, self._ig = names.index("x"), names.index("g")
        self._ilg, self._ilx = names.index("lam_g"), names.index("lam_x")
        self.construct("best_iterate", {})

    def begin(self, state: _StartState, idx, check):
        self.state, self.idx, self.check = state, idx, check
        self.grow = self.grow_x = self.grow_rows = None

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        n = ca.nlpsol_out(i)
        if n == "f":
            return ca.Sparsity.scalar()
        if n in ("x", "lam_x"):
            return ca.Sparsity.dense(self.nx)
        if n in ("g", "lam_g"):
            return ca.Sparsity.dense(self.ng)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        st = self.state
        st.iter += 1
        x = dm_vector(arg[self._ix])
        g = dm_vector(arg[self._ig])
        if interrupts.requested():  # Ctrl+C / SIGTERM: stop IPOPT, the caller ends the run
            return [1]
        rest = g[self.n_sigma:]
        f_act = np.max(g[: self.n_sigma]) + x[-1]  # scaled sigma^2 max over the active rows
        f = f_act
        if self.check is not None:  # every row at this iterate
            u = np.clip(x[:-1], 0, 1)
            full = self.check.all_rows(u)
            mx = float(np.max(full)) * self.check.scale
            if mx > f_act * (1 + self.check.GROW_TOL) + 1e-300:
                f = mx  # the full objective at this iterate
            if mx > f_act * (1 + self.check.INTERRUPT_TOL) + 1e-300:
                lvl = f_act / self.check.scale
                self.grow = np.union1d(np.flatnonzero(full > lvl), self.check._peaks(full))
                self.grow_x, self.grow_rows = x.copy(), full
                self.grow_lam_g = dm_vector(arg[self._ilg])
                self.grow_lam_x = dm_vector(arg[self._ilx])
        if rest.size == 0 or np.max(rest) <= 0.0:
            if f < st.best_f and np.all(x[:-1] >= 0) and np.all(x[:-1] <= 1):
                if f < st.best_f * (1 - 1e-6):
                    st.last_improvement = st.iter
                st.best_f, st.best = f, x.copy()
        if st.eval_cap is not None:
            used = st.counter()
            st._max_step = max(st._max_step, used - st._last_used)
            st._last_used = used
            if used + 2 * st._max_step + 2 >= st.eval_cap:
                st.eval_limited = True
                return [1]  # the next iteration could pass the start's evaluation budget
        if st.max_iter is not None and st.iter >= st.max_iter:
            st.iter_limited = True
            return [1]  # max_iter holds for the whole start, over every solve of its active set
        if self.grow is not None:
            return [1]  # stop: the active set grows and IPOPT goes on from here
        if st.stall and st.best is not None and st.iter - st.last_improvement >= st.stall:
            st.stalled = True
            return [1]  # ask IPOPT to stop: no progress at a feasible point
        return [0]
