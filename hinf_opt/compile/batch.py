"""Batched evaluation of a whole population of candidates (PBIL, CMA-ES, DE, multistart
screening): objective, constraint violation, damping, controller stability.

One CasADi map over the candidates returns the objective, the norm-constraint values, the
controller matrices and their pole conditions; the loop matrices of every model are then
assembled in numpy (the package's one LFT over stacks) and their eigenvalues computed by the
compiled kernel (`hinf_opt.compile.native`) or LAPACK, in chunks over the worker threads.  Each candidate
is computed on its own, so results do not depend on the thread count.

How the violation is counted (a sum over terms, so that Deb's feasibility rules can rank
infeasible candidates): per model, each mode violates once: by its damping shortfall
``max(0, zeta_min - zeta(l))`` under the Damping terms that cover it if that is positive, else
by how far it lies past the stability margin ``max(0, Re(l) + margin)``; the model's share is the
worst mode's.  Norm constraints add ``max(0, value - gamma)``, the controllers
``max(0, max Re(pole) + margin)``.  An ill-posed or non-finite candidate has infinite violation.
"""

from __future__ import annotations

import contextlib
import os
from concurrent.futures import ThreadPoolExecutor

import casadi as ca
import numpy as np

from .. import config
from . import fused, native
from .callbacks import BufferedFunction
from ..model.closed_loop import NUMPY_OPS, lft
from .modes import damping_of

__all__ = ["BatchEvaluator", "threads", "blas_threads_limited"]

_POOL: dict = {}
_THREAD_MAP_WORK = 25_000  # CasADi's thread map pays off from candidates x frequencies ~ this
FUSED_MIN_BATCH = 8  # the first batch of this many candidates compiles the fused kernel
_FUSED_THREAD_WORK = 200_000  # candidates x frequencies from which the fused kernel is split
_EIG_CHUNK_MIN = 48  # eigenvalue stacks are split over threads from 2 x this many (measured)


def blas_threads_limited():
    """A context in which BLAS/LAPACK (OpenBLAS) use one thread, around the package's LAPACK
    work on matrices above the compiled kernel's size: OpenBLAS's threads contend with the
    package's own worker threads (measured n = 100: 68x slower).  `native.blas_threads_limited`
    (threadpoolctl; re-entrant and safe across threads)."""
    return native.blas_threads_limited(1)


def threads() -> int:
    """Worker threads for batched evaluation: the ``threads`` setting (`hinf_opt.config`,
    $HINF_OPT_THREADS), else min(2, cores)."""
    n = config.threads_setting()
    return n if n is not None else max(1, min(2, os.cpu_count() or 1))


def _executor(n: int):
    """A thread pool owned by this process (a forked child makes its own)."""
    key = (os.getpid(), n)
    if key not in _POOL:
        _POOL[key] = ThreadPoolExecutor(max_workers=n)
    return _POOL[key]


