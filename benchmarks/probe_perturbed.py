"""Probe: do starts near the best ending of a BFGS multistart end better than fresh starts?
(the evidence behind `BFGS(perturbed=)`).

On `families.power_system_problem` (4 machines, band damping at ``--zeta``): BFGS from x0 and
8 Sobol starts (one round, ``perturbed=0``), then, for each radius, ``--k`` starts at x + r z
(z standard normal, clipped to the box) around the best ending x in BFGS's log coordinates,
the perturbations from numpy Generator([seed, 11]) (the shipped round draws from [seed, 19]).
Every ending's objective as the multistart records it (exact norm, inf if infeasible). One JSON
line per seed and radius:

    python benchmarks/probe_perturbed.py --seeds 9,4,7 --radii 0.05,0.15 --k 8
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None):
    import hinf_opt as ho
    from bench_bfgs import _power_problem
    from hinf_opt.compile.exact import oracle
    from hinf_opt.solvers import bfgs as B
    from hinf_opt.solvers.multistart import start_points

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--machines", type=int, default=4)
    ap.add_argument("--seeds", default="9,4,7")
    ap.add_argument("--zeta", type=float, default=0.20)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--radii", default="0.05,0.15")
    ap.add_argument("--k", type=int, default=8)
    args = ap.parse_args(argv)

    def endings(r):
        return [h["objective"] if h["feasible"] else float("inf") for h in r.history]

    for seed in [int(s) for s in args.seeds.split(",")]:
        p = _power_problem(args.machines, seed, args.zeta)
        pe = p.exact()
        ms = ho.BFGS(starts=0, include_x0=False, seed=seed, processes=1, perturbed=0)
        U = start_points(p, args.starts, seed, ms.sampler, True)
        t = time.perf_counter()
        r = ms.solve_from(p, U)
        out = {"machines": args.machines, "seed": seed, "zeta": args.zeta,
               "starts": args.starts, "first": endings(r),
               "first_seconds": round(time.perf_counter() - t)}
        cc = B._coordinates(pe, oracle(pe), "log")
        xb = cc.to_x(p.to_unit(np.asarray(r.theta, float)))
        rng = np.random.default_rng([seed, 11])
        for rad in [float(x) for x in args.radii.split(",")]:
            X = np.clip(xb + rad * rng.normal(size=(args.k, xb.size)), 0, 1)
            t = time.perf_counter()
            rr = ms.solve_from(p, cc.to_u(X))
            out[f"r{rad:g}"] = endings(rr)
            out[f"r{rad:g}_seconds"] = round(time.perf_counter() - t)
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
