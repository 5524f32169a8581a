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
solve and kept (``compiled`` says whether it has been), so variants are cheap.  A built
problem is immutable (its analyses and compiled form depend on every field): a variant is a new
problem, ``prob.replace(constraints=[...])`` (any constructor argument), or
``prob.with_x0(theta)`` (another default start, sharing the compiled form).
This module declares: the coordinates, the checks, the variants and the solver protocol.  The
compiled form is `hinf_opt.compile.compiled.CompiledProblem` (``compiled_form``; the evaluation
and NLP members below forward to it), the verdicts and the `Result` are
`hinf_opt.verify.reporting`'s; both are reached through `provide`, not imported.

The solver protocol (all a solver may use of a problem, with what each member is) is typed in
`hinf_opt.compile.protocol.SolverProblem`; a test reads every solver's use of a problem against
it.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import numpy as np

from ..errors import ModelError, SignalError
from .closed_loop import Loop
from .parameters import ParameterSpace
from .systems import GeneralizedPlant
from .terms import Constraint, Constraints, Hinf, NormBound, default_grid

__all__ = ["Problem", "Evaluation", "NLPParts", "provide"]

# ----- the layers above the model -------------------------------------------------------------
# A Problem declares and checks; its compiled form (`hinf_opt.compile.compiled`: the analyses of
# the loops, the CasADi closed loop, evaluation) and its verdicts (`hinf_opt.verify.reporting`)
# belong to layers above this one, which this module does not import: the package's top level
# names them here (`provide`), and they load at their first use.
_PROVIDERS: dict = {}


def provide(layer: str, loader) -> None:
    """Name the module that serves ``layer`` ("compile" or "verify"): ``loader()`` returns it
    (called once, at the first use)."""
    _PROVIDERS[layer] = [loader, None]