class BatchEvaluator:
    """Evaluates unit-coordinate candidates of a compiled problem in batches."""

    def __init__(self, problem):
        self.problem = problem
        sym = problem.symbolic
        u = sym.u
        self._k_shapes = [tuple(m.shape) for m in (sym.Ak, sym.Bk, sym.Ck, sym.Dk)]
        outs = [problem._objective_expr]
        self.n_norms = len(problem.norm_exprs)
        outs += problem.norm_exprs
        outs += [ca.vec(m) for m in (sym.Ak, sym.Bk, sym.Ck, sym.Dk)]
        self._batch_outputs = ca.Function("batch1", [u], [ca.vertcat(*outs)])
        self._maps: dict[int, BufferedFunction] = {}
        self._serial_only = sym.has_callbacks
        self._grid_work = max([t.grid.size for t in problem.objective_terms], default=1)
        self.models = []
        for m in problem.models:
            blocks = problem.loop_static_blocks(m)
            self.models.append((m, blocks, problem.mode_specs_batch(m.name)))
        self._ctrl_blocks = [lp.structure.n_states for lp in problem.loops]
        self.controller_margin = problem.controller_margin
        self._custom = problem.custom_fn()[0]  # the `Constraint` subclasses' rows, or None
        self._custom_maps: dict = {}

    def batch_map(self, n: int) -> ca.Function:
        return self._buffered_map(n).F

    def _buffered_map(self, n: int) -> BufferedFunction:
        """The map over ``n`` candidates, called through CasADi function buffers."""
        if n not in self._maps:
            nt = threads()
            use_threads = (nt > 1 and n > 1 and not self._serial_only and
                           n * self._grid_work >= _THREAD_MAP_WORK)
            self._maps[n] = BufferedFunction(self._batch_outputs.map(n, "thread", nt)
                                             if use_threads
                                             else self._batch_outputs.map(n, "serial"))
            if len(self._maps) > 8:  # keep a few population sizes only
                self._maps.pop(next(iter(self._maps)))
        return self._maps[n]

    def _call_map(self, U: np.ndarray) -> np.ndarray:
        """``batch_map(N)(U.T)`` as a numpy (outputs, N) array, through CasADi function
        buffers (`BufferedFunction`: no DM conversions either way, 70 us less per SMIB batch
        of 30; the same values).  (N, p) row-major is the map's (p, N) column-major input."""
        return self._buffered_map(U.shape[0])(np.ascontiguousarray(U, dtype=float))

    def _split(self, out: np.ndarray, N: int):
        f = out[0]
        norms = out[1:1 + self.n_norms]
        Ks, k = [], 1 + self.n_norms
        for r, c in self._k_shapes:  # CasADi vec() is column-major
            Ks.append(out[k:k + r * c].T.reshape(N, c, r).transpose(0, 2, 1))
            k += r * c
        return f, norms, Ks

    def candidate_outputs(self, U: np.ndarray):
        """(1 + norms + controller entries, N): objective, norm values, vec(Ak, Bk, Ck, Dk) of
        every candidate, from the compiled fused kernel (`hinf_opt.compile.fused`; chunks over the
        worker threads) or else CasADi's map; and {model index: (N, n, n) loop matrices} where
        the compiled kernel assembled them."""
        N = U.shape[0]
        fz = fused.get(self.problem, build=N >= FUSED_MIN_BATCH)
        if fz is None:
            return self._call_map(U), {}
        nt = threads()
        if nt == 1 or N < 2 or N * self._grid_work < _FUSED_THREAD_WORK:
            out, loops = fz.batch(U)
        else:
            cuts = np.array_split(np.arange(N), min(nt, N))
            futures = [_executor(nt - 1).submit(fz.batch, U[c[0]:c[-1] + 1]) for c in cuts[1:]]
            parts = [fz.batch(U[cuts[0][0]:cuts[0][-1] + 1])] + [fu.result() for fu in futures]
            out = np.concatenate([x[0] for x in parts])
            loops = {mi: np.concatenate([x[1][mi] for x in parts]) for mi in parts[0][1]}
        return out.T, loops

    def evaluate(self, U: np.ndarray) -> dict:
        """``U`` (N, p) unit coordinates -> dict of (N,) arrays: objective, violation,
        min_damping (over every model's loop modes), max_real (largest real part of a loop mode),
        controller_max_real, ill_posed (bool)."""
        U = np.atleast_2d(np.asarray(U, float))
        N = U.shape[0]
        out, loops = self.candidate_outputs(U)
        f, norms, Ks = self._split(out, N)
        finite = np.all(np.isfinite(np.concatenate([k.reshape(N, -1) for k in Ks], axis=1)),
                        axis=1) & np.isfinite(f)
        mind = np.full(N, np.inf)
        maxre = np.full(N, -np.inf)
        mode_v = np.zeros(N)
        ill = np.zeros(N, bool)
        for mi, (_m, blocks, specs) in enumerate(self.models):
            md, mr, v, bad = self._modes(blocks, specs, Ks, finite, loops.get(mi))
            mind = np.minimum(mind, md)
            maxre = np.maximum(maxre, mr)
            mode_v = mode_v + v
            ill |= bad
        mind = np.where(np.isfinite(mind) | (mind < 0), mind, 1.0)  # no loop modes at all
        kre = self._controller_max_real(Ks[0])
        viol = mode_v.copy()
        if self.controller_margin is not None:
            viol = viol + np.maximum(0.0, kre + self.controller_margin)
        if self._custom is not None:  # the `Constraint` subclasses: sum of positive parts
            if N not in self._custom_maps:
                if len(self._custom_maps) > 8:
                    self._custom_maps.pop(next(iter(self._custom_maps)))
                self._custom_maps[N] = self._custom.map(N, "serial")
            C = np.asarray(self._custom_maps[N](U.T), float).reshape(-1, N)
            viol = viol + np.where(np.all(np.isfinite(C), axis=0),
                                   np.sum(np.maximum(C, 0.0), axis=0), np.inf)
        nbv = np.zeros(N)  # the norm bounds' part, apart (exact terms replace it)
        for j, nb in enumerate(self.problem.norm_bounds):
            val = norms[j]
            part = (np.maximum(0.0, val - nb.upper) if nb.upper is not None else
                    np.maximum(0.0, nb.lower - val))
            viol = viol + part
            nbv = nbv + part
        bad = ~finite | ill
        viol = np.where(np.isfinite(viol) & ~bad, viol, np.inf)
        f = np.where(bad, np.inf, f)
        mind = np.where(bad, -np.inf, mind)
        return {"objective": f, "violation": viol, "min_damping": mind, "max_real": maxre,
                "controller_max_real": kre, "ill_posed": ill, "norm_violation": nbv}

    def loop_matrices(self, U: np.ndarray, model: int = 0) -> np.ndarray:
        """The (N, n, n) loop matrices of a model for unit points U (the batched path)."""
        U = np.atleast_2d(np.asarray(U, float))
        N = U.shape[0]
        out, loops = self.candidate_outputs(U)
        if model in loops:
            return loops[model]
        _, _, Ks = self._split(out, N)
        return self._assemble(self.models[model][1], *Ks)

    # ----- modes ----------------------------------------------------------------------------
    def _modes(self, blocks, specs, Ks, finite, loops=None):
        """Per candidate: min damping, max real part, mode violation, ill-posed flag
        (``loops``: the loop matrices when the compiled kernel assembled them)."""
        N = Ks[0].shape[0]
        md = np.full(N, -np.inf)
        mr = np.full(N, np.inf)
        v = np.full(N, np.inf)
        ill = np.zeros(N, bool)
        idx = np.flatnonzero(finite)
        if idx.size == 0:
            return md, mr, v, ill
        ks = [k[idx] for k in Ks]
        if loops is not None:
            ks = [loops[idx] if idx.size < N else loops]
        n = threads()

        def chunk(kc, threaded=False):
            A = kc[0] if loops is not None else self._assemble(blocks, *kc)
            lam = native.eigvals(A, threaded=threaded) if A.shape[1] else \
                np.zeros((A.shape[0], 0), complex)
            return _mode_numbers(lam, specs)

        big = blocks[0].shape[0] > native.MAX_N  # LAPACK (threaded BLAS) does these
        with blas_threads_limited() if big else contextlib.nullcontext():
            if n == 1 or idx.size < 2 * _EIG_CHUNK_MIN:
                res = chunk(ks)
            else:  # the calling thread takes the first chunk itself: one hand-off fewer
                cuts = np.array_split(np.arange(idx.size), n)
                parts = [[k[c[0]:c[-1] + 1] for k in ks] for c in cuts]
                futures = [_executor(n - 1).submit(chunk, p, True) for p in parts[1:]]
                rs = [chunk(parts[0], True)] + [fu.result() for fu in futures]
                res = tuple(np.concatenate([r[i] for r in rs]) for i in range(4))
        md[idx], mr[idx], v[idx], ill[idx] = res
        return md, mr, v, ill

    @staticmethod
    def _assemble(blocks, Ak, Bk, Ck, Dk) -> np.ndarray:
        """Loop matrices of a stack of controllers: the package's LFT on numpy stacks."""
        M11, M12, M21, M22, m22_zero = blocks
        nk, N = Ak.shape[-1], Ak.shape[0]
        Kt = np.empty((N, nk + Ck.shape[1], nk + Bk.shape[2]))  # [[Ak, Bk], [Ck, Dk]]
        Kt[:, :nk, :nk], Kt[:, :nk, nk:], Kt[:, nk:, :nk], Kt[:, nk:, nk:] = Ak, Bk, Ck, Dk
        return np.broadcast_to(lft(NUMPY_OPS, M11, M12, M21, M22, Kt, M22_zero=m22_zero),
                               (Ak.shape[0],) + M11.shape)

    def _controller_max_real(self, Ak) -> np.ndarray:
        """Largest real part of the controller poles, per candidate (block by block)."""
        N = Ak.shape[0]
        kre = np.full(N, -np.inf)
        i = 0
        for nb in self._ctrl_blocks:
            if nb == 0:
                continue
            blk = Ak[:, i:i + nb, i:i + nb]
            i += nb
            ok = np.all(np.isfinite(blk.reshape(N, -1)), axis=1)
            every = bool(ok.all())  # the usual case: no masking needed
            b = blk if every else blk[ok]
            if nb == 1:
                rk = b[:, 0, 0]
            elif nb == 2:
                tr = b[:, 0, 0] + b[:, 1, 1]
                det = b[:, 0, 0] * b[:, 1, 1] - b[:, 0, 1] * b[:, 1, 0]
                disc = tr * tr / 4 - det
                rk = tr / 2 + np.sqrt(np.maximum(disc, 0.0))
            else:
                rk = np.max(native.eigvals(b).real, axis=1) if b.shape[0] else np.zeros(0)
            if every:
                r = rk
            else:
                r = np.full(N, np.inf)
                r[ok] = rk
            kre = np.maximum(kre, r)
        return kre


