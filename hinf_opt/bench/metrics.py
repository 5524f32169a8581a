"""COCO/BBOB-style metrics over the sweep's records.

- a run's final value: its design's exact H-infinity norm where the record has one, else its
  objective (the tables' best / median / worst and f* use it).
- best known value ``f*`` of a problem: the lowest final value of the runs (any solver, any
  seed) whose design is *certified* (feasible, and the sampled objective agrees with the exact
  norm of every term); when no run on that problem is certified, the lowest feasible final
  value, and the source says "feasible (uncertified)".
- target at precision ``eps``: ``f* + eps |f*|`` (``f* (1 + eps)`` for positive ``f*``).
- a run reaches a target at the first point of its trace (evaluations, best feasible objective
  so far, CPU seconds) with objective <= target and evaluations <= its budget, when its design
  is certified; a design that is not (its sampled objective shown wrong by its exact norm, e.g.
  a peak between the grid points) reaches the target only if its exact norm does, and then at
  the end of the run (only its final design is known good), never by its sampled values.
- success rate: runs that reach the target / runs.
- ERT (expected running time, COCO's aRT): (evaluations of every run up to its success, or all
  its evaluations within the budget when it fails) / successes; infinite with no success.
- ERT in seconds: the same in CPU seconds (the seconds of the trace point that reaches the
  target, or the run's whole ``cpu_time_s`` when it fails) / successes, over the *timed* runs
  only (`timed`: records of older versions have no seconds; `untimed` counts them).
- runtime ECDF: over runs x targets (precisions `ECDF_PRECISIONS`), the fraction of pairs reached
  within x evaluations, or (``currency="seconds"``, timed runs only) within x CPU seconds.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

__all__ = ["ECDF_PRECISIONS", "group", "best_known", "best_known_by_problem", "target",
           "hit_evaluations", "hit_seconds", "timed", "untimed", "success_ert", "ert_seconds",
           "ecdf", "summary_rows", "family_rows", "used_evaluations", "used_seconds"]

ECDF_PRECISIONS = (1e-3, 3e-3, 1e-2, 3e-2, 1e-1, 3e-1, 1.0)


def group(records) -> dict:
    """``{problem: {solver: [records sorted by seed]}}`` (insertion order of problems)."""
    g: dict = defaultdict(lambda: defaultdict(list))
    for r in records:
        g[r["problem"]][r["solver"]].append(r)
    for p in g.values():
        for s in p:
            p[s].sort(key=lambda r: r["seed"])
    return g


def _obj(r) -> float:
    """A run's final value: its design's exact H-infinity norm where the record has one (a
    sampled objective can be far below it: a peak between the grid points), else its
    objective."""
    ex = r.get("hinf_exact")
    if _number(ex) and math.isfinite(float(ex)):
        return float(ex)
    o = r.get("objective")
    return math.inf if o is None else float(o)


def best_known(runs) -> tuple[float, str]:
    """(f*, source) over a problem's runs (see the module docstring)."""
    cert = [_obj(r) for r in runs if r.get("certified") and r.get("feasible")]
    if cert:
        return min(cert), "certified"
    feas = [_obj(r) for r in runs if r.get("feasible")]
    if feas:
        return min(feas), "feasible (uncertified)"
    return math.inf, "none feasible"


def target(fstar: float, eps: float) -> float:
    if not math.isfinite(fstar):
        return math.nan
    return fstar + eps * abs(fstar)


def used_evaluations(r) -> int:
    return int(min(int(r.get("evaluations") or 0), int(r.get("budget") or 0) or 10**18))


def _first_hit(r, tgt: float):
    """The first trace point of ``r`` that reaches ``tgt`` within its budget, or None."""
    if not math.isfinite(tgt):
        return None
    b = int(r.get("budget") or 10**18)
    hit = None
    for p in r.get("trace") or []:
        ev, f = p[0], p[1]
        if f is not None and ev <= b and f <= tgt:
            hit = p
            break
    if hit is None or r.get("certified") is not False:
        return hit
    ex = r.get("hinf_exact")  # not certified: by its exact norm, at the end of the run
    if not (r.get("feasible") and _number(ex) and ex <= tgt):
        return None
    return [used_evaluations(r), float(ex), r.get("cpu_time_s")]


