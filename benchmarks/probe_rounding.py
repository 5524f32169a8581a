"""Probe: one BFGS start on PBIL's log-scaled copy of a 4-machine power problem (zeta 0.20) and
on the same problem in BFGS's own map with the same coordinates ("floored_bounds" of
probe_log_coordinates.py: the same function up to rounding); where the two trajectories (the
points the oracle is asked, in BFGS's coordinates) first part by more than 1e-14 ... 1e-2, and
the two endings:

    python benchmarks/probe_rounding.py SEED START
"""
import sys, numpy as np
sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))
import hinf_opt as ho
from bench_bfgs import _power_problem
from hinf_opt.solvers.multistart import start_points
from hinf_opt.solvers.pbil import _log_scaled_copy, _log_search_spec
from hinf_opt.solvers import bfgs as B

seed = int(sys.argv[1]) if len(sys.argv) > 1 else 4
start = int(sys.argv[2]) if len(sys.argv) > 2 else 0
p = _power_problem(4, seed, 0.20)
idx, floor = _log_search_spec(p, 1e-3)
pp = _log_scaled_copy(p, idx, floor)
pf = _log_scaled_copy(p, idx, floor, log_scale=False)
ms = ho.BFGS(starts=0, include_x0=False, seed=seed, processes=1, perturbed=0)
U = start_points(p, 8, seed, ms.sampler, True)
orig = B._coordinates
shipped = B._log_decades
def run(prob, rule):
    log = []
    class Rec:
        def __init__(self, inner): self.inner = inner
        def __getattr__(self, k): return getattr(self.inner, k)
        def evaluate(self, x, objective=True):
            q = self.inner.evaluate(x, objective=objective)
            log.append((np.array(x), q.f if objective else np.nan, float(np.max(q.c, initial=-np.inf))))
            return q
        def pieces_at(self, q):
            q = self.inner.pieces_at(q); log.append(("p", None if q.F is None else q.F.size)); return q
    B._coordinates = lambda problem, orc, kind: Rec(orig(problem, orc, kind))
    B._log_decades = rule
    r = ms.solve_from(prob, prob.to_unit(p.from_unit(U[start:start + 1])))
    B._coordinates, B._log_decades = orig, shipped
    return r, log
ra, la = run(pp, shipped)
rb, lb = run(pf, lambda lo, hi: np.where(lo > 0, np.log10(hi / np.where(lo > 0, lo, 1.0)), 3.0))
print("pp", ra.objective, len(la), "pf", rb.objective, len(lb))
ea = [r for r in la if not isinstance(r[0], str)]; eb = [r for r in lb if not isinstance(r[0], str)]
n = min(len(ea), len(eb))
d = np.array([np.max(np.abs(ea[i][0] - eb[i][0])) for i in range(n)])
for thr in (1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2):
    k = int(np.argmax(d > thr)) if (d > thr).any() else None
    print(f"first call with |dx| > {thr:g}: {k}")
k = int(np.argmax(d > 1e-8)) if (d > 1e-8).any() else n - 1
for i in range(max(0, k - 6), min(n, k + 4)):
    print(i, f"dx {d[i]:.2e}", f"f {ea[i][1]!r} {eb[i][1]!r}", f"cmax {ea[i][2]:.6e} {eb[i][2]:.6e}")
