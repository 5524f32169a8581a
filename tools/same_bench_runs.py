"""Compare two `hinf-opt bench` runs.jsonl files record by record, timings left out.

    python tools/same_bench_runs.py A/runs.jsonl B/runs.jsonl
"""
import json, sys
TIMING = {"host_pid", "seconds", "cpu_seconds", "wall", "wall_seconds", "time", "started", "finished", "date", "load", "host", "pid", "elapsed", "t", "cpu", "timestamp", "version", "code"}
def strip(x):
    if isinstance(x, dict) and "trace" in x:
        x = dict(x, trace=[e[:2] for e in x["trace"]])
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items() if k not in TIMING and not k.endswith(("_seconds", "_time", "_s"))}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x
a = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
b = [json.loads(l) for l in open(sys.argv[2]) if l.strip()]
key = lambda r: (r.get("problem"), r.get("solver"), r.get("seed"))
A = {key(r): strip(r) for r in a}; B = {key(r): strip(r) for r in b}
print(len(A), len(B), "same keys", A.keys() == B.keys())
diff = [k for k in A if A[k] != B.get(k)]
print("differing records:", len(diff))
for k in diff[:3]:
    ra, rb = A[k], B[k]
    print(k, [f for f in ra if ra[f] != rb.get(f)])
