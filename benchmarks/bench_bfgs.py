#!/usr/bin/env python3
"""The nonsmooth solver (`ho.BFGS`, exact norm) against IPOPT (sampled grid), side by side.

    python benchmarks/bench_bfgs.py thesis [--cases smib,wscc_3m9b] [--seed 1] [--starts 24]
                                           [--repeat 3]
    python benchmarks/bench_bfgs.py sof [--sizes 4,8,12,20,30,60] [--seeds 10] [--starts 8]
    python benchmarks/bench_bfgs.py power [--machines 4] [--seeds 3] [--first-seed 0] [--floors 0.15,0.20]

``thesis``: the same start points (x0 + ``--starts`` Sobol points of seed ``--seed``) one after
another in one process per side, in fresh subprocesses, alternating: IPOPT at db0de74 (the old
baseline of the speed work; a git worktree at $HINF_OPT_BASELINE, default /work/wt-db0de74),
IPOPT of this checkout, BFGS of this checkout.  Per start: CPU seconds (``time.process_time``,
setup excluded; each side run ``--repeat`` times round robin, a start's CPU the least of its
repeats, since timing noise only adds time), the ending's exact H-infinity norm (every side's
design evaluated by this checkout's `Problem.exact()`), feasibility.  Reported: median CPU per start and its ratio to
the baseline, starts within 1 % of the best known value, the best exact norm.

``sof``: `families.random_sof(seed, n, 2, 2)` problems (open-loop unstable by construction,
Stable(1e-3)), 3 methods on each: ``bfgs`` (exact norm), ``ipopt`` (sampled, ``refine=3``) with
the same starts, and ``cmaes`` (2000 evaluations); every ending measured by its exact norm.
Reported per size: the share of instances where each method is within 1 % of the best value any
method found, and the median wall seconds (one process) of each method's whole run.

``power``: `families.power_system_problem` (PSS on every machine, band damping) at each floor,
``bfgs`` and ``ipopt`` (same starts) and ``pbil+bfgs`` / ``pbil+ipopt`` (PBIL.hybrid, 30 x 60,
the polish from PBIL's 3 candidates and from x0 + ``--starts`` points, as the hybrid's default
does with the local solver's default count; records before 2026-12-25 without
``polish_starts`` in their ``pbil_options`` polished the candidates only).  IPOPT and PBIL +
IPOPT refine their grids (``--ipopt-options`` default ``{"refine": 3}``, as the ``sof``
comparison; records without ``ipopt_options`` ran unrefined).

Results are appended as JSON lines to ``--out`` (default benchmarks/results/bfgs_<part>.jsonl)
and summarised on stdout; ``--summary-only`` re-prints a summary from that file.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import time

import numpy as np

os.environ.setdefault("HINF_OPT_BASELINE", "/work/wt-db0de74")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _baseline import HERE, load, run  # noqa: E402

BEST = {"smib": 0.8892, "wscc_3m9b": 1.0525}
VARIANT = {"smib": "thesis", "wscc_3m9b": "constrained"}

THESIS_CODE = r'''
import json, time, numpy as np, hinf_opt as ho
p = ho.cases.load("{case}").problem("{variant}")
U0 = np.array({U0})
out = []
if "{side}" == "bfgs":
    from hinf_opt.compile.exact import oracle
    s = ho.BFGS(starts=0, include_x0=False, processes=1)
    pe = s.prepare(p)
    t = time.process_time(); oracle(pe); setup = time.process_time() - t
    for i, u0 in enumerate(U0):
        t = time.process_time(); o = s.run_start(pe, u0, i)
        out.append([time.process_time() - t, o["theta"], o["status"], o["evaluations"]])
else:
    from hinf_opt.solvers.ipopt import _Solver, IpoptMultistart
    ms = IpoptMultistart(starts=0, processes=1)
    t = time.process_time(); s = _Solver(p, ms); setup = time.process_time() - t
    for i, u0 in enumerate(U0):
        t = time.process_time(); o = s.run(u0, i)
        out.append([time.process_time() - t, list(map(float, o["theta"])), o["status"],
                    int(o.get("evaluations", 0))])
print(json.dumps({{"setup": setup, "starts": out}}))
'''


def _write(out, rec):
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "a") as fh:
        fh.write(json.dumps(rec) + "\n")


def thesis(args):
    import hinf_opt as ho
    from hinf_opt.solvers.multistart import start_points

    print(load())
    for case in args.cases.split(","):
        p = ho.cases.load(case).problem(VARIANT[case])
        pe = p.exact()
        U0 = start_points(p, args.starts, args.seed, "sobol", True)
        runs = {side: [] for side in ("base", "bfgs", "ipopt")}
        for _ in range(args.repeat):  # round robin: every side sees the same machine load
            for side in runs:
                which = "base" if side == "base" else "new"
                runs[side].append(run(which, THESIS_CODE.format(
                    case=case, variant=VARIANT[case], side=side,
                    U0=json.dumps(U0.tolist()))))
        res = {}
        for side, rs in runs.items():
            # Each start's CPU: the least over the repeats (timing noise only ever adds time);
            # the endings must be the same in every repeat (the runs are deterministic).
            for r in rs[1:]:
                assert [s[1] for s in r["starts"]] == [s[1] for s in rs[0]["starts"]], side
            ends = []
            for i, (cpu, theta, status, evals) in enumerate(rs[0]["starts"]):
                ev = pe.evaluate(np.asarray(theta, float))
                ends.append({"cpu": min(r["starts"][i][0] for r in rs),
                             "cpu_repeats": [r["starts"][i][0] for r in rs],
                             "exact": float(ev.objective) if ev.feasible else
                             float("inf"), "feasible": bool(ev.feasible),
                             "min_damping": float(ev.min_damping), "status": status,
                             "evaluations": evals})
            setup = min(r["setup"] for r in rs)
            res[side] = {"setup": setup, "ends": ends}
            _write(args.out, {"part": "thesis", "case": case, "side": side, "seed": args.seed,
                              "starts": len(U0), "repeat": args.repeat, "setup": setup,
                              "ends": ends, "load": os.getloadavg()[0],
                              "date": time.strftime("%Y-%m-%d")})
        _thesis_summary(case, res)
    print(load())


def _thesis_summary(case, res):
    best = BEST[case]
    base_cpu = np.median([e["cpu"] for e in res["base"]["ends"]])
    print(f"{case} (best known {best}):")
    for side, r in res.items():
        cpu = np.median([e["cpu"] for e in r["ends"]])
        ex = np.array([e["exact"] for e in r["ends"]])
        within = int(np.sum(ex <= best * 1.01))
        print(f"  {side:6s} median CPU/start {cpu:.3f} s ({cpu / base_cpu:.2f}x db0de74), "
              f"within 1 % {within}/{ex.size}, best exact {np.min(ex):.5f}, "
              f"feasible {sum(e['feasible'] for e in r['ends'])}/{ex.size}")


def _sof_problem(seed, n):
    """The benchmark suite's own SOF problem (random_sof, Stable(1e-3), its grid)."""
    from hinf_opt.bench.problems import build

    return build(f"sof/n{n}m2p2/s{seed}")


