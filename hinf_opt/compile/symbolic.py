"""Building the symbolic closed loop of a `Problem` once, in CasADi.

One `ModelLoop` per model (operating point) holds what does not depend on the parameters: the
plant blocks reduced to the loops' signals, the loop plant (fixed modes split off, see
`hinf_opt.compile.modes`) and the plant's frequency response on every grid its terms use.  `Symbolic`
builds, from the unit coordinates ``u``:

* the controllers' realisations (block diagonal over the loops) and their frequency responses,
* per (objective term, model): the weighted squared sigma-max row over the term's grid, from the
  LFT of the plant's response (computed once) and the controllers' (cheap in theta),
* per model: the loop matrix (plant loop states + controller states) whose eigenvalues are the
  modes the constraints see, and the full closed-loop state space,
* the controllers' pole conditions (`Structure.stability_conditions`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..model.closed_loop import (NUMPY_OPS, casadi_ops, closed_loop_state_space, lft,
                                 reduced_blocks, state_space_blocks)
from .fixed_modes import LoopPlant, loop_plant
from .objectives import CROW_OPS, CRow, SigmaMax2, controller_response, sigma2_rows
from ..model.systems import GeneralizedPlant, freqresp

__all__ = ["ModelLoop", "Symbolic"]


@dataclass
class ModelLoop:
    """The parameter-independent part of one model."""

    name: str
    plant: GeneralizedPlant
    P: tuple                      # the nine blocks reduced to the loops' signals
    loop: LoopPlant               # what the loops move
    response: dict = field(default_factory=dict)  # grid key -> (rows, cols, P(jw) stack)

    @property
    def loop_blocks(self):
        """The loop plant as reduced blocks with no exogenous inputs or performance outputs."""
        lp = self.loop
        n, nu, ny = lp.A.shape[0], lp.B2.shape[1], lp.C2.shape[0]
        return (lp.A, np.zeros((n, 0)), lp.B2, np.zeros((0, n)), lp.C2, np.zeros((0, 0)),
                np.zeros((0, nu)), np.zeros((ny, 0)), lp.D22)


@dataclass
class RowSpec:
    """One objective row (term, model) as `Symbolic._sigma2` builds it: the plant response of
    the term's channel ``H`` (nw, nz + ny, nwi + nu), rows [z; y], columns [w; u]."""

    term: object
    model: str
    H: np.ndarray
    nz: int
    nwi: int
    nu: int
    ny: int


def grid_key(grid: np.ndarray) -> tuple:
    return (grid.size, float(grid[0]), float(grid[-1]), hash(grid.tobytes()))


