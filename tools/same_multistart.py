"""Multistart Results to compare two checkouts byte for byte: IPOPT and BFGS on SMIB, 3 starts,
serial and with 2 worker processes (status, message, history without timings, settings, extra).

    PYTHONPATH=<checkout> python tools/same_multistart.py > out.json
"""
import json, hinf_opt as ho
p = ho.cases.load("smib").problem("thesis")
out = {}
for procs in (1, 2):
    for name, s in (("ipopt", ho.IpoptMultistart(starts=3, processes=procs, seed=2)),
                    ("bfgs", ho.BFGS(starts=3, processes=procs, seed=2))):
        r = s.solve(p)
        h = [{k: v for k, v in o.items() if k not in ("seconds", "cpu_seconds", "wall_time_s")} for o in r.history]
        out[f"{name}/{procs}"] = {"status": r.status, "message": r.message, "history": h,
                                  "settings": r.settings, "extra": r.extra}
print(json.dumps(out, sort_keys=True, default=str))