def _ending(pe, res, t):
    ev = pe.evaluate(np.asarray(res.theta, float))
    return {"exact": float(ev.objective) if ev.feasible else float("inf"),
            "feasible": bool(ev.feasible), "seconds": t, "evaluations": int(res.evaluations)}


def _first_round(pe, solver, res):
    """An IPOPT run with perturbed rounds: its first round's ending (the best of the given
    starts, as the Result picks it: the run without the rounds, bit for bit), exact norm and
    theta; None for other runs."""
    from hinf_opt.solvers.ipopt import IpoptMultistart
    from hinf_opt.solvers.multistart import best_outcome

    if not isinstance(solver, IpoptMultistart) or not solver.perturbed:
        return None
    n0 = solver.starts + bool(solver.include_x0)
    given = [h for h in res.history if h["start"] < n0 and "theta" in h]
    if not given:
        return None
    best = best_outcome(given)
    ev = pe.evaluate(np.asarray(best["theta"], float))
    return {"exact": float(ev.objective) if ev.feasible else float("inf"),
            "feasible": bool(ev.feasible), "theta": [float(x) for x in best["theta"]],
            "starts": len(given)}


def sof(args):
    import hinf_opt as ho

    print(load())
    done = _done(args.out, "sof")
    for seed in range(args.seeds):  # every size for a seed, then the next seed
        for n in [int(x) for x in args.sizes.split(",")]:
            if (n, seed) in done:
                continue
            p = _sof_problem(seed, n)
            pe = p.exact()
            rec = {"part": "sof", "n": n, "seed": seed, "load": os.getloadavg()[0]}
            for name, solver in (("bfgs", ho.BFGS(starts=args.starts, seed=seed, processes=1)),
                                 ("ipopt", ho.IpoptMultistart(starts=args.starts, seed=seed,
                                                              processes=1, refine=3)),
                                 ("cmaes", ho.CMAES(evaluations=2000, seed=seed))):
                t = time.perf_counter()
                try:
                    res = solver.solve(p)
                    rec[name] = _ending(pe, res, time.perf_counter() - t)
                except Exception as exc:  # a crash is a result too
                    rec[name] = {"exact": float("inf"), "feasible": False,
                                 "seconds": time.perf_counter() - t, "error": str(exc)[:200]}
            _write(args.out, rec)
            print(f"n={n:2d} seed={seed}: " + ", ".join(
                f"{k} {rec[k]['exact']:.5g} ({rec[k]['seconds']:.1f} s)"
                for k in ("bfgs", "ipopt", "cmaes")), flush=True)
    _sof_summary(args.out)


