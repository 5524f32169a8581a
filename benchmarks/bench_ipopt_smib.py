#!/usr/bin/env python3
"""IPOPT time per start on SMIB (App. D setting), with scipy's SLSQP on the same compiled
functions and the same start points side by side.

    python benchmarks/bench_ipopt_smib.py [--starts 24] [--seed 1]
"""

import argparse
import time

import casadi as ca
import numpy as np
from scipy.optimize import minimize

import hinf_opt as ho
from hinf_opt.solvers import IpoptMultistart


def slsqp_runs(p, U0, maxiter=300):
    u = ca.MX.sym("u", p.n_params)
    s = ca.MX.sym("s")
    f0 = float(np.max(np.asarray(p.sigma2(p.to_unit(p.x0)))))
    sc = 1.0 / f0
    cb1 = p.mode_constraint("loop", fd_hessian=False)
    cb2 = p.mode_constraint("controller", fd_hessian=False)
    g = ca.vertcat(ca.vec(p.sigma2(u)) * sc - s, cb1(u), cb2(u))
    x = ca.vertcat(u, s)
    G = ca.Function("G", [x], [g, ca.jacobian(g, x)])
    out = []
    for u0 in U0:
        cache = {}

        def gv(xx, cache=cache):
            k = xx.tobytes()
            if k not in cache:
                cache.clear()
                cache[k] = [np.asarray(v) for v in G(xx)]
            return cache[k]

        s0 = float(np.max(np.asarray(p.sigma2(u0)))) * sc * 1.01
        t = time.perf_counter()
        r = minimize(lambda xx: xx[-1], np.r_[u0, s0],
                     jac=lambda xx: np.r_[np.zeros(p.n_params), 1.0], method="SLSQP",
                     constraints=[{"type": "ineq", "fun": lambda xx: -gv(xx)[0].ravel(),
                                   "jac": lambda xx: -gv(xx)[1]}],
                     bounds=[(0, 1)] * p.n_params + [(0, None)],
                     options={"maxiter": maxiter, "ftol": 1e-10})
        ev = p.evaluate(p.from_unit(np.clip(r.x[:-1], 0, 1)))
        out.append((time.perf_counter() - t, ev.objective, ev.feasible))
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--starts", type=int, default=24)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    p = ho.cases.load("smib").problem("thesis")
    ms = IpoptMultistart(starts=a.starts, seed=a.seed, processes=1)
    U0 = ms.start_points(p)
    t = time.perf_counter()
    r = ms.solve_from(p, U0)
    wall = time.perf_counter() - t
    secs = [h["seconds"] for h in r.history]
    objs = np.array([h["objective"] for h in r.history if h["feasible"]])
    print(f"SMIB, {len(U0)} starts (x0 + {a.starts} Sobol, seed {a.seed}), one process")
    print(f"  IPOPT : median {np.median(secs):.3f} s/start, total {wall:.1f} s; feasible "
          f"{len(objs)}/{len(U0)}; best {objs.min():.4f}; within 1 % of 0.8892: "
          f"{int(np.sum(objs <= 0.8892 * 1.01))}; in the 1.1225 basin: "
          f"{int(np.sum(np.abs(objs - 1.1225) < 0.005))}")
    sl = slsqp_runs(p, U0)
    st = [x[0] for x in sl]
    so = np.array([x[1] for x in sl if x[2]])
    print(f"  SLSQP : median {np.median(st):.3f} s/start; feasible {len(so)}/{len(U0)}; best "
          f"{so.min() if so.size else float('nan'):.4f}; within 1 % of 0.8892: "
          f"{int(np.sum(so <= 0.8892 * 1.01))}; in the 1.1225 basin: "
          f"{int(np.sum(np.abs(so - 1.1225) < 0.005))}")


if __name__ == "__main__":
    main()
