"""Probe: are PBIL's log-scaled copy and BFGS's own map with the same coordinates
("floored_bounds" of probe_log_coordinates.py) the same function?  Every oracle call of one BFGS
start on the copy (4 machines, zeta 0.20) is recorded, then the same points (in BFGS's
coordinates, in the same order, so the peak tracking sees the same history) are asked of the
other in a fresh oracle; printed per quantity: the largest and median relative difference
(f, g: objective and gradient; c, J: constraint rows and Jacobian; mr, gmr: spectral abscissa
and gradient; F, G: the local pieces and their gradients):

    python benchmarks/probe_same_points.py SEED START
"""
import sys, numpy as np
sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
import hinf_opt as ho
from bench_bfgs import _power_problem
from hinf_opt.solvers.multistart import start_points
from hinf_opt.solvers.pbil import _log_scaled_copy, _log_search_spec
from hinf_opt.solvers import bfgs as B
from hinf_opt.compile.exact import oracle

seed = int(sys.argv[1]) if len(sys.argv) > 1 else 4
start = int(sys.argv[2]) if len(sys.argv) > 2 else 0
p = _power_problem(4, seed, 0.20)
idx, floor = _log_search_spec(p, 1e-3)
pp = _log_scaled_copy(p, idx, floor)
pf = _log_scaled_copy(p, idx, floor, log_scale=False)
ms = ho.BFGS(starts=0, include_x0=False, seed=seed, processes=1, perturbed=0)
U = start_points(p, 8, seed, ms.sampler, True)

log = []
orig = B._coordinates
class Rec:
    def __init__(self, inner): self.inner = inner
    def __getattr__(self, k): return getattr(self.inner, k)
    def evaluate(self, x, objective=True):
        q = self.inner.evaluate(x, objective=objective)
        log.append(("e", np.array(x), objective, q.f, q.g.copy(), q.c.copy(), q.J.copy(), q.max_real, q.g_max_real.copy()))
        return q
    def pieces_at(self, q):
        q = self.inner.pieces_at(q)
        log.append(("p", None, None, None if q.F is None else q.F.copy(), None if q.G is None else q.G.copy()))
        return q
B._coordinates = lambda problem, orc, kind: Rec(orig(problem, orc, kind))
UU = pp.to_unit(p.from_unit(U[start:start+1]))
r = ms.solve_from(pp, UU)
print("pp ending", r.objective, "calls", len(log))
B._coordinates = orig

B._log_decades = lambda lo, hi: np.where(lo > 0, np.log10(hi / np.where(lo > 0, lo, 1.0)), 3.0)
pfe = ms.prepare(pf); orc = B._coordinates(pfe, oracle(pfe), "log"); print(type(orc).__name__)
orc.reset()
worst = {}
last = None
for rec in log:
    if rec[0] == "e":
        _, x, obj, f, g, c, J, mr, gmr = rec
        q = orc.evaluate(x, objective=obj); last = q
        def rel(a, b):
            a = np.asarray(a, float); b = np.asarray(b, float)
            if a.shape != b.shape: return np.inf
            fin = np.isfinite(a) & np.isfinite(b)
            if not np.array_equal(np.isfinite(a), np.isfinite(b)): return np.inf
            if not fin.any(): return 0.0
            return float(np.max(np.abs(a[fin]-b[fin])) / max(1e-300, np.max(np.abs(b[fin]))))
        for k, a, b in (("f", q.f, f), ("g", q.g, g), ("c", q.c, c), ("J", q.J, J), ("mr", q.max_real, mr), ("gmr", q.g_max_real, gmr)):
            if obj or k not in ("f", "g"):
                v = rel(a, b); worst.setdefault(k, []).append(v)
    else:
        q = orc.pieces_at(last)
        F, G = rec[3], rec[4]
        if (F is None) != (q.F is None) or (F is not None and F.shape != q.F.shape):
            worst.setdefault("pieces_shape", []).append(1.0)
        elif F is not None:
            worst.setdefault("F", []).append(float(np.max(np.abs(F-q.F))/np.max(np.abs(F))))
            worst.setdefault("G", []).append(float(np.max(np.abs(G-q.G))/np.max(np.abs(G))))
for k, v in worst.items():
    v = np.array(v)
    print(k, "n", v.size, "max", v.max(), "median", np.median(v), "n>1e-6", int((v > 1e-6).sum()),
          "first>1e-6", int(np.argmax(v > 1e-6)) if (v > 1e-6).any() else None)