def _done(out, part):
    if not os.path.exists(out):
        return set()
    recs = [json.loads(x) for x in open(out) if x.strip()]
    return {(r["n"], r["seed"]) for r in recs if r.get("part") == part}


def _sof_summary(out):
    recs = [json.loads(x) for x in open(out) if x.strip()]
    recs = [r for r in recs if r.get("part") == "sof"]
    methods = ("bfgs", "ipopt", "cmaes")
    print(f"{'states':>6s} {'n':>3s} " + " ".join(f"{m + ' ok':>9s} {m + ' s':>9s}"
                                                  for m in methods) + "  bfgs/ipopt time")
    allok = {m: [] for m in methods}
    ratios = []
    for n in sorted({r["n"] for r in recs}):
        rs = [r for r in recs if r["n"] == n]
        line = f"{n:6d} {len(rs):3d} "
        for m in methods:
            ok = [r[m]["exact"] <= 1.01 * min(r[k]["exact"] for k in methods) for r in rs]
            allok[m] += ok
            line += f"{np.mean(ok) * 100:8.0f}% {np.median([r[m]['seconds'] for r in rs]):9.2f} "
        rt = [r["bfgs"]["seconds"] / r["ipopt"]["seconds"] for r in rs]
        ratios += rt
        line += f" {np.median(rt):.2f}x"
        print(line)
    print("all    " + f"{len(allok['bfgs']):3d} " + " ".join(
        f"{np.mean(allok[m]) * 100:8.0f}% {'':9s}" for m in methods) +
        f"  {np.median(ratios):.2f}x")


def power(args):
    import hinf_opt as ho

    print(load())
    pbil_options = json.loads(args.pbil_options)
    ipopt_options = json.loads(args.ipopt_options)
    bfgs_options = json.loads(args.bfgs_options)
    for machines in [int(x) for x in args.machines.split(",")]:
        for seed in range(args.first_seed, args.first_seed + args.seeds):
            for zeta in [float(z) for z in args.floors.split(",")]:
                p = _power_problem(machines, seed, zeta)
                pe = p.exact()
                rec = {"part": args.record_part, "machines": machines, "seed": seed,
                       "zeta": zeta, "starts": args.starts, "load": os.getloadavg()[0],
                       "date": time.strftime("%Y-%m-%d")}
                if bfgs_options:
                    rec["bfgs_options"] = bfgs_options
                if ipopt_options:
                    rec["ipopt_options"] = ipopt_options
                rec["pbil_options"] = {"polish_starts": args.starts, **pbil_options}
                for name, solver in (
                        ("bfgs", ho.BFGS(starts=args.starts, seed=seed, processes=1,
                                         **bfgs_options)),
                        ("ipopt", ho.IpoptMultistart(starts=args.starts, seed=seed,
                                                     processes=1, **ipopt_options)),
                        # the hybrids' default rule at this run's start count: the polish
                        # also starts from x0 and the --starts points of the local solver
                        ("pbil+bfgs", ho.PBIL.hybrid(**{
                            "population": 30, "generations": 60, "seed": seed,
                            "polish_solver": "bfgs", "progress": False,
                            "polish_starts": args.starts, **pbil_options,
                            "polish_options": {"processes": 1,
                                               **pbil_options.get("polish_options", {})}})),
                        # --ipopt-options reach its polish too (refine: the hybrid's own)
                        ("pbil+ipopt", ho.PBIL.hybrid(
                            population=30, generations=60, seed=seed, progress=False,
                            polish_starts=args.starts,
                            refine=ipopt_options.get("refine", 0),
                            polish_options={"processes": 1, **{
                                k: v for k, v in ipopt_options.items() if k != "refine"}}))):
                    if name not in args.methods.split(","):
                        continue
                    t = time.perf_counter()
                    try:
                        res = solver.solve(p)
                        rec[name] = _ending(pe, res, time.perf_counter() - t)
                        rec[name]["theta"] = [float(x) for x in res.theta]
                        first = _first_round(pe, solver, res)
                        if first is not None:
                            rec[name]["first_round"] = first
                    except Exception as exc:
                        rec[name] = {"exact": float("inf"), "feasible": False,
                                     "seconds": time.perf_counter() - t,
                                     "error": str(exc)[:200]}
                _write(args.out, rec)
                print(f"{machines}m seed={seed} zeta={zeta}: " + ", ".join(
                    f"{k} {rec[k]['exact']:.5g} ({rec[k]['seconds']:.0f} s)"
                    for k in METHODS_POWER if k in rec), flush=True)


