"""TuningProblem: the closed loop built once, symbolically, compiled into CasADi Functions.

Parameters theta (the free parameters of every loop's structure, concatenated) are searched in
unit coordinates u in [0, 1]^p: theta = lo + (hi - lo) u, or log-uniformly between the bounds
where a parameter has ``log_scale``.  Every solver uses the same compiled functions:

* ``sigma2(u)``: squared sigma-max of every channel at every grid frequency (one row), from the
  plant's frequency response (computed once) and the controllers' (the LFT);
* ``objective(u)``: the sampled sigma-max (max over channels and frequencies) and its gradient;
* ``a_loop(u)``: the closed-loop A restricted to plant + controller states (for damping);
* ``a_ctrl(u)``: the block-diagonal controller A (for controller stability);
* ``closed_loop(u)``: the symbolic closed-loop state space (A_cl, B_cl, C_cl, D_cl);
* ``batch(U)``: objective and the A matrices of a whole population at once (CasADi map), with
  damping from batched numpy eigenvalues.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Sequence

import casadi as ca
import numpy as np

from . import native
from .analysis import Channel, ClosedLoop, validate_grid
from .closed_loop import Loop, casadi_ops, lft_state_space, loop_state_mask, reduced_blocks
from .errors import ModelError
from .objectives import CRow, cmat_mul, cmat_solve, damping_of, leverrier, sigma2_rows
from .systems import GeneralizedPlant, _freqresp

__all__ = ["TuningProblem", "Evaluation", "threads"]

_POOL: dict = {}


def threads() -> int:
    """Worker threads for batched evaluation: $HINF_OPT_THREADS, else min(2, cores).  Each
    candidate is computed independently, so results do not depend on the thread count."""
    env = os.environ.get("HINF_OPT_THREADS")
    if env:
        return max(1, int(env))
    return max(1, min(2, os.cpu_count() or 1))


def _executor(n: int):
    """A thread pool owned by this process (a forked child makes its own)."""
    key = (os.getpid(), n)
    if key not in _POOL:
        _POOL[key] = ThreadPoolExecutor(max_workers=n)
    return _POOL[key]


_THREAD_MAP_WORK = 25_000  # CasADi's thread map pays off from candidates x frequencies ~ this
_EIG_CHUNK_MIN = 48  # eigenvalue stacks are split over threads from 2 x this many (measured)


@dataclass
class Evaluation:
    """Numbers for one candidate (theta space)."""

    objective: float
    min_damping: float
    controller_max_real: float
    violation: float
    feasible: bool
    worst_mode: complex | None = None


class TuningProblem:
    """A fixed-structure H-infinity tuning problem over a generalised plant with N loops.

    Parameters
    ----------
    plant : GeneralizedPlant
    loops : sequence of Loop, each with a ``structure``
    channels : sequence of channel specs ((inputs, outputs) or `Channel`)
    grid : frequencies in rad/s, positive and strictly increasing
    min_damping : floor on the closed-loop damping ratio of plant + controller modes, or None
    controller_pole_margin : controller poles must have real part <= -margin
    objective_lower_bound : optional lower bound on the objective (the thesis' "norm >= 1")
    """

    def __init__(self, plant: GeneralizedPlant, loops: Sequence[Loop], channels, grid, *,
                 min_damping: float | None = None, controller_pole_margin: float = 1e-6,
                 objective_lower_bound: float | None = None, name: str = "",
                 variant: str | None = None, x0=None, notes: Sequence[str] = ()):
        self.plant = plant
        self.loops = list(loops)
        self.name = name
        self.variant = variant
        self.notes = list(notes)
        if not self.loops:
            raise ModelError("a tuning problem needs at least one loop")
        for lp in self.loops:
            s = lp.structure
            if s is None:
                raise ModelError(f"loop '{lp.name}' has no controller structure to tune")
            if s.n_inputs != len(lp.measurements) or s.n_outputs != len(lp.controls):
                raise ModelError(
                    f"loop '{lp.name}': structure {type(s).__name__} is {s.n_outputs}x"
                    f"{s.n_inputs} (outputs x inputs) but the loop has {len(lp.controls)} "
                    f"control(s) and {len(lp.measurements)} measurement(s); the structure does "
                    "not fit the loop")
        if isinstance(channels, (Channel, dict)) or (
                isinstance(channels, tuple) and len(channels) == 2 and
                isinstance(channels[0], (str, list, tuple)) and
                not isinstance(channels[0], (Channel, dict))):
            channels = [channels]
        self.channels = [Channel.coerce(c) for c in channels]
        if not self.channels:
            raise ModelError("at least one objective channel is needed")
        for ch in self.channels:  # raises SignalError naming the unknown signal
            plant.exogenous_index(ch.inputs)
            plant.performance_index(ch.outputs)
        self.grid = validate_grid(grid)
        if min_damping is not None:
            min_damping = float(min_damping)
            if not (-1.0 < min_damping < 1.0) or math.isnan(min_damping):
                raise ModelError(f"min_damping must lie in (-1, 1), got {min_damping}")
        self.min_damping = min_damping
        if controller_pole_margin is not None and controller_pole_margin < 0:
            raise ModelError("controller_pole_margin must be >= 0")
        self.controller_pole_margin = controller_pole_margin
        self.objective_lower_bound = objective_lower_bound
        # parameters
        self.param_names = [f"{lp.name}.{n}" for lp in self.loops for n in lp.structure.names]
        self.lower = np.concatenate([lp.structure.lower for lp in self.loops]).astype(float)
        self.upper = np.concatenate([lp.structure.upper for lp in self.loops]).astype(float)
        self.log_scale = np.concatenate([lp.structure.log_scale for lp in self.loops]).astype(bool)
        self.sizes = [lp.structure.n_params for lp in self.loops]
        bad = np.flatnonzero(~(self.lower <= self.upper))
        if bad.size:
            i = bad[0]
            raise ModelError(f"inverted bounds for {self.param_names[i]}: lower "
                             f"{self.lower[i]} > upper {self.upper[i]}")
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            i = int(np.flatnonzero(~(np.isfinite(self.lower) & np.isfinite(self.upper)))[0])
            raise ModelError(f"bounds of {self.param_names[i]} must be finite for tuning")
        self.x0 = self.check_theta(np.concatenate([lp.structure.x0 for lp in self.loops])
                                   if x0 is None else x0, "x0")
        self._build()
        self._maps: dict[int, ca.Function] = {}

    # ----- coordinates ---------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def check_theta(self, theta, what: str = "theta") -> np.ndarray:
        theta = np.asarray(theta, float).ravel()
        if theta.size != self.n_params:
            raise ModelError(f"{what} has {theta.size} entries, the problem has {self.n_params} "
                             f"parameters ({', '.join(self.param_names)})")
        if not np.all(np.isfinite(theta)):
            raise ModelError(f"{what} contains NaN or Inf")
        tol = 1e-12 * np.maximum(1.0, np.abs(self.upper - self.lower))
        out = np.flatnonzero((theta < self.lower - tol) | (theta > self.upper + tol))
        if out.size:
            i = out[0]
            raise ModelError(f"{what}: {self.param_names[i]} = {theta[i]:g} is outside its bounds "
                             f"[{self.lower[i]:g}, {self.upper[i]:g}]")
        return theta

    def _log_parts(self):
        lo = np.where(self.log_scale, np.log10(np.where(self.log_scale, self.lower, 1.0)), 0.0)
        hi = np.where(self.log_scale, np.log10(np.where(self.log_scale, self.upper, 1.0)), 0.0)
        return lo, hi

    def from_unit(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        lin = self.lower + (self.upper - self.lower) * u
        llo, lhi = self._log_parts()
        return np.where(self.log_scale, 10.0 ** (llo + (lhi - llo) * u), lin)

    def to_unit(self, theta) -> np.ndarray:
        theta = np.asarray(theta, float)
        span = np.where(self.upper > self.lower, self.upper - self.lower, 1.0)
        lin = (theta - self.lower) / span
        llo, lhi = self._log_parts()
        lspan = np.where(lhi > llo, lhi - llo, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            lg = (np.log10(np.where(self.log_scale, np.maximum(theta, 1e-300), 1.0)) - llo) / lspan
        return np.clip(np.where(self.log_scale, lg, lin), 0.0, 1.0)

    def split(self, theta) -> list[np.ndarray]:
        theta = np.asarray(theta, float)
        return np.split(theta, np.cumsum(self.sizes)[:-1])

    # ----- symbolic construction -------------------------------------------------------------
    def _build(self):
        p = self.n_params
        u = ca.MX.sym("u", p)
        llo, lhi = self._log_parts()
        lin = ca.DM(self.lower) + ca.DM(self.upper - self.lower) * u
        logv = 10 ** (ca.DM(llo) + ca.DM(lhi - llo) * u)
        mask = ca.DM(self.log_scale.astype(float))
        theta = (1 - mask) * lin + mask * logv
        self._u, self._theta = u, theta
        parts = ca.vertsplit(theta, list(np.concatenate([[0], np.cumsum(self.sizes)]).astype(int)))
        ss = [lp.structure.ss_symbolic(parts[i]) for i, lp in enumerate(self.loops)]
        Ak = ca.diagcat(*[s[0] for s in ss])
        Bk = ca.diagcat(*[s[1] for s in ss])
        Ck = ca.diagcat(*[s[2] for s in ss])
        Dk = ca.diagcat(*[s[3] for s in ss])
        self.n_controller_states = int(Ak.shape[0])
        P = reduced_blocks(self.plant, self.loops)
        self._P = P
        d22_zero = not np.any(P[8])
        A_cl, B_cl, C_cl, D_cl = lft_state_space(casadi_ops(), tuple(ca.DM(m) for m in P),
                                                 Ak, Bk, Ck, Dk, D22_zero=d22_zero)
        self.loop_mask = loop_state_mask(self.plant, self.n_controller_states)
        idx = list(np.flatnonzero(self.loop_mask))
        A_loop = A_cl[idx, idx]
        self.n_loop_states = len(idx)
        # the frequency-domain objective (LFT of the plant's response and the controllers')
        S2 = self._sigma2_vector(parts, P)
        self.n_sigma = int(S2.shape[1])
        f = ca.sqrt(ca.mmax(S2))
        self.sigma2 = ca.Function("sigma2", [u], [S2], ["u"], ["sigma2"])
        self.objective_fn = ca.Function("objective", [u], [f], ["u"], ["f"])
        self.value_and_grad = ca.Function("objective_grad", [u], [f, ca.gradient(f, u)],
                                          ["u"], ["f", "grad"])
        self.a_loop = ca.Function("a_loop", [u], [ca.vec(A_loop)], ["u"], ["a"])
        self.a_ctrl = ca.Function("a_ctrl", [u], [ca.vec(Ak)], ["u"], ["a"])
        self.closed_loop_fn = ca.Function("closed_loop", [u], [A_cl, B_cl, C_cl, D_cl], ["u"],
                                          ["A", "B", "C", "D"])
        self.theta_fn = ca.Function("theta", [u], [theta])
        # batched path: CasADi returns the objective and the (small) controller matrices only;
        # the loop A matrices are assembled in numpy (converting 24x24 DM stacks costs more
        # than the whole objective)
        self._k_shapes = [tuple(m.shape) for m in (Ak, Bk, Ck, Dk)]
        self._batch_outputs = ca.Function(
            "batch1", [u], [ca.vertcat(f, ca.vec(Ak), ca.vec(Bk), ca.vec(Ck), ca.vec(Dk))])
        keep = self.loop_mask[: self.plant.n_states]
        A, B1, B2, C1, C2, D11, D12, D21, D22 = P
        self._loop_plant = (A[np.ix_(keep, keep)], B2[keep], C2[:, keep], D22)
        self._ctrl_blocks = [lp.structure.n_states for lp in self.loops]

    def _controller_response(self, parts):
        """K(j w) of every loop as a block-diagonal matrix of CRow entries (None = 0)."""
        w = self.grid
        jw = 1j * w
        max_deg = max(max(lp.structure.n_states for lp in self.loops), 0) + 1
        pw = np.vstack([jw ** k for k in range(max_deg + 1)])  # (deg+1, nw), lowest power first
        R, I = ca.DM(pw.real), ca.DM(pw.imag)

        def peval(coeffs_low):  # coefficients lowest power first -> CRow
            c = ca.horzcat(*coeffs_low) if isinstance(coeffs_low, list) else coeffs_low
            k = c.shape[1]
            return CRow(ca.mtimes(c, R[:k, :]), ca.mtimes(c, I[:k, :]))

        nu = sum(len(lp.controls) for lp in self.loops)
        ny = sum(len(lp.measurements) for lp in self.loops)
        K = [[None] * ny for _ in range(nu)]
        r0 = c0 = 0
        for i, lp in enumerate(self.loops):
            s = lp.structure
            if hasattr(s, "num_den_function"):
                num, den = s.num_den_function(parts[i])
                num_low = num[:, list(range(num.shape[1] - 1, -1, -1))]
                den_low = den[:, list(range(den.shape[1] - 1, -1, -1))]
                Kij = peval(num_low) / peval(den_low)
                K[r0][c0] = Kij
            else:
                Ak, Bk, Ck, Dk = s.ss_symbolic(parts[i])
                num_low, den_low = leverrier(Ak, Bk, Ck, Dk)
                d = peval([ca.MX(x) if not isinstance(x, (ca.MX, ca.SX)) else x
                           for x in den_low]) if s.n_states else None
                for a in range(s.n_outputs):
                    for b in range(s.n_inputs):
                        coeffs = [m[a, b] for m in num_low]
                        if s.n_states:
                            K[r0 + a][c0 + b] = peval(coeffs) / d
                        else:
                            K[r0 + a][c0 + b] = CRow(coeffs[0] * ca.DM.ones(1, w.size),
                                                     ca.DM.zeros(1, w.size))
            r0 += s.n_outputs
            c0 += s.n_inputs
        return K

    def _plant_response(self, P):
        A, B1, B2, C1, C2, D11, D12, D21, D22 = P
        # plant response once: inputs [w (all); u_loops], outputs [z (all); y_loops]
        return _freqresp(A, np.hstack([B1, B2]), np.vstack([C1, C2]),
                         np.block([[D11, D12], [D21, D22]]), self.grid)

    def _lft_sigma2(self, entry, K, ones, zero):
        """sigma^2 of every channel from plant entries ``entry(i, j)`` (CRow or None for an
        identically zero entry; rows [z; y], columns [w; u]) and the controllers' ``K``.

        Every CRow is a row over the whole grid: one MX operation per element-wise step.  (A
        per-frequency SX function mapped over the grid, JIT-compiled or not, measured 1.3-5x
        slower on these problems.)"""
        gp = self.plant
        nz, nw = gp.n_z, gp.n_w
        ny, nu = len(K[0]) if K else 0, len(K)
        P22 = [[entry(nz + i, nw + j) for j in range(nu)] for i in range(ny)]
        P22K = cmat_mul(P22, K)
        M = [[(ones if i == j else None) for j in range(ny)] for i in range(ny)]
        for i in range(ny):
            for j in range(ny):
                if P22K[i][j] is not None:
                    M[i][j] = (M[i][j] - P22K[i][j]) if M[i][j] is not None else \
                        CRow(0, 0) - P22K[i][j]
        in_cols = sorted({i for ch in self.channels for i in gp.exogenous_index(ch.inputs)})
        P21 = [[entry(nz + i, c) for c in in_cols] for i in range(ny)]
        X = cmat_solve(M, P21)
        KX = cmat_mul(K, X)  # nu x len(in_cols)
        out = []
        for ch in self.channels:
            iw = gp.exogenous_index(ch.inputs)
            iz = gp.performance_index(ch.outputs)
            T = []
            for zi in iz:
                P12 = [[entry(zi, nw + j) for j in range(nu)]]
                term = cmat_mul(P12, [[KX[j][in_cols.index(c)] for c in iw] for j in range(nu)])
                row = []
                for a, c in enumerate(iw):
                    p11 = entry(zi, c)
                    t = term[0][a]
                    row.append(p11 if t is None else (t if p11 is None else p11 + t))
                T.append(row)
            out.append(zero if all(x is None for r in T for x in r) else sigma2_rows(T))
        return out

    def _sigma2_vector(self, parts, P):
        """Vector mode: every operation acts on a row over the whole grid (MX)."""
        Pw = self._plant_response(P)
        w = self.grid

        def entry(i, j):
            x = Pw[:, i, j]
            if not np.any(x):
                return None
            return CRow(ca.DM(x.real.reshape(1, -1)), ca.DM(x.imag.reshape(1, -1)))

        K = self._controller_response(parts)
        ones = CRow(ca.DM.ones(1, w.size), ca.DM.zeros(1, w.size))
        rows = self._lft_sigma2(entry, K, ones, ca.DM.zeros(1, w.size))
        return ca.horzcat(*rows)

    # ----- numeric evaluation ---------------------------------------------------------------
    def objective(self, theta) -> float:
        """Sampled sigma-max (max over channels and grid) at theta."""
        return float(self.objective_fn(self.to_unit(self.check_theta(theta))))

    def sigma_rows(self, theta) -> np.ndarray:
        """sigma-max per channel per frequency, shape (n_channels, n_grid)."""
        s2 = np.asarray(self.sigma2(self.to_unit(self.check_theta(theta)))).ravel()
        return np.sqrt(np.maximum(s2, 0)).reshape(len(self.channels), -1)

    def closed_loop_ss(self, theta):
        A, B, C, D = self.closed_loop_fn(self.to_unit(self.check_theta(theta)))
        return tuple(np.asarray(m) for m in (A, B, C, D))

    def loop_eigenvalues(self, theta) -> np.ndarray:
        a = np.asarray(self.a_loop(self.to_unit(self.check_theta(theta)))).ravel()
        n = self.n_loop_states
        return np.linalg.eigvals(a.reshape(n, n, order="F"))

    def controller_poles(self, theta) -> np.ndarray:
        a = np.asarray(self.a_ctrl(self.to_unit(self.check_theta(theta)))).ravel()
        n = self.n_controller_states
        return np.linalg.eigvals(a.reshape(n, n, order="F")) if n else np.zeros(0, complex)

    def batch_map(self, n: int) -> ca.Function:
        if n not in self._maps:
            nt = threads()
            self._maps[n] = (self._batch_outputs.map(n, "thread", nt)
                             if nt > 1 and n > 1 and n * self.grid.size >= _THREAD_MAP_WORK
                             else self._batch_outputs.map(n, "serial"))
            if len(self._maps) > 8:  # keep a few population sizes only
                self._maps.pop(next(iter(self._maps)))
        return self._maps[n]

    def evaluate_unit_batch(self, U: np.ndarray) -> dict:
        """Objective, min damping, controller stability and violation for many unit points.

        ``U`` has shape (N, p).  One CasADi map call for the objective and the controller
        matrices, then the loop matrices and their eigenvalues in numpy, in chunks over the
        worker threads; no per-candidate Python loop.
        """
        U = np.atleast_2d(np.asarray(U, float))
        N = U.shape[0]
        f, Ks = self._split_batch(np.asarray(self.batch_map(N)(U.T)), N)
        finite = np.all(np.isfinite(np.concatenate([k.reshape(N, -1) for k in Ks], axis=1)),
                        axis=1) & np.isfinite(f)
        mind = np.full(N, -np.inf)
        if finite.any():
            mind[finite] = self._min_damping([k[finite] for k in Ks])
        kre = self._controller_max_real(Ks[0])
        viol = self._violation(f, mind, kre)
        f = np.where(finite, f, np.inf)
        return {"objective": f, "min_damping": mind, "controller_max_real": kre,
                "violation": viol}

    def _split_batch(self, out: np.ndarray, N: int):
        """Objective row and the controller matrix stacks (Ak, Bk, Ck, Dk) of a map output."""
        Ks, k = [], 1
        for r, c in self._k_shapes:  # CasADi vec() is column-major
            Ks.append(out[k:k + r * c].T.reshape(N, c, r).transpose(0, 2, 1))
            k += r * c
        return out[0], Ks

    def _min_damping(self, Ks) -> np.ndarray:
        """Smallest damping ratio of the loop modes for a stack of (finite) controllers: loop
        matrices and their eigenvalues (the compiled kernel, else LAPACK; both release the
        GIL) in one chunk per thread."""
        N = Ks[0].shape[0]
        n = threads()

        def chunk(ks, threaded=False):
            lam = native.eigvals(self._assemble(self._loop_plant, *ks), threaded=threaded)
            return np.min(damping_of(lam), axis=1)

        if n == 1 or N < 2 * _EIG_CHUNK_MIN:
            return chunk(Ks)
        # the calling thread takes the first chunk itself: one hand-off fewer
        cuts = np.array_split(np.arange(N), n)
        parts = [[k[c[0]:c[-1] + 1] for k in Ks] for c in cuts]
        futures = [_executor(n - 1).submit(chunk, ks, True) for ks in parts[1:]]
        return np.concatenate([chunk(parts[0], True)] + [f.result() for f in futures])

    @staticmethod
    def _assemble(plant, Ak, Bk, Ck, Dk) -> np.ndarray:
        """Closed-loop A on plant + controller states for a stack of controllers (numpy);
        products with the few loop signals are written as sums of broadcast outer products,
        which numpy does several times faster than stacked matmul at these sizes."""
        A, B2, C2, D22 = plant
        N = Ak.shape[0]
        n, nk = A.shape[0], Ak.shape[1]
        if not np.any(D22):
            Y_x, Y_k = np.broadcast_to(C2, (N,) + C2.shape), None
        else:
            Q = np.eye(D22.shape[0])[None] - D22[None] @ Dk
            Y_x = np.linalg.solve(Q, np.broadcast_to(C2, (N,) + C2.shape))
            Y_k = np.linalg.solve(Q, D22[None] @ Ck)
        U_x = Dk @ Y_x  # (N, m, n)
        U_k = Ck if Y_k is None else Ck + Dk @ Y_k
        out = np.empty((N, n + nk, n + nk))
        top = out[:, :n, :]
        top[:, :, :n] = A
        top[:, :, n:] = 0.0
        for j in range(B2.shape[1]):
            b = B2[None, :, j, None]
            top[:, :, :n] += b * U_x[:, j, None, :]
            top[:, :, n:] += b * U_k[:, j, None, :]
        bot = out[:, n:, :]
        bot[:, :, n:] = Ak if Y_k is None else Ak + Bk @ Y_k
        if Y_k is None:
            bot[:, :, :n] = 0.0
            for j in range(C2.shape[0]):
                bot[:, :, :n] += Bk[:, :, j, None] * C2[None, None, j, :]
        else:
            bot[:, :, :n] = Bk @ Y_x
        return out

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
            r = np.full(N, np.inf)
            if nb == 1:
                r[ok] = blk[ok, 0, 0]
            elif nb == 2:
                tr = blk[ok, 0, 0] + blk[ok, 1, 1]
                det = blk[ok, 0, 0] * blk[ok, 1, 1] - blk[ok, 0, 1] * blk[ok, 1, 0]
                disc = tr * tr / 4 - det
                r[ok] = tr / 2 + np.sqrt(np.maximum(disc, 0.0))
            elif ok.any():
                r[ok] = np.max(native.eigvals(blk[ok]).real, axis=1)
            kre = np.maximum(kre, r)
        return kre

    def evaluate_batch(self, thetas: np.ndarray) -> dict:
        thetas = np.atleast_2d(np.asarray(thetas, float))
        return self.evaluate_unit_batch(self.to_unit(thetas))

    def _violation(self, f, mind, kre):
        v = np.zeros_like(np.asarray(f, float))
        if self.min_damping is not None:
            v = v + np.maximum(0.0, self.min_damping - mind)
        else:  # stability of the loop is always required
            v = v + np.maximum(0.0, -mind)
        if self.controller_pole_margin is not None:
            v = v + np.maximum(0.0, kre + self.controller_pole_margin)
        if self.objective_lower_bound is not None:
            v = v + np.maximum(0.0, self.objective_lower_bound - f)
        v = np.where(np.isfinite(v), v, np.inf)
        return v

    def evaluate(self, theta) -> Evaluation:
        theta = self.check_theta(theta)
        r = self.evaluate_batch(theta[None])
        lam = self.loop_eigenvalues(theta)
        zeta = damping_of(lam)
        worst = complex(lam[int(np.argmin(zeta))]) if lam.size else None
        v = float(r["violation"][0])
        return Evaluation(float(r["objective"][0]), float(r["min_damping"][0]),
                          float(r["controller_max_real"][0]), v, v <= 1e-6, worst)

    # ----- constraint callbacks (shared by IPOPT) --------------------------------------------
    def mode_constraint(self, which: str = "loop", zeta: float | None = None, *,
                        ratio: bool = False, fd_hessian: bool = True):
        """u -> sorted mode constraints (plant + controller modes, or controller poles)."""
        from .objectives import ModeConstraint

        u = ca.MX.sym("u", self.n_params)
        if which == "loop":
            fun, n = self.a_loop, self.n_loop_states
            zeta = (self.min_damping if self.min_damping is not None else 0.0) if zeta is None \
                else zeta
            shift = 0.0
        else:
            fun, n = self.a_ctrl, self.n_controller_states
            zeta, shift = 0.0, self.controller_pole_margin or 0.0
            if n == 0:
                return None
        jac = ca.Function(f"{fun.name()}_jac", [u], [ca.jacobian(fun(u), u)])
        return ModeConstraint(f"modes_{which}", fun, jac, n, zeta, shift, ratio, fd_hessian)

    # ----- controllers and reports --------------------------------------------------------
    def controllers(self, theta) -> list:
        """One `control` system per loop (TransferFunction for SISO structures)."""
        out = []
        for lp, th in zip(self.loops, self.split(self.check_theta(theta))):
            out.append(lp.structure.tf(th) if hasattr(lp.structure, "num_den") else
                       lp.structure.to_control(th))
        return out

    def controller_dicts(self, theta) -> list[dict]:
        out = []
        for lp, th in zip(self.loops, self.split(self.check_theta(theta))):
            s = lp.structure
            d = {"loop": lp.name, "structure": type(s).__name__,
                 "parameters": dict(zip(s.names, map(float, th)))}
            if hasattr(s, "num_den"):
                num, den = s.num_den(th)
                d.update(num=[float(x) for x in num], den=[float(x) for x in den],
                         text=s.describe(th))
            else:
                A, B, C, D = s.ss(th)
                d.update(A=A.tolist(), B=B.tolist(), C=C.tolist(), D=D.tolist())
            out.append(d)
        return out

    def numeric_closed_loop(self, theta) -> ClosedLoop:
        """The independent numeric closed loop (analysis path) for the controllers at theta."""
        ks = []
        for lp, th in zip(self.loops, self.split(self.check_theta(theta))):
            ks.append(tuple(lp.structure.ss(th)))
        return ClosedLoop(self.plant, self.loops, ks)

    def report(self, theta) -> dict:
        """Objective on the grid, exact and band-limited H-inf norms, damping, feasibility."""
        theta = self.check_theta(theta)
        ev = self.evaluate(theta)
        cl = self.numeric_closed_loop(theta)
        out = {"objective": ev.objective, "min_damping": ev.min_damping,
               "controller_max_real": ev.controller_max_real, "violation": ev.violation,
               "feasible": ev.feasible,
               "worst_mode": None if ev.worst_mode is None else [ev.worst_mode.real,
                                                                  ev.worst_mode.imag]}
        if cl.is_stable():
            r = cl.hinf_norm(self.channels)
            rb = cl.hinf_norm(self.channels, band=(float(self.grid[0]), float(self.grid[-1])))
            out.update(hinf_exact=r.value, peak_frequency=r.peak_frequency, hinf_band=rb.value,
                       band_peak_frequency=rb.peak_frequency)
        else:
            out.update(hinf_exact=float("inf"), peak_frequency=None, hinf_band=float("inf"),
                       band_peak_frequency=None)
        out["unmet"] = self.unmet_constraints(theta, ev)
        return out

    def unmet_constraints(self, theta, ev: Evaluation | None = None) -> list[str]:
        ev = ev or self.evaluate(theta)
        msgs = []
        if self.min_damping is not None and ev.min_damping < self.min_damping - 1e-6:
            m = ev.worst_mode
            msgs.append(f"damping floor {self.min_damping:g} not met: mode {m.real:.4g}"
                        f"{m.imag:+.4g}j has damping {ev.min_damping:.4g}")
        elif self.min_damping is None and ev.min_damping <= 0:
            msgs.append(f"closed loop unstable: mode {ev.worst_mode:.4g}")
        if self.controller_pole_margin is not None and \
                ev.controller_max_real > -self.controller_pole_margin + 1e-6:
            msgs.append(f"controller pole with real part {ev.controller_max_real:.4g} > "
                        f"-{self.controller_pole_margin:g}")
        if self.objective_lower_bound is not None and \
                ev.objective < self.objective_lower_bound - 1e-6:
            msgs.append(f"objective {ev.objective:.4g} below its lower bound "
                        f"{self.objective_lower_bound:g}")
        return msgs

    def make_result(self, theta, *, solver: str, status: str, message: str, evaluations: int,
                    wall_time_s: float, seed=None, settings=None, history=None, extra=None):
        """The common `Result` for a final design (exact norms computed here)."""
        from .result import Result

        theta = self.check_theta(np.clip(theta, self.lower, self.upper))
        rep = self.report(theta)
        return Result(
            solver=solver, status=status, message=message, problem=self.name,
            variant=self.variant, names=list(self.param_names), theta=theta.tolist(),
            controllers=self.controller_dicts(theta), objective=rep["objective"],
            hinf_exact=rep["hinf_exact"], peak_frequency=rep["peak_frequency"],
            hinf_band=rep["hinf_band"], band_peak_frequency=rep["band_peak_frequency"],
            min_damping=rep["min_damping"], feasible=bool(rep["feasible"]),
            violation=rep["violation"], unmet=rep["unmet"], evaluations=int(evaluations),
            wall_time_s=float(wall_time_s), seed=seed,
            settings={"problem": self.settings(), "solver": settings or {}},
            history=history or [], extra=extra or {})

    def settings(self) -> dict:
        return {"problem": self.name, "variant": self.variant,
                "min_damping": self.min_damping,
                "controller_pole_margin": self.controller_pole_margin,
                "objective_lower_bound": self.objective_lower_bound,
                "grid": {"n": int(self.grid.size), "min": float(self.grid[0]),
                         "max": float(self.grid[-1])},
                "channels": [{"inputs": list(c.inputs), "outputs": list(c.outputs)}
                             for c in self.channels],
                "parameters": self.param_names,
                "lower": self.lower.tolist(), "upper": self.upper.tolist(),
                "log_scale": self.log_scale.tolist(),
                "structures": {lp.name: lp.structure.to_dict() for lp in self.loops}}

    def __repr__(self):
        return (f"TuningProblem({self.name or 'unnamed'}{'/' + self.variant if self.variant else ''}"
                f": {self.n_params} parameters, {len(self.channels)} channel(s), "
                f"{self.grid.size} frequencies, min_damping={self.min_damping})")

