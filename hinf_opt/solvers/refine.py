"""Grid refinement: re-solve on a grid that contains the exact peaks, until certified.

The sampled objective is the thesis' method and it stays; but a design can game the grid (a
controller pole below the grid's lowest frequency, a peak between two samples).  After a solve,
the report gives every objective term's exact H-infinity norm and its peak frequency
(`reporting.term_norms`).  Refinement adds those peak frequencies, of the best design and of the
next best distinct designs the solver kept, to the terms' grids (a peak at DC adds a few
frequencies below the grid), and re-solves with IPOPT from those designs on the refined
problem (with x0 and seeded samples added when the solver kept fewer than 4 distinct designs); it stops when the best design is certified (sampled = exact within the tolerance) or
after ``rounds`` rounds.  Each round is kept in ``Result.extra["refinement"]``.

Enable with ``refine=N`` (or True = 3 rounds) on any solver, ``Problem(..., refine=N)``, or
``hinf-opt tune --refine``.
"""

from __future__ import annotations

import functools
import math
import time

import numpy as np

from ..model.terms import Hinf

__all__ = ["refinable", "refine_result", "refined_problem", "rounds_of"]

DEFAULT_ROUNDS = 3
MIN_STARTS = 4  # re-solve from at least this many points (designs first, then x0 and samples)


def rounds_of(solver, problem) -> int:
    """Refinement rounds asked for by the solver or the problem (True = 3)."""
    for v in (getattr(solver, "refine", 0), getattr(problem, "refine", 0)):
        if v is True:
            return DEFAULT_ROUNDS
        if v:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"refine must be a number of rounds >= 0 or True, got {v!r}")
            return int(v)
    return 0


def _new_points(row, grid) -> np.ndarray:
    w = row.get("peak_frequency")
    if w is None or not math.isfinite(w):
        return np.zeros(0)
    if w <= 0 or w < grid[0] * 1e-6:  # DC: frequencies below the grid, down four decades
        return np.geomspace(grid[0] * 1e-4, grid[0], 5)[:-1]
    return np.array([w])


def refined_problem(problem, rows_per_design):
    """A copy of ``problem`` whose objective terms' grids also hold the exact peaks of the
    given designs (each a list of `term_norms` rows)."""
    add: dict[str, list] = {}
    for rows in rows_per_design:
        for r in rows:
            add.setdefault(r["term"], []).append(r)
    terms = []
    changed = False
    for t in problem.objective_terms:
        pts = [_new_points(r, t.grid) for r in add.get(t.name, [])]
        pts = np.concatenate(pts) if pts else np.zeros(0)
        grid = np.unique(np.concatenate([t.grid, pts]))
        # drop points closer than 1e-9 relative to a neighbour (keep the grid strictly increasing)
        grid = grid[np.concatenate([[True], np.diff(grid) > 1e-9 * grid[1:]])]
        changed |= grid.size != t.grid.size
        terms.append(Hinf(t.inputs, t.outputs, grid=grid, weight=t.weight, models=t.models,
                          name=t.name))
    if not changed:
        return None
    return problem.with_objective(terms)


