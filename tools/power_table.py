"""The 0.20-floor table of the power benchmarks: per seed, the best design any method found at
0.15 that meets 0.20 (every design re-evaluated by this checkout's exact problem), and each
method's 0.20 ending against it.

    python tools/power_table.py MACHINES FILE.jsonl [FILE.jsonl ...]   # later records of a method replace earlier ones
"""
import sys, json, math, numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_bfgs import _power_problem
M = int(sys.argv[1]); files = sys.argv[2:]
recs = []
for f in files:
    for l in open(f):
        r = json.loads(l)
        if r["machines"] != M: continue
        tag = {"power": "", "power_bfgs": "", "power_bfgs_cont": "+cont.75", "power_bfgs_cont05": "+cont.5",
               "power_portfolio": "+starts", "power_portfolio_cont": "+starts+cont.75",
               "power_hybrid_default": "+starts"}[r["part"]]
        for m in ("bfgs", "ipopt", "pbil+bfgs", "pbil+ipopt"):
            if m in r and r[m].get("theta") is not None:
                recs.append((r["seed"], round(r["zeta"], 3), m + tag, np.array(r[m]["theta"]), r[m]["seconds"], r["part"]))
probs = {}
def ex(seed, z):
    if (seed, z) not in probs: probs[(seed, z)] = _power_problem(M, seed, z).exact()
    return probs[(seed, z)]
# later part records replace earlier of the same (seed, zeta, method): keep last
last = {}
for s, z, m, th, sec, part in recs: last[(s, z, m)] = (th, sec)
seeds = sorted({s for s, z, m in last})
methods = sorted({m for s, z, m in last if z == 0.2})
res = {m: [] for m in methods}
rows = []
for s in seeds:
    ph = ex(s, 0.2)
    ref = math.inf; who = None
    for (s2, z, m), (th, sec) in last.items():
        if s2 == s and z == 0.15:
            e = ph.evaluate(th)
            if e.feasible and e.objective < ref: ref, who = float(e.objective), m
    line = [f"{s}", f"{ref:.6g} ({who})"]
    for m in methods:
        if (s, 0.2, m) not in last: line.append("-"); continue
        th, sec = last[(s, 0.2, m)]
        e = ph.evaluate(th); v = float(e.objective) if e.feasible else math.inf
        rel = (v / ref - 1) * 100 if math.isfinite(ref) else float("nan")
        if math.isfinite(ref): res[m].append(v <= ref * 1.01)
        line.append(f"{v:.6g} ({rel:+.1f} %, {sec:.0f} s)")
    rows.append(line)
print("| seed | best 0.15 design meeting 0.20 | " + " | ".join(methods) + " |")
print("|---" * (2 + len(methods)) + "|")
for l in rows: print("| " + " | ".join(l) + " |")
print("within 1 %: " + ", ".join(f"{m} {sum(v)}/{len(v)}" for m, v in res.items()))
