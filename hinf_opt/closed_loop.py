"""The closed loop of a generalised plant with N controllers, built in exactly one place.

`lft_state_space` is written once against a tiny set of array operations and used both with
numpy (numeric analysis) and with CasADi (the symbolic closed loop that tuning differentiates).

Loops are ``u[controls] += K(s) y[measurements]`` on the generalised plant (positive feedback in
the standard LFT form).  Several loops are stacked into one block-diagonal controller; two loops
may share a measurement, and loops driving the same control input add up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .errors import IllPosedLoopError, ModelError
from .systems import GeneralizedPlant

__all__ = ["Loop", "selectors", "lft_state_space", "NUMPY_OPS", "casadi_ops"]


@dataclass(frozen=True)
class Loop:
    """One controller: from named measurements to named control inputs of a generalised plant.

    ``structure`` is a controller parameterisation (`hinf_opt.structures`) for tuning; analysis of
    given controllers does not need it.
    """

    measurements: tuple[str, ...]
    controls: tuple[str, ...]
    name: str = "K"
    structure: Any = field(default=None, compare=False)

    def __post_init__(self):
        for attr in ("measurements", "controls"):
            v = getattr(self, attr)
            if isinstance(v, str):
                v = (v,)
            v = tuple(v)
            if not v:
                raise ModelError(f"loop '{self.name}' has no {attr}")
            if len(set(v)) != len(v):
                raise ModelError(f"loop '{self.name}' names a signal twice in {attr}: {v}")
            object.__setattr__(self, attr, v)

    def with_structure(self, structure) -> "Loop":
        return Loop(self.measurements, self.controls, self.name, structure)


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


class _Ops:
    """The array operations lft_state_space needs."""

    def __init__(self, hcat, vcat, solve, eye):
        self.hcat, self.vcat, self.solve, self.eye = hcat, vcat, solve, eye


NUMPY_OPS = _Ops(lambda xs: np.hstack(xs), lambda xs: np.vstack(xs),
                 lambda A, B: np.linalg.solve(A, B), np.eye)


def casadi_ops():
    import casadi as ca

    return _Ops(lambda xs: ca.horzcat(*xs), lambda xs: ca.vertcat(*xs),
                lambda A, B: ca.solve(A, B), lambda n: ca.DM.eye(n))


def lft_state_space(ops, P, Ak, Bk, Ck, Dk, *, D22_zero: bool | None = None):
    """Closed-loop (A, B, C, D) from w to z of the plant blocks P and a controller (Ak..Dk).

    ``P`` is a tuple (A, B1, B2, C1, C2, D11, D12, D21, D22) already reduced to the loops'
    measurements and controls (see `reduced_blocks`).  With ``y = C2 x + D21 w + D22 u`` and
    ``u = Ck xk + Dk y`` we solve ``Q y = C2 x + D22 Ck xk + D21 w`` with ``Q = I - D22 Dk``.
    """
    A, B1, B2, C1, C2, D11, D12, D21, D22 = P
    ny = C2.shape[0]
    if D22_zero is None:
        D22_zero = not np.any(np.asarray(D22))
    if D22_zero:
        Y_x, Y_k, Y_w = C2, None, D21          # y = C2 x + D21 w
        U_x, U_k, U_w = Dk @ C2, Ck, Dk @ D21  # u = Dk C2 x + Ck xk + Dk D21 w
    else:
        Q = ops.eye(ny) - D22 @ Dk
        Y_x = ops.solve(Q, C2)
        Y_k = ops.solve(Q, D22 @ Ck)
        Y_w = ops.solve(Q, D21)
        U_x, U_k, U_w = Dk @ Y_x, Ck + Dk @ Y_k, Dk @ Y_w
    top = ops.hcat([A + B2 @ U_x, B2 @ U_k])
    bot = ops.hcat([Bk @ Y_x, Ak if Y_k is None else Ak + Bk @ Y_k])
    A_cl = ops.vcat([top, bot])
    B_cl = ops.vcat([B1 + B2 @ U_w, Bk @ Y_w])
    C_cl = ops.hcat([C1 + D12 @ U_x, D12 @ U_k])
    D_cl = D11 + D12 @ U_w
    return A_cl, B_cl, C_cl, D_cl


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


def loop_state_mask(gp: GeneralizedPlant, n_controller_states: int) -> np.ndarray:
    """Boolean mask of the closed-loop states that take part in damping constraints.

    Plant states listed in ``gp.damping_states`` (all states by default) plus every controller
    state.  Weight states that the loop does not feed back (augw's W1, W3) are left out: their
    double real poles make eigenvalue derivatives ill-conditioned and never bind.
    """
    mask = np.ones(gp.n_states + n_controller_states, dtype=bool)
    keep = getattr(gp, "damping_states", None)
    if keep is not None:
        mask[: gp.n_states] = np.isin(np.array(gp.state_names), list(keep))
    return mask
