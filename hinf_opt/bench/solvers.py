"""The benchmark's solvers at an equal budget of objective evaluations, and their traces.

What one "evaluation" is, for every solver: one computation of the sampled objective rows and
the constraint values at one point.  PBIL, CMA-ES and DE evaluate whole populations through
``Problem.evaluate_unit_batch``: each row is one evaluation.  IPOPT evaluates the epigraph NLP's
constraint function ``g`` (the objective rows and constraints) and its Jacobian ``jac_g``;
`IpoptMultistart` counts every evaluation of the objective rows (IPOPT's ``g``), of their
Jacobian (``jac_g``: one evaluation, it also returns the values) and of all rows (the
active-set check at each iterate), plus the final evaluation of the chosen point; the epigraph
objective ``f = s`` and its gradient are free (they never touch the model).  So at equal evaluations IPOPT gets its derivatives for
nothing; the wall time beside every run shows what they cost.

Budgets: ``ipopt`` runs seeded Sobol starts (the problem's x0 is not used) one after another,
each with ``max_evaluations`` the evaluations left (IPOPT is stopped between iterations before
the next one could pass it; every evaluation of the rows, their Jacobian or all rows counts),
until fewer than ``MIN_START`` evaluations are left; a start that still overshoots the budget is
dropped.  ``pbil`` is the thesis PBIL
(the case's thesis settings where it has them, else population 30, 22 bits) with
``generations = budget // population``.  ``pbil+ipopt`` is `PBIL.hybrid` with 60 % of the
budget for PBIL and the rest for the IPOPT polish of its best 3 candidates only
(``polish_starts=0``: not the hybrid's default, which also polishes from IPOPT's own starts;
``max_evaluations`` a third of the rest each); when the polish overshoots, PBIL's own best is the run's design.
``bfgs`` runs seeded Sobol starts like ``ipopt``, each with ``max_evaluations`` the evaluations
left; one evaluation is one call of the exact oracle (`hinf_opt.compile.exact`: the exact norm, the
constraint rows and all their gradients at one point; the spectral-abscissa phase counts the
same way), so its gradients are free too and the wall time shows their cost.  ``pbil+bfgs``
is ``pbil+ipopt`` with the BFGS polish.  ``cmaes`` and ``de`` take ``evaluations=budget``; CMA-ES starts from a seeded uniform point (not
the problem's x0); DE's popsize (15 x n_params by default) shrinks when two generations would not
fit the budget.

Trace: ``[[evaluations, best feasible objective so far, seconds], ...]`` at every improvement
(per evaluation for the population methods; at the end of each start for IPOPT and BFGS and of
the polish for the hybrids).  ``seconds``: CPU seconds of the worker process since the run
started (``time.process_time``: one run per process at a time, as the local workers and
``dask worker --nthreads 1`` run them, makes it the run's own CPU time; the problem's build,
cached per process, is not in it); ``cpu_time_s`` is the run's total.  ``wall_time_s`` is its
wall-clock time (``time.perf_counter``).  Records of older versions have ``[evaluations,
best]`` pairs and no ``cpu_time_s``: their seconds are unknown.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..libwarn import merge_counts
from ..solvers import registry

__all__ = ["SOLVERS", "DEFAULT_SOLVERS", "run_solver", "MIN_START"]

#: every solver the benchmark can run; DEFAULT_SOLVERS: the ones a plan without --solvers runs
SOLVERS = list(registry.NAMES)
DEFAULT_SOLVERS = list(SOLVERS)
MIN_START = 12
POLISH_SHARE = 0.4


class _Traced:
    """A problem proxy that counts ``evaluate_unit_batch`` rows (up to ``limit``) and records
    the best feasible objective against the evaluation count, and the best unit point by
    feasibility rules (feasible by objective, then by violation)."""

    def __init__(self, problem, limit: int | None = None, clock=None):
        self._problem = problem
        self._clock = clock or (lambda: 0.0)
        self.n = 0
        self.limit = limit
        self.best = math.inf
        self.trace: list[list] = []
        self.best_key = (2, math.inf)
        self.best_u = None

    def evaluate_unit_batch(self, U):
        r = self._problem.evaluate_unit_batch(U)
        if self.limit is not None and self.n >= self.limit:
            return r
        f = np.asarray(r["objective"], float)
        v = np.asarray(r["violation"], float)
        for i in range(f.shape[0]):
            if self.limit is not None and self.n >= self.limit:
                break
            self.n += 1
            if not (np.isfinite(f[i]) and np.isfinite(v[i])):
                continue
            key = (0, f[i]) if v[i] <= 0 else (1, v[i])
            if key < self.best_key:
                self.best_key, self.best_u = key, np.array(U[i], float)
            if v[i] <= 0 and f[i] < self.best:
                self.best = float(f[i])
                self.trace.append([self.n, self.best, self._clock()])
        return r

    def __getattr__(self, name):
        return getattr(self._problem, name)


def _pbil_kwargs(bp) -> tuple[int, dict]:
    pb = dict(bp.pbil or {})
    pop = int(pb.pop("population", 30))
    pb.pop("generations", None)
    return pop, pb


def run_solver(problem, bp, solver: str, seed: int, budget: int) -> dict:
    """Run ``solver`` on ``problem`` (the built `BenchProblem` ``bp``) with ``budget``
    evaluations; return the run's record fields (no problem/solver/seed keys)."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver '{solver}': expected one of {', '.join(SOLVERS)}")
    t0, c0 = time.perf_counter(), time.process_time()

    def clock() -> float:  # CPU seconds of this process since the run started
        return round(time.process_time() - c0, 6)

    if solver in ("ipopt", "bfgs"):
        out = _ipopt(problem, seed, budget, clock, local=solver)
    elif solver in ("pbil", "pbil+ipopt", "pbil+bfgs"):
        out = _pbil(problem, bp, seed, budget, clock, hybrid=solver != "pbil",
                    polish_solver="bfgs" if solver == "pbil+bfgs" else "ipopt")
    else:
        out = _population(problem, solver, seed, budget, clock)
    out["cpu_time_s"] = clock()
    out["wall_time_s"] = time.perf_counter() - t0
    return out


