#!/usr/bin/env python3
"""Declaring a problem against compiling it: wall time of ``Problem(...)`` (the declaration and
its checks) and of the first evaluation (which builds the compiled form), for this checkout
and a baseline checkout side by side, alternating fresh subprocesses.

    python benchmarks/bench_problem.py --base PATH [--reps 5]

``--base``: a checkout of the code to compare with (e.g. ``git worktree add --detach
/tmp/base <commit>``; a compiled extension it needs is copied from this checkout when
missing).  Problems: the four-machine example (`examples/four_machine.py`, two operating
points, 200 grid points), with its plants generated and, a second time, generated before
(the ``Problem(...)`` call alone), and each thesis case's default problem.  Printed per problem and
side: the median over ``--reps`` of the construction and of construction + first evaluation,
and the ratio this checkout / baseline.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _baseline import HERE, load  # noqa: E402

CODE = r'''
import json, sys, time
sys.path.insert(0, {root!r}); sys.path.insert(0, {root!r} + "/examples")
import numpy as np, hinf_opt as ho
import functools
import four_machine
builders = {{"four_machine": four_machine.build}}
# the same, its plants generated once before: the Problem(...) call alone
four_machine_cached = __import__("importlib").reload(four_machine)
four_machine_cached.power_system_problem = functools.lru_cache(None)(
    four_machine_cached.power_system_problem)
four_machine_cached.build()
builders["four_machine, Problem() only"] = four_machine_cached.build
for name in ("smib", "ch3_siso", "wscc_3m9b", "eskom_2pss", "eskom_pss_gov"):
    case = ho.cases.load(name)
    builders[name] = case.problem
builders["four_machine"]()  # imports and first-call costs out of the way
ho.cases.load("smib").problem()
out = {{}}
for name, build in builders.items():
    t = time.perf_counter(); p = build(); t1 = time.perf_counter() - t
    p.evaluate(p.x0); t2 = time.perf_counter() - t
    out[name] = [t1, t2]
print(json.dumps(out))
'''


def _side(root: Path) -> dict:
    r = subprocess.run([sys.executable, "-c", CODE.format(root=str(root))], capture_output=True,
                       text=True, cwd=str(root), timeout=1200)
    if r.returncode != 0:
        raise RuntimeError(f"{root} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", required=True, help="a checkout of the code to compare with")
    ap.add_argument("--reps", type=int, default=5)
    a = ap.parse_args(argv)
    base = Path(a.base).resolve()
    ours = HERE / "hinf_opt" / "_native"
    if ours.is_dir() and (base / "hinf_opt" / "_native").is_dir():
        for so in ours.glob("*.so"):
            if not (base / "hinf_opt" / "_native" / so.name).exists():
                shutil.copy2(so, base / "hinf_opt" / "_native" / so.name)
    print(load())
    runs = {"new": [], "base": []}
    for _ in range(a.reps):
        runs["new"].append(_side(HERE))
        runs["base"].append(_side(base))
    print(f"{'problem':30s} {'declare (ms)':>20s} {'declare + 1st evaluation (ms)':>32s}")
    for name in runs["new"][0]:
        med = {s: np.median([r[name] for r in runs[s]], axis=0) * 1e3 for s in runs}
        print(f"{name:30s} {med['new'][0]:7.1f} vs {med['base'][0]:7.1f} "
              f"({med['new'][0] / med['base'][0]:.2f}x)   {med['new'][1]:7.1f} vs "
              f"{med['base'][1]:7.1f} ({med['new'][1] / med['base'][1]:.2f}x)")
    print(load())
    return 0


if __name__ == "__main__":
    sys.exit(main())
