#!/usr/bin/env python3
"""Pareto fronts of objective vs minimum damping for the thesis cases (the thesis' Fig. 22
scatter of H-inf norm against damping for 3M9B, done as an epsilon-constraint sweep).

    python benchmarks/pareto_damping.py [--cases smib/thesis,wscc_3m9b/constrained,...]
        [--out benchmarks/results/pareto] [--runs benchmarks/results/full/runs.jsonl]
        [--step 0.02] [--starts 8] [--seed 0]

For each case/variant: floors 0, step, 2 step, ... up to --top (0.5) (stopping after two infeasible
floors); IPOPT warm-started from the previous floor's design, and passes up and down from the
best certified benchmark design of the problem (--anchors; see hinf_opt.bench.pareto).
Writes <case>_<variant>.json and .png; the benchmark's runs on the same problem (at the
variant's own floor), when --runs exists, are drawn as a scatter.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from hinf_opt.bench.pareto import damping_front, plot_front
from hinf_opt.bench.runner import RunStore

DEFAULT = "smib/thesis,wscc_3m9b/constrained,wscc_3m9b/well_posed"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=DEFAULT)
    ap.add_argument("--out", default="benchmarks/results/pareto")
    ap.add_argument("--runs", default="benchmarks/results/full/runs.jsonl")
    ap.add_argument("--step", type=float, default=0.025)
    ap.add_argument("--top", type=float, default=0.5)
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--anchors", type=int, default=1,
                    help="also sweep from the best N certified benchmark designs of the problem "
                         "(from --runs; 0: none)")
    a = ap.parse_args(argv)
    from hinf_opt import config

    if config.defaults["threads"] is None:
        config.set_defaults(threads=1)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = RunStore(a.runs).load(repair=False) if Path(a.runs).exists() else []
    floors = np.round(np.arange(0.0, a.top + 1e-9, a.step), 6)
    for name in a.cases.split(","):
        case, variant = name.split("/")
        cert = sorted((r for r in runs if r["problem"] == name and r.get("certified")
                       and r.get("theta")), key=lambda r: r["objective"])
        anchors = [r["theta"] for r in cert[: a.anchors]]
        res = damping_front(case, variant, floors, starts=a.starts, seed=a.seed,
                            anchors=anchors,
                            progress=lambda s: print(s, file=sys.stderr, flush=True))
        res["anchors_from"] = [{k: r[k] for k in ("solver", "seed", "objective", "min_damping")}
                               for r in cert[: a.anchors]]
        tag = f"{case}_{variant}"
        (out / f"{tag}.json").write_text(json.dumps(res, indent=1))
        mine = [r for r in runs if r["problem"] == name and r.get("min_damping") is not None]
        plot_front(res, out / f"{tag}.png", runs=mine)
        print(f"{name}: {len(res['front'])} front points, {res['wall_time_s']:.0f} s; thesis "
              + ", ".join(f"{t['name']} {t['objective']:.4g} @ {t['min_damping']:.3f}"
                          for t in res["thesis"]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
