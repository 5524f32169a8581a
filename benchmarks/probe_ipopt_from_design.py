"""Probe: IPOPT (sampled grid) started from another method's design on a power bench problem.

Takes the design of ``--method`` (default bfgs) for one seed from a `bench_bfgs.py power`
record file, checks it on the bench's problem (exact and sampled objective, feasibility), runs
one IPOPT start from it (``--ipopt-options`` JSON, e.g. ``{"bound_push": 1e-9, "bound_frac":
1e-9}``), and prints where IPOPT ends: its sampled objective, its exact norm and, per
(term, model), the exact peak and the verdict (`term_norms`; ``between_grid_points`` = a peak
the grid misses).  With ``--refined`` the start runs on the grid refined by that ending's peaks
as well, as one refinement round would re-solve it.

    python benchmarks/probe_ipopt_from_design.py benchmarks/results/bfgs_power_noise.jsonl
        --seed 9 [--machines 4] [--zeta 0.2] [--method bfgs] [--refined]

Measured 2026-12-25 (benchmarks/RESULTS.md, "IPOPT's band rows ..."): from BFGS's seed-9
design (0.012880) IPOPT ends at sampled 0.012832, exact 0.014122, a heavy-model resonance at
82.65 rad/s between two grid points.
"""
import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _design(path, seed, machines, zeta, method):
    theta = None
    for line in open(path):
        r = json.loads(line)
        if (r.get("seed") == seed and r.get("machines", 4) == machines
                and r.get("zeta") == zeta and "theta" in r.get(method, {})):
            theta = np.asarray(r[method]["theta"], float)  # the last such record
    if theta is None:
        raise SystemExit(f"no {method} design for seed {seed}, {machines} machines, "
                         f"zeta {zeta} in {path}")
    return theta


def _ends(p, pe, theta, label):
    from hinf_opt.verify.reporting import term_norms

    e, x = p.evaluate(theta), pe.evaluate(theta)
    print(f"{label}: sampled {e.objective:.6g}, exact {x.objective:.6g}, feasible {e.feasible}")
    for t in term_norms(p, theta):
        print(f"    {t['model']}: exact {t['exact']:.6g} at {t['peak_frequency']:.4g} rad/s, "
              f"sampled {t['sampled']:.6g}: {t['status']}")


def main(argv=None):
    import hinf_opt as ho
    from bench_bfgs import _power_problem
    from hinf_opt.solvers.refine import refined_problem
    from hinf_opt.verify.reporting import term_norms

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("records")
    ap.add_argument("--seed", type=int, required=True)
    ap.add_argument("--machines", type=int, default=4)
    ap.add_argument("--zeta", type=float, default=0.2)
    ap.add_argument("--method", default="bfgs")
    ap.add_argument("--ipopt-options", default="{}")
    ap.add_argument("--refined", action="store_true")
    args = ap.parse_args(argv)
    theta = _design(args.records, args.seed, args.machines, args.zeta, args.method)
    p = _power_problem(args.machines, args.seed, args.zeta)
    pe = p.exact()
    _ends(p, pe, theta, f"{args.method}'s design")
    solver = ho.IpoptMultistart(starts=0, include_x0=False, processes=1,
                                ipopt_options=json.loads(args.ipopt_options))
    t = time.perf_counter()
    r = solver.solve_from(p, p.to_unit(theta)[None, :])
    h = r.history[0]
    print(f"IPOPT from it: {h['status']}, {h['iterations']} iterations, "
          f"{time.perf_counter() - t:.0f} s")
    _ends(p, pe, np.asarray(r.theta), "  its ending")
    if args.refined:
        pr = refined_problem(p, [term_norms(p, np.asarray(r.theta))])
        if pr is None:
            print("the ending's peaks are on the grid already")
            return 0
        r2 = solver.solve_from(pr, pr.to_unit(np.asarray(r.theta))[None, :])
        h = r2.history[0]
        print(f"IPOPT again on the refined grid: {h['status']}, {h['iterations']} iterations")
        _ends(pr, pe, np.asarray(r2.theta), "  its ending")
    return 0


if __name__ == "__main__":
    sys.exit(main())
