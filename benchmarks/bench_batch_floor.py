#!/usr/bin/env python3
"""Batched evaluation of whole candidates (objective + every damping ratio, violation, ...)
against the measured floor on the same candidates: the best eigenvalue kernel
(`hinf_opt.compile.native`) on the same loop matrices plus the fused sigma-max kernel alone
(`FusedObjective.objective_batch`), timed alternately in one process; and against the baseline
(main at 2dd7fdc) in a subprocess, alternating.

    python benchmarks/bench_batch_floor.py [--cases smib,wscc_3m9b,eskom_2pss] [--reps 7]
                                          [--jit 1|auto]

One-thread and two-thread figures are separate runs (HINF_OPT_THREADS=1 / 2); the two-thread
floor runs its eigenvalue and objective halves on two threads as well.  Our side runs with
HINF_OPT_JIT=1 (the floor is the compiled kernel); ``--jit auto`` times our side at the default
instead, where problems below 2000 sampled rows (SMIB, 3M9B) keep CasADi's MX rows (the floor
still compiles its kernel for itself).
"""

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _baseline import load, ratio_line, run  # noqa: E402

SIZES = {"smib": 3000, "wscc_3m9b": 3000, "eskom_2pss": 80, "ch3_siso": 300,
         "eskom_pss_gov": 80}

BASE_CODE = r'''
import json, time, numpy as np, hinf_opt as ho
p = ho.cases.load("{case}").problem()
U = np.random.default_rng(0).uniform(size=({N}, p.n_params))
p.evaluate_unit_batch(U)
ts = []
for _ in range({k}):
    t = time.perf_counter(); p.evaluate_unit_batch(U); ts.append((time.perf_counter() - t) / {N})
print(json.dumps(ts))
'''


def child(case, N, reps, threads):
    """Runs inside a subprocess with HINF_OPT_THREADS set: ours vs the floor, alternating."""
    from concurrent.futures import ThreadPoolExecutor

    import hinf_opt as ho
    from hinf_opt.compile import fused, native

    p = ho.cases.load(case).problem()
    U = np.random.default_rng(0).uniform(size=(N, p.n_params))
    p.evaluate_unit_batch(U)  # compiles (HINF_OPT_JIT=1)
    fz = fused.get(p)
    if fz is None:  # --jit auto on a problem the default leaves to the MX rows
        fz = fused.FusedObjective(p)  # the floor's kernel only, not used by our side
    A = np.ascontiguousarray(p.loop_matrices(U))
    pool = ThreadPoolExecutor(max_workers=2)

    def floor():
        if threads == 1:
            native.eigvals(A)
            fz.objective_batch(U)
            return
        h = N // 2
        f1 = pool.submit(native.eigvals, A[h:], threaded=True)
        f2 = pool.submit(fz.objective_batch, U[h:])
        native.eigvals(A[:h], threaded=True)
        fz.objective_batch(U[:h])
        f1.result()
        f2.result()

    ours, fl = [], []
    for _ in range(reps):
        t = time.perf_counter()
        p.evaluate_unit_batch(U)
        ours.append((time.perf_counter() - t) / N)
        t = time.perf_counter()
        floor()
        fl.append((time.perf_counter() - t) / N)
    return ours, fl


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", default="smib,wscc_3m9b,eskom_2pss")
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--jit", default="1", choices=("1", "auto"))
    ap.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        import json

        case, N, reps, th = a.child
        print(json.dumps(child(case, int(N), int(reps), int(th))))
        return
    import json
    import subprocess

    print(load())
    for th in a.threads.split(","):
        env = dict(os.environ, HINF_OPT_THREADS=th, HINF_OPT_JIT=a.jit)
        for case in a.cases.split(","):
            N = SIZES.get(case, 300)
            r = subprocess.run([sys.executable, __file__, "--child", case, str(N), str(a.reps),
                                th], capture_output=True, text=True, env=env, check=True)
            ours, fl = (np.array(x) for x in json.loads(r.stdout.strip().splitlines()[-1]))
            base_ratio = []
            for _ in range(3):  # baseline vs ours, alternating subprocesses
                b = run("base", BASE_CODE.format(case=case, N=N, k=max(1, a.reps // 2)),
                        {"HINF_OPT_THREADS": th})
                n = run("new", BASE_CODE.format(case=case, N=N, k=max(1, a.reps // 2)),
                        {"HINF_OPT_THREADS": th})
                base_ratio.append(np.median(b) / np.median(n))
            print(f"threads {th} HINF_OPT_JIT={a.jit} {case} ({N} candidates): ours {np.median(ours) * 1e6:.1f} us, "
                  f"floor {np.median(fl) * 1e6:.1f} us per candidate; "
                  + ratio_line("ours / floor", ours / fl) + "; "
                  + ratio_line("baseline / ours", base_ratio), flush=True)


if __name__ == "__main__":
    main()