def hit_evaluations(r, tgt: float) -> float:
    """Evaluations at which run ``r`` first reaches ``tgt`` (inf if never within its budget)."""
    p = _first_hit(r, tgt)
    return math.inf if p is None else float(p[0])


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def timed(r) -> bool:
    """Whether a record has CPU seconds: its ``cpu_time_s`` and a third entry (seconds) in
    every trace point (records of older versions have neither)."""
    return _number(r.get("cpu_time_s")) and all(
        len(p) > 2 and _number(p[2]) for p in r.get("trace") or [])


def untimed(records) -> int:
    """How many of ``records`` have no seconds (left out of every seconds figure and ERT)."""
    return sum(not timed(r) for r in records)


def used_seconds(r) -> float:
    """The CPU seconds a run spent (nan when it has none)."""
    return float(r["cpu_time_s"]) if timed(r) else math.nan


def hit_seconds(r, tgt: float) -> float:
    """CPU seconds at which run ``r`` first reaches ``tgt`` (inf if never within its budget,
    nan if the record has no seconds)."""
    if not timed(r):
        return math.nan
    p = _first_hit(r, tgt)
    return math.inf if p is None else float(p[2])


def success_ert(runs, tgt: float) -> tuple[float, float, int]:
    """(success rate, ERT, successes) of ``runs`` at target ``tgt``."""
    if not runs:
        return math.nan, math.nan, 0
    hits = [hit_evaluations(r, tgt) for r in runs]
    succ = sum(math.isfinite(h) for h in hits)
    spent = sum(h if math.isfinite(h) else used_evaluations(r) for h, r in zip(hits, runs))
    return succ / len(runs), (spent / succ if succ else math.inf), succ


def ert_seconds(runs, tgt: float) -> tuple[float, int]:
    """(ERT in CPU seconds, timed runs it is over) of ``runs`` at target ``tgt``: seconds spent
    by the timed runs until success (or all their seconds when they fail) / their successes;
    inf with no success, nan with no timed run."""
    tr = [r for r in runs if timed(r)]
    if not tr:
        return math.nan, 0
    hits = [hit_seconds(r, tgt) for r in tr]
    succ = sum(math.isfinite(h) for h in hits)
    spent = sum(h if math.isfinite(h) else used_seconds(r) for h, r in zip(hits, tr))
    return (spent / succ if succ else math.inf), len(tr)


def ecdf(runs, targets, x, *, scale=None, currency="evaluations") -> np.ndarray:
    """Fraction of (run, target) pairs reached within ``x`` evaluations (``x`` an array; with
    ``scale`` (one number per run) the x axis is evaluations / scale).  ``currency="seconds"``:
    within ``x`` CPU seconds, over the timed runs only (nan everywhere when none is timed)."""
    if currency not in ("evaluations", "seconds"):
        raise ValueError(f"currency must be 'evaluations' or 'seconds', got {currency!r}")
    x = np.asarray(x, float)
    hits = []
    for i, r in enumerate(runs):
        if currency == "seconds" and not timed(r):
            continue
        s = 1.0 if scale is None else float(scale[i])
        for t in targets:
            h = hit_evaluations(r, t) if currency == "evaluations" else hit_seconds(r, t)
            hits.append(h / s)
    if not hits:
        return np.full(x.shape, np.nan)
    hits = np.sort(np.asarray(hits))
    return np.searchsorted(hits, x, side="right") / hits.size


def _in_order(by_solver):
    from .solvers import SOLVERS

    rank = {s: i for i, s in enumerate(SOLVERS)}
    return sorted(by_solver.items(), key=lambda kv: (rank.get(kv[0], 99), kv[0]))


def _quantiles(vals):
    v = np.sort(np.asarray(vals, float))
    if v.size == 0:
        return math.nan, math.nan, math.nan
    return float(v[0]), float(np.median(v)), float(v[-1])


def best_known_by_problem(records) -> dict:
    """``{problem: (f*, source)}`` over ``records`` (every solver, seed and budget)."""
    return {prob: best_known([r for rs in by.values() for r in rs])
            for prob, by in group(records).items()}


