#!/usr/bin/env python3
"""BFGS of this checkout on the 60 SOF instances of benchmarks/results/bfgs_sof.jsonl, against
the IPOPT (refine=3) and CMA-ES endings stored there: the share within 1 % of the best of the
three (this BFGS, the stored IPOPT and CMA-ES), the same share of the stored BFGS, and the median
ratio of this BFGS's wall time to the stored IPOPT runs' (those ran at another time and load:
indicative only).

    python benchmarks/bench_sof_recheck.py OUT.jsonl
"""
import sys, json, time, numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
import hinf_opt as ho
from bench_bfgs import _sof_problem, _ending
recs = [json.loads(l) for l in open(str(__import__("pathlib").Path(__file__).resolve().parent / "results" / "bfgs_sof.jsonl")) if l.strip()]
recs = [r for r in recs if r.get("part") == "sof"]
out = open(sys.argv[1] if len(sys.argv) > 1 else "sof_recheck.jsonl", "w")
ok_new = ok_old = 0; rat = []
for r in recs:
    p = _sof_problem(r["seed"], r["n"]); pe = p.exact()
    t = time.perf_counter(); res = ho.BFGS(starts=8, seed=r["seed"], processes=1).solve(p)
    e = _ending(pe, res, time.perf_counter() - t)
    best = min(e["exact"], r["ipopt"]["exact"], r["cmaes"]["exact"])
    best_old = min(r["bfgs"]["exact"], r["ipopt"]["exact"], r["cmaes"]["exact"])
    ok_new += e["exact"] <= 1.01 * best; ok_old += r["bfgs"]["exact"] <= 1.01 * best_old
    rat.append(e["seconds"] / r["ipopt"]["seconds"])
    out.write(json.dumps({"n": r["n"], "seed": r["seed"], "bfgs_new": e, "bfgs_old": r["bfgs"]["exact"], "ipopt": r["ipopt"]["exact"], "cmaes": r["cmaes"]["exact"]}) + "\n"); out.flush()
    print(r["n"], r["seed"], f"new {e['exact']:.6g} old {r['bfgs']['exact']:.6g} ipopt {r['ipopt']['exact']:.6g} cmaes {r['cmaes']['exact']:.6g} {e['seconds']:.1f}s", flush=True)
print(f"within 1 %: new {ok_new}/{len(recs)}, old {ok_old}/{len(recs)}; median time ratio to the stored IPOPT runs {np.median(rat):.2f}")
