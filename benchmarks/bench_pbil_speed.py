#!/usr/bin/env python3
"""PBIL wall time at the thesis budgets, and candidates per second against the naive
python-control loop, side by side in one process.

    python benchmarks/bench_pbil_speed.py [--skip-eskom]
"""

import argparse
import time

import numpy as np

import hinf_opt as ho
from hinf_opt.solvers import PBIL
from naive import make_naive


def run(case, variant, pop, gens, naive_n):
    p = ho.cases.load(case).problem(variant)
    p.evaluate_unit_batch(np.full((pop, p.n_params), 0.5))  # compile the map outside the timing
    t = time.perf_counter()
    r = PBIL(population=pop, generations=gens, seed=0, progress=False).solve(p)
    wall = time.perf_counter() - t
    naive = make_naive(p)
    thetas = p.from_unit(np.random.default_rng(0).uniform(size=(naive_n, p.n_params)))
    t = time.perf_counter()
    for th in thetas:
        naive(th)
    t_naive = (time.perf_counter() - t) / naive_n
    cps = r.evaluations / wall
    print(f"{case}/{variant}: PBIL {pop} x {gens} = {r.evaluations} candidates, "
          f"{p.grid.size}-point grid: {wall:.2f} s wall ({cps:,.0f} candidates/s, objective "
          f"{r.objective:.5g}); naive python-control {1 / t_naive:,.0f} candidates/s -> "
          f"x{cps * t_naive:.0f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-eskom", action="store_true")
    a = ap.parse_args()
    run("wscc_3m9b", "constrained", 30, 100, 100)
    if not a.skip_eskom:
        run("eskom_2pss", "thesis", 80, 80, 10)


if __name__ == "__main__":
    main()