def _provided(layer: str):
    try:
        entry = _PROVIDERS[layer]
    except KeyError:
        raise RuntimeError(f"no '{layer}' layer to compile or check a Problem with: import "
                           "hinf_opt (its top level provides them)") from None
    if entry[1] is None:
        entry[1] = entry[0]()
    return entry[1]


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
        if "_declared" not in self.__dict__:  # (a subclass records its own arguments first)
            self.__dict__["_declared"] = dict(
                plants=plants, loops=loops, objective=objective, constraints=constraints,
                name=name, variant=variant, x0=x0, notes=notes, fixed_tol=fixed_tol,
                refine=refine)
        self.plants = _as_plants(plants)
        self.refine = refine  # grid-refinement rounds every solver applies (hinf_opt.solvers.refine)
        self.name = name
        self.variant = variant
        self.notes = tuple(notes)
        self.loops = tuple(self._check_loops(loops))
        if isinstance(objective, Hinf):
            objective = [objective]
        try:
            objective = list(objective)
        except TypeError:
            raise ModelError(f"objective: expected an Hinf term or a list of them, got "
                             f"{type(objective).__name__}") from None
        if not objective or not all(isinstance(t, Hinf) for t in objective):
            raise ModelError("objective: expected one or more Hinf terms")
        if isinstance(constraints, (Constraint, Hinf)):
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
        self.objective_terms = tuple(objective)
        self.terms = tuple({id(t): t for t in copies.values()}.values())
        self._check_terms()
        self.space = ParameterSpace(self.loops, x0)
        if self.space.n == 0:
            raise ModelError("nothing to tune: every loop is fixed (give at least one loop a "
                             "structure with free parameters)")
        # the analyses of the loops (fixed modes split off, held modes, the plants' responses
        # on the grids) are the compile layer's: a bad input is an error here, all the same
        compiled = _provided("compile")
        compiled.analyse(self)
        self.controller_margin = self.constraints.controller.margin
        self._check_fixed_controllers()
        compiled.check_responses(self)
        # the compiled form (CasADi symbols and functions, the batch evaluator) is built at the
        # first use of one of its attributes (`__getattr__`): declaring and checking a problem,
        # or a variant of it, costs no compilation
        self.__dict__["_frozen"] = True

    # ----- immutable: variants are new problems ----------------------------------------------
    def __setattr__(self, name, value):
        if self.__dict__.get("_frozen"):
            raise AttributeError(
                f"a {type(self).__name__} is immutable once built (its analyses and compiled "
                f"form depend on every field): make a variant with "
                f"problem.replace({name}=...)")
        super().__setattr__(name, value)

    def __delattr__(self, name):
        if self.__dict__.get("_frozen"):
            raise AttributeError(f"a {type(self).__name__} is immutable once built")
        super().__delattr__(name)

    def replace(self, **changes) -> "Problem":
        """A new problem declared as this one with ``changes`` to its constructor's arguments
        (``problem.replace(constraints=[...])``, ``replace(x0=...)``, ``replace(name=...)``),
        built and checked anew; this problem (and its compiled form) is left as it is.
        `copy.replace(problem, ...)` (Python 3.13) does the same."""
        args = dict(self.__dict__["_declared"])
        unknown = sorted(set(changes) - set(args))
        if unknown:
            raise TypeError(f"{type(self).__name__}.replace: unknown argument(s) {unknown}; "
                            f"it takes {sorted(args)}")
        args.update(changes)
        return type(self)(**args)

    __replace__ = replace

    # ----- the compiled form, on first use -----------------------------------------------------
    _COMPILED = frozenset({"symbolic", "n_sigma", "_objective_expr", "_objective_rows", "sigma2",
                           "objective_fn", "value_and_grad", "norm_bounds", "norm_exprs",
                           "_norm_rows", "a_loop", "_a_jac", "closed_loop_fn",
                           "n_controller_states", "_batch"})

    def __getattr__(self, name):
        # called only for attributes not found otherwise: the compiled ones, from the compiled
        # form (built at the first such use)
        if name in Problem._COMPILED and "space" in self.__dict__:
            return getattr(self.compiled_form, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @property
    def compiled_form(self):
        """The compiled form (`hinf_opt.compile.compiled.CompiledProblem`): built at its first
        use, once (threads that ask at the same time wait for the one compilation), and kept."""
        d = self.__dict__
        c = d.get("_compiled_form")
        if c is None:
            with _COMPILE_LOCK:  # another thread compiling: wait for it
                c = d.get("_compiled_form")
                if c is None:
                    if d.get("_compiling"):  # asked for while compiling: not there
                        raise AttributeError(f"{type(self).__name__!r} object is being "
                                             "compiled")
                    d["_compiling"] = True
                    try:
                        c = _provided("compile").CompiledProblem(self)
                    finally:
                        d.pop("_compiling", None)
                    d["_compiled_form"] = c
        return c

    @property
    def compiled(self) -> bool:
        """Whether the compiled form has been built (it is, at the first evaluation)."""
        return "_compiled_form" in self.__dict__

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

    def loop_static_blocks(self, model):
        """(M11, M12, M21, M22, M22 is zero) of a model's loop matrix (numpy)."""
        return self.compiled_form.loop_static_blocks(model)

    def mode_specs_batch(self, model: str):
        return self.compiled_form.mode_specs_batch(model)

    def mode_specs_nlp(self, model: str, *, ratio: bool = False):
        """The mode constraints IPOPT sees for a model.  Stability margins are left out where a
        damping floor > 0 on every mode already implies Re(l) <= -zeta |l| (they can only bind
        within margin/zeta of the origin, and the final verdict checks them exactly)."""
        return self.compiled_form.mode_specs_nlp(model, ratio=ratio)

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

    def with_x0(self, x0) -> "Problem":
        """The same problem with another default start: a copy that shares this one's analyses
        and compiled form (neither depends on the start), so it costs nothing to make."""
        import copy

        space = copy.copy(self.space)
        space.x0 = space.check(x0, "x0")
        new = copy.copy(self)
        d = new.__dict__
        d["space"] = space
        d["_declared"] = {**d["_declared"], "x0": space.x0}
        d.pop("_exact_problem", None)  # (made from this one's start)
        return new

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
        return self.compiled_form.objective(theta)

    def sigma_rows(self, theta) -> np.ndarray:
        """Weighted sigma-max per objective (term, model) pair per frequency: shape (pairs, n)
        when every term has the same grid size, else a list of rows."""
        return self.compiled_form.sigma_rows(theta)

    def evaluate_unit_batch(self, U: np.ndarray) -> dict:
        """Objective, violation, min damping, ... for many unit points (rows of U)."""
        return self.compiled_form.evaluate_unit_batch(U)

    def loop_matrices(self, U: np.ndarray, model=None) -> np.ndarray:
        """The loop matrices (N, n, n) of a model at unit points ``U`` (rows), assembled by the
        batched path; their eigenvalues are the modes the constraints see."""
        return self.compiled_form.loop_matrices(U, model)

    def evaluate_batch(self, thetas: np.ndarray) -> dict:
        return self.compiled_form.evaluate_batch(thetas)

    def loop_eigenvalues(self, theta, model=None) -> np.ndarray:
        """Eigenvalues of a model's loop matrix (the modes the constraints see: without the
        held modes of `hinf_opt.compile.structural_modes`)."""
        return self.compiled_form.loop_eigenvalues(theta, model)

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


    def evaluate(self, theta) -> Evaluation:
        return self.compiled_form.evaluate(theta)

    # ----- the NLP (IPOPT) --------------------------------------------------------------------
    def nlp(self, u, *, ratio: bool = False, fd_hessian: bool = True,
            continuous: bool = False) -> NLPParts:
        """Squared objective rows and constraints ``g(u) <= 0`` as expressions of ``u`` (MX):
        mode blocks per model (damping floors, stability margins; exact eigenvector
        derivatives), norm constraints, the controllers' pole conditions (``continuous``: a
        damping band's rows in `ModeSpec`'s continuous form)."""
        return self.compiled_form.nlp(u, ratio=ratio, fd_hessian=fd_hessian,
                                      continuous=continuous)

    def controller_conditions_fn(self):
        """(CasADi function u -> rows c <= 0, labels) of the conditions on the controllers: the
        pole conditions of `ControllerStable` that bounds do not guarantee, then the rows of
        every `Constraint` subclass (`custom_fn`); (None, []) without any."""
        return self.compiled_form.controller_conditions_fn()

    def custom_fn(self):
        """(CasADi function u -> rows c <= 0, labels) of the problem's `Constraint`
        subclasses (`terms.Constraint`); (None, []) without any."""
        return self.compiled_form.custom_fn()

    def mode_block(self, model: str, specs, *, fd_hessian: bool = True):
        """A `ModeBlock` callback (u -> rows of the mode constraints ``specs``) of a model."""
        return self.compiled_form.mode_block(model, specs, fd_hessian=fd_hessian)

    def mode_constraint(self, which: str = "loop", zeta: float | None = None, *,
                        ratio: bool = False, fd_hessian: bool = True, model=None):
        """Back-compatible: the damping rows ``Re + zeta |l| <= 0`` of a model's loop modes
        (``which="loop"``), for tests and researchers."""
        return self.compiled_form.mode_constraint(which, zeta, ratio=ratio,
                                                  fd_hessian=fd_hessian, model=model)

    # ----- controllers, closed loops, reports ------------------------------------------------
    def closed_loop_ss(self, theta, model=None):
        """The symbolic closed loop (A, B, C, D) from w to z of a model, evaluated at theta."""
        return self.compiled_form.closed_loop_ss(theta, model)

    def controllers(self, theta) -> list:
        """One python-control system per loop (TransferFunction for SISO structures)."""
        out = []
        for lp, th in zip(self.loops, self.split(self.check_theta(theta))):
            out.append(lp.structure.tf(th) if hasattr(lp.structure, "num_den") else
                       lp.structure.to_control(th))
        return out

    def controller_dicts(self, theta) -> list[dict]:
        return _provided("verify").controller_dicts(self, theta)

    def numeric_closed_loop(self, theta, model=None):
        """The independent numeric closed loop (analysis path) of a model at theta."""
        return _provided("verify").numeric_closed_loop(self, theta, model)

    def report(self, theta, **kw) -> dict:
        return _provided("verify").report(self, theta, **kw)

    def unmet_constraints(self, theta, ev: Evaluation | None = None) -> list[str]:
        return _provided("verify").unmet_constraints(self, self.check_theta(theta), ev)

    def make_result(self, theta, *, solver: str, status: str, message: str, evaluations: int,
                    wall_time_s: float, seed=None, settings=None, history=None, extra=None):
        """The common `Result` for a final design (exact norms computed here)."""
        return _provided("verify").make_result(
            self, theta, solver=solver, status=status, message=message, evaluations=evaluations,
            wall_time_s=wall_time_s, seed=seed, settings=settings, history=history, extra=extra)

    def settings(self) -> dict:
        return _provided("verify").problem_settings(self)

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


