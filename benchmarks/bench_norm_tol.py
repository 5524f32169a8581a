#!/usr/bin/env python3
"""The exact oracle's norm tolerance (`hinf_opt.compile.exact.NORM_TOL`) against BFGS's work:
per tolerance, BFGS (x0 + 24 Sobol starts, one process) on a thesis case for seeds 1-4; printed:
the median and mean evaluations per start, the CPU per evaluation, the starts within 1 % of the
best known value and each seed's best exact norm (every ending evaluated by the exact problem).

    python benchmarks/bench_norm_tol.py smib 1e-10 1e-9 1e-8
    python benchmarks/bench_norm_tol.py wscc_3m9b 1e-10 1e-9

The evaluation counts do not depend on the machine's load; the CPU per evaluation does (run
the tolerances one after another at the same load).
"""

from __future__ import annotations

import sys
import time

import numpy as np


def run(case: str, tol: float) -> str:
    import hinf_opt as ho
    import hinf_opt.compile.exact as ex

    ex.NORM_TOL = tol
    c = ho.cases.load(case)
    p = c.problem("constrained", min_damping=0.202) if case == "wscc_3m9b" else \
        c.problem("thesis")
    best = 1.0525 if case == "wscc_3m9b" else 0.8892
    ev, cpu, within, bests = [], [], 0, []
    for seed in (1, 2, 3, 4):
        s = ho.BFGS(starts=24, seed=seed, processes=1)
        pe = s.prepare(p)
        vals = []
        for i, u in enumerate(s.start_points(pe)):
            t = time.process_time()
            o = s.run_start(pe, u, i)
            cpu.append(time.process_time() - t)
            ev.append(o["evaluations"])
            e = pe.evaluate(o["theta"])
            vals.append(float(e.objective) if e.feasible else np.inf)
        vals = np.array(vals)
        within += int(np.sum(vals <= best * 1.01))
        bests.append(f"{vals.min():.5f}")
    return (f"{case} NORM_TOL={tol:g}: evaluations per start median {np.median(ev):.1f} mean "
            f"{np.mean(ev):.1f}, CPU per evaluation {1e3 * np.sum(cpu) / np.sum(ev):.3f} ms, "
            f"within 1 % {within}/{len(ev)}, best per seed {', '.join(bests)}")


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    case, tols = argv[0], [float(x) for x in argv[1:]] or [1e-10, 1e-9]
    for tol in tols:
        print(run(case, tol), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