def refine_result(solver, problem, result, rounds: int, resolver):
    """Refine ``result`` (see the module docstring); ``resolver`` is the class that re-solves
    (`IpoptMultistart`, given by the solver's module so that this one imports no solver)."""
    from ..verify.reporting import term_norms

    t0 = time.perf_counter()
    log = [{"round": 0, "grid_sizes": [int(t.grid.size) for t in problem.objective_terms],
            "objective": result.objective, "hinf_exact": result.hinf_exact,
            "certified": result.certified, "evaluations": result.evaluations}]
    best, prob = result, problem
    evals = result.evaluations
    for k in range(1, rounds + 1):
        if best.certified:
            break
        designs = _designs(prob, best)
        rows = [term_norms(prob, th) for th in designs]
        new = refined_problem(prob, rows)
        if new is None:  # the peaks are on the grid already: nothing to add
            log.append({"round": k, "note": "no new frequencies (peaks already on the grid)"})
            break
        prob = new
        base = resolver(**_ipopt_options(solver, resolver))
        starts = np.array([prob.to_unit(th) for th in designs])
        if len(designs) < MIN_STARTS:  # too few distinct designs: add x0 and seeded samples
            more = resolver(starts=MIN_STARTS - len(designs), include_x0=True,
                                   seed=getattr(solver, "seed", 0)).start_points(prob)
            starts = np.vstack([starts, more])
        try:
            r = base.solve_from(prob, starts)
        except KeyboardInterrupt:  # keep the finished solve; say the refinement was cut short
            log.append({"round": k, "note": "interrupted before a start finished"})
            best.extra["refinement_interrupted"] = True
            break
        evals += r.evaluations
        cut = r.status == "interrupted"
        # keep the better of the re-solved design and the old best, on the refined problem
        old = prob.evaluate(np.asarray(best.theta))
        if (old.feasible, -old.objective) > (r.feasible, -r.objective):
            r = prob.make_result(np.asarray(best.theta), solver=r.solver, status=r.status,
                                 message=r.message, evaluations=r.evaluations,
                                 wall_time_s=r.wall_time_s, seed=r.seed, history=r.history)
        log.append({"round": k, "grid_sizes": [int(t.grid.size) for t in prob.objective_terms],
                    "added": [[float(x) for x in np.setdiff1d(t.grid, t0_.grid)]
                              for t, t0_ in zip(prob.objective_terms,
                                                problem.objective_terms)],
                    "objective": r.objective, "hinf_exact": r.hinf_exact,
                    "certified": r.certified, "evaluations": r.evaluations,
                    "starts": int(starts.shape[0])})
        best = r
        if cut:
            best.extra["refinement_interrupted"] = True
            break
    if best is not result:
        best.solver, best.seed, best.status = result.solver, result.seed, result.status
        best.checkpoint = None  # the refined design is not a resumable state of the solver
        best.history = result.history
        best.extra = {**result.extra, **best.extra}
        best.settings = {**best.settings, "solver": result.settings.get("solver", {})}
        best.message = result.message + f"; refined in {len(log) - 1} round(s)"
    best.evaluations = int(evals)
    best.wall_time_s = float(result.wall_time_s + (time.perf_counter() - t0))
    best.extra["refinement"] = log
    return best


def _designs(problem, result, n: int = 4, pool: int = 32):
    """Where to re-solve from: the best design, and the distinct feasible designs of the
    solver's history ranked by their honest value max(sampled, exact norm) (a design that games
    the grid ranks by its exact norm), n in all."""
    from ..verify.reporting import term_norms

    out = [np.asarray(result.theta, float)]
    rows = list(result.history) + list((result.extra or {}).get("polish", []) or [])
    cands = [h for h in rows if isinstance(h, dict) and "theta" in h and h.get("feasible")]
    cands.sort(key=lambda h: h.get("objective", math.inf))
    scored = []
    for h in cands[:pool]:
        th = np.clip(np.asarray(h["theta"], float), problem.lower, problem.upper)
        try:
            rows = term_norms(problem, th)
        except Exception:  # noqa: BLE001 - a design the report cannot handle is not a start
            continue
        honest = max(max(r["sampled"], r["exact"]) for r in rows)
        scored.append((honest, th))
    scored.sort(key=lambda t: t[0])
    for _, th in scored:
        u = problem.to_unit(th)
        if all(np.max(np.abs(u - problem.to_unit(o))) > 1e-3 for o in out):
            out.append(th)
        if len(out) >= n:
            break
    return out


def _ipopt_options(solver, resolver) -> dict:
    keep = ("max_iter", "tol", "constr_viol_tol", "hessian", "stall_iterations",
            "damping_form", "band_rows", "processes", "ipopt_options")
    if isinstance(solver, resolver):
        opts = {k: getattr(solver, k) for k in keep if hasattr(solver, k)}
    else:
        opts = dict(getattr(solver, "polish_options", {}) or {})
    opts.update(starts=0, include_x0=False, seed=getattr(solver, "seed", 0), refine=0,
                verbose=False)
    return opts


def refinable(cls=None, *, resolver=None):
    """Class decorator: ``solve(problem)`` refines its result when the solver's ``refine`` or
    the problem's ``refine`` asks for rounds.  ``resolver()`` returns the class that re-solves on
    the refined grid (IPOPT); by default the decorated class itself."""
    if cls is None:
        return lambda c: refinable(c, resolver=resolver)
    inner = cls.solve
    get = resolver or (lambda: cls)

    @functools.wraps(inner)
    def solve(self, problem, *args, **kwargs):
        result = inner(self, problem, *args, **kwargs)
        n = rounds_of(self, problem)
        if n and result.status != "interrupted":
            return refine_result(self, problem, result, n, get())
        return result

    cls.solve = solve
    return cls