def _power_problem(machines, seed, zeta):
    import hinf_opt as ho
    from hinf_opt.cases.families import power_system_problem

    d = power_system_problem(seed, machines, operating_points=("light", "heavy"),
                             grid_points=200, zeta_min=zeta)
    ch, dm = d["channel"], d["damping"]
    return ho.Problem(d["plants"], d["loops"],
                      objective=ho.Hinf(ch["inputs"], ch["outputs"], grid=d["grid"]),
                      constraints=[ho.Damping(dm["zeta_min"], band=dm["band"],
                                              exclude_fixed=True),
                                   ho.Stable(1e-4, exclude_fixed=True)],
                      name=f"power {machines}m s{seed} z{zeta}")


# how the power table names a record's methods by its part ("power", "power_bfgs": as run)
# ("power_hybrid_default": the runs of 2026-12-25, every method as this version ships it;
# "power", "power_bfgs": earlier versions' runs, the hybrids polishing their candidates only)
PART_TAGS = {"power_hybrid_default": "", "power": "+earlier", "power_bfgs": "+earlier",
             "power_default_starts": "+20starts", "power_candidates_only": "+candidates",
             "power_bfgs_cont": "+cont.75", "power_bfgs_cont05": "+cont.5",
             "power_portfolio": "+starts", "power_portfolio_cont": "+starts+cont.75",
             "power_perturbed": "+perturbed", "power_default_perturbed": "+20starts+perturbed",
             "power8_perturbed": "+perturbed",
             "power_trial_bounds": "+20starts+perturbed+bounds",
             "power_rounds2": "+20starts+perturbed+bounds+2rounds",
             "power_adaptive": "+20starts+rounds", "power8_shipped": "+rounds",
             "power_noise": "+20starts+rounds+noise", "power8_noise": "+rounds+noise",
             "power_band": "+20starts+rounds+noise+band", "power8_band": "+rounds+noise+band",
             "power_ipopt_perturbed": "+20starts+perturbed", "power_ipopt_refine": "+refine",
             "power_ipopt_refine_band": "+refine+band",
             "power_ipopt_resolve": "+refine+resolve",
             "power_ipopt_refine_band2": "+refine+band+resolves"}


def _power_records(machines, files):
    """{(seed, floor, method + tag): (theta, seconds)} of the power records in ``files``; of
    the same key the record read last counts."""
    last = {}
    for f in files:
        for line in open(f):
            if not line.strip():
                continue
            r = json.loads(line)
            if r["machines"] != machines:
                continue
            tag = PART_TAGS.get(r["part"], "+" + r["part"])
            for m in METHODS_POWER:
                if m in r and r[m].get("theta") is not None:
                    last[(r["seed"], round(r["zeta"], 3), m + tag)] = (
                        np.array(r[m]["theta"]), r[m]["seconds"])
    return last


@functools.lru_cache(maxsize=None)
def _exact_power(machines, seed, zeta):
    """The exact power problem, built once per (machines, seed, floor) for the tables."""
    return _power_problem(machines, seed, zeta).exact()


def power_references(machines, files, floors=(0.15, 0.20), records=None):
    """Per seed, (value, method) of the best design any method found at the lower floor that
    meets the higher one, by this checkout's exact problem at the higher floor."""
    lo, hi = (round(z, 3) for z in floors)
    last = _power_records(machines, files) if records is None else records
    out = {}
    for seed in sorted({s for s, _, _ in last}):
        ph = _exact_power(machines, seed, hi)
        ref, who = math.inf, None
        for (s, z, m), (th, _) in last.items():
            if s == seed and z == lo:
                e = ph.evaluate(th)
                if e.feasible and e.objective < ref:
                    ref, who = float(e.objective), m
        out[seed] = (ref, who)
    return out


