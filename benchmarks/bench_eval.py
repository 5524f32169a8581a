#!/usr/bin/env python3
"""Evaluator speed, side by side in one process: the compiled CasADi functions of a
TuningProblem against a naive python-control evaluation of the same candidates.

    python benchmarks/bench_eval.py [--case wscc_3m9b] [--variant constrained] [--n 200]

Prints per-candidate times and the ratios.  (Never a timed assertion in a test.)
"""

import argparse
import time

import numpy as np

import hinf_opt as ho
from naive import make_naive


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--case", default="wscc_3m9b")
    ap.add_argument("--variant", default=None)
    ap.add_argument("--n", type=int, default=200, help="candidates")
    a = ap.parse_args()
    case = ho.cases.load(a.case)
    p = case.problem(a.variant)
    rng = np.random.default_rng(0)
    U = rng.uniform(size=(a.n, p.n_params))
    thetas = p.from_unit(U)
    naive = make_naive(p)

    m = min(a.n, 40)
    t = time.perf_counter()
    ref = [naive(th) for th in thetas[:m]]
    t_naive = (time.perf_counter() - t) / m

    t = time.perf_counter()
    for u in U:
        p.value_and_grad(u)
    t_vg = (time.perf_counter() - t) / a.n

    t = time.perf_counter()
    for u in U:
        p.objective_fn(u)
    t_val = (time.perf_counter() - t) / a.n

    p.evaluate_unit_batch(U)  # build the map once
    t = time.perf_counter()
    r = p.evaluate_unit_batch(U)
    t_batch = (time.perf_counter() - t) / a.n

    err = max(abs(r["objective"][i] - ref[i][0]) / abs(ref[i][0]) for i in range(m))
    print(f"case {a.case}/{p.variant}: {p.n_params} parameters, {p.grid.size} frequencies, "
          f"{p.n_loop_states} loop states; {a.n} candidates")
    print(f"  naive python-control (value + poles): {1e3 * t_naive:8.3f} ms/candidate")
    print(f"  compiled value + gradient           : {1e3 * t_vg:8.3f} ms/candidate   "
          f"x{t_naive / t_vg:7.1f}")
    print(f"  compiled value                      : {1e3 * t_val:8.3f} ms/candidate   "
          f"x{t_naive / t_val:7.1f}")
    print(f"  batched value + damping (map + eig) : {1e3 * t_batch:8.3f} ms/candidate   "
          f"x{t_naive / t_batch:7.1f}  ({1 / t_batch:,.0f} candidates/s)")
    print(f"  max relative difference of the objective vs naive: {err:.2e}")


if __name__ == "__main__":
    main()