class Symbolic:
    """The compiled pieces of a problem (see module docstring)."""

    def __init__(self, space, loops, models: list[ModelLoop], terms, *, fd_hessian=False):
        self.space = space
        self.loops = loops
        self.models = {m.name: m for m in models}
        p = space.n
        u = ca.MX.sym("u", p)
        theta = space.symbolic(u)
        self.u, self.theta = u, theta
        parts = space.split_symbolic(theta)
        self.parts = parts
        ss = [lp.structure.ss_symbolic(parts[i]) if lp.structure.n_params else
              lp.structure.ss_symbolic(ca.MX(0, 1)) for i, lp in enumerate(loops)]
        self.loop_ss = {lp.name: s for lp, s in zip(loops, ss)}
        self.Ak = ca.diagcat(*[s[0] for s in ss])
        self.Bk = ca.diagcat(*[s[1] for s in ss])
        self.Ck = ca.diagcat(*[s[2] for s in ss])
        self.Dk = ca.diagcat(*[s[3] for s in ss])
        self.nk = int(self.Ak.shape[0])
        self.fd_hessian = fd_hessian
        self.callbacks: list = []  # CasADi callbacks must outlive the functions that call them
        self.has_callbacks = False
        self._K: dict = {}
        self.row_specs: list[RowSpec] = []  # what the fused kernels (hinf_opt.compile.fused) need
        # objective rows: one per (term, model), in term order then model order
        self.rows: list[tuple] = []   # (term index, model name, MX row (1 x nw))
        self.row_callbacks: list = []  # per row: its SigmaMax2 callback (wide channels), or None
        for ti, t in enumerate(terms):
            for mname in t.models or list(self.models):
                n_cb = len(self.callbacks)
                row = self._sigma2(t, self.models[mname])
                self.rows.append((ti, mname, row if t.weight == 1.0 else row * t.weight ** 2))
                new = self.callbacks[n_cb:]
                self.row_callbacks.append(new[-1] if new and isinstance(new[-1], SigmaMax2)
                                          else None)
        if any(isinstance(cb, ca.Callback) for cb in self.callbacks):
            self.has_callbacks = True

    # ----- frequency domain ---------------------------------------------------------------
    def _controller(self, grid):
        key = grid_key(grid)
        if key not in self._K:
            self._K[key] = controller_response([lp.structure for lp in self.loops], self.parts,
                                               grid)
        return self._K[key]

    def _sigma2(self, term, model: ModelLoop):
        grid = term.grid
        H, iz, iw = channel_response(model, term)
        B2, C2 = model.P[2], model.P[4]
        nu, ny = B2.shape[1], C2.shape[0]
        nz, nwi = len(iz), len(iw)
        self.row_specs.append(RowSpec(term, model.name, H, nz, nwi, nu, ny))

        def entry(i, j):
            x = H[:, i, j]
            if not np.any(x):
                return None
            return CRow(ca.DM(x.real.reshape(1, -1)), ca.DM(x.imag.reshape(1, -1)))

        P11 = [[entry(i, j) for j in range(nwi)] for i in range(nz)]
        P12 = [[entry(i, nwi + j) for j in range(nu)] for i in range(nz)]
        P21 = [[entry(nz + i, j) for j in range(nwi)] for i in range(ny)]
        P22 = [[entry(nz + i, nwi + j) for j in range(nu)] for i in range(ny)]
        K = self._controller(grid)
        p22_zero = all(x is None for r in P22 for x in r)
        T = lft(CROW_OPS, P11, P12, P21, P22, K, M22_zero=p22_zero)
        if all(x is None for r in T for x in r):
            return ca.DM.zeros(1, grid.size)
        return sigma2_rows(T, nw=grid.size, callbacks=self.callbacks,
                           fd_hessian=self.fd_hessian)

    # ----- state space --------------------------------------------------------------------
    def loop_matrix(self, model: ModelLoop):
        """The loop matrix (plant loop states + controller states) as an MX expression."""
        P = model.loop_blocks
        A, _, _, _ = closed_loop_state_space(casadi_ops(), P, self.Ak, self.Bk, self.Ck,
                                             self.Dk, nk=self.nk, convert=_dm)
        return A

    def closed_loop(self, model: ModelLoop):
        """The full closed loop (A, B, C, D) from w to z of one model, states [x; xk]."""
        return closed_loop_state_space(casadi_ops(), model.P, self.Ak, self.Bk, self.Ck,
                                       self.Dk, nk=self.nk, convert=_dm)

    def controller_conditions(self, margin):
        """The controllers' pole conditions (MX column, g <= 0) that bounds do not guarantee,
        with one label per row."""
        exprs, labels = [], []
        for lp, th in zip(self.loops, self.parts):
            s = lp.structure
            if s.is_fixed or s.n_states == 0 or margin is None:
                continue
            f, lab = s.stability_function(margin)
            if f is None:
                continue
            exprs.append(f(th))
            labels += [f"{lp.name}: {x}" for x in lab]
        return (ca.vertcat(*exprs) if exprs else None), labels


    def custom_rows(self, terms):
        """The rows (MX column, c <= 0) of the `Constraint` subclasses ``terms`` and one label
        each; (None, []) without any."""
        from ..model.terms import ControllerView

        if not terms:
            return None, []
        view = ControllerView(self.theta, [lp.name for lp in self.loops],
                              {lp.name: self.parts[i] for i, lp in enumerate(self.loops)},
                              self.loop_ss)
        exprs, labels = [], []
        for c in terms:
            r = c.rows(view)
            if isinstance(r, (list, tuple)):
                r = ca.vertcat(*r)
            if not isinstance(r, (ca.MX, ca.SX, ca.DM)):
                r = ca.MX(ca.DM(np.asarray(r, float)))
            r = ca.vec(r)
            if r.numel() == 0:
                continue
            exprs.append(r)
            labels += list(c.labels(view, int(r.numel())))
        return (ca.vertcat(*exprs) if exprs else None), labels


def channel_response(model: ModelLoop, term):
    """The open-loop plant's frequency response from the term's inputs and the controls to its
    outputs and the measurements, on the term's grid (cached on the model), and the indices
    (iz, iw) of its outputs and inputs.  Raises `ModelError` for a pole at a grid frequency."""
    gp = model.plant
    iw = gp.exogenous_index(term.inputs)
    iz = gp.performance_index(term.outputs)
    A, B1, B2, C1, C2, D11, D12, D21, D22 = model.P
    key = (grid_key(term.grid), tuple(iz), tuple(iw))
    if key not in model.response:
        model.response[key] = freqresp(
            A, np.hstack([B1[:, iw], B2]), np.vstack([C1[iz], C2]),
            np.block([[D11[np.ix_(iz, iw)], D12[iz]], [D21[:, iw], D22]]), term.grid)
    return model.response[key], iz, iw


def _dm(m):
    return ca.sparsify(ca.DM(np.asarray(m, float))) if np.size(m) else ca.DM(*np.shape(m))


def build_models(plants: dict, loops, *, deflate: dict, tol: float) -> list[ModelLoop]:
    """A `ModelLoop` per plant; ``deflate[name]``: split off numerically fixed modes."""
    out = []
    for name, gp in plants.items():
        P = reduced_blocks(gp, loops)
        lp = loop_plant(P, gp.state_names, deflate=deflate.get(name, False), tol=tol)
        out.append(ModelLoop(name, gp, P, lp))
    return out


def numeric_loop_blocks(model: ModelLoop, nk: int):
    """The static blocks of the loop matrix for a controller with ``nk`` states (numpy), for
    the batched evaluator: ``Fl(M, [[Ak, Bk], [Ck, Dk]])`` is the loop matrix."""
    return state_space_blocks(model.loop_blocks, nk)


__all__ += ["build_models", "numeric_loop_blocks", "NUMPY_OPS"]
