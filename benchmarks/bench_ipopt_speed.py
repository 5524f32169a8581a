#!/usr/bin/env python3
"""IPOPT per-start CPU time and endings, this checkout against the baseline (main at 2dd7fdc),
each repetition one subprocess per side running the same starts one after another
(``IpoptMultistart(starts=24, seed=S)``: x0 + 24 Sobol points; one process), alternating.

    python benchmarks/bench_ipopt_speed.py [--cases smib,wscc_3m9b] [--reps 2] [--seeds 1]

Per repetition: the ratio of the median CPU seconds per start (ours / baseline); endings:
feasible starts within 1 % of the best known (SMIB 0.8892, 3M9B 1.0525) and, on SMIB, in the
1.1225 basin.  ``--seeds 1,2,3`` runs the repetitions on each seed's 25 starts in turn (the
endings of one seed's 25 starts are a small sample: a different floating-point path, e.g.
compiling the objective kernel or not, moves single starts between basins).
"""

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _baseline import load, ratio_line, run  # noqa: E402

CODE = r'''
import json, time, numpy as np, hinf_opt as ho
from hinf_opt.solvers.ipopt import _Solver, IpoptMultistart
p = ho.cases.load("{case}").problem()
ms = IpoptMultistart(starts=24, seed={seed}, processes=1)
U0 = ms.start_points(p)
t = time.process_time(); s = _Solver(p, ms); setup = time.process_time() - t
out = []
for i, u0 in enumerate(U0):
    t = time.process_time(); o = s.run(u0, i)
    out.append([time.process_time() - t, o["objective"], o["feasible"], o["iterations"]])
print(json.dumps({{"setup": setup, "starts": out}}))
'''


def summary(r, best):
    a = np.array(r["starts"], float)
    o = a[a[:, 2] > 0, 1]
    return (np.median(a[:, 0]), int(np.sum(o <= best * 1.01)),
            int(np.sum(np.abs(o - 1.1225) < 0.005)), np.median(a[:, 3]), o.min(), r["setup"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="smib,wscc_3m9b")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--seeds", default="1", help="comma-separated Sobol seeds (default 1)")
    a = ap.parse_args()
    seeds = [int(x) for x in a.seeds.split(",")]
    print(load())
    best = {"smib": 0.8892, "wscc_3m9b": 1.0525}  # best known (README), default variants
    env = {"HINF_OPT_THREADS": "1"}
    for case in a.cases.split(","):
        ratios = []
        tot = {"baseline": [0, 0, 0], "ours": [0, 0, 0]}
        for k in range(a.reps * len(seeds)):
            seed = seeds[k % len(seeds)]
            code = CODE.format(case=case, seed=seed)
            b = summary(run("base", code, env), best.get(case, np.inf))
            n = summary(run("new", code, env), best.get(case, np.inf))
            ratios.append(n[0] / b[0])
            for nm, s in (("baseline", b), ("ours", n)):
                if k < len(seeds):  # each seed's endings counted once
                    tot[nm][0] += 25
                    tot[nm][1] += s[1]
                    tot[nm][2] += s[2]
                print(f"  {case} seed {seed} rep {k} {nm:8s}: median {s[0]:.3f} s CPU/start, {s[3]:.0f} "
                      f"iterations, best {s[4]:.4f}, within 1 % of {best.get(case)}: {s[1]}/25, "
                      f"1.1225 basin: {s[2]} (setup {s[5]:.2f} s)", flush=True)
        print(ratio_line(f"{case}: ours / baseline, time per start", ratios), flush=True)
        for nm, (n_all, w, basin) in tot.items():
            print(f"  {case} {nm}: {w}/{n_all} starts within 1 %, {basin} in the 1.1225 basin "
                  f"(seeds {a.seeds})", flush=True)


if __name__ == "__main__":
    main()
