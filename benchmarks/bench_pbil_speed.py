#!/usr/bin/env python3
"""PBIL wall time at the thesis budgets, and candidates per second against the naive
python-control loop, side by side in one process.

    python benchmarks/bench_pbil_speed.py [--skip-eskom] [--reps 5]

Each repetition times one PBIL run (seed = repetition) and, right after it, the naive loop on
a slice of candidates, so both see the same machine speed (this 2-vCPU VM drifts by tens of
per cent within a minute).  Reported: median [min, max] over the repetitions.
"""

import argparse
import time

import numpy as np

import hinf_opt as ho
from hinf_opt.solvers import PBIL
from naive import make_naive


def run(case, variant, pop, gens, naive_n, reps):
    p = ho.cases.load(case).problem(variant)
    p.evaluate_unit_batch(np.full((pop, p.n_params), 0.5))  # compile the map outside the timing
    naive = make_naive(p)
    thetas = p.from_unit(np.random.default_rng(0).uniform(size=(naive_n * reps, p.n_params)))
    walls, ratios, objs = [], [], []
    for k in range(reps):
        t = time.perf_counter()
        r = PBIL(population=pop, generations=gens, seed=k, progress=False).solve(p)
        wall = time.perf_counter() - t
        t = time.perf_counter()
        for th in thetas[k * naive_n:(k + 1) * naive_n]:
            naive(th)
        t_naive = (time.perf_counter() - t) / naive_n
        walls.append(wall)
        ratios.append(r.evaluations / wall * t_naive)
        objs.append(r.objective)
    w, q = np.array(walls), np.array(ratios)
    print(f"{case}/{variant}: PBIL {pop} x {gens} = {r.evaluations} candidates, "
          f"{p.grid.size}-point grid, {reps} runs (seeds 0-{reps - 1}): wall "
          f"{np.median(w):.3f} s [{w.min():.3f}, {w.max():.3f}] "
          f"({r.evaluations / np.median(w):,.0f} candidates/s); vs naive python-control "
          f"x{np.median(q):.0f} [{q.min():.0f}, {q.max():.0f}]; objectives "
          f"{min(objs):.5g}-{max(objs):.5g}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--skip-eskom", action="store_true")
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args()
    run("wscc_3m9b", "constrained", 30, 100, 40, a.reps)
    if not a.skip_eskom:
        run("eskom_2pss", "thesis", 80, 80, 4, max(1, min(a.reps, 3)))


if __name__ == "__main__":
    main()
