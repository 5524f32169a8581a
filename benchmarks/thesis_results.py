#!/usr/bin/env python3
"""The numbers of the README's "Results on the thesis problems" table, measured again.

    python benchmarks/thesis_results.py [--json OUT.json] [--quick]

Runs, with fixed seeds: IPOPT (24 Sobol starts + x0, seed 1) on SMIB and on 3M9B constrained
(zeta >= 0.2494), each without and with grid refinement (``refine=3``); the thesis PBIL
(30 x 100, the thesis script's bits / learning rate / mutation) and ``PBIL.hybrid`` on 3M9B
constrained (zeta >= 0.202) over seeds 0-19; PBIL 80 x 80 on both Eskom thesis settings; PBIL
60 x 150 + polish on ch. 3.  ``--quick`` uses 5 seeds for the 3M9B PBIL lines.  Prints one line
per measurement; ``--json`` also writes them to the file you name (nothing is written
otherwise).  About 10 minutes on 2 idle cores.
"""

import argparse
import json
import sys
import time

import numpy as np

import hinf_opt as ho
from hinf_opt.cases.thesis import thesis_pbil_settings

SMIB_BEST = 0.8892  # best known sampled objective on smib/thesis (any solver, any run)
WSCC_BEST = 1.0525  # best known on wscc_3m9b/constrained at zeta >= 0.202 (PBIL.hybrid, IPOPT)
CH3_BOUND = 0.7466  # verified full-order H-infinity level of ch3_siso (reference.full_order_bound)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", default=None, help="also write the measurements to this file")
    ap.add_argument("--quick", action="store_true", help="5 seeds for the 3M9B PBIL lines")
    args = ap.parse_args(argv)
    seeds = range(5 if args.quick else 20)
    out = {}

    def rec(key, **v):
        out[key] = v
        print(key, " ".join(f"{k}={x:.6g}" if isinstance(x, float) else f"{k}={x}"
                            for k, x in v.items()), flush=True)

    def pbil_kw(case, variant):
        pb = thesis_pbil_settings(case, variant)
        return {k: pb[k] for k in ("bits", "learning_rate", "mutation_prob", "mutation_shift")}

    p = ho.cases.load("smib").problem("thesis")
    for ref in (0, 3):
        t = time.time()
        r = ho.IpoptMultistart(starts=24, seed=1, refine=ref).solve(p)
        h = [x for x in r.history if "objective" in x]
        rec(f"smib_ipopt_refine{ref}", objective=r.objective, hinf_exact=r.hinf_exact,
            peak_rad_s=r.peak_frequency, min_damping=r.min_damping, certified=r.certified,
            starts_within_1pct=sum(x["feasible"] and x["objective"] <= SMIB_BEST * 1.01
                                   for x in h),
            starts_in_1_1225_basin=sum(x["feasible"] and abs(x["objective"] - 1.1225) < 2e-3
                                       for x in h),
            starts=len(h), wall_s=time.time() - t)

    p = ho.cases.load("wscc_3m9b").problem("constrained", min_damping=0.2494)
    for ref in (0, 3):
        t = time.time()
        r = ho.IpoptMultistart(starts=24, seed=1, refine=ref).solve(p)
        rec(f"wscc_0.2494_ipopt_refine{ref}", objective=r.objective, hinf_exact=r.hinf_exact,
            peak_rad_s=r.peak_frequency, min_damping=r.min_damping, certified=r.certified,
            wall_s=time.time() - t)

    c = ho.cases.load("wscc_3m9b")
    p = c.problem("constrained", min_damping=0.202)
    objs = [ho.PBIL(population=30, generations=100, seed=s, progress=False,
                    **pbil_kw(c, "constrained")).solve(p).objective for s in seeds]
    rec("wscc_0.202_thesis_pbil", seeds=len(objs), at_or_below_1_5253=int(sum(
        o <= 1.5253 for o in objs)), best=min(objs), median=float(np.median(objs)),
        worst=max(objs))
    hy = [ho.PBIL.hybrid(population=30, generations=100, seed=s, progress=False,
                         polish_starts=0).solve(p)
          for s in seeds]
    rec("wscc_0.202_pbil_hybrid", seeds=len(hy),
        within_1pct_of_1_0525=int(sum(r.objective <= WSCC_BEST * 1.01 for r in hy)),
        certified=int(sum(bool(r.certified) for r in hy)),
        best=min(r.objective for r in hy), median=float(np.median([r.objective for r in hy])),
        evaluations_median=float(np.median([r.evaluations for r in hy])))

    for case in ("eskom_2pss", "eskom_pss_gov"):
        c = ho.cases.load(case)
        p = c.problem("thesis")
        t = time.time()
        r = ho.PBIL(population=80, generations=80, seed=0, progress=False,
                    polish=3 if case == "eskom_pss_gov" else 0,
                    **pbil_kw(c, "thesis")).solve(p)
        rec(case, objective=r.objective, min_damping=r.min_damping, certified=r.certified,
            wall_s=time.time() - t)

    p = ho.cases.load("ch3_siso").problem("thesis")
    t = time.time()
    r = ho.PBIL(population=60, generations=150, seed=0, polish=3, progress=False,
                polish_options={"processes": 1}).solve(p)
    rec("ch3_siso", objective=r.objective, hinf_exact=r.hinf_exact,
        above_bound=r.objective / CH3_BOUND - 1, certified=r.certified, wall_s=time.time() - t)

    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())
