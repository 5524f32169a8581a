"""One run of a sweep: build the named problem (checking its data against the plan), run the
solver at the task's budget, and return the run's record (an error is a record too)."""

from __future__ import annotations

import math
import os
import time

from .. import config, interrupts
from ..errors import HinfOptError
from . import problems as P
from .solvers import run_solver

__all__ = ["run_task", "BenchRunError", "nonfinite_to_none"]


class BenchRunError(HinfOptError, RuntimeError):
    """The sweep could not go on (a worker died, the scheduler is gone, a record could not be
    stored); the finished runs are saved."""


def nonfinite_to_none(o):
    """JSON without NaN/Infinity: non-finite floats become None."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: nonfinite_to_none(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [nonfinite_to_none(v) for v in o]
    return o


def error_fields(task, exc, t0) -> dict:
    return {"objective": None, "feasible": False, "certified": False, "hinf_exact": None,
            "min_damping": None, "violation": None, "evaluations": 0,
            "budget": int(task["budget"]), "status": "error",
            "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:2000], "trace": [],
            "wall_time_s": time.perf_counter() - t0}


def run_task(task: dict) -> dict:
    """Run one task (in whatever process); return its record.  A problem that cannot be built
    (a model error, a changed file) or a solver that fails is a record with status "error",
    not the end of the sweep."""

    if config.defaults["threads"] is None:  # one thread per task unless the user chose
        config.set_defaults(threads=1)
    t0 = time.perf_counter()
    n_params = None
    digest = None
    bounds = None
    family = task.get("family")
    try:
        bp = P.get(task["problem"])  # a COMPleib file gone since the plan: a failed run
        family = bp.family
        prob, digest = P.build_with_digest(task["problem"], task.get("gain_bound"))
        n_params = int(prob.n_params)
        bounds = P.bounds_summary(prob)
        want = task.get("data_sha256")
        if want is not None and digest != want:
            raise HinfOptError(f"the data of {task['problem']} changed during the sweep "
                               f"(SHA-256 {digest[:12]}, planned {want[:12]})")
    except Exception as exc:  # a problem that cannot be built is a failed run
        out = error_fields(task, exc, t0)
        build_s = out["wall_time_s"]
    else:
        build_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        try:
            out = run_solver(prob, bp, task["solver"], int(task["seed"]), int(task["budget"]))
        except Exception as exc:  # a solver that fails on a problem is a result, not a crash
            out = error_fields(task, exc, t1)
    if interrupts.last_signal() is not None:  # the solver stopped early: not a finished run
        raise KeyboardInterrupt(interrupts.signal_name(interrupts.last_signal()))
    rec = {"problem": task["problem"], "family": family, "solver": task["solver"],
           "seed": int(task["seed"]), "n_params": n_params,
           "budget_scale": task.get("budget_scale"), **out,
           "gain_bound": task.get("gain_bound"), "bounds": bounds,
           "build_time_s": build_s, "host_pid": os.getpid(), "data_sha256": digest}
    return nonfinite_to_none(rec)
