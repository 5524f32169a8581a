#!/usr/bin/env python3
"""Large plants: construction time, peak memory and per-candidate cost of batched evaluation
on seeded random plants of n = 10 to 500 states and grids of 200 to 20000 frequencies, this
checkout against the baseline (main at 2dd7fdc), each in its own subprocess, alternating.

    python benchmarks/bench_large.py [--sizes 10,50,100,200,500] [--grids 200,20000]
                                     [--reps 2] [--threads 1,2]

The plant (`plant(n, seed)`): n states, A = randn/sqrt(n) - 1.5 I (stable, spread modes), one
exogenous input, two controls and measurements, two performance outputs; two lead-lag loops;
objective the sampled sigma-max of w1 -> [z1; z2]; Damping(0.05) and Stable().  The floor per
candidate is numpy's eigvals of the same loop matrices (LAPACK, BLAS limited to one thread).  Peak memory is the
subprocess's maximum resident set (ru_maxrss), construction and 64 evaluations included.
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _baseline import load, run  # noqa: E402

CODE = r'''
import json, resource, time, numpy as np, hinf_opt as ho
LeadLag = ho.structures.LeadLag  # (either layout: the baseline side runs older code)
n, G, N = {n}, {G}, {N}
rng = np.random.default_rng(1000 + n)
A = rng.standard_normal((n, n)) / np.sqrt(n) - 1.5 * np.eye(n)
B = rng.standard_normal((n, 3)); C = rng.standard_normal((4, n)); D = np.zeros((4, 3))
gp = ho.GeneralizedPlant(A, B, C, D, 1, 2)
ll = lambda: LeadLag(stages=1, washout=5.0, T1=(0.05, 2), T2=(0.05, 2), kG=(0.1, 5))
loops = [ho.Loop(gp.measurements[i], gp.controls[i], f"K{{i}}", ll()) for i in range(2)]
t = time.perf_counter()
p = ho.Problem(gp, loops, objective=ho.Hinf(gp.exogenous, gp.performance,
                                            grid=np.logspace(-1, 2, G)),
               constraints=[ho.Damping(0.05), ho.Stable()])
U = np.random.default_rng(0).uniform(size=(N, p.n_params))
p.evaluate_unit_batch(U[:8])          # warm-up (compiles where the code does)
build = time.perf_counter() - t
t = time.perf_counter(); r = p.evaluate_unit_batch(U); ev = (time.perf_counter() - t) / N
A = p.loop_matrices(U) if hasattr(p, "loop_matrices") else None
from threadpoolctl import threadpool_limits
with threadpool_limits(1, "blas"):  # the floor: LAPACK on one thread
    t = time.perf_counter(); np.linalg.eigvals(A); eig = (time.perf_counter() - t) / N
print(json.dumps({{"build": build, "eval": ev, "eig": eig,
                  "rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "objective": float(np.nanmedian(r["objective"]))}}))
'''


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="10,50,100,200,500")
    ap.add_argument("--grids", default="200,20000")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--baseline-max-n", type=int, default=100,
                    help="the baseline only up to this size (it takes minutes above)")
    a = ap.parse_args()
    print(load())
    for th in a.threads.split(","):
        env = {"HINF_OPT_THREADS": th}
        for n in map(int, a.sizes.split(",")):
            for G in map(int, a.grids.split(",")):
                N = int(max(16, min(512, 4e5 / (n * n))))
                code = CODE.format(n=n, G=G, N=N)
                res = {"new": [], "base": []}
                for _ in range(a.reps):
                    res["new"].append(run("new", code, env))
                    if not a.no_baseline and n <= a.baseline_max_n:
                        res["base"].append(run("base", code, env))
                nw = res["new"]
                line = (f"threads {th} n={n:3d} grid={G:5d}: build {np.median([x['build'] for x in nw]):.2f} s, "
                        f"peak {max(x['rss_mb'] for x in nw):.0f} MB, per candidate "
                        f"{np.median([x['eval'] for x in nw]) * 1e3:.3f} ms = x"
                        f"{np.median([x['eval'] / x['eig'] for x in nw]):.2f} numpy eigvals")
                if res["base"]:
                    bs = res["base"]
                    line += (f"; vs baseline: eval x{np.median([b['eval'] / x['eval'] for b, x in zip(bs, nw)]):.2f} "
                             f"faster, build x{np.median([b['build'] / x['build'] for b, x in zip(bs, nw)]):.2f}, "
                             f"baseline peak {max(x['rss_mb'] for x in bs):.0f} MB")
                print(line, flush=True)


if __name__ == "__main__":
    main()
