"""`Problem`: an objective and constraints on the closed loops of one or more models, compiled
once, at its first use.

    prob = ho.Problem(plants, loops,
                      objective=ho.Hinf(["w1", "w2"], ["z1", "z2"], grid=grid),
                      constraints=[ho.Damping(0.15, band=(0.6, 16), exclude_fixed=True),
                                   ho.Stable(margin=1e-4, exclude_fixed=True)])

``plants`` is one `GeneralizedPlant` or a dict ``{name: GeneralizedPlant}`` of operating points
that share the loops' signal names; ``loops`` are `Loop` objects with a structure each (a given
python-control controller is a fixed, untuned loop).  The objective is the maximum over its
terms and their models; the terms are in `hinf_opt.model.terms`.

Constructing a problem declares and checks it (signals, bounds, fixed modes, the plants'
responses on the grids: a bad input is an error at once) and compiles nothing: the compiled
form (CasADi symbols and functions, the batch evaluator) is built at the first evaluation or
solve and kept (``compiled`` says whether it has been), so variants are cheap.
Compiling splits the work (one module each): `symbolic` builds the closed loop in CasADi,
`batch` evaluates populations, `reporting` turns a design into a `Result`; this module holds the
coordinates and the solver protocol.

The solver protocol (all a solver may use; `IpoptMultistart`, `PBIL`, `CMAES` and
`DifferentialEvolution` use nothing else):

=====================================  ============================================================
``n_params``, ``param_names``          the search space: bounds ``lower``/``upper``, ``log_scale``,
``lower``, ``upper``, ``log_scale``,   the default start ``x0``, and the maps between parameters
``x0``, ``to_unit``, ``from_unit``,    theta and unit coordinates u in [0, 1]^p
``check_theta``
``evaluate_unit_batch(U)``             objective, violation, min_damping, ... of many candidates
``evaluate(theta)``                    one candidate's `Evaluation` (feasible: strictly stable,
                                       every constraint met, finite objective)
``nlp(u, ...)``                        the epigraph NLP's pieces as CasADi expressions of u:
                                       squared objective rows and constraints g(u) <= 0
``sigma2(u)``, ``objective_fn(u)``     compiled: the squared objective rows, the objective
``make_result(theta, ...)``            the common `Result` (exact norms, certification, modes)
``with_structures(...)``               a copy with other loop structures (e.g. rescaled bounds)
=====================================  ============================================================
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from ..compile.batch import BatchEvaluator, threads
from .closed_loop import Loop
from ..errors import ModelError, SignalError
from ..compile.modes import ModeBlock, ModeRows, ModeSpec, damping_of
from .parameters import ParameterSpace
from ..compile.structural_modes import (MaskedEigCache, MaskedSpecs, find_held_modes, listed,
                                        mask_of, named_by)
from ..compile.symbolic import Symbolic, build_models, channel_response, numeric_loop_blocks
from .systems import GeneralizedPlant
from .terms import (FEAS_TOL, Constraints, ControllerStable, Damping, Hinf, NormBound, Stable,
                    default_grid)

__all__ = ["Problem", "TuningProblem", "Evaluation", "NLPParts", "threads"]



@dataclass
class Evaluation:
    """Numbers for one candidate (theta space)."""

    objective: float
    min_damping: float
    controller_max_real: float
    violation: float
    feasible: bool
    worst_mode: complex | None = None
    max_real: float = float("nan")
    ill_posed: bool = False
    worst_model: str | None = None


@dataclass
class NLPParts:
    """The epigraph NLP of a problem, as CasADi expressions of the unit coordinates u:
    minimise s subject to ``rows(u) * scale - s <= 0`` and every ``g(u) <= 0`` in
    ``constraints``: (expression, label, scaled) triples, ``scaled`` meaning the expression is in
    the units of the squared objective and is to be scaled like the rows."""

    rows: object
    constraints: list = field(default_factory=list)
    callbacks: list = field(default_factory=list)


def _mode_states(gp, lam, among=()) -> tuple:
    """The states a mode lives on: where its eigenvector (the null vector of A - lam I) has at
    least a tenth of its largest entry, largest first; restricted to ``among`` (the states of
    the block a structural fixed mode was found in) when given."""
    names = list(gp.state_names)
    A = np.asarray(gp.A, float)
    if A.size == 0:
        return tuple(among)
    _, _, vh = np.linalg.svd(A - lam * np.eye(A.shape[0]))
    mag = np.abs(vh[-1])
    order = [i for i in np.argsort(-mag) if mag[i] >= 0.1 * mag.max()]
    own = tuple(names[i] for i in order if not among or names[i] in among)
    return own or tuple(among)


def _as_plants(plants) -> dict[str, GeneralizedPlant]:
    if isinstance(plants, GeneralizedPlant):
        return {"nominal": plants}
    if isinstance(plants, Mapping):
        if not plants:
            raise ModelError("plants: give at least one GeneralizedPlant")
        out = {}
        for k, v in plants.items():
            if not isinstance(k, str) or not k:
                raise ModelError(f"plants: model names must be non-empty strings, got {k!r}")
            if not isinstance(v, GeneralizedPlant):
                raise ModelError(f"plants['{k}']: expected a GeneralizedPlant (see "
                                 f"ho.augment or GeneralizedPlant.from_control), got "
                                 f"{type(v).__name__}")
            out[k] = v
        return out
    raise ModelError(f"plants: expected a GeneralizedPlant or a dict of them, got "
                     f"{type(plants).__name__}")


_COMPILE_LOCK = threading.RLock()  # one compilation at a time (threads share problems)


class Problem:
    """A fixed-structure H-infinity tuning problem (see the module docstring)."""

    def __init__(self, plants, loops: Sequence[Loop], objective, constraints: Sequence = (), *,
                 name: str = "", variant: str | None = None, x0=None, notes: Sequence[str] = (),
                 fixed_tol: float = 1e-6, refine: int | bool = 0):
        self.plants = _as_plants(plants)
        self.refine = refine  # grid-refinement rounds every solver applies (hinf_opt.solvers.refine)
        self.name = name
        self.variant = variant
        self.notes = list(notes)
        self.loops = self._check_loops(loops)
        if isinstance(objective, Hinf):
            objective = [objective]
        try:
            objective = list(objective)
        except TypeError:
            raise ModelError(f"objective: expected an Hinf term or a list of them, got "
                             f"{type(objective).__name__}") from None
        if not objective or not all(isinstance(t, Hinf) for t in objective):
            raise ModelError("objective: expected one or more Hinf terms")
        if isinstance(constraints, (Damping, Stable, NormBound, ControllerStable, Hinf)):
            constraints = [constraints]
        self.constraints = Constraints.from_list(list(constraints))
        if not (isinstance(fixed_tol, (int, float)) and 0 < fixed_tol < 1):
            raise ModelError(f"fixed_tol must be in (0, 1), got {fixed_tol!r}")
        self.fixed_tol = float(fixed_tol)
        # a term without a grid gets the automatic one (the same for every such term) in a
        # copy: the user's term is left as it was (it may serve other problems, other plants)
        grid0 = None
        copies: dict = {}  # id(user's term) -> the problem's term
        for t in objective + [t for nb in self.constraints.norms for t in nb.terms]:
            if id(t) in copies:
                continue
            if t.grid is None:
                if grid0 is None:
                    grid0 = default_grid(self.plants.values())
                copies[id(t)] = replace(t, grid=grid0)
            else:
                copies[id(t)] = t
        objective = [copies[id(t)] for t in objective]
        self.constraints.norms = [
            nb if all(copies[id(t)] is t for t in nb.terms) else
            replace(nb, terms=tuple(copies[id(t)] for t in nb.terms))
            for nb in self.constraints.norms]
        self.objective_terms = objective
        self.terms = list({id(t): t for t in copies.values()}.values())
        self._check_terms()
        self.space = ParameterSpace(self.loops, x0)
        if self.space.n == 0:
            raise ModelError("nothing to tune: every loop is fixed (give at least one loop a "
                             "structure with free parameters)")
        # models: fixed modes split off (numerically only where a term excludes them)
        deflate = {m: any((c.exclude_fixed or c.exclude is not None) and
                          (c.models is None or m in c.models)
                          for c in self.constraints.damping + self.constraints.stable)
                   for m in self.plants}
        self.models = build_models(self.plants, self.loops, deflate=deflate, tol=self.fixed_tol)
        self.excluded_fixed = self._check_fixed_modes()
        # modes no controller of the loops' structures moves, which the plant-only test above
        # cannot see (hinf_opt.compile.structural_modes): left out by their value where a term asks
        self.held_modes = find_held_modes(self)
        self.excluded_fixed += listed(self.held_modes)
        self.controller_margin = self.constraints.controller.margin
        self._check_fixed_controllers()
        by_name = {m.name: m for m in self.models}
        for t in self.terms:  # the plants' responses on the grids (a pole on a grid: an error)
            for mname in t.models or list(by_name):
                channel_response(by_name[mname], t)
        # the compiled form (CasADi symbols and functions, the batch evaluator) is built at the
        # first use of one of its attributes (`__getattr__`): declaring and checking a problem,
        # or a variant of it, costs no compilation

    # ----- the compiled form, on first use -----------------------------------------------------
    _COMPILED = frozenset({"symbolic", "n_sigma", "_objective_expr", "_objective_rows", "sigma2",
                           "objective_fn", "value_and_grad", "norm_bounds", "norm_exprs",
                           "_norm_rows", "a_loop", "_a_jac", "closed_loop_fn",
                           "n_controller_states", "_batch"})

    def __getattr__(self, name):
        # called only for attributes not found otherwise: the compiled ones before compiling
        d = self.__dict__
        if name in Problem._COMPILED and "space" in d:
            with _COMPILE_LOCK:  # another thread compiling: wait for it
                if name not in d:
                    if d.get("_compiling"):  # asked for while compiling: not there
                        raise AttributeError(f"{type(self).__name__!r} object has no "
                                             f"attribute {name!r} (yet)")
                    d["_compiling"] = True
                    try:
                        self.symbolic = Symbolic(self.space, self.loops, self.models, self.terms)
                        self._compile()
                        self._batch = BatchEvaluator(self)
                    except BaseException:
                        for k in Problem._COMPILED:
                            d.pop(k, None)
                        raise
                    finally:
                        d.pop("_compiling", None)
            return d[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def compiled(self) -> bool:
        """Whether the compiled form has been built (it is, at the first evaluation)."""
        return "_batch" in self.__dict__

    # ----- validation ------------------------------------------------------------------------
    def _check_loops(self, loops) -> list[Loop]:
        try:
            loops = list(loops)
        except TypeError:
            raise ModelError(f"loops: expected a list of Loop, got {type(loops).__name__}") \
                from None
        if not loops:
            raise ModelError("a tuning problem needs at least one loop")
        for i, lp in enumerate(loops):
            if not isinstance(lp, Loop):
                raise ModelError(f"loops[{i}]: expected a Loop, got {type(lp).__name__}")
            s = lp.structure
            if s is None:
                raise ModelError(f"loop '{lp.name}' has no controller structure to tune")
            if s.n_inputs != len(lp.measurements) or s.n_outputs != len(lp.controls):
                raise ModelError(
                    f"loop '{lp.name}': structure {type(s).__name__} is {s.n_outputs}x"
                    f"{s.n_inputs} (outputs x inputs) but the loop has {len(lp.controls)} "
                    f"control(s) and {len(lp.measurements)} measurement(s); the structure does "
                    "not fit the loop")
        names = [lp.name for lp in loops]
        if len(set(names)) != len(names):
            raise ModelError(f"duplicate loop names: {names}")
        for mname, gp in self.plants.items():
            for lp in loops:  # raises SignalError naming the signal and the model
                try:
                    gp.measurement_index(lp.measurements)
                    gp.control_index(lp.controls)
                except SignalError as exc:
                    raise SignalError(f"model '{mname}', loop '{lp.name}': {exc}") from None
        return loops

    def _check_terms(self):
        known = set(self.plants)
        for t in self.terms:
            for m in t.models or ():
                if m not in known:
                    raise ModelError(f"term {t.name}: unknown model '{m}'; models: "
                                     f"{', '.join(self.plants)}")
            for m in t.models or self.plants:
                gp = self.plants[m]
                try:
                    gp.exogenous_index(t.inputs)
                    gp.performance_index(t.outputs)
                except SignalError as exc:
                    raise SignalError(f"term {t.name} on model '{m}': {exc}") from None
        for c in self.constraints.damping + self.constraints.stable:
            for m in c.models or ():
                if m not in known:
                    raise ModelError(f"{type(c).__name__}: unknown model '{m}'; models: "
                                     f"{', '.join(self.plants)}")

    def _terms_on(self, model: str):
        d = [c for c in self.constraints.damping if c.models is None or model in c.models]
        s = [c for c in self.constraints.stable if c.models is None or model in c.models]
        return d, s

    def _check_fixed_modes(self) -> list[dict]:
        """Fixed modes violate no constraint that does not exclude them (else: infeasible for
        every controller, an error now); returns those that a constraint leaves out on request
        and would otherwise fail (listed in results)."""
        excluded = []
        for m in self.models:
            d_terms, s_terms = self._terms_on(m.name)
            every = np.concatenate([np.linalg.eigvals(m.loop.A) if m.loop.n else [],
                                    [f.eigenvalue for f in m.loop.fixed]]).astype(complex)
            for f in m.loop.fixed:
                lam = f.eigenvalue
                own = _mode_states(m.plant, lam, f.states) if f.states else ()
                where = (f"model '{m.name}': fixed mode {lam.real:.6g}{lam.imag:+.6g}j "
                         + (f"(x{f.multiplicity}) " if f.multiplicity > 1 else "")
                         + f"({f.kind}" + (f", on states {', '.join(own[:4])}"
                                           f"{'...' if len(own) > 4 else ''}" if own else
                                           f", PBH measure {f.measure:.2g}") + ")")
                excl_by = []  # terms the mode would violate, had they not excluded it
                for c in d_terms:
                    inband = c.band is None or c.band[0] <= abs(lam.imag) <= c.band[1]
                    if not inband or damping_of(lam) >= c.zeta - FEAS_TOL:
                        continue
                    if c.exclude_fixed or named_by(c, lam, every):
                        excl_by.append(c)
                    else:
                        raise ModelError(
                            f"{where} has damping {damping_of(lam):.4g} < {c.zeta:g}: no "
                            f"controller moves it, so {c.describe()} cannot be met; pass "
                            "exclude_fixed=True to leave fixed modes out (they are then listed "
                            "in the result)")
                for c in s_terms:
                    if lam.real <= -c.margin:
                        continue
                    if c.exclude_fixed or named_by(c, lam, every):
                        excl_by.append(c)
                    else:
                        raise ModelError(
                            f"{where} has real part {lam.real:.4g} > -{c.margin:g}: no "
                            "controller moves it, so the closed loop cannot be strictly stable; "
                            + ("it lies in the weights' states: make the weights stable"
                               if f.kind == "structural" and own and all(
                                   s.startswith("weight") for s in own) else
                               "pass Stable(exclude_fixed=True) to leave fixed modes out (they "
                               "are then listed in the result)"))
                if excl_by:
                    why = (f"on states the loops do not reach or see ({', '.join(f.states[:4])}"
                           f"{'...' if len(f.states) > 4 else ''})" if f.kind == "structural"
                           else f"{f.kind} from the loops (PBH measure {f.measure:.2g})")
                    excluded.append({"model": m.name, **f.as_dict(), "why": why,
                                     "excluded_from": [c.describe() for c in excl_by]})
        return excluded

    def _check_fixed_controllers(self):
        margin = self.controller_margin
        for lp in self.loops:
            s = lp.structure
            if s.is_fixed and margin is not None and s.n_states:
                lam = np.linalg.eigvals(s.ss(np.zeros(0))[0])
                if np.max(lam.real) > -margin:
                    raise ModelError(f"loop '{lp.name}': the given (fixed) controller has a pole "
                                     f"at {lam[np.argmax(lam.real)]:.4g}, not at real part <= "
                                     f"-{margin:g}; pass ControllerStable(None) to allow it")

    # ----- compilation -----------------------------------------------------------------------
    def _compile(self):
        sym = self.symbolic
        u = sym.u
        obj_ids = {id(t) for t in self.objective_terms}
        obj_rows = [r for (ti, m, r) in sym.rows if id(self.terms[ti]) in obj_ids]
        S2 = ca.horzcat(*obj_rows)
        self.n_sigma = int(S2.shape[1])
        f = ca.sqrt(ca.mmax(S2))
        self._objective_expr = f
        self._objective_rows = S2
        self.sigma2 = ca.Function("sigma2", [u], [S2], ["u"], ["sigma2"])
        self.objective_fn = ca.Function("objective", [u], [f], ["u"], ["f"])
        self.value_and_grad = ca.Function("objective_grad", [u], [f, ca.gradient(f, u)],
                                          ["u"], ["f", "grad"])
        self.norm_bounds = list(self.constraints.norms)
        self.norm_exprs = []
        self._norm_rows = []
        for nb in self.norm_bounds:
            ids = {id(t) for t in nb.terms}
            rows = ca.horzcat(*[r for (ti, m, r) in sym.rows if id(self.terms[ti]) in ids])
            self._norm_rows.append(rows)
            self.norm_exprs.append(ca.sqrt(ca.mmax(rows)))
        self.a_loop = {}
        self._a_jac = {}
        for m in self.models:
            A = sym.loop_matrix(m)
            self.a_loop[m.name] = ca.Function(f"a_loop_{m.name}", [u], [ca.vec(A)])
        self.closed_loop_fn = {}
        self.n_controller_states = sym.nk

    def loop_static_blocks(self, model):
        """(M11, M12, M21, M22, M22 is zero) of a model's loop matrix (numpy)."""
        M11, M12, M21, M22 = numeric_loop_blocks(model, self.n_controller_states)
        return M11, M12, M21, M22, not np.any(M22)

    def mode_specs_batch(self, model: str):
        d_terms, s_terms = self._terms_on(model)
        specs = [("damping", c.zeta, c.band) for c in d_terms] + \
            [("stable", c.margin, None) for c in s_terms]
        mask = mask_of(self, model)
        return MaskedSpecs(specs, mask) if mask else specs

    def mode_specs_nlp(self, model: str, *, ratio: bool = False) -> list[ModeSpec]:
        """The mode constraints IPOPT sees for a model.  Stability margins are left out where a
        damping floor > 0 on every mode already implies Re(l) <= -zeta |l| (they can only bind
        within margin/zeta of the origin, and the final verdict checks them exactly)."""
        d_terms, s_terms = self._terms_on(model)
        specs = [ModeSpec(c.zeta, 0.0, c.band, ratio) for c in d_terms]
        covered = any(c.band is None and c.zeta > 0 for c in d_terms)
        if not covered:
            specs += [ModeSpec(0.0, c.margin, None, False) for c in s_terms]
        return specs

    # ----- coordinates (the solver protocol) --------------------------------------------------
    @property
    def n_params(self) -> int:
        return self.space.n

    @property
    def param_names(self) -> list[str]:
        return self.space.names

    @property
    def lower(self) -> np.ndarray:
        return self.space.lower

    @property
    def upper(self) -> np.ndarray:
        return self.space.upper

    @property
    def log_scale(self) -> np.ndarray:
        return self.space.log_scale

    @property
    def sizes(self) -> list[int]:
        return self.space.sizes

    @property
    def x0(self) -> np.ndarray:
        return self.space.x0

    @x0.setter
    def x0(self, value):
        self.space.x0 = self.space.check(value, "x0")

    def check_theta(self, theta, what: str = "theta") -> np.ndarray:
        return self.space.check(theta, what)

    def from_unit(self, u) -> np.ndarray:
        return self.space.from_unit(u)

    def to_unit(self, theta) -> np.ndarray:
        return self.space.to_unit(theta)

    def split(self, theta) -> list[np.ndarray]:
        return self.space.split(theta)

    @property
    def model_names(self) -> list[str]:
        return list(self.plants)

    def _model(self, model):
        if model is None:
            return self.models[0]
        for m in self.models:
            if m.name == model:
                return m
        raise ModelError(f"unknown model {model!r}; models: {', '.join(self.plants)}")

    # ----- numeric evaluation -----------------------------------------------------------------
    def objective(self, theta) -> float:
        """The objective at theta: max over terms and models of the sampled norm (max over
        the grid frequencies) or, for exact terms, the exact norm (inf if not stable)."""
        u = self.to_unit(self.check_theta(theta))
        if any(t.exact for t in self.objective_terms):
            from ..compile.exact import oracle

            return float(oracle(self).evaluate(u).f)
        return float(self.objective_fn(u))

    def sigma_rows(self, theta) -> np.ndarray:
        """Weighted sigma-max per objective (term, model) pair per frequency: shape (pairs, n)
        when every term has the same grid size, else a list of rows."""
        s2 = np.asarray(self.sigma2(self.to_unit(self.check_theta(theta)))).ravel()
        sizes = [self.terms[ti].grid.size for (ti, m, r) in self.symbolic.rows
                 if any(self.terms[ti] is t for t in self.objective_terms)]
        out = np.split(np.sqrt(np.maximum(s2, 0)), np.cumsum(sizes)[:-1])
        return np.array(out) if len(set(sizes)) == 1 else out

    def evaluate_unit_batch(self, U: np.ndarray) -> dict:
        """Objective, violation, min damping, ... for many unit points (rows of U)."""
        U = np.atleast_2d(np.asarray(U, float))
        if U.ndim != 2 or U.shape[1] != self.n_params:
            raise ModelError(f"U must have shape (N, {self.n_params}), got {np.shape(U)}")
        r = self._batch.evaluate(U)
        return self._exact_numbers(U, r) if self.has_exact else r

    def loop_matrices(self, U: np.ndarray, model=None) -> np.ndarray:
        """The loop matrices (N, n, n) of a model at unit points ``U`` (rows), assembled by the
        batched path; their eigenvalues are the modes the constraints see."""
        names = [m.name for m in self.models]
        return self._batch.loop_matrices(U, names.index(self._model(model).name))

    def evaluate_batch(self, thetas: np.ndarray) -> dict:
        thetas = np.atleast_2d(np.asarray(thetas, float))
        return self.evaluate_unit_batch(self.to_unit(thetas))

    def loop_eigenvalues(self, theta, model=None) -> np.ndarray:
        """Eigenvalues of a model's loop matrix (the modes the constraints see: without the
        held modes of `hinf_opt.compile.structural_modes`)."""
        m = self._model(model)
        a = np.asarray(self.a_loop[m.name](self.to_unit(self.check_theta(theta)))).ravel()
        n = int(round(np.sqrt(a.size)))
        if not n:
            return np.zeros(0, complex)
        if not np.all(np.isfinite(a)):  # an ill-posed loop: no modes to speak of
            return np.full(n, np.nan + 0j)
        lam = np.linalg.eigvals(a.reshape(n, n, order="F"))
        mask = mask_of(self, m.name)
        return mask.drop(lam) if mask else lam

    @property
    def has_exact(self) -> bool:
        """Whether an objective or norm-bound term is the exact norm (``Hinf(exact=True)``)."""
        return any(getattr(t, "exact", False) for t in self.terms)

    def exact(self) -> "Problem":
        """The same problem with every `Hinf` term (objective and norm bounds) the exact
        H-infinity norm of its channel, each keeping its grid for the solvers that sample.
        Built once and kept."""
        if all(t.exact for t in self.terms):
            return self
        p = self.__dict__.get("_exact_problem")
        if p is None:
            new = {id(t): t.as_exact() for t in self.terms}
            obj = [new[id(t)] for t in self.objective_terms]
            norms = [NormBound(tuple(new[id(t)] for t in nb.terms), upper=nb.upper,
                               lower=nb.lower) for nb in self.constraints.norms]
            cons = self.constraints.items(norms=norms)
            p = Problem(self.plants, self.loops, obj, cons, name=self.name,
                        variant=self.variant, x0=self.x0, notes=self.notes,
                        fixed_tol=self.fixed_tol, refine=self.refine)
            # the single-model shorthand's descriptive fields (results record them)
            for k in ("plant", "channels", "grid", "min_damping", "controller_pole_margin",
                      "objective_lower_bound"):
                if k in self.__dict__:
                    p.__dict__.setdefault(k, self.__dict__[k])
            self.__dict__["_exact_problem"] = p
        return p

    def _exact_numbers(self, U: np.ndarray, r: dict) -> dict:
        """Batch numbers with the exact terms evaluated exactly (stable candidates only)."""
        from ..compile.exact import oracle

        orc = oracle(self)
        f = np.array(r["objective"], float)
        v = np.array(r["violation"], float)
        exact_obj = any(t.exact for t in self.objective_terms)
        exact_nb = [j for j, nb in enumerate(self.norm_bounds) if any(t.exact for t in nb.terms)]
        nbv = r.get("norm_violation")
        for i in np.flatnonzero(np.isfinite(f)):
            # from ab13dd's own start (no peak frequency carried over from an earlier point):
            # a candidate's numbers do not depend on what was evaluated before it
            orc.reset()
            pt = orc.evaluate(U[i], objective=exact_obj)
            if exact_obj:
                f[i] = pt.f
            if exact_nb:
                ex = 0.0
                for j, nb in enumerate(self.norm_bounds):
                    row = pt.c[orc.n_rows - len(self.norm_bounds) + j]
                    scale = nb.upper if nb.upper is not None else max(nb.lower, 1e-300)
                    ex += max(0.0, row) * scale
                v[i] = v[i] - (nbv[i] if nbv is not None else 0.0) + ex
        out = dict(r)
        out["objective"], out["violation"] = f, v
        return out

    def evaluate(self, theta) -> Evaluation:
        theta = self.check_theta(theta)
        r = self.evaluate_batch(theta[None])
        worst, wm, zmin = None, None, np.inf
        for m in self.models:
            lam = self.loop_eigenvalues(theta, m.name)
            if lam.size and np.all(np.isfinite(lam)):
                z = damping_of(lam)
                i = int(np.argmin(z))
                if z[i] < zmin:
                    zmin, worst, wm = z[i], complex(lam[i]), m.name
        v = float(r["violation"][0])
        f = float(r["objective"][0])
        maxre = float(r["max_real"][0])
        ill = bool(r["ill_posed"][0])
        feasible = bool(v <= FEAS_TOL and np.isfinite(f) and not ill and maxre < 0)
        return Evaluation(f, float(r["min_damping"][0]), float(r["controller_max_real"][0]), v,
                          feasible, worst, maxre, ill, wm)

    # ----- the NLP (IPOPT) --------------------------------------------------------------------
    def nlp(self, u, *, ratio: bool = False, fd_hessian: bool = True) -> NLPParts:
        """Squared objective rows and constraints ``g(u) <= 0`` as expressions of ``u`` (MX):
        mode blocks per model (damping floors, stability margins; exact eigenvector
        derivatives), norm constraints, the controllers' pole conditions."""
        parts = NLPParts(rows=ca.vec(self.sigma2(u)))
        for m in self.models:
            specs = self.mode_specs_nlp(m.name, ratio=ratio)
            if not specs:
                continue
            fun = self.a_loop[m.name]
            n = int(round(np.sqrt(fun.size1_out(0))))
            cb = ModeRows(f"modes_{m.name}", n, specs, fd_hessian)
            mask = mask_of(self, m.name)
            if mask:  # held modes: constant rows
                cb.cache = MaskedEigCache(mask)
            parts.callbacks.append(cb)
            parts.constraints.append((cb(fun(u)), f"modes of {m.name}", False))
        rows_f = {}
        for j, nb in enumerate(self.norm_bounds):
            key = f"norm{j}"
            if key not in rows_f:
                rows_f[key] = ca.Function(key, [self.symbolic.u], [self._norm_rows[j]])
            R = ca.vec(rows_f[key](u))
            if nb.upper is not None:
                parts.constraints.append((R - nb.upper ** 2, nb.describe(), True))
            else:
                parts.constraints.append((nb.lower ** 2 - ca.mmax(R), nb.describe(), True))
        g, labels = self.controller_conditions_fn()
        if g is not None:
            parts.constraints.append((g(u), "controller conditions", False))
        return parts

    def controller_conditions_fn(self):
        """(CasADi function u -> rows c <= 0, labels) of the conditions on the controllers: the
        pole conditions of `ControllerStable` that bounds do not guarantee, then the rows of
        every `Constraint` subclass (`custom_fn`); (None, []) without any."""
        if not hasattr(self, "_ctrl_fn"):
            g, labels = self.symbolic.controller_conditions(self.controller_margin)
            cf, clabels = self.custom_fn()
            u = self.symbolic.u
            parts = ([g] if g is not None else []) + ([cf(u)] if cf is not None else [])
            self._ctrl_fn = (None if not parts else
                             ca.Function("controller_conditions", [u], [ca.vertcat(*parts)]),
                             list(labels) + list(clabels))
        return self._ctrl_fn

    def custom_fn(self):
        """(CasADi function u -> rows c <= 0, labels) of the problem's `Constraint`
        subclasses (`terms.Constraint`); (None, []) without any."""
        if not hasattr(self, "_custom_fn"):
            g, labels = self.symbolic.custom_rows(self.constraints.custom)
            fn = None
            if g is not None:
                try:
                    fn = ca.Function("constraints", [self.symbolic.u], [g])
                except RuntimeError as exc:  # free symbols: not made from the view
                    raise ModelError(
                        "a Constraint's rows must be expressions of the ControllerView it is "
                        f"given (its params, ss, theta): {' '.join(str(exc).split())[:300]}"
                    ) from None
            self._custom_fn = (fn, labels)
        return self._custom_fn

    def mode_block(self, model: str, specs, *, fd_hessian: bool = True) -> ModeBlock:
        """A `ModeBlock` callback (u -> rows of the mode constraints ``specs``) of a model."""
        m = self._model(model)
        fun = self.a_loop[m.name]
        if m.name not in self._a_jac:
            uu = ca.MX.sym("u", self.n_params)
            self._a_jac[m.name] = ca.Function(f"{fun.name()}_jac", [uu],
                                              [ca.jacobian(fun(uu), uu)])
        n = int(round(np.sqrt(fun.size1_out(0))))
        block = ModeBlock(f"modes_{m.name}", fun, self._a_jac[m.name], n, specs, fd_hessian)
        mask = mask_of(self, m.name)
        if mask:  # held modes: constant rows
            block.cache = MaskedEigCache(mask)
        return block

    def mode_constraint(self, which: str = "loop", zeta: float | None = None, *,
                        ratio: bool = False, fd_hessian: bool = True, model=None):
        """Back-compatible: the damping rows ``Re + zeta |l| <= 0`` of a model's loop modes
        (``which="loop"``), for tests and researchers."""
        if which != "loop":
            raise ModelError("controller poles are constrained through the structures' pole "
                             "conditions (see Structure.stability_conditions), not eigenvalues")
        if zeta is None:
            d, _ = self._terms_on(self._model(model).name)
            zeta = d[0].zeta if d else 0.0
        return self.mode_block(self._model(model).name, [ModeSpec(zeta, 0.0, None, ratio)],
                               fd_hessian=fd_hessian)

    # ----- controllers, closed loops, reports ------------------------------------------------
    def closed_loop_ss(self, theta, model=None):
        """The symbolic closed loop (A, B, C, D) from w to z of a model, evaluated at theta."""
        m = self._model(model)
        if m.name not in self.closed_loop_fn:
            self.closed_loop_fn[m.name] = ca.Function(
                f"closed_loop_{m.name}", [self.symbolic.u], list(self.symbolic.closed_loop(m)),
                ["u"], ["A", "B", "C", "D"])
        out = self.closed_loop_fn[m.name](self.to_unit(self.check_theta(theta)))
        return tuple(np.asarray(x) for x in out)

    def controllers(self, theta) -> list:
        """One python-control system per loop (TransferFunction for SISO structures)."""
        out = []
        for lp, th in zip(self.loops, self.split(self.check_theta(theta))):
            out.append(lp.structure.tf(th) if hasattr(lp.structure, "num_den") else
                       lp.structure.to_control(th))
        return out

    def controller_dicts(self, theta) -> list[dict]:
        from ..verify.reporting import controller_dicts

        return controller_dicts(self, theta)

    def numeric_closed_loop(self, theta, model=None):
        """The independent numeric closed loop (analysis path) of a model at theta."""
        from ..verify.analysis import ClosedLoop

        m = self._model(model)
        ks = [tuple(lp.structure.ss(th)) for lp, th in
              zip(self.loops, self.split(self.check_theta(theta)))]
        return ClosedLoop(m.plant, self.loops, ks)

    def report(self, theta, **kw) -> dict:
        from ..verify.reporting import report

        return report(self, theta, **kw)

    def unmet_constraints(self, theta, ev: Evaluation | None = None) -> list[str]:
        from ..verify.reporting import unmet_constraints

        return unmet_constraints(self, self.check_theta(theta), ev)

    def make_result(self, theta, *, solver: str, status: str, message: str, evaluations: int,
                    wall_time_s: float, seed=None, settings=None, history=None, extra=None):
        """The common `Result` for a final design (exact norms computed here)."""
        from ..verify.reporting import make_result

        return make_result(self, theta, solver=solver, status=status, message=message,
                           evaluations=evaluations, wall_time_s=wall_time_s, seed=seed,
                           settings=settings, history=history, extra=extra)

    def settings(self) -> dict:
        from ..verify.reporting import problem_settings

        return problem_settings(self)

    def with_structures(self, structures: Mapping[str, object], *, x0=None) -> "Problem":
        """A copy with the given loops' structures replaced (``{loop name: Structure}``), the
        same plants, objective and constraints."""
        unknown = [k for k in structures if k not in [lp.name for lp in self.loops]]
        if unknown:
            raise ModelError(f"with_structures: unknown loop(s) {unknown}")
        loops = [lp.with_structure(structures[lp.name]) if lp.name in structures else lp
                 for lp in self.loops]
        cons = self.constraints.items()
        return Problem(self.plants, loops, self.objective_terms, cons, name=self.name,
                       variant=self.variant, x0=x0, notes=self.notes, fixed_tol=self.fixed_tol,
                       refine=self.refine)

    def with_objective(self, terms) -> "Problem":
        """A copy with other objective terms (e.g. refined grids), the same plants, loops and
        constraints."""
        cons = self.constraints.items()
        return Problem(self.plants, self.loops, list(terms), cons, name=self.name,
                       variant=self.variant, x0=self.x0, notes=self.notes,
                       fixed_tol=self.fixed_tol, refine=self.refine)

    def describe(self) -> str:
        lines = [repr(self), "  objective: max of " + "; ".join(t.describe() for t in
                                                                 self.objective_terms)]
        for c in self.constraints.items():
            lines.append("  subject to: " + c.describe())
        for m in self.models:
            for f in m.loop.fixed:
                if f.kind != "structural":
                    lines.append(f"  model {m.name}: fixed mode {f.eigenvalue:.4g} "
                                 + (f"x{f.multiplicity} " if f.multiplicity > 1 else "")
                                 + f"({f.kind}, PBH {f.measure:.2g})")
            for h in self.held_modes.get(m.name, ()):
                lines.append(f"  model {m.name}: held mode {h.eigenvalue:.4g} ({h.kind}, "
                             f"left out of: {'; '.join(h.excluded_from)})")
        return "\n".join(lines)

    def __repr__(self):
        return (f"{type(self).__name__}({self.name or 'unnamed'}"
                f"{'/' + self.variant if self.variant else ''}: {self.n_params} parameters, "
                f"{len(self.objective_terms)} objective term(s), {len(self.plants)} model(s), "
                f"{self.n_sigma} sampled rows)")