def power_table(machines, files, floors=(0.15, 0.20)):
    """The table of the power runs at the higher floor: per seed, the best design any method
    found at the lower floor that meets the higher one (every design re-evaluated by this
    checkout's exact problem), and each method's ending at the higher floor against it (within
    1 % counted).  A method is named by its record's part (`PART_TAGS`); of the same (seed,
    floor, method) the record read last counts."""
    lo, hi = (round(z, 3) for z in floors)
    last = _power_records(machines, files)
    seeds = sorted({s for s, _, _ in last})
    methods = sorted({m for _, z, m in last if z == hi})
    wins = {m: [] for m in methods}
    rows = []
    refs = power_references(machines, files, floors, last)
    for seed in seeds:
        ph = _exact_power(machines, seed, hi)
        ref, who = refs[seed]
        line = [f"{seed}", f"{ref:.6g} ({who})"]
        for m in methods:
            if (seed, hi, m) not in last:
                line.append("-")
                continue
            th, sec = last[(seed, hi, m)]
            e = ph.evaluate(th)
            v = float(e.objective) if e.feasible else math.inf
            if math.isfinite(ref):
                wins[m].append(v <= ref * 1.01)
            rel = (v / ref - 1) * 100 if math.isfinite(ref) else float("nan")
            line.append(f"{v:.6g} ({rel:+.1f} %, {sec:.0f} s)")
        rows.append(line)
    print(f"| seed | best {lo} design meeting {hi} | " + " | ".join(methods) + " |")
    print("|---" * (2 + len(methods)) + "|")
    for line in rows:
        print("| " + " | ".join(line) + " |")
    print("within 1 %: " + ", ".join(f"{m} {sum(v)}/{len(v)}" for m, v in wins.items()))
    return wins


METHODS_POWER = ("bfgs", "ipopt", "pbil+bfgs", "pbil+ipopt")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("part", choices=("thesis", "sof", "power"))
    ap.add_argument("--cases", default="smib,wscc_3m9b")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3,
                    help="thesis: runs of each side, round robin; a start's CPU is its least")
    ap.add_argument("--starts", type=int, default=None)
    ap.add_argument("--sizes", default="4,8,12,20,30,60")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0, help="power: the first seed")
    ap.add_argument("--methods", default=",".join(METHODS_POWER),
                    help="power: which of " + ",".join(METHODS_POWER))
    ap.add_argument("--bfgs-options", default="{}",
                    help='power: BFGS options as JSON, e.g. \'{"continuation": 0.75}\'')
    ap.add_argument("--ipopt-options", default='{"refine": 3}',
                    help='power: IPOPT options as JSON for ipopt and pbil+ipopt\'s polish (refine: '
                         'the hybrid\'s; default {"refine": 3}; give {} for none), e.g. '
                         '\'{"refine": 3, "perturbed": 8}\'')
    ap.add_argument("--pbil-options", default="{}",
                    help="power: JSON of further PBIL.hybrid options for pbil+bfgs "
                         '(e.g. \'{"polish_starts": 0}\': the candidates only)')
    ap.add_argument("--record-part", default="power",
                    help='power: the records\' "part" (power; power_bfgs: BFGS runs that '
                         'replace those of "power"; power_bfgs_cont: BFGS with continuation)')
    ap.add_argument("--machines", default="4")
    ap.add_argument("--floors", default="0.15,0.20")
    ap.add_argument("--out", default=None)
    ap.add_argument("--summary-only", action="store_true")
    args = ap.parse_args(argv)
    args.out = args.out or str(HERE / "benchmarks" / "results" / f"bfgs_{args.part}.jsonl")
    if args.starts is None:
        args.starts = {"thesis": 24, "sof": 8, "power": 8}[args.part]
    if args.summary_only:
        if args.part == "sof":
            _sof_summary(args.out)
        if args.part == "power":
            for machines in [int(x) for x in args.machines.split(",")]:
                power_table(machines, [args.out],
                            tuple(float(z) for z in args.floors.split(",")))
        return
    {"thesis": thesis, "sof": sof, "power": power}[args.part](args)


if __name__ == "__main__":
    main()