def summary_rows(records, precisions=(0.01, 0.05), *, fstars=None) -> list[dict]:
    """One row per (problem, solver): runs, feasible rate, certified rate, best / median /
    worst objective (an infeasible run counts as +inf), success rate, ERT and ERT in seconds
    at each precision, median evaluations, wall and CPU time, f* and its source, runs without
    seconds (``untimed``).  ``fstars`` (``{problem: (f*, source)}``, e.g. over every budget of
    a sweep) replaces the f* of ``records``."""
    rows = []
    for prob, by_solver in group(records).items():
        allruns = [r for rs in by_solver.values() for r in rs]
        fstar, src = (fstars or {}).get(prob) or best_known(allruns)
        for solver, runs in _in_order(by_solver):
            objs = [_obj(r) if r.get("feasible") else math.inf for r in runs]
            best, med, worst = _quantiles(objs)
            row = {"problem": prob, "family": runs[0].get("family", prob.split("/")[0]),
                   "solver": solver, "runs": len(runs),
                   "seeds": sorted({r["seed"] for r in runs}),
                   "budget": int(np.median([r.get("budget") or 0 for r in runs])),
                   "n_params": runs[0].get("n_params"),
                   "feasible_rate": float(np.mean([bool(r.get("feasible")) for r in runs])),
                   "certified_rate": float(np.mean([bool(r.get("certified")) for r in runs])),
                   "best": best, "median": med, "worst": worst,
                   "fstar": fstar, "fstar_source": src,
                   "median_evaluations": float(np.median([used_evaluations(r) for r in runs])),
                   "median_wall_s": float(np.median([r.get("wall_time_s") or 0 for r in runs])),
                   "total_wall_s": float(np.sum([r.get("wall_time_s") or 0 for r in runs])),
                   "median_cpu_s": float(np.median([used_seconds(r) for r in runs
                                                    if timed(r)] or [math.nan])),
                   "untimed": untimed(runs),
                   "errors": sum(r.get("status") == "error" for r in runs)}
            for eps in precisions:
                sr, ert, _ = success_ert(runs, target(fstar, eps))
                row[f"success_{eps:g}"] = sr
                row[f"ert_{eps:g}"] = ert
                row[f"ert_s_{eps:g}"] = ert_seconds(runs, target(fstar, eps))[0]
            rows.append(row)
    return rows


def family_rows(records, eps=0.01, *, fstars=None) -> list[dict]:
    """Per (family, solver): problems, runs, pooled success rate at precision ``eps`` (each
    problem's own f*), pooled ERT (all evaluations spent / all successes, in evaluations), ERT
    as a fraction of the budget (each run's evaluations divided by its budget, pooled the same
    way), pooled ERT in CPU seconds (timed runs: all their seconds spent / their successes;
    ``untimed``: the runs left out), and problems solved at least once.  ``fstars``: as in
    `summary_rows`."""
    g = group(records)
    fam: dict = defaultdict(lambda: defaultdict(list))
    for prob, by_solver in g.items():
        allruns = [r for rs in by_solver.values() for r in rs]
        tgt = target(((fstars or {}).get(prob) or best_known(allruns))[0], eps)
        for solver, runs in _in_order(by_solver):
            f = runs[0].get("family", prob.split("/")[0])
            fam[f][solver].append((prob, runs, tgt))
    rows = []
    for f, by_solver in fam.items():
        for solver, items in by_solver.items():
            n = succ = 0
            spent = spent_frac = 0.0
            solved = 0
            secs, succ_t, n_untimed = 0.0, 0, 0
            for _, runs, tgt in items:
                s_here = 0
                for r in runs:
                    if timed(r):
                        hs = hit_seconds(r, tgt)
                        succ_t += math.isfinite(hs)
                        secs += hs if math.isfinite(hs) else used_seconds(r)
                    else:
                        n_untimed += 1
                    h = hit_evaluations(r, tgt)
                    n += 1
                    b = float(r.get("budget") or 1)
                    if math.isfinite(h):
                        succ += 1
                        s_here += 1
                        spent += h
                        spent_frac += h / b
                    else:
                        spent += used_evaluations(r)
                        spent_frac += used_evaluations(r) / b
                solved += s_here > 0
            rows.append({"family": f, "solver": solver, "problems": len(items), "runs": n,
                         "success": succ / n if n else math.nan,
                         "ert": spent / succ if succ else math.inf,
                         "ert_budget_fraction": spent_frac / succ if succ else math.inf,
                         "ert_s": (secs / succ_t if succ_t else math.inf)
                         if n_untimed < n else math.nan,
                         "untimed": n_untimed, "solved_problems": solved})
    return rows
