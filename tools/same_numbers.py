"""Numbers of every shipped case, to compare two checkouts byte for byte (a pure move of code
must leave them equal): x0 evaluation, IPOPT (1 start), PBIL (20 x 5), BFGS (1 start, 60
iterations) on each case and its first two variants, and Problem.report(x0), as one JSON line.

    PYTHONPATH=<checkout A> python tools/same_numbers.py > a.json
    PYTHONPATH=<checkout B> python tools/same_numbers.py > b.json && cmp a.json b.json
"""
import json, sys, hinf_opt as ho
print(ho.__file__, file=sys.stderr)
out = {}
for name in ho.cases.names():
    case = ho.cases.load(name)
    for var in list(case.variants())[:2]:
        p = case.problem(var)
        ev = p.evaluate(p.x0)
        out[f"{name}/{var}/x0"] = [float(ev.objective), float(ev.min_damping), float(ev.violation)]
        sols = {"ipopt": ho.IpoptMultistart(starts=1, seed=3, processes=1),
                "pbil": ho.PBIL(population=20, generations=5, seed=3, progress=False),
                "bfgs": ho.BFGS(starts=1, seed=3, processes=1, max_iter=60)}
        for k, s in sols.items():
            try:
                r = s.solve(p)
                out[f"{name}/{var}/{k}"] = [list(map(float, r.theta)), float(r.objective), bool(r.feasible), int(r.evaluations)]
            except Exception as e:
                out[f"{name}/{var}/{k}"] = repr(e)[:200]
        rep = p.report(p.x0)
        out[f"{name}/{var}/report"] = json.loads(json.dumps(rep, default=str))
print(json.dumps(out, sort_keys=True))
