"""Probe: does BFGS do better in PBIL's log-scaled copy of a power-system problem than in its own
log coordinates?

From the same x0 + k Sobol starts (those of ``BFGS(starts=k, seed=seed)``), one BFGS multistart
on the problem as it is (BFGS's ``coordinates="log"``: nonnegative parameters spread over
their decades, 0 reachable) and one on the copy PBIL's hybrid polishes its candidates in
(linear parameters bounded below by 1e-3 and log-scaled); both endings measured by the exact
problem. ``--variants`` adds BFGS in its own log coordinates with other ranges: "bounds" (a
parameter with lower > 0 on the pure log scale of its bounds, decades = log10(upper / lower); one
with lower = 0 over 3 decades as "own"), "bounds:D" (those with lower = 0 over D decades), "pbil_log_positive" (the copy with only the
parameters whose lower bound is > 0 log-scaled, the others in BFGS's own log coordinates: the
same coordinates as "bounds" computed another way, so any difference between the two is
rounding carried along the runs), "floored_bounds" (the copy's bounds, gains from 1e-3, in
BFGS's own map with the "bounds" ranges: PBIL's copy up to rounding). One
JSON line per seed:

    python benchmarks/probe_log_coordinates.py --machines 4 --seeds 0,1,2 --zeta 0.20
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
    from hinf_opt.solvers.multistart import start_points
    from hinf_opt.solvers.pbil import _log_scaled_copy, _log_search_spec

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--machines", type=int, default=4)
    ap.add_argument("--seeds", default="0,1,2,3,4,5,6,7,8,9")
    ap.add_argument("--zeta", type=float, default=0.20)
    ap.add_argument("--starts", type=int, default=8)
    ap.add_argument("--floor", type=float, default=1e-3, help="PBIL's log_search floor")
    ap.add_argument("--variants", default="own,pbil_log")
    ap.add_argument("--start-offset", type=int, default=0,
                    help="draw the starts with seed (problem seed + this)")
    ap.add_argument("--per-start", action="store_true",
                    help="also record each start's ending (exact norm, inf if infeasible)")
    args = ap.parse_args(argv)
    from hinf_opt.solvers import bfgs as _bfgs

    shipped = _bfgs._log_decades

    def decades_rule(name):
        if name == "own":
            return shipped
        zero = float(name.split(":")[1]) if ":" in name else _bfgs.LOG_DECADES

        def rule(lo, hi):
            return np.where(lo > 0, np.log10(hi / np.where(lo > 0, lo, 1.0)), zero)
        return rule

    for seed in [int(s) for s in args.seeds.split(",")]:
        p = _power_problem(args.machines, seed, args.zeta)
        pe = p.exact()
        ms = ho.BFGS(starts=0, include_x0=False, seed=seed, processes=1, perturbed=0)
        U = start_points(p, args.starts, seed + args.start_offset, ms.sampler, True)
        idx, floor = _log_search_spec(p, args.floor)
        pp = _log_scaled_copy(p, idx, floor)
        out = {"machines": args.machines, "seed": seed, "zeta": args.zeta,
               "starts": args.starts, "start_offset": args.start_offset}
        pf = _log_scaled_copy(p, idx, floor, log_scale=False)  # the copy's bounds only
        pos = np.asarray(p.lower)[idx] > 0
        pt = _log_scaled_copy(p, idx[pos], floor[pos])  # only those with lower > 0
        for name in args.variants.split(","):
            prob = {"pbil_log": pp, "pbil_log_positive": pt, "floored_bounds": pf}.get(name, p)
            UU = U if prob is p else prob.to_unit(p.from_unit(U))
            _bfgs._log_decades = (decades_rule(name) if prob is p or prob is pf else shipped)
            t = time.perf_counter()
            r = ms.solve_from(prob, UU)
            ev = pe.evaluate(np.asarray(r.theta, float))
            out[name] = {"exact": float(ev.objective) if ev.feasible else float("inf"),
                         "seconds": round(time.perf_counter() - t, 1),
                         "evaluations": int(r.evaluations)}
            if args.per_start:
                out[name]["per_start"] = [
                    pe.evaluate(np.asarray(h["theta"], float)).objective
                    if h.get("feasible") else float("inf") for h in r.history]
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
