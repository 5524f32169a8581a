"""Probe: what `BFGS(perturb_rounds=3)` (rounds of perturbed starts while they improve the best
ending by ``perturb_gain``) costs where the first round finds nothing better: the thesis cases
(x0 + 24 Sobol starts of seed 1) and the benchmark suite's random SOF problems (seed 0, 4-30
states, x0 + 8), one process, ``perturb_rounds`` 1 and 3 side by side: starts run, CPU seconds,
best ending.

    python benchmarks/probe_perturb_rounds.py
"""
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main():
    import hinf_opt as ho
    from bench_bfgs import _sof_problem

    cases = [(c, ho.cases.load(c).problem(v), 24, 1)
             for c, v in (("smib", "thesis"), ("wscc_3m9b", "constrained"))]
    cases += [(f"sof{n}", _sof_problem(0, n), 8, 0) for n in (4, 8, 12, 20, 30)]
    for name, p, starts, seed in cases:
        out = {}
        for rounds in (1, 3):
            t = time.process_time()
            res = ho.BFGS(starts=starts, seed=seed, processes=1,
                          perturb_rounds=rounds).solve(p)
            out[rounds] = (time.process_time() - t, len(res.history), res.objective)
        print(f"{name}: 1 round {out[1][1]} starts {out[1][0]:.1f} s best {out[1][2]:.6g}; "
              f"up to 3 rounds {out[3][1]} starts {out[3][0]:.1f} s best {out[3][2]:.6g}",
              flush=True)


if __name__ == "__main__":
    main()
