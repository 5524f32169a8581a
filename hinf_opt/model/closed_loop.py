"""The closed loop of a generalised plant with N controllers, written once.

Every closed loop in the package, numeric or symbolic, in the time or the frequency domain, for
one controller or a stack of them, is the lower linear fractional transformation

    Fl(M, K) = M11 + M12 K (I - M22 K)^-1 M21

computed by `lft` against a small set of array operations (`Ops`): numpy (real or complex,
broadcasting over stacks of candidates), CasADi (the symbolic closed loop that tuning
differentiates) and rows of complex numbers over a frequency grid (`objectives.CROW_OPS`).

* In the frequency domain ``M = P(jw)`` and ``K = K(jw)``.
* In state space the same formula closes the loop on the *system matrices*: with the controller
  ``[xk'; u] = [[Ak, Bk], [Ck, Dk]] [xk; y]`` as a static gain on the signals ``[xk; y]``, the
  closed-loop matrix ``[[A_cl, B_cl], [C_cl, D_cl]]`` (states ``[x; xk]``, input ``w``, output
  ``z``) is ``Fl(M, Ktilde)`` with the static plant `state_space_blocks` builds.

Loops are ``u[controls] += K(s) y[measurements]`` on the generalised plant (positive feedback in
the standard LFT form).  Several loops are stacked into one block-diagonal controller; two loops
may share a measurement, and loops driving the same control input add up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ..errors import IllPosedLoopError, ModelError
from .systems import GeneralizedPlant

__all__ = ["Loop", "Ops", "NUMPY_OPS", "casadi_ops", "lft", "state_space_blocks",
           "closed_loop_state_space", "selectors", "reduced_blocks", "check_well_posed"]


@dataclass(frozen=True)
class Loop:
    """One controller: from named measurements to named control inputs of a generalised plant.

    ``structure`` is the controller parameterisation to tune (`hinf_opt.model.structures`); a
    python-control `StateSpace`/`TransferFunction` (or anything `analysis.controller_ss` reads)
    given as ``structure`` is a fixed, untuned controller (`structures.Fixed`).  Analysis of given
    controllers does not need a structure.
    """

    measurements: tuple[str, ...]
    controls: tuple[str, ...]
    name: str = "K"
    structure: Any = field(default=None, compare=False)

    def __post_init__(self):
        from .systems import signal_names

        for attr in ("measurements", "controls"):
            object.__setattr__(self, attr,
                               signal_names(getattr(self, attr), f"loop '{self.name}' {attr}"))
        if not isinstance(self.name, str) or not self.name:
            raise ModelError(f"a loop name must be a non-empty string, got {self.name!r}")
        s = self.structure
        if s is not None and not hasattr(s, "ss_symbolic"):
            from .structures import Fixed

            object.__setattr__(self, "structure", Fixed(s))

    def with_structure(self, structure) -> "Loop":
        return Loop(self.measurements, self.controls, self.name, structure)


# ---------------------------------------------------------------------------------------------
# the array operations and the one LFT
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Ops:
    """The array operations `lft` needs: ``mul(a, b)`` (matrix product), ``add``, ``sub``,
    ``solve(M, R)`` (M^-1 R), ``eye(n)``; ``blocks(rows)`` assembles a block matrix from a list of
    block rows and ``part(X, rows, cols)`` takes a sub-block (slices)."""

    mul: Callable
    add: Callable
    sub: Callable
    solve: Callable
    eye: Callable
    blocks: Callable
    part: Callable


def _np_mul(a, b):
    """Matrix product that broadcasts over leading (candidate) axes.  A product of a stack with
    a small inner dimension is written as a sum of broadcast outer products, which numpy does
    several times faster than stacked matmul at these sizes (measured: 4.4 -> 1.7 us per
    candidate on the 3M9B loop matrices)."""
    a = np.asarray(a)
    b = np.asarray(b)
    k = a.shape[-1]
    if (a.ndim > 2 or b.ndim > 2) and 0 < k <= 4:
        out = a[..., :, 0, None] * b[..., None, 0, :]
        for j in range(1, k):
            out = out + a[..., :, j, None] * b[..., None, j, :]
        return out
    return a @ b


def _np_solve(M, R):
    """M^-1 R for a matrix or a stack; singular members of a stack give NaN instead of
    aborting the whole stack (one ill-posed candidate must not kill a batch)."""
    M = np.asarray(M)
    R = np.broadcast_to(R, M.shape[:-2] + np.shape(R)[-2:]) if M.ndim > 2 else np.asarray(R)
    try:
        return np.linalg.solve(M, R)
    except np.linalg.LinAlgError:
        if M.ndim == 2:
            raise
    out = np.full(np.broadcast_shapes(M.shape[:-2], R.shape[:-2]) + (M.shape[-1], R.shape[-1]),
                  np.nan, dtype=np.result_type(M, R))
    Mf = np.broadcast_to(M, out.shape[:-2] + M.shape[-2:]).reshape(-1, *M.shape[-2:])
    Rf = np.broadcast_to(R, out.shape[:-2] + R.shape[-2:]).reshape(-1, *R.shape[-2:])
    flat = out.reshape(-1, *out.shape[-2:])
    for i in range(Mf.shape[0]):
        try:
            flat[i] = np.linalg.solve(Mf[i], Rf[i])
        except np.linalg.LinAlgError:
            pass
    return out


def _np_blocks(rows):
    lead = np.broadcast_shapes(*[np.shape(b)[:-2] for r in rows for b in r])
    return np.concatenate([np.concatenate([np.broadcast_to(b, lead + np.shape(b)[-2:])
                                           for b in r], axis=-1) for r in rows], axis=-2)


NUMPY_OPS = Ops(mul=_np_mul, add=lambda a, b: a + b, sub=lambda a, b: a - b, solve=_np_solve,
                eye=np.eye, blocks=_np_blocks, part=lambda X, r, c: X[..., r, c])


def casadi_ops() -> Ops:
    import casadi as ca

    return Ops(mul=ca.mtimes, add=lambda a, b: a + b, sub=lambda a, b: a - b,
               solve=lambda M, R: ca.solve(M, R), eye=ca.DM.eye,
               blocks=lambda rows: ca.vertcat(*[ca.horzcat(*r) for r in rows]),
               part=lambda X, r, c: X[r, c])


def lft(ops: Ops, M11, M12, M21, M22, K, *, M22_zero: bool = False):
    """``Fl(M, K) = M11 + M12 K (I - M22 K)^-1 M21``: the one place a loop is closed.

    ``M22_zero`` skips the solve when the loop has no direct feedthrough (M22 = 0)."""
    if M22_zero:
        X = M21
    else:
        n = _rows(M22)
        X = ops.solve(ops.sub(ops.eye(n), ops.mul(M22, K)), M21)
    return ops.add(M11, ops.mul(M12, ops.mul(K, X)))


def _rows(M) -> int:
    if isinstance(M, list):  # a matrix of CRow entries
        return len(M)
    s = M.shape
    return int(s[-2]) if len(s) >= 2 else int(s[0])


# ---------------------------------------------------------------------------------------------
# state space: the static plant whose LFT with [[Ak, Bk], [Ck, Dk]] is the closed loop
# ---------------------------------------------------------------------------------------------

def state_space_blocks(P, nk: int):
    """The static plant (M11, M12, M21, M22) of the reduced blocks ``P`` = (A, B1, B2, C1, C2,
    D11, D12, D21, D22) for a controller with ``nk`` states: signals
    ``[x'; xk'; z] = M11 [x; xk; w] + M12 [xk'_K; u]`` and ``[xk; y] = M21 [x; xk; w] + M22 u``,
    so that ``Fl(M, [[Ak, Bk], [Ck, Dk]])`` is ``[[A_cl, B_cl], [C_cl, D_cl]]``."""
    A, B1, B2, C1, C2, D11, D12, D21, D22 = (np.asarray(m, float) for m in P)
    n, nw, nu, nz, ny = A.shape[0], B1.shape[1], B2.shape[1], C1.shape[0], C2.shape[0]
    Z = np.zeros
    M11 = np.block([[A, Z((n, nk)), B1], [Z((nk, n + nk + nw))], [C1, Z((nz, nk)), D11]])
    M12 = np.block([[Z((n, nk)), B2], [np.eye(nk), Z((nk, nu))], [Z((nz, nk)), D12]])
    M21 = np.block([[Z((nk, n)), np.eye(nk), Z((nk, nw))], [C2, Z((ny, nk)), D21]])
    M22 = np.block([[Z((nk, nk + nu))], [Z((ny, nk)), D22]])
    return M11, M12, M21, M22


def closed_loop_state_space(ops: Ops, P, Ak, Bk, Ck, Dk, *, nk: int | None = None,
                            convert: Callable | None = None):
    """Closed-loop (A, B, C, D) from w to z, states ``[x; xk]``, of the reduced blocks ``P`` and a
    controller (numpy arrays or stacks of them, or CasADi symbols).  ``convert`` turns the
    constant numpy blocks into the ops' type (e.g. ``casadi.DM``)."""
    A, B1, _, C1, _, _, _, _, D22 = P
    n, nw, nz = np.shape(A)[0], np.shape(B1)[1], np.shape(C1)[0]
    nk = int(Ak.shape[-1]) if nk is None else nk
    M11, M12, M21, M22 = state_space_blocks(P, nk)
    m22_zero = not np.any(D22)
    if convert is not None:
        M11, M12, M21, M22 = (convert(m) for m in (M11, M12, M21, M22))
    Kt = ops.blocks([[Ak, Bk], [Ck, Dk]])
    S = lft(ops, M11, M12, M21, M22, Kt, M22_zero=m22_zero)
    nx = n + nk
    return (ops.part(S, slice(0, nx), slice(0, nx)), ops.part(S, slice(0, nx), slice(nx, nx + nw)),
            ops.part(S, slice(nx, nx + nz), slice(0, nx)),
            ops.part(S, slice(nx, nx + nz), slice(nx, nx + nw)))


# ---------------------------------------------------------------------------------------------
# wiring the loops into the plant
# ---------------------------------------------------------------------------------------------

def selectors(gp: GeneralizedPlant, loops: Sequence[Loop]) -> tuple[np.ndarray, np.ndarray]:
    """Selection matrices: ``y_loops = S_y y`` and ``u = S_u u_loops`` (controls add up)."""
    if not loops:
        raise ModelError("at least one loop is needed")
    names = [lp.name for lp in loops]
    if len(set(names)) != len(names):
        raise ModelError(f"duplicate loop names: {names}")
    rows, cols = [], []
    for lp in loops:
        rows += gp.measurement_index(lp.measurements)
        cols += gp.control_index(lp.controls)
    S_y = np.zeros((len(rows), gp.n_y))
    S_y[np.arange(len(rows)), rows] = 1.0
    S_u = np.zeros((gp.n_u, len(cols)))
    S_u[cols, np.arange(len(cols))] = 1.0
    return S_y, S_u


def reduced_blocks(gp: GeneralizedPlant, loops: Sequence[Loop]):
    """The nine blocks with measurements/controls reduced to the loops' (see `selectors`)."""
    S_y, S_u = selectors(gp, loops)
    return (gp.A, gp.B1, gp.B2 @ S_u, gp.C1, S_y @ gp.C2, gp.D11, gp.D12 @ S_u, S_y @ gp.D21,
            S_y @ gp.D22 @ S_u)


def check_well_posed(D22r: np.ndarray, Dk: np.ndarray, what: str = "loop") -> None:
    """Raise `IllPosedLoopError` when I - D22 Dk is (numerically) singular."""
    if D22r.size == 0 or not np.any(D22r):
        return
    Q = np.eye(D22r.shape[0]) - D22r @ Dk
    s = np.linalg.svd(Q, compute_uv=False)
    if s[-1] <= 1e-12 * max(1.0, s[0]):
        raise IllPosedLoopError(
            f"the {what} is ill-posed: I - P22(inf) K(inf) is singular (smallest singular value "
            f"{s[-1]:.3g}); the feedback loop has no unique solution at infinite frequency")
