#!/usr/bin/env python3
"""SQP (IPOPT multistart) vs PBIL vs PBIL+IPOPT vs CMA-ES vs DE on the thesis problems, same
compiled problem, same budget for the population methods, one table per problem.

    python benchmarks/compare_solvers.py [--cases smib,wscc_3m9b] [--seeds 3] [--quick]
        [--out results.json]

Every run's Result is saved when --out is given (a JSON list), so tables can be re-made.
"""

import argparse
import json
import time

import hinf_opt as ho
from hinf_opt.result import compare
from hinf_opt.solvers import CMAES, PBIL, DifferentialEvolution, IpoptMultistart
from hinf_opt.thesis import thesis_pbil_settings

PROBLEMS = {"smib": ("thesis", {}), "wscc_3m9b": ("constrained", {"min_damping": 0.202}),
            "eskom_2pss": ("thesis", {}), "eskom_pss_gov": ("thesis", {}),
            "ch3_siso": ("thesis", {})}


def solvers_for(case, variant, seed, quick):
    pb = thesis_pbil_settings(case, variant)
    pop, gens = pb.get("population", 30), pb.get("generations", 100)
    if quick:
        gens = max(5, gens // 10)
    budget = pop * gens
    kw = {k: pb[k] for k in ("bits", "learning_rate", "mutation_prob", "mutation_shift")
          if k in pb}
    return [
        IpoptMultistart(starts=4 if quick else 24, seed=seed),
        PBIL(population=pop, generations=gens, seed=seed, progress=False, **kw),
        PBIL(population=pop, generations=gens, seed=seed, progress=False, polish=3, **kw),
        CMAES(evaluations=budget, seed=seed),
        DifferentialEvolution(evaluations=budget, seed=seed),
    ]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="smib,wscc_3m9b,eskom_2pss,eskom_pss_gov,ch3_siso")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="a tenth of the budgets")
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    saved = []
    for name in a.cases.split(","):
        variant, kw = PROBLEMS[name]
        case = ho.cases.load(name)
        prob = case.problem(variant, **kw)
        print(f"\n== {prob}")
        for seed in range(a.seeds):
            results = []
            for s in solvers_for(case, variant, seed, a.quick):
                t = time.perf_counter()
                r = s.solve(prob)
                r.extra["benchmark_wall_s"] = time.perf_counter() - t
                results.append(r)
                saved.append(r.to_dict())
            print(f"-- seed {seed}")
            print(compare(results))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(saved, fh)


if __name__ == "__main__":
    main()
