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

import multiprocessing as mp
import numbers
import os
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .. import interrupts
from ..errors import HinfOptError, ModelError
from ..safeio import close_inherited_locks
from ..validation import check_choice, check_int, check_real
from ..refine import refinable

MAX_STARTS = 100_000  # a million IPOPT solves is weeks of CPU: surely a typo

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
class IpoptMultistart:
    """Multistart IPOPT.

    Parameters
    ----------
    starts : number of random starts (besides x0 when ``include_x0``)
    seed : seed of the numpy Generator that draws the start points
    sampler : "sobol" (scrambled) or "lhs"
    processes : worker processes (default: the machine's cores, at most ``starts``)
    max_iter, tol : IPOPT settings; ``hessian`` "limited-memory" (the eigenvalue constraints
        have no second derivatives)
    polish : re-solve the best ``polish`` endings with tighter tolerances
    verbose : print one line per start on stderr
    """

    starts: int = 20
    seed: int | None = 0
    sampler: str = "sobol"
    include_x0: bool = True
    processes: int | None = None
    max_iter: int = 500
    tol: float = 1e-8
    constr_viol_tol: float = 1e-8
    hessian: str = "limited-memory"
    polish: int = 0
    stall_iterations: int | None = 60
    damping_form: str = "linear"
    verbose: bool = False
    ipopt_options: dict = field(default_factory=dict)
    refine: int | bool = 0

    name = "ipopt"

    def settings(self) -> dict:
        return {"starts": self.starts, "seed": self.seed, "sampler": self.sampler,
                "include_x0": self.include_x0, "processes": self.processes,
                "max_iter": self.max_iter, "tol": self.tol,
                "constr_viol_tol": self.constr_viol_tol, "hessian": self.hessian,
                "polish": self.polish, "stall_iterations": self.stall_iterations,
                "damping_form": self.damping_form, "ipopt_options": dict(self.ipopt_options),
                "refine": self.refine}

    # ---------------------------------------------------------------------------------------
    def start_points(self, problem) -> np.ndarray:
        """Unit-coordinate start points: x0 first (if included), then the seeded samples."""
        from scipy.stats import qmc

        if self.starts < 0:
            raise ModelError("starts must be >= 0")
        p = problem.n_params
        rng = np.random.default_rng(self.seed)
        pts = []
        if self.include_x0:
            pts.append(problem.to_unit(problem.x0))
        if self.starts:
            if self.sampler == "sobol":
                eng = qmc.Sobol(d=p, scramble=True, seed=rng)
                m = int(np.ceil(np.log2(max(self.starts, 1))))
                sample = eng.random_base2(m)[: self.starts]
            elif self.sampler == "lhs":
                sample = qmc.LatinHypercube(d=p, seed=rng).random(self.starts)
            elif self.sampler == "uniform":
                sample = rng.uniform(size=(self.starts, p))
            else:
                raise ModelError(f"unknown sampler '{self.sampler}' (sobol, lhs, uniform)")
            pts.extend(sample)
        return np.array(pts, float).reshape(-1, p)

    def __post_init__(self):
        self.starts = check_int("starts", self.starts, 0, hi=MAX_STARTS)
        self.processes = check_int("processes", self.processes, 1, allow_none=True)
        self.max_iter = check_int("max_iter", self.max_iter, 1)
        self.polish = check_int("polish", self.polish, 0)
        self.stall_iterations = check_int("stall_iterations", self.stall_iterations, 1,
                                          allow_none=True)
        self.tol = check_real("tol", self.tol, lo=0, lo_open=True)
        self.constr_viol_tol = check_real("constr_viol_tol", self.constr_viol_tol, lo=0,
                                          lo_open=True)
        check_choice("sampler", self.sampler, ("sobol", "lhs", "uniform"))
        check_choice("hessian", self.hessian, ("limited-memory", "exact"))
        check_choice("damping_form", self.damping_form, ("linear", "ratio"))
        if isinstance(self.seed, (numbers.Real, bool)):
            self.seed = check_int("seed", self.seed, 0)

    def solve(self, problem, x0=None, *, resume=None, checkpoint=None):
        """Run every start; return the common `Result` (best feasible ending).

        ``resume`` and ``checkpoint``: see `solve_from`."""
        if x0 is not None:
            problem.x0 = problem.check_theta(x0, "x0")
        return self.solve_from(problem, self.start_points(problem), resume=resume,
                               checkpoint=checkpoint)

    def solve_from(self, problem, U0, *, resume=None, checkpoint=None):
        """Run IPOPT from the given unit-coordinate start points (rows of U0).

        Ctrl+C (or SIGTERM under ``hinf-opt tune``) ends the run with the starts finished so
        far (status "interrupted", a ``checkpoint`` in the Result); a worker process that dies
        ends it the same way (``extra["stop_reason"] == "worker_died"``).  ``resume``: the
        ``checkpoint`` of such a Result (same problem and start points): its finished starts are
        kept and only the others run, so the result equals an uninterrupted run's (up to
        timings).  ``checkpoint``: called as ``checkpoint(build)`` after every finished start;
        ``build()`` gives the Result so far (status "running").  No start finished: the
        `KeyboardInterrupt` (or `WorkerDiedError`) propagates.
        """
        self._best_so_far = np.inf  # for the progress lines
        with interrupts.handling():
            return self._solve_from(problem, U0, resume, checkpoint)

    def _solve_from(self, problem, U0, resume, checkpoint):
        t0 = time.perf_counter()
        U0 = np.atleast_2d(np.asarray(U0, float))
        if U0.shape[0] == 0:
            raise ModelError("no start points: set starts > 0 or include_x0")
        if U0.shape[1] != problem.n_params or np.any(U0 < 0) or np.any(U0 > 1):
            raise ModelError("start points must be unit coordinates in [0, 1]^n_params")
        done: dict[int, dict] = {}
        phase, wall0 = "starts", 0.0
        if resume is not None:
            phase, wall0 = self._restore(resume, U0, done)
        n = U0.shape[0]

        def state(ph):
            return {"kind": "ipopt", "phase": ph, "U0": U0.tolist(),
                    "outcomes": [done[i] for i in sorted(done)],
                    "wall_time_s": wall0 + time.perf_counter() - t0}

        def on_outcome(o):
            if checkpoint is not None:
                checkpoint(lambda: self._result(problem, list(done.values()),
                                                wall0 + time.perf_counter() - t0, "running", n,
                                                state("starts")))

        stop = died = None
        if phase == "starts":
            stop, died = self._run_all(problem, U0, done, on_outcome)
        outcomes = [done[i] for i in sorted(done)]
        if stop is None and self.polish and outcomes:
            polished = self._polish(problem, [dict(o) for o in outcomes])
            if polished is None:
                stop = "interrupted"
                phase = "polish"
            else:
                outcomes = polished
        if not outcomes:
            if stop == "worker_died":
                raise WorkerDiedError("an IPOPT worker process died before any start finished "
                                      f"({died})")
            raise KeyboardInterrupt("interrupted before any start finished")
        wall = wall0 + time.perf_counter() - t0
        if stop is None:
            return self._result(problem, outcomes, wall, None, n, None)
        ck = state("polish" if phase == "polish" else "starts")
        return self._result(problem, outcomes, wall, "interrupted", n, ck, stop, died)

    def _restore(self, ck, U0, done):
        if not isinstance(ck, dict) or ck.get("kind") != "ipopt":
            raise ModelError("not a multistart checkpoint (kind 'ipopt')", field="checkpoint")
        try:
            U = np.asarray(ck.get("U0", []), float)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"damaged checkpoint ({exc})", field="checkpoint.U0") from None
        if U.shape != U0.shape or not np.array_equal(U, U0):
            raise ModelError(f"the checkpoint's {U.shape[0]} start points are not this run's "
                             f"{U0.shape[0]} (different seed, starts or problem)",
                             field="checkpoint.U0")
        for o in ck.get("outcomes", []):
            ok = isinstance(o, dict) and isinstance(o.get("start"), int) and \
                0 <= o["start"] < U0.shape[0] and len(o.get("theta", ())) == U0.shape[1]
            if not ok:
                raise ModelError(f"damaged checkpoint: outcome {str(o)[:80]} does not fit the "
                                 f"{U0.shape[0]} starts of this problem",
                                 field="checkpoint.outcomes")
            done[o["start"]] = dict(o)
        return ck.get("phase", "starts"), float(ck.get("wall_time_s", 0.0))

    # ---------------------------------------------------------------------------------------
    def _nproc(self, n_todo):
        nproc = self.processes or min(os.cpu_count() or 1, 2)
        return max(1, min(nproc, n_todo))

    def _run_all(self, problem, U0, done, on_outcome):
        """Run the starts not in ``done`` (index -> outcome), adding their outcomes; returns why
        it stopped early (None, "interrupted" or "worker_died") and the worker's error."""
        todo = [i for i in range(U0.shape[0]) if i not in done]
        if not todo:
            return None, None
        nproc = self._nproc(len(todo))
        n = U0.shape[0]
        if nproc == 1 or sys.platform == "win32":
            try:
                solver = _Solver(problem, self)
                for i in todo:
                    with interrupts.deferred():  # the iteration callback stops IPOPT instead
                        o = solver.run(U0[i], i)
                        if not interrupts.requested():  # else the start did not finish
                            done[i] = o
                            self._progress(o, len(done), n)
                            on_outcome(o)
            except KeyboardInterrupt:
                return "interrupted", None
            return None, None
        global _WORKER
        _WORKER = (problem, self)
        ex = ProcessPoolExecutor(nproc, mp_context=mp.get_context("fork"),
                                 initializer=_init_worker, initargs=(os.getpid(),))
        stop = died = None
        clean = False
        try:
            with interrupts.deferred():  # polled below: no exception inside the executor
                futures = {ex.submit(_work, (i, U0[i])): i for i in todo}
                pending = set(futures)
                while pending and stop is None:
                    finished, pending = wait(pending, timeout=0.2,
                                             return_when=FIRST_COMPLETED)
                    for f in sorted(finished, key=futures.get):
                        try:
                            o = f.result()
                        except BrokenProcessPool as exc:
                            stop, died = "worker_died", str(exc)
                            continue
                        if "theta" not in o:
                            continue
                        done[o["start"]] = o
                        self._progress(o, len(done), n)
                        on_outcome(o)
                    if interrupts.requested():
                        stop = "interrupted"
            clean = stop is None
        except KeyboardInterrupt:
            stop = "interrupted"
        finally:
            if not clean:  # interrupted, a worker died, or an error: end the workers now
                for proc in list(getattr(ex, "_processes", {}).values()):
                    if proc.is_alive():
                        proc.terminate()
            ex.shutdown(wait=True, cancel_futures=True)
            _WORKER = None
        return stop, died

    def _progress(self, o, k, n):
        if self.verbose and "theta" in o:
            if o["feasible"] and o["objective"] < getattr(self, "_best_so_far", np.inf):
                self._best_so_far = o["objective"]
            best = getattr(self, "_best_so_far", np.inf)
            tail = f"best feasible so far {best:.6g}" if np.isfinite(best) else \
                "no feasible start yet"
            print(f"[ipopt] start {o['start']:3d} ({k}/{n}): {o['status']:16s} objective "
                  f"{o['objective']:.6g} min damping {o['min_damping']:.4f} "
                  f"{'feasible' if o['feasible'] else 'infeasible'} {o['iterations']} it "
                  f"{o['seconds']:.2f} s; {tail}", file=sys.stderr, flush=True)

    def _polish(self, problem, outcomes):
        """Re-solve the best endings with tighter tolerances; None when interrupted."""
        good = sorted([o for o in outcomes if "theta" in o],
                      key=lambda o: (not o["feasible"], o["objective"]))[: self.polish]
        tight = IpoptMultistart(**{**self.__dict__, "tol": self.tol * 1e-2,
                                   "max_iter": self.max_iter, "stall_iterations": None})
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

    def _result(self, problem, outcomes, wall, override, n_starts, checkpoint, stop=None,
                died=None):
        done = [o for o in outcomes if "theta" in o]
        done.sort(key=lambda o: o["start"])
        feas = [o for o in done if o["feasible"]]
        if feas:
            best = min(feas, key=lambda o: o["objective"])
        else:
            best = min(done, key=lambda o: (o["violation"], o["objective"]))
        evals = sum(o["evaluations"] for o in done)
        if override is not None:
            status = override
        elif not feas:
            status = "infeasible"
        else:
            status = best["status"] if best["status"] in ("success", "acceptable") else \
                "feasible_" + best["status"]
        n_conv = sum(o["status"] in ("success", "acceptable") for o in done)
        msg = (f"{len(done)}/{n_starts} starts done, {n_conv} converged, {len(feas)} feasible; "
               f"best from start {best['start']} ({best['status']})")
        extra = {}
        if stop == "worker_died":
            msg += f"; stopped: an IPOPT worker process died ({died})"
            extra = {"stop_reason": "worker_died", "error": died}
        elif stop is not None:
            msg += "; stopped: interrupted"
            extra = {"stop_reason": "interrupted"}
        history = [{k: v for k, v in o.items()} for o in done]
        r = problem.make_result(np.asarray(best["theta"]), solver=self.name, status=status,
                                message=msg, evaluations=evals, wall_time_s=wall,
                                seed=self.seed, settings=self.settings(), history=history,
                                extra=extra)
        r.checkpoint = checkpoint
        return r


