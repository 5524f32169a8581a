#!/usr/bin/env python3
"""Redraw the Pareto figures from their JSON (benchmarks/results/pareto/*.json) with the
benchmark runs of the same problem from --runs (no optimisation).

    python benchmarks/pareto_replot.py [--dir benchmarks/results/pareto] [--runs benchmarks/results/full/runs.jsonl]
"""

import argparse
import json
from pathlib import Path

from hinf_opt.bench.pareto import plot_front
from hinf_opt.bench.runner import RunStore


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dir", default="benchmarks/results/pareto")
    ap.add_argument("--runs", default="benchmarks/results/full/runs.jsonl")
    a = ap.parse_args()
    runs = RunStore(a.runs).load(repair=False) if Path(a.runs).exists() else []
    for f in sorted(Path(a.dir).glob("*.json")):
        res = json.loads(f.read_text())
        name = f"{res['case']}/{res['variant']}"
        mine = [r for r in runs if r["problem"] == name and r.get("min_damping") is not None]
        plot_front(res, f.with_suffix(".png"), runs=mine)
        print(f.with_suffix(".png"), len(mine), "runs")


if __name__ == "__main__":
    main()
