#!/usr/bin/env python3
"""PBIL at the thesis budgets, this checkout against the baseline (main at 2dd7fdc): each
repetition runs the same seeds in one subprocess per side, alternating.  The problem is built
and its first population evaluated before the clock starts, on both sides (the baseline's CasADi
map, our compiled kernel: a one-off per problem and process, reported separately).

    python benchmarks/bench_pbil_baseline.py [--cases smib,wscc_3m9b,eskom_2pss] [--reps 3]
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _baseline import load, ratio_line, run  # noqa: E402

BUDGET = {"smib": (30, 100, 3), "wscc_3m9b": (30, 100, 3), "eskom_2pss": (80, 80, 1)}

CODE = r'''
import json, time, numpy as np, hinf_opt as ho
from hinf_opt.solvers import PBIL
t = time.perf_counter()
p = ho.cases.load("{case}").problem()
p.evaluate_unit_batch(np.full(({pop}, p.n_params), 0.5))
prep = time.perf_counter() - t
walls, objs = [], []
for seed in range({seeds}):
    t = time.perf_counter()
    r = PBIL(population={pop}, generations={gens}, seed=seed, progress=False).solve(p)
    walls.append(time.perf_counter() - t); objs.append(r.objective)
print(json.dumps({{"prep": prep, "walls": walls, "objs": objs}}))
'''


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="smib,wscc_3m9b,eskom_2pss")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", default="2")
    a = ap.parse_args()
    print(load())
    for th in a.threads.split(","):
        env = {"HINF_OPT_THREADS": th}
        for case in a.cases.split(","):
            pop, gens, seeds = BUDGET[case]
            code = CODE.format(case=case, pop=pop, gens=gens, seeds=seeds)
            ratios, bw, nw, bp, npp = [], [], [], [], []
            for _ in range(a.reps):
                b = run("base", code, env)
                n = run("new", code, env)
                assert np.allclose(b["objs"], n["objs"], rtol=1e-9), (b["objs"], n["objs"])
                ratios.append(np.median(b["walls"]) / np.median(n["walls"]))
                bw.append(np.median(b["walls"]))
                nw.append(np.median(n["walls"]))
                bp.append(b["prep"])
                npp.append(n["prep"])
            print(f"threads {th} {case} PBIL {pop} x {gens} (seeds 0-{seeds - 1}, same "
                  f"objectives both sides): baseline {np.median(bw):.3f} s, ours "
                  f"{np.median(nw):.3f} s; " + ratio_line("baseline / ours", ratios)
                  + f"; problem + first population: baseline {np.median(bp):.2f} s, ours "
                  f"{np.median(npp):.2f} s", flush=True)


if __name__ == "__main__":
    main()
