#!/usr/bin/env python3
"""Start-up: wall time of ``hinf-opt cases`` against ``python -c "import casadi, numpy,
scipy.linalg"`` (and the baseline's ``hinf-opt cases``), alternating, median [min, max].

    python benchmarks/bench_startup.py [--reps 9]
"""

import argparse
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _baseline import ensure_baseline, load, ratio_line, HERE  # noqa: E402


def wall(cmd, cwd):
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True, cwd=cwd)
    return time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=9)
    a = ap.parse_args()
    base = ensure_baseline()
    print(load())
    py = sys.executable
    cases = [py, "-c", "import sys; sys.argv = ['hinf-opt', 'cases']; "
             "from hinf_opt.cli import main; main()"]
    ref = [py, "-c", "import casadi, numpy, scipy.linalg"]
    r_ref, r_base, t_ours = [], [], []
    for _ in range(a.reps):
        o = wall(cases, str(HERE))
        r = wall(ref, str(HERE))
        b = wall(cases, str(base))
        r_ref.append(o / r)
        r_base.append(o / b)
        t_ours.append(o)
    print(f"hinf-opt cases: {np.median(t_ours):.2f} s; " + ratio_line("ours / import casadi, "
          "numpy, scipy.linalg", r_ref) + "; " + ratio_line("ours / baseline", r_base))


if __name__ == "__main__":
    main()