class WorkerDiedError(HinfOptError, RuntimeError):
    """A worker process of the multistart died (killed, out of memory) before any start
    finished."""


_WORKER = None


def _init_worker(parent_pid: int):
    """A forked worker: Ctrl+C is the parent's business (it ends the workers); SIGTERM ends a
    worker silently; the worker dies with its parent (Linux), so a killed parent leaves no
    workers behind to print BrokenPipeError tracebacks."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
    interrupts.reset_in_child()
    close_inherited_locks()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(0)


def _work(args):
    i, u0 = args
    problem, opts = _WORKER
    cache = globals().setdefault("_SOLVER_CACHE", {})
    key = (id(problem), id(opts), os.getpid())
    if key not in cache:
        cache[key] = _Solver(problem, opts)
    return cache[key].run(u0, i)


class _Solver:
    """The epigraph NLP for one problem, built once per process."""

    def __init__(self, problem, opts: IpoptMultistart):
        self.problem = problem
        p = problem.n_params
        u = ca.MX.sym("u", p)
        s = ca.MX.sym("s")
        exact = opts.hessian == "exact"
        parts = problem.nlp(u, ratio=opts.damping_form == "ratio", fd_hessian=exact)
        self._callbacks = parts.callbacks  # CasADi callbacks must outlive the solver
        S2 = parts.rows
        f0 = float(np.max(np.asarray(problem.sigma2(problem.to_unit(problem.x0)))))
        self.scale = 1.0 / max(f0, 1e-12) if np.isfinite(f0) else 1.0
        g = [S2 * self.scale - s]
        self.n_sigma = int(S2.numel())
        for expr, _label, scaled in parts.constraints:
            g.append(expr * self.scale if scaled else expr)
        G = ca.vertcat(*g)
        self.ng = int(G.numel())
        nlp = {"x": ca.vertcat(u, s), "f": s, "g": G}
        # the damping optimum typically sits where modes coalesce (a non-Lipschitz point), so
        # IPOPT may wander near it: keep the best feasible iterate it visits
        self.tracker = _Tracker(self, opts.stall_iterations)
        ipopt = {"print_level": 0, "sb": "yes", "max_iter": opts.max_iter, "tol": opts.tol,
                 "constr_viol_tol": opts.constr_viol_tol,
                 "hessian_approximation": opts.hessian, "mu_strategy": "adaptive",
                 "acceptable_tol": 1e-6, "acceptable_constr_viol_tol": 1e-7,
                 "acceptable_iter": 10}
        ipopt.update(opts.ipopt_options)
        self.solver = ca.nlpsol("epigraph", "ipopt", nlp,
                                {"ipopt": ipopt, "print_time": False, "error_on_fail": False,
                                 "iteration_callback": self.tracker})
        self.lbx = np.concatenate([np.zeros(p), [0.0]])
        self.ubx = np.concatenate([np.ones(p), [np.inf]])

    def run(self, u0, index: int) -> dict:
        pr = self.problem
        t0 = time.perf_counter()
        u0 = np.clip(np.asarray(u0, float), 0, 1)
        s0 = float(np.max(np.asarray(pr.sigma2(u0)))) * self.scale
        if not np.isfinite(s0):
            s0 = 1e3
        self.tracker.reset()
        try:
            sol = self.solver(x0=np.concatenate([u0, [1.01 * s0 + 1e-9]]), lbx=self.lbx,
                              ubx=self.ubx, lbg=-np.inf, ubg=0.0)
            stats = self.solver.stats()
            x = np.asarray(sol["x"]).ravel()
            raw = stats.get("return_status", "unknown")
        except RuntimeError as exc:  # a start that crashes IPOPT is reported, not fatal
            x = np.concatenate([u0, [s0]])
            stats, raw = {}, f"error: {exc}"
        theta = pr.from_unit(np.clip(x[:-1], 0, 1))
        ev = pr.evaluate(theta)
        tracked = False
        if self.tracker.best is not None:
            th2 = pr.from_unit(np.clip(self.tracker.best[:-1], 0, 1))
            ev2 = pr.evaluate(th2)
            if (ev2.feasible, -ev2.objective) > (ev.feasible, -ev.objective):
                theta, ev, tracked = th2, ev2, True
        evals = int(stats.get("n_call_nlp_g", 0)) + int(stats.get("n_call_nlp_jac_g", 0))
        status = STATUS.get(raw, raw)
        if status == "interrupted" and self.tracker.stalled:
            status = "stalled"  # stopped by us: no progress in stall_iterations at a feasible point
        return {"start": index, "status": status, "ipopt_status": raw,
                "objective": ev.objective, "min_damping": ev.min_damping,
                "violation": ev.violation, "feasible": ev.feasible,
                "controller_max_real": ev.controller_max_real,
                "iterations": int(stats.get("iter_count", 0)), "evaluations": evals,
                "seconds": time.perf_counter() - t0, "theta": theta.tolist(),
                "best_iterate": tracked,
                "theta0": pr.from_unit(u0).tolist()}


class _Tracker(ca.Callback):
    """IPOPT iteration callback: remembers the best feasible iterate (objective from g)."""

    def __init__(self, solver: "_Solver", stall: int | None):
        ca.Callback.__init__(self)
        self.stall = stall
        self.nx = solver.problem.n_params + 1
        self.ng = solver.ng
        self.n_sigma = solver.n_sigma
        self.best = None
        self.best_f = np.inf
        self.construct("best_iterate", {})

    def reset(self):
        self.best, self.best_f = None, np.inf
        self.iter = 0
        self.last_improvement = 0
        self.stalled = False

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
        self.iter += 1
        d = dict(zip(ca.nlpsol_out(), arg))
        x = np.asarray(d["x"]).ravel()
        g = np.asarray(d["g"]).ravel()
        if interrupts.requested():  # Ctrl+C / SIGTERM: stop IPOPT, the caller ends the run
            return [1]
        rest = g[self.n_sigma:]
        if rest.size == 0 or np.max(rest) <= 0.0:
            f = np.max(g[: self.n_sigma]) + x[-1]  # scaled sigma^2 max
            if f < self.best_f and np.all(x[:-1] >= 0) and np.all(x[:-1] <= 1):
                if f < self.best_f * (1 - 1e-6):
                    self.last_improvement = self.iter
                self.best_f, self.best = f, x.copy()
        if self.stall and self.best is not None and \
                self.iter - self.last_improvement >= self.stall:
            self.stalled = True
            return [1]  # ask IPOPT to stop: no progress at a feasible point
        return [0]