class TuningProblem(Problem):
    """The single-model shorthand: ``TuningProblem(plant, loops, channels, grid,
    min_damping=..., controller_pole_margin=..., objective_lower_bound=...)`` is

        Problem(plant, loops, objective=[Hinf(ch.inputs, ch.outputs, grid=grid) for ch in channels],
                constraints=[Damping(min_damping), Stable(),
                             ControllerStable(controller_pole_margin),
                             NormBound(objective terms, lower=objective_lower_bound)])
    """

    def __init__(self, plant: GeneralizedPlant, loops: Sequence[Loop], channels, grid, *,
                 min_damping: float | None = None, controller_pole_margin: float | None = 1e-6,
                 objective_lower_bound: float | None = None, name: str = "",
                 variant: str | None = None, x0=None, notes: Sequence[str] = (),
                 stability_margin: float = 1e-6, refine: int | bool = 0):
        from .channels import Channel, validate_grid

        if isinstance(channels, (Channel, dict)) or (
                isinstance(channels, tuple) and len(channels) == 2 and
                isinstance(channels[0], (str, list, tuple)) and
                not isinstance(channels[0], (Channel, dict))):
            channels = [channels]
        self.channels = [Channel.coerce(c) for c in channels]
        if not self.channels:
            raise ModelError("at least one objective channel is needed")
        self.grid = validate_grid(grid)
        if min_damping is not None:
            min_damping = float(min_damping)
            if not (0.0 <= min_damping < 1.0):
                raise ModelError(f"min_damping must lie in [0, 1) (a floor on the damping "
                                 f"ratio; stability is always required), got {min_damping}")
        if controller_pole_margin is not None and not controller_pole_margin >= 0:
            raise ModelError(f"controller_pole_margin must be >= 0, got "
                             f"{controller_pole_margin}")
        self.plant = plant
        self.min_damping = min_damping
        self.controller_pole_margin = controller_pole_margin
        self.objective_lower_bound = objective_lower_bound
        self.stability_margin = stability_margin
        terms = [Hinf(c.inputs, c.outputs, grid=self.grid, name=c.name) for c in self.channels]
        cons: list = [Stable(stability_margin), ControllerStable(controller_pole_margin)]
        if min_damping is not None:
            cons.insert(0, Damping(min_damping))
        if objective_lower_bound is not None:
            cons.append(NormBound(tuple(terms), lower=float(objective_lower_bound)))
        super().__init__(plant, loops, terms, cons, name=name, variant=variant, x0=x0,
                         notes=notes, refine=refine)

    def with_structures(self, structures, *, x0=None):
        unknown = [k for k in structures if k not in [lp.name for lp in self.loops]]
        if unknown:
            raise ModelError(f"with_structures: unknown loop(s) {unknown}")
        loops = [lp.with_structure(structures[lp.name]) if lp.name in structures else lp
                 for lp in self.loops]
        return TuningProblem(self.plant, loops, self.channels, self.grid,
                             min_damping=self.min_damping,
                             controller_pole_margin=self.controller_pole_margin,
                             objective_lower_bound=self.objective_lower_bound, name=self.name,
                             variant=self.variant, x0=x0, notes=self.notes,
                             stability_margin=self.stability_margin, refine=self.refine)
