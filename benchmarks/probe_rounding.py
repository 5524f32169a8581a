"""Probe: PBIL's log-scaled copy of a 4-machine power problem (zeta 0.20) against the same
problem in BFGS's own map with the same coordinates ("floored_bounds" of
probe_log_coordinates.py): the same function up to rounding?

``same-points``: every oracle call of one BFGS start on the copy is recorded, then the same
points (in BFGS's coordinates, in the same order, so the peak tracking sees the same history)
are asked of the other in a fresh oracle; printed per quantity, the largest and median relative
difference (f, g: objective and gradient; c, J: constraint rows and Jacobian; mr, gmr: spectral
abscissa and gradient; F, G: the local pieces and their gradients).
``trajectories``: one BFGS start on each; the first oracle call at which the two trajectories
part by more than 1e-14 ... 1e-2, and the two endings.

    python benchmarks/probe_rounding.py same-points 4 0      # MODE SEED START
    python benchmarks/probe_rounding.py trajectories 4 0
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _rel(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape or not np.array_equal(np.isfinite(a), np.isfinite(b)):
        return np.inf
    fin = np.isfinite(a)
    if not fin.any():
        return 0.0
    return float(np.max(np.abs(a[fin] - b[fin])) / max(1e-300, np.max(np.abs(b[fin]))))


def main(argv=None):
    import hinf_opt as ho
    from bench_bfgs import _power_problem
    from hinf_opt.compile.exact import oracle
    from hinf_opt.solvers import bfgs as B
    from hinf_opt.solvers.multistart import start_points
    from hinf_opt.solvers.pbil import _log_scaled_copy, _log_search_spec

    argv = sys.argv[1:] if argv is None else argv
    mode = argv[0] if argv else "same-points"
    seed = int(argv[1]) if len(argv) > 1 else 4
    start = int(argv[2]) if len(argv) > 2 else 0
    p = _power_problem(4, seed, 0.20)
    idx, floor = _log_search_spec(p, 1e-3)
    pp = _log_scaled_copy(p, idx, floor)
    pf = _log_scaled_copy(p, idx, floor, log_scale=False)
    ms = ho.BFGS(starts=0, include_x0=False, seed=seed, processes=1, perturbed=0)
    u0 = start_points(p, 8, seed, ms.sampler, True)[start:start + 1]
    orig, shipped = B._coordinates, B._log_decades

    def bounds_rule(lo, hi):  # floored_bounds: each parameter over its bounds' decades
        return np.where(lo > 0, np.log10(hi / np.where(lo > 0, lo, 1.0)), 3.0)

    def run(prob, rule, log):
        class Rec:  # the coordinates' oracle, every call recorded
            def __init__(self, inner):
                self.inner = inner

            def __getattr__(self, k):
                return getattr(self.inner, k)

            def evaluate(self, x, objective=True):
                q = self.inner.evaluate(x, objective=objective)
                log.append(("e", np.array(x), objective, q.f, q.g.copy(), q.c.copy(),
                            q.J.copy(), q.max_real, q.g_max_real.copy()))
                return q

            def pieces_at(self, q):
                q = self.inner.pieces_at(q)
                log.append(("p", None if q.F is None else q.F.copy(),
                            None if q.G is None else q.G.copy()))
                return q

        B._coordinates = lambda problem, orc, kind: Rec(orig(problem, orc, kind))
        B._log_decades = rule
        try:
            return ms.solve_from(prob, prob.to_unit(p.from_unit(u0)))
        finally:
            B._coordinates, B._log_decades = orig, shipped

    la = []
    ra = run(pp, shipped, la)
    if mode == "trajectories":
        lb = []
        rb = run(pf, bounds_rule, lb)
        print("copy", ra.objective, len(la), "calls; floored_bounds", rb.objective, len(lb))
        xa = [r[1] for r in la if r[0] == "e"]
        xb = [r[1] for r in lb if r[0] == "e"]
        d = np.array([np.max(np.abs(a - b)) for a, b in zip(xa, xb)])
        for thr in (1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4, 1e-2):
            k = int(np.argmax(d > thr)) if (d > thr).any() else None
            print(f"first call with |dx| > {thr:g}: {k}")
        return
    print("copy ending", ra.objective, "calls", len(la))
    B._log_decades = bounds_rule
    try:
        pfe = ms.prepare(pf)
        orc = B._coordinates(pfe, oracle(pfe), "log")
        orc.reset()
        worst, last = {}, None
        for rec in la:
            if rec[0] == "e":
                _, x, obj, f, g, c, J, mr, gmr = rec
                q = last = orc.evaluate(x, objective=obj)
                for k, a, b in (("f", q.f, f), ("g", q.g, g), ("c", q.c, c), ("J", q.J, J),
                                ("mr", q.max_real, mr), ("gmr", q.g_max_real, gmr)):
                    if obj or k not in ("f", "g"):
                        worst.setdefault(k, []).append(_rel(a, b))
            else:
                q = orc.pieces_at(last)
                F, G = rec[1], rec[2]
                if (F is None) != (q.F is None) or (F is not None and F.shape != q.F.shape):
                    worst.setdefault("pieces_shape", []).append(1.0)
                elif F is not None:
                    worst.setdefault("F", []).append(_rel(q.F, F))
                    worst.setdefault("G", []).append(_rel(q.G, G))
    finally:
        B._log_decades = shipped
    for k, v in worst.items():
        v = np.array(v)
        print(k, "n", v.size, "max", v.max(), "median", np.median(v))


if __name__ == "__main__":
    main()
