"""Probe: what `BFGS(trial_bounds=True)` saves (line-search trials rejected by a lower bound of
the norm instead of the exact norm and the gradients), side by side in one process.

For each problem the same start points (x0 + ``--starts`` Sobol points of seed ``--seed``) are
run by BFGS with ``trial_bounds`` False and True alternately, each start ``--repeat`` times
(its CPU the least of them; the runs are deterministic), one round (``perturbed=0``), after
one uncounted warm-up start.  Per side:
median CPU seconds per start, evaluations, the oracle calls the bound answered, CPU per
evaluation, starts within 1 % of the best ending of both sides, the best ending.  The two
sides' paths differ only by rounding (a rejected trial does not move the next norm's starting
frequency), so their endings are two draws of the same method's distribution.

``--toggle noise`` compares instead the line search's noise floor (both sides with the trial
bounds): ``nonsmooth.Options.noise`` 0 (bisection to 2^-40 or a 1e-14 bracket) against the 2
NORM_TOL BFGS gives it (the bracket ends once its predicted change is below the norm's error).
``--toggle band`` compares the damping rows of a band: discrete (g for the in-band modes
only, which jumps when a mode crosses the band's edge) against the continuous form the oracle
can use (``Oracle.band_rows(True)``: min(g, depth in the band) for every mode).

    python benchmarks/probe_trial_bounds.py [--problems smib,wscc_3m9b,sof8,sof20,power4]
        [--starts 24] [--toggle bounds|noise|band]

One JSON line per problem in ``--out`` (default benchmarks/results/probe_trial_bounds.jsonl).
"""
import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _problem(name):
    import hinf_opt as ho
    from bench_bfgs import VARIANT, _power_problem, _sof_problem

    if name.startswith("sof"):  # sof<n>: random_sof(seed 0, n, 2, 2) of the benchmark suite
        return _sof_problem(0, int(name[3:]))
    if name.startswith("power"):  # power<m>: the m-machine PSS problem of seed 0, zeta 0.20
        return _power_problem(int(name[5:]), 0, 0.20)
    return ho.cases.load(name).problem(VARIANT[name])


def main(argv=None):
    import hinf_opt as ho
    from hinf_opt.compile.exact import NORM_TOL, oracle
    from hinf_opt.solvers import bfgs as bfgs_module
    from hinf_opt.solvers.multistart import start_points

    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--problems", default="smib,wscc_3m9b,sof8,sof20")
    ap.add_argument("--starts", type=int, default=24)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--toggle", choices=("bounds", "noise", "band"), default="bounds")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" /
                                         "probe_trial_bounds.jsonl"))
    args = ap.parse_args(argv)
    for name in args.problems.split(","):
        p = _problem(name)
        noise = args.toggle == "noise"
        band = args.toggle == "band"
        sides = {k: ho.BFGS(starts=0, include_x0=False, processes=1, perturbed=0,
                            trial_bounds=k or noise or band) for k in (False, True)}
        pe = sides[True].prepare(p)
        orc = oracle(pe)
        plain = orc.evaluate
        bounded = [0]

        def counted(u, objective=True, cutoff=None):
            q = plain(u, objective=objective, cutoff=cutoff)
            bounded[0] += q.bounded
            return q

        orc.evaluate = counted
        U0 = start_points(p, args.starts, args.seed, "sobol", True)
        # a warm-up start, not counted: the first start of a process is slower (first calls,
        # caches), which would count against whichever side runs first
        sides[True].run_start(pe, U0[-1], len(U0) - 1)
        rec = {k: {"cpu": [], "ends": [], "evaluations": 0, "bounded": 0} for k in sides}
        for i, u0 in enumerate(U0):
            for k, s in sides.items():
                ts = []
                if noise:  # BFGS's line-search noise floor is 2 NORM_TOL (0: none)
                    bfgs_module.NORM_TOL = NORM_TOL if k else 0.0
                if band:
                    orc.band_rows(k)
                for _ in range(args.repeat):
                    bounded[0] = 0
                    t = time.process_time()
                    o = s.run_start(pe, u0, i)
                    ts.append(time.process_time() - t)
                r = rec[k]
                r["cpu"].append(min(ts))
                r["ends"].append(o["objective"] if o["feasible"] else float("inf"))
                r["evaluations"] += o["evaluations"]
                r["bounded"] += bounded[0]
        del orc.evaluate
        bfgs_module.NORM_TOL = NORM_TOL
        orc.band_rows(False)
        best = min(min(r["ends"]) for r in rec.values())
        on = args.toggle
        out = {"problem": name, "toggle": args.toggle, "starts": len(U0), "seed": args.seed,
               "repeat": args.repeat,
               "load": os.getloadavg()[0], "date": time.strftime("%Y-%m-%d")}
        print(f"{name} (best of both {best:.6g}):")
        for k, r in rec.items():
            side = on if k else "plain"
            cpu = float(np.sum(r["cpu"]))
            out[side] = {**r, "median_cpu": float(np.median(r["cpu"])),
                         "cpu_per_evaluation": cpu / r["evaluations"],
                         "within_1pct": int(sum(e <= 1.01 * best for e in r["ends"]))}
            print(f"  {side:6s} median CPU/start {out[side]['median_cpu']:.4f} s, "
                  f"{r['evaluations']} evaluations ({r['bounded']} by the bound), "
                  f"{1e3 * out[side]['cpu_per_evaluation']:.3f} ms CPU per evaluation, "
                  f"within 1 % {out[side]['within_1pct']}/{len(U0)}, best {min(r['ends']):.6g}")
        ratio = out[on]["cpu_per_evaluation"] / out["plain"]["cpu_per_evaluation"]
        out["ratio_cpu_per_evaluation"] = ratio
        out["ratio_median_cpu"] = out[on]["median_cpu"] / out["plain"]["median_cpu"]
        out["ratio_cpu"] = float(np.sum(out[on]["cpu"]) / np.sum(out["plain"]["cpu"]))
        print(f"  {on} / plain: CPU per evaluation {ratio:.2f}x, median CPU per start "
              f"{out['ratio_median_cpu']:.2f}x, CPU in sum {out['ratio_cpu']:.2f}x", flush=True)
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "a") as fh:
            fh.write(json.dumps(out) + "\n")


if __name__ == "__main__":
    main()
