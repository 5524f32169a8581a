#!/usr/bin/env python3
"""PBIL variants on WSCC 3-machine 9-bus at zeta_min = 0.202 (issue 4): how often does each one
come within 1 % of the best known design (1.0525)?

    python benchmarks/pbil_3m9b_variants.py [--quick] [--seeds 20] [--first-seed 0]
        [--only SUBSTRING[,SUBSTRING...]] [--out results.json]

Every variant runs on the case's own problem (``case.problem("constrained",
min_damping=0.202)``: time constants linear in [0, 100] s (T3, T4 >= 1e-4), kG in [0, 20])
over seeds first_seed .. first_seed + seeds - 1, one process, one run at a time (the IPOPT
polish with ``processes=1``).  "log" variants use ``PBIL(log_search=1e-3)``: PBIL samples every
parameter log-uniformly in [1e-3, upper] (the problem is not changed) and the polish runs on the
log-scaled copy of the problem.

Columns: budget = PBIL evaluations (population x generations) [+ IPOPT polish of k candidates,
whose evaluations ``Result.evaluations`` also counts]; success = feasible with objective
<= 1.01 x 1.0525 = 1.0630; <=thesis = feasible with objective <= 1.5253 (the thesis PBIL design);
median objective; median / max evaluations; wall time of all seeds.  The goal: success >= 10 of
20 seeds with at most 30000 evaluations.

``--quick``: two seeds and five variants (a smoke run of a minute or so).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import hinf_opt as ho
from hinf_opt.solvers import PBIL

BEST_KNOWN = 1.0525
SUCCESS = 1.01 * BEST_KNOWN  # 1.0630
THESIS = 1.5253
MAX_EVALUATIONS = 30000  # 10 x the thesis' 30 x 100

LOG = {"log_search": 1e-3}
LOG_T = {"log_search": {"T1": 1e-3, "T2": 1e-3, "T3": 1e-3, "T4": 1e-3}}  # kG stays linear
PLUS = {"elitism": True, "negative_learning_rate": 0.075}  # elitism + Baluja's negative learning

#: The recommended "global search" for this problem (issue 4).
RECOMMENDED = dict(log_search=1e-3, restarts=9, elitism=True, negative_learning_rate=0.075,
                   generations=900, polish=3)

# (name, PBIL keyword arguments); population 30, 22 bits, LR 0.1, MP 0.02, MS 0.05 unless given
VARIANTS: list[tuple[str, dict]] = [
    # the thesis' PBIL, linear coordinates
    ("thesis 30x100", {}),
    ("thesis 30x1000", {"generations": 1000}),
    ("thesis + polish3", {"polish": 3}),
    ("restarts9 30x1000", {"generations": 1000, "restarts": 9}),
    ("restarts99 patience30 30x1000", {"generations": 1000, "restarts": 99,
                                       "restart_patience": 30}),
    ("restarts99 entropy0.05 30x1000", {"generations": 1000, "restarts": 99,
                                        "restart_entropy": 0.05}),
    ("restarts9 30x900 + polish3", {"generations": 900, "restarts": 9, "polish": 3}),
    ("restarts9 elit nlr 30x900 + polish3", {"generations": 900, "restarts": 9, "polish": 3,
                                             **PLUS}),
    ("restarts9 elit nlr gray 30x900 + polish3", {"generations": 900, "restarts": 9,
                                                  "polish": 3, "gray": True, **PLUS}),
    # log-scaled search (PBIL's own coordinates)
    ("logT thesis 30x100", {**LOG_T}),
    ("log thesis 30x100", {**LOG}),
    ("log thesis 30x1000", {**LOG, "generations": 1000}),
    ("logT restarts9 30x1000", {**LOG_T, "generations": 1000, "restarts": 9}),
    ("log restarts4 30x1000", {**LOG, "generations": 1000, "restarts": 4}),
    ("log restarts9 30x1000", {**LOG, "generations": 1000, "restarts": 9}),
    ("log restarts19 30x1000", {**LOG, "generations": 1000, "restarts": 19}),
    ("log restarts99 patience30 30x1000", {**LOG, "generations": 1000, "restarts": 99,
                                           "restart_patience": 30}),
    ("log restarts99 entropy0.05 30x1000", {**LOG, "generations": 1000, "restarts": 99,
                                            "restart_entropy": 0.05}),
    ("log restarts9 gray 30x1000", {**LOG, "generations": 1000, "restarts": 9, "gray": True}),
    ("log restarts9 nlr0.075 30x1000", {**LOG, "generations": 1000, "restarts": 9,
                                        "negative_learning_rate": 0.075}),
    ("log restarts9 elitism 30x1000", {**LOG, "generations": 1000, "restarts": 9,
                                       "elitism": True}),
    ("log restarts9 elit nlr 30x1000", {**LOG, "generations": 1000, "restarts": 9, **PLUS}),
    ("log restarts9 n_best3 30x1000", {**LOG, "generations": 1000, "restarts": 9, "n_best": 3}),
    ("log restarts9 lr0.05 30x1000", {**LOG, "generations": 1000, "restarts": 9,
                                      "learning_rate": 0.05}),
    ("log restarts9 mp0.05 ms0.1 30x1000", {**LOG, "generations": 1000, "restarts": 9,
                                            "mutation_prob": 0.05, "mutation_shift": 0.1}),
    ("log elit nlr 30x100", {**LOG, **PLUS}),
    # log-scaled search + IPOPT polish
    ("log thesis 30x100 + polish3", {**LOG, "polish": 3}),
    ("log elit nlr 30x100 + polish3", {**LOG, **PLUS, "polish": 3}),
    ("log restarts2 elit nlr 30x300 + polish3", {**LOG, **PLUS, "generations": 300,
                                                 "restarts": 2, "polish": 3}),
    ("logT restarts9 30x900 + polish3", {**LOG_T, "generations": 900, "restarts": 9,
                                         "polish": 3}),
    ("log restarts9 30x900 + polish3", {**LOG, "generations": 900, "restarts": 9, "polish": 3}),
    ("log restarts9 elit nlr 30x950 + polish1", {**LOG, **PLUS, "generations": 950,
                                                 "restarts": 9, "polish": 1}),
    ("log restarts4 elit nlr 30x900 + polish3", {**LOG, **PLUS, "generations": 900,
                                                 "restarts": 4, "polish": 3}),
    ("log restarts9 elit nlr 30x900 + polish3, polish in problem coords",
     {**RECOMMENDED, "polish_in_search_space": False}),
    ("RECOMMENDED: log restarts9 elit nlr 30x900 + polish3", dict(RECOMMENDED)),
]

QUICK = ("thesis 30x100", "log thesis 30x100", "log restarts9 elit nlr 30x1000",
         "log thesis 30x100 + polish3", "RECOMMENDED: log restarts9 elit nlr 30x900 + polish3")


def budget_text(kw: dict) -> str:
    b = f"{kw.get('population', 30) * kw.get('generations', 100)}"
    return b + (f" + polish{kw['polish']}" if kw.get("polish") else "")


def run_variant(prob, kw: dict, seeds) -> dict:
    rows = []
    t0 = time.perf_counter()
    for s in seeds:
        opts = {"progress": False, "seed": s, **kw}
        if opts.get("polish"):
            opts["polish_options"] = {"processes": 1, **opts.get("polish_options", {})}
        r = PBIL(**opts).solve(prob)
        rows.append({"seed": s, "objective": r.objective, "feasible": r.feasible,
                     "min_damping": r.min_damping, "evaluations": r.evaluations,
                     "hinf_exact": r.hinf_exact, "theta": list(r.theta),
                     "wall_s": r.wall_time_s})
    wall = time.perf_counter() - t0
    obj = np.array([x["objective"] for x in rows])
    feas = np.array([x["feasible"] for x in rows])
    ev = np.array([x["evaluations"] for x in rows])
    return {"rows": rows, "n": len(rows), "success": int(np.sum(feas & (obj <= SUCCESS))),
            "thesis": int(np.sum(feas & (obj <= THESIS))), "median": float(np.median(obj)),
            "best": float(np.min(obj)), "median_evals": float(np.median(ev)),
            "max_evals": int(np.max(ev)), "wall": wall}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, 5 variants (smoke run)")
    ap.add_argument("--seeds", type=int, default=None, help="number of seeds (default 20)")
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--only", default=None,
                    help="comma-separated substrings: run the variants whose name contains one")
    ap.add_argument("--out", default=None, help="save every run (JSON)")
    a = ap.parse_args()
    n_seeds = a.seeds if a.seeds is not None else (2 if a.quick else 20)
    seeds = range(a.first_seed, a.first_seed + n_seeds)
    variants = VARIANTS
    if a.quick:
        variants = [v for v in VARIANTS if v[0] in QUICK]
    if a.only:
        keys = [k.strip() for k in a.only.split(",") if k.strip()]
        variants = [v for v in variants if any(k in v[0] for k in keys)]

    case = ho.cases.load("wscc_3m9b")
    prob = case.problem("constrained", min_damping=0.202)
    print(f"{prob}; seeds {seeds.start}..{seeds.stop - 1}; success: feasible and objective <= "
          f"{SUCCESS:.4f} (1 % of {BEST_KNOWN}); budget limit {MAX_EVALUATIONS} evaluations",
          flush=True)
    w = max(len(v[0]) for v in variants)
    head = (f"{'variant':{w}s}  {'budget':>14s}  {'success':>7s}  {'<=1.5253':>8s}  "
            f"{'median obj':>10s}  {'best':>7s}  {'med evals':>9s}  {'max evals':>9s}  "
            f"{'wall s':>7s}")
    print(head + "\n" + "-" * len(head), flush=True)
    saved = {}
    for name, kw in variants:
        st = run_variant(prob, kw, seeds)
        saved[name] = {"kwargs": kw, **st}
        over = " (over budget)" if st["max_evals"] > MAX_EVALUATIONS else ""
        print(f"{name:{w}s}  {budget_text(kw):>14s}  {st['success']:3d}/{st['n']:<3d}  "
              f"{st['thesis']:4d}/{st['n']:<3d}  {st['median']:10.4f}  {st['best']:7.4f}  "
              f"{st['median_evals']:9.0f}  {st['max_evals']:9d}  {st['wall']:7.1f}{over}",
              flush=True)
    if a.out:
        with open(a.out, "w") as fh:
            json.dump(saved, fh, indent=1)


if __name__ == "__main__":
    main()
