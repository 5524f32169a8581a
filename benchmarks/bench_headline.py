#!/usr/bin/env python3
"""Put the benchmark report's headline table (per family and solver: success rate and ERT at
the 1 % target, in evaluations and, for runs that have them, in CPU seconds) into README.md
between the bench-headline markers.

    python benchmarks/bench_headline.py [--runs benchmarks/results/full/runs.jsonl] [--readme README.md]
"""

import argparse
import math
import re
from pathlib import Path

from hinf_opt.bench import metrics as M
from hinf_opt.bench.runner import RunStore


def table(records) -> str:
    rows = M.family_rows(records, 0.01)
    seeds = {}
    for r in records:
        seeds.setdefault(r["family"], set()).add(r["seed"])
    secs = M.untimed(records) < len(records)  # runs with CPU seconds: their ERT too
    lines = ["| family | solver | problems | runs | success at 1 % | ERT at 1 % (evaluations) |"
             + (" ERT at 1 % (CPU s) |" if secs else ""),
             "|---|---|---|---|---|---|" + ("---|" if secs else "")]
    for r in rows:
        ert = "inf" if math.isinf(r["ert"]) else f"{r['ert']:.3g}"
        ert_s = "-" if math.isnan(r["ert_s"]) else (
            "inf" if math.isinf(r["ert_s"]) else f"{r['ert_s']:.3g}")
        lines.append(f"| {r['family']} | {r['solver']} | {r['problems']} | {r['runs']} | "
                     f"{100 * r['success']:.0f} % | {ert} |" + (f" {ert_s} |" if secs else ""))
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", default="benchmarks/results/full/runs.jsonl")
    ap.add_argument("--readme", default="README.md")
    a = ap.parse_args()
    recs = RunStore(a.runs).load(repair=False)
    t = table(recs)
    p = Path(a.readme)
    s = p.read_text()
    new = f"<!-- bench-headline -->\n{t}\n<!-- /bench-headline -->"
    s2, n = re.subn(r"<!-- bench-headline -->.*?<!-- /bench-headline -->", new, s, flags=re.S)
    if n == 0:
        s2 = s.replace("HEADLINE_TABLE", new)
    p.write_text(s2)
    print(t)


if __name__ == "__main__":
    main()
