#!/usr/bin/env python3
"""The compiled eigenvalue kernel (hinf_opt._native._eigvals) against numpy.linalg.eigvals,
side by side in one process, and the cost and effect of native.blas_threads_limited.

    python benchmarks/bench_native.py [--sizes 10 24 50 64 80 100 200 300 500] [--reps 7]
                                      [--work 0.04] [--section kernel loops blas]

kernel: stacks of random dense real matrices and of closed-loop-like ones (lightly damped
companion blocks, sparse coupling, a few dense controller rows and columns) for every size.
Each repetition times every contender once, in rotating order; a ratio is numpy's time over
the kernel's in the same repetition, reported as median [min, max] over repetitions (> 1: the
kernel is faster).  One thread: one Python thread, BLAS limited to one thread (numpy is also
timed with the BLAS library's default threads).  Two threads: the stack split over two Python
threads, as hinf_opt.model.problem does (the kernel releases the GIL; numpy's gufunc does for more
than 500 eigenvalues per call), numpy with one BLAS thread and with the default.

loops: the loop matrices of the five thesis cases (2000 random candidates each), as the batched
damping path builds them.

blas: the enter + exit overhead of blas_threads_limited(1), and numpy eigvals of a
(64, 100, 100) stack run in two Python threads, with and without it.

The kernel is called directly here (also above native.MAX_N, which this benchmark decides).
The machine is shared: state its load with the figures.  Never a timed assertion in a test.
"""

import argparse
import os
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from hinf_opt import blas
from hinf_opt.compile import native

try:
    from hinf_opt._native import _eigvals as kernel
except ImportError:  # pragma: no cover - a build without a C compiler
    kernel = None


def dense(N, n, rng):
    return rng.standard_normal((N, n, n))