def _fields(res, trace, evaluations, budget, **extra) -> dict:
    d = {"objective": float(res.objective), "feasible": bool(res.feasible),
         "certified": bool(res.certified), "hinf_exact": float(res.hinf_exact),
         "min_damping": float(res.min_damping), "violation": float(res.violation),
         "evaluations": int(evaluations), "budget": int(budget), "status": res.status,
         "theta": [float(x) for x in res.theta], "trace": trace}
    d.update(extra)
    return d


def _ipopt(problem, seed, budget, clock, local="ipopt"):
    from ..solvers import BFGS, IpoptMultistart

    cls = BFGS if local == "bfgs" else IpoptMultistart
    n_max = int(min(512, max(4, budget // MIN_START)))
    U0 = IpoptMultistart(starts=n_max, include_x0=False, seed=seed).start_points(problem)
    used, best, best_res, trace, starts, dropped = 0, math.inf, None, [], [], 0
    fallback, warned = None, {}
    from .. import interrupts

    for u0 in U0:
        left = budget - used
        if left < MIN_START:
            break
        if interrupts.last_signal() is not None:  # SIGINT/SIGTERM stopped the last start
            raise KeyboardInterrupt(interrupts.signal_name(interrupts.last_signal()))
        ms = cls(starts=0, include_x0=False, seed=seed, processes=1,
                 max_evaluations=int(left), **_one_round(local))
        r = ms.solve_from(problem, u0[None])
        if used + r.evaluations > budget:
            dropped += 1
            break
        used += r.evaluations
        warned = merge_counts(warned, r.extra.get("casadi_warnings"))
        h = r.history[0] if r.history else {}
        starts.append({"evaluations": int(r.evaluations), "status": h.get("status", r.status),
                       "objective": float(r.objective), "feasible": bool(r.feasible)})
        if r.feasible and r.objective < best:
            best, best_res = float(r.objective), r
            trace.append([used, best, clock()])
        if best_res is None and (fallback is None or r.violation < fallback.violation):
            fallback = r
    res = best_res or fallback
    if res is None:  # the budget is below one start: the first start point, one evaluation
        used += 1
        res = problem.make_result(problem.from_unit(U0[0]), solver=local, status="budget",
                                  message="budget below one start", evaluations=used,
                                  wall_time_s=0.0, seed=seed)
        if res.feasible:
            trace.append([used, float(res.objective), clock()])
    return _fields(res, trace, used, budget, starts=len(starts), dropped_starts=dropped,
                   start_outcomes=starts, **_warned(warned))


def _one_round(local) -> dict:
    """The budgeted runs draw and count their own starts: BFGS without its perturbed rounds."""
    return {"perturbed": 0} if local == "bfgs" else {}


def _warned(counts) -> dict:
    """The CasADi warnings of a run, counted (libwarn), as a record field when there are
    any."""
    return {"casadi_warnings": counts} if counts else {}


def _pbil(problem, bp, seed, budget, clock, hybrid, polish_solver="ipopt"):
    from ..solvers import PBIL

    pop, kw = _pbil_kwargs(bp)
    pop = max(2, min(pop, budget))
    if hybrid:
        gens = max(1, int(budget * (1 - POLISH_SHARE)) // pop)
        share = (budget - gens * pop) / 3.0
        solver = PBIL.hybrid(population=pop, generations=gens, seed=seed, progress=False,
                             polish_starts=0,  # the budget's polish share: candidates only
                             polish_options={"processes": 1,
                                             "max_evaluations": max(MIN_START, int(share)),
                                             **_one_round(polish_solver)},
                             polish_solver=polish_solver, **kw)
    else:
        gens = max(1, budget // pop)
        solver = PBIL(population=pop, generations=gens, seed=seed, progress=False, **kw)
    traced = _Traced(problem, limit=pop * gens, clock=clock)
    res = solver.solve(traced)
    trace = list(traced.trace)
    evals = int(res.evaluations)
    if hybrid and evals > budget:  # the polish overshot: PBIL's own best within the budget
        u = traced.best_u if traced.best_u is not None else problem.to_unit(problem.x0)
        res = problem.make_result(problem.from_unit(u), solver=solver.name, status="budget",
                                  message="polish over budget; PBIL best", evaluations=pop * gens,
                                  wall_time_s=0.0, seed=seed)
        return _fields(res, trace, pop * gens, budget, population=pop, generations=gens,
                       polish_over_budget=evals)
    if hybrid and res.feasible and res.objective < traced.best:
        trace.append([evals, float(res.objective), clock()])
    return _fields(res, trace, evals, budget, population=pop, generations=gens,
                   **_warned(res.extra.get("casadi_warnings")))


def _population(problem, solver, seed, budget, clock):
    from ..solvers import CMAES, DifferentialEvolution

    if solver == "cmaes":
        rng = np.random.default_rng([int(seed), 7])
        problem = problem.with_x0(problem.from_unit(rng.uniform(size=problem.n_params)))
        traced = _Traced(problem, limit=budget, clock=clock)
        res = CMAES(evaluations=budget, seed=seed).solve(traced)
    else:
        traced = _Traced(problem, limit=budget, clock=clock)
        # scipy's population is popsize x n_params and it runs at least two generations:
        # shrink popsize (default 15) so that two generations fit the budget
        popsize = int(max(1, min(15, budget // (2 * problem.n_params))))
        res = DifferentialEvolution(evaluations=budget, popsize=popsize, seed=seed).solve(traced)
    evals = int(res.evaluations)
    if evals > budget:  # never happens by design; if it does, the best within the budget
        u = traced.best_u if traced.best_u is not None else problem.to_unit(problem.x0)
        res = problem.make_result(problem.from_unit(u), solver=solver, status="budget",
                                  message="over budget; best within it", evaluations=budget,
                                  wall_time_s=0.0, seed=seed)
        return _fields(res, list(traced.trace), budget, budget, over_budget=evals)
    return _fields(res, list(traced.trace), evals, budget)