def _mode_numbers(lam: np.ndarray, specs):
    """From a (N, n) eigenvalue stack: min damping, max real part, mode violation (see module
    docstring) and an ill-posed/non-finite flag."""
    N = lam.shape[0]
    mask = getattr(specs, "mask", None)  # held modes (hinf_opt.compile.structural_modes)
    if mask is not None:
        lam = mask.neutral(lam)
    bad = ~np.all(np.isfinite(lam), axis=1)
    if lam.shape[1] == 0:
        z = np.zeros(N)
        return np.full(N, np.inf), np.full(N, -np.inf), z, bad
    if bad.any():
        lam = np.where(np.isfinite(lam), lam, 0.0)
    zeta = damping_of(lam)
    D = S = None  # zeros until a term adds to them (each term's part is >= 0 or NaN)
    for kind, a, b in specs:
        if kind == "damping":
            zmin, band = a, b
            short = np.maximum(0.0, zmin - zeta)
            if band is not None:
                aim = np.abs(lam.imag)
                short = np.where((aim >= band[0]) & (aim <= band[1]), short, 0.0)
            D = short if D is None else np.maximum(D, short)
        else:  # stability margin
            part = np.maximum(0.0, lam.real + a)
            S = part if S is None else np.maximum(S, part)
    if D is None:
        v = np.max(S, axis=1) if S is not None else np.zeros(N)
    else:
        v = np.max(np.where(D > 0, D, 0.0 if S is None else S), axis=1)
    return np.min(zeta, axis=1), np.max(lam.real, axis=1), v, bad