def closed_loop_like(N, n, rng):
    """Plant-like block diagonal of companion blocks (machine modes: lightly damped pairs,
    orders 2-6), coupled by sparse weak entries, and a controller part (the last n // 8 states)
    with dense rows and columns; each matrix with its own random entries."""
    out = np.zeros((N, n, n))
    nk = max(1, n // 8)
    npl = n - nk
    for m in range(N):
        A = out[m]
        i = 0
        while i < npl:
            b = min(int(rng.integers(2, 7)), npl - i)
            r = -rng.uniform(0.05, 2.0, size=b) + 1j * rng.uniform(1.0, 12.0, size=b)
            r = np.concatenate([r[: b // 2], r[: b // 2].conj(), r.real[: b % 2]])
            A[i, i:i + b] = -np.real(np.poly(r))[1:]
            A[i + 1:i + b, i:i + b - 1] += np.eye(b - 1)
            i += b
        mask = rng.random((npl, npl)) < 3.0 / n
        A[:npl, :npl] += mask * rng.standard_normal((npl, npl)) * 0.1
        A[npl:, :] = rng.standard_normal((nk, n))  # controller: reads the plant states
        A[:npl, npl:] = rng.standard_normal((npl, nk)) * (rng.random((npl, nk)) < 0.3)
    return out


def run_kernel(M):
    wr, wi = np.empty(M.shape[:2]), np.empty(M.shape[:2])
    kernel.eigvals(M, wr, wi)
    return wr


def split2(pool, fn, M):
    h = M.shape[0] // 2
    f = pool.submit(fn, M[h:])
    fn(M[:h])
    f.result()


def fmt(r):
    r = np.asarray(r)
    return f"{np.median(r):6.2f} [{r.min():.2f}, {r.max():.2f}]"


def bench_kernel(sizes, reps, work, pool):
    rng = np.random.default_rng(0)
    lim = native.blas_threads_limited(1)

    def np1(M):
        with lim:
            np.linalg.eigvals(M)

    def np1_2t(M):
        with lim:
            split2(pool, np.linalg.eigvals, M)

    print("ratio = numpy time / kernel time (median [min, max]); > 1: the kernel is faster")
    print(f"{'kind':>12} {'n':>4} {'N':>5} {'kernel us/mat':>13} | {'1 thread, BLAS 1':>21}"
          f" {'1 thread, BLAS dflt':>21} | {'2 threads, BLAS 1':>21} {'2 thr, BLAS dflt':>21}")
    for kind, gen in (("dense", dense), ("closed-loop", closed_loop_like)):
        for n in sizes:
            N = max(4, int(round(work / (n ** 3 * 1.0e-9 * 12)))) // 2 * 2  # ~work s per call
            M = np.ascontiguousarray(gen(N, n, rng))
            c = {"k1": lambda M=M: run_kernel(M), "n1": lambda M=M: np1(M),
                 "nd": lambda M=M: np.linalg.eigvals(M),
                 "k2": lambda M=M: split2(pool, run_kernel, M), "n2": lambda M=M: np1_2t(M),
                 "nd2": lambda M=M: split2(pool, np.linalg.eigvals, M)}
            for f in c.values():  # warm up
                f()
            t = {k: [] for k in c}
            keys = list(c)
            for r in range(reps):
                for k in keys[r % len(keys):] + keys[:r % len(keys)]:
                    t0 = time.perf_counter()
                    c[k]()
                    t[k].append(time.perf_counter() - t0)
            t = {k: np.array(v) for k, v in t.items()}
            print(f"{kind:>12} {n:>4} {N:>5} {np.median(t['k1']) / N * 1e6:13.1f} | "
                  f"{fmt(t['n1'] / t['k1']):>21} {fmt(t['nd'] / t['k1']):>21} | "
                  f"{fmt(t['n2'] / t['k2']):>21} {fmt(t['nd2'] / t['k2']):>21}", flush=True)


def bench_loops(reps, pool):
    """The thesis loop matrices (as the batched damping path builds them) of every case."""
    import hinf_opt as ho

    lim = native.blas_threads_limited(1)
    print("thesis loops, 2000 candidates each: us per matrix, kernel vs numpy (BLAS 1 thread); "
          "ratio numpy/kernel")
    for case, variant in (("smib", "thesis"), ("ch3_siso", "thesis"),
                          ("wscc_3m9b", "constrained"), ("eskom_2pss", "thesis"),
                          ("eskom_pss_gov", "thesis")):
        p = ho.cases.load(case).problem(variant)
        N = 2000
        U = np.random.default_rng(0).uniform(size=(N, p.n_params))
        M = np.ascontiguousarray(p.loop_matrices(U))

        def np1(M=M):
            with lim:
                np.linalg.eigvals(M)

        c = {"k": lambda M=M: run_kernel(M), "n": np1,
             "k2": lambda M=M: split2(pool, run_kernel, M),
             "n2": lambda M=M: split2(pool, lambda X: np1(X), M)}
        for f in c.values():
            f()
        t = {k: [] for k in c}
        keys = list(c)
        for r in range(reps):
            for k in keys[r % 4:] + keys[:r % 4]:
                t0 = time.perf_counter()
                c[k]()
                t[k].append(time.perf_counter() - t0)
        t = {k: np.array(v) for k, v in t.items()}
        print(f"  {case:>14} n = {M.shape[1]:>3}: kernel {np.median(t['k']) / N * 1e6:6.1f} us, "
              f"numpy {np.median(t['n']) / N * 1e6:6.1f} us: {fmt(t['n'] / t['k'])}; "
              f"2 threads: {fmt(t['n2'] / t['k2'])}", flush=True)


def bench_blas(reps, pool):
    lim = native.blas_threads_limited(1)
    with lim:  # threadpoolctl's library discovery happens once, on first use
        pass
    m = 20000
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        for _ in range(m):
            with lim:
                pass
        ts.append((time.perf_counter() - t0) / m * 1e6)
    print(f"blas_threads_limited(1) enter + exit: {fmt(ts)} us")
    M = np.random.default_rng(1).standard_normal((64, 100, 100))

    def free():
        split2(pool, np.linalg.eigvals, M)

    def limited():
        with lim:
            split2(pool, np.linalg.eigvals, M)

    def serial_limited():
        with lim:
            np.linalg.eigvals(M)

    c = {"free": free, "limited": limited, "serial": serial_limited}
    for f in c.values():
        f()
    t = {k: [] for k in c}
    keys = list(c)
    for r in range(reps):
        for k in keys[r % 3:] + keys[:r % 3]:
            t0 = time.perf_counter()
            c[k]()
            t[k].append(time.perf_counter() - t0)
    t = {k: np.array(v) for k, v in t.items()}
    print("numpy eigvals of a (64, 100, 100) stack, halves on 2 Python threads:")
    print(f"  BLAS default threads {np.median(t['free']) * 1e3:8.1f} ms   "
          f"BLAS limited to 1 {np.median(t['limited']) * 1e3:8.1f} ms   "
          f"ratio default/limited {fmt(t['free'] / t['limited'])}")
    print(f"  (one Python thread, BLAS 1: {np.median(t['serial']) * 1e3:.1f} ms)")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+",
                    default=[10, 24, 50, 64, 80, 100, 200, 300, 500])
    ap.add_argument("--reps", type=int, default=7)
    ap.add_argument("--work", type=float, default=0.04,
                    help="seconds of LAPACK work per call (sets the stack size)")
    ap.add_argument("--section", nargs="+", default=["kernel", "loops", "blas"],
                    choices=["kernel", "loops", "blas"])
    a = ap.parse_args()
    print(f"backend: {native.status()}")
    print(f"numpy {np.__version__}; cores {os.cpu_count()}; load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}; threadpoolctl BLAS: "
          + ", ".join(f"{lib.internal_api} {lib.version} ({lib.num_threads} threads)"
                      for lib in blas._blas_libs()))
    pool = ThreadPoolExecutor(1)
    if "kernel" in a.section:
        if kernel is None:
            print("the compiled kernel is not installed: nothing to compare")
        else:
            bench_kernel(a.sizes, a.reps, a.work, pool)
    if "loops" in a.section and kernel is not None:
        bench_loops(a.reps, pool)
    if "blas" in a.section:
        bench_blas(a.reps, pool)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
