#!/usr/bin/env python3
"""Evaluator speed, side by side in one process: the compiled CasADi functions of a
TuningProblem against a naive python-control evaluation of the same candidates.

    python benchmarks/bench_eval.py [--case wscc_3m9b] [--variant constrained] [--batch 3000]
                                    [--reps 7]

The naive loop and the batched evaluator are timed alternately ``--reps`` times (the machine is
a shared 2-vCPU VM whose speed drifts by tens of per cent within a minute); the ratio of each
pair is reported as median [min, max].  The batched evaluator is timed with the default worker
threads and with one thread.  Never a timed assertion in a test.
"""

import argparse
import time

import numpy as np

import hinf_opt as ho
from naive import make_naive


def timed(fn, n):
    t = time.perf_counter()
    fn()
    return (time.perf_counter() - t) / n


def serial(fn):
    """Run fn with one worker thread (the thread count is read at each call)."""
    from hinf_opt import config

    old = config.defaults["threads"]
    config.set_defaults(threads=1)
    try:
        return fn()
    finally:
        config.defaults["threads"] = old


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="wscc_3m9b")
    ap.add_argument("--variant", default=None)
    ap.add_argument("--batch", type=int, default=3000, help="candidates per batched call")
    ap.add_argument("--naive", type=int, default=40, help="naive candidates per repetition")
    ap.add_argument("--single", type=int, default=200, help="candidates for the per-call paths")
    ap.add_argument("--reps", type=int, default=7)
    a = ap.parse_args()
    case = ho.cases.load(a.case)
    p = case.problem(a.variant)
    p1 = case.problem(a.variant)  # evaluated with HINF_OPT_THREADS=1 (see serial())
    rng = np.random.default_rng(0)
    U = rng.uniform(size=(a.batch, p.n_params))
    thetas = p.from_unit(U)
    naive = make_naive(p)
    m = a.naive
    ref = [naive(th) for th in thetas[:m]]
    p.evaluate_unit_batch(U)  # build the maps outside the timing
    serial(lambda: p1.evaluate_unit_batch(U))
    Us = U[: a.single]
    t_vg = timed(lambda: [p.value_and_grad(u) for u in Us], len(Us))
    t_val = timed(lambda: [p.objective_fn(u) for u in Us], len(Us))

    rows = []
    for k in range(a.reps):
        sl = thetas[(k * m) % (a.batch - m):][:m]
        tn = timed(lambda sl=sl: [naive(th) for th in sl], m)
        tb = timed(lambda: p.evaluate_unit_batch(U), a.batch)
        t1 = serial(lambda: timed(lambda: p1.evaluate_unit_batch(U), a.batch))
        rows.append((tn, tb, t1))
    tn, tb, t1 = (np.array(c) for c in zip(*rows))
    r = p.evaluate_unit_batch(U)
    err = max(abs(r["objective"][i] - ref[i][0]) / abs(ref[i][0]) for i in range(m))

    def ratio(x):
        q = tn / x
        return f"x{np.median(q):6.1f} [{q.min():.0f}, {q.max():.0f}]"

    print(f"case {a.case}/{p.variant}: {p.n_params} parameters, {p.grid.size} frequencies, "
          f"{p.models[0].loop.n + p.symbolic.nk} loop states; batches of {a.batch}, {a.reps} alternating repetitions; "
          f"eigenvalues: {ho.native.status()}")
    print(f"  naive python-control (value + poles): {1e6 * np.median(tn):9.1f} us/candidate")
    print(f"  compiled value + gradient, per call  : {1e6 * t_vg:9.1f} us/candidate   "
          f"x{np.median(tn) / t_vg:6.1f}")
    print(f"  compiled value, per call             : {1e6 * t_val:9.1f} us/candidate   "
          f"x{np.median(tn) / t_val:6.1f}")
    print(f"  batched value + damping, {ho.batch.threads()} threads   : "
          f"{1e6 * np.median(tb):9.1f} us/candidate   {ratio(tb)}  "
          f"({1 / np.median(tb):,.0f} candidates/s)")
    print(f"  batched value + damping, 1 thread    : {1e6 * np.median(t1):9.1f} us/candidate   "
          f"{ratio(t1)}")
    print(f"  max relative difference of the objective vs naive: {err:.2e}")


if __name__ == "__main__":
    main()
