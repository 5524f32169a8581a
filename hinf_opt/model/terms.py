"""Objective and constraint terms: what a `Problem` is made of.

A problem is an objective (one `Hinf` term or a list of them: the objective is their maximum,
over every model they apply to) and a list of constraints:

=================================  =================================================================
``Hinf(inputs, outputs, grid=)``   sampled sigma-max of a closed-loop channel (any shape), times
                                   ``weight``, on the models named in ``models`` (default: all)
``Hinf(...) <= gamma``             a norm constraint (multi-objective designs); ``>= gamma`` too
``Damping(zeta, band=)``           damping ratio >= zeta for the closed-loop modes, or only those
                                   whose |imaginary part| lies in ``band`` (rad/s)
                                   (``exclude=``: modes you name as fixed, see below)
``Stable(margin=)``                every closed-loop mode has real part <= -margin
``ControllerStable(margin=)``      every controller pole has real part <= -margin
a `Constraint` subclass            your own rows c(theta) <= 0 of the controllers' parameters
                                   (e.g. a bound on a DC gain): one class, nothing else to write
=================================  =================================================================

A feasible design is always strictly stable: if no `Stable` term is given, ``Stable(1e-6)``
applies to every model, and ``ControllerStable(1e-6)`` to the controllers.  Modes that no loop
can move (see `hinf_opt.compile.modes`) are left out of a `Damping` or `Stable` term only with
``exclude_fixed=True``, and then listed in the result; otherwise they are checked once when the
problem is built, and a fixed mode that violates a term makes the problem infeasible, reported as
an error there rather than as a run whose every candidate fails.

With ``exclude_fixed=True`` a term also leaves out modes that the plant-only test cannot see but
no controller of the loops' structures moves (nearly uncontrollable or unobservable modes, and
modes at a zero of every controller, such as a washout's at s = 0: `hinf_opt.compile.structural_modes`).
Where that automatic test cannot decide, name them: ``exclude=`` a predicate of the open-loop
eigenvalue (``lambda l: abs(l) < 0.01``) or a list of approximate open-loop eigenvalues
(``exclude=[0.0]``: the mode nearest 0); each is left out where it violates the term, if its
closed-loop eigenvalue stays apart from the others, and listed in the result.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from ..errors import ModelError

#: violation tolerance of a feasible design (damping 1e-6 below its floor, a row 1e-6 above 0)
FEAS_TOL = 1e-6

__all__ = ["Constraint", "ControllerView", "Hinf", "NormBound", "Damping", "Stable",
           "ControllerStable", "default_grid"]


class Constraint:
    """The base of every constraint term.

    The built-in kinds (`Damping`, `Stable`, `NormBound`, `ControllerStable`) are met by the
    machinery that knows their structure (eigenvalue sensitivities, norm rows).  Any other kind
    is a subclass that states its rows ``c(theta) <= 0`` as CasADi expressions of the
    controllers' parameters; every solver (IPOPT's rows, BFGS's rows and their gradients, the
    population methods' violation), the verdict and the report then take it from there, with
    nothing else to write:

        class DCGainBound(ho.Constraint):          # |K(0)| <= kmax for every loop
            def __init__(self, kmax): self.kmax = kmax
            def rows(self, view):
                return ca.vertcat(*[ca.vec(ca.fabs(view.dc_gain(n))) - self.kmax
                                    for n in view.loops])
            def describe(self): return f"|K(0)| <= {self.kmax:g}"

    ``rows(view)`` returns an MX column (or a list of MX scalars); ``view`` is a
    `ControllerView`.  ``labels(view)`` names the rows (default: ``describe()`` and the row
    index).  Rows are best scaled to about 1 (solvers compare violations across rows)."""

    def rows(self, view: "ControllerView"):
        raise NotImplementedError(f"{type(self).__name__}.rows(view): the rows c(theta) <= 0")

    def labels(self, view: "ControllerView", n: int) -> list[str]:
        d = self.describe()
        return [d] if n == 1 else [f"{d} [{i}]" for i in range(n)]

    def describe(self) -> str:
        return type(self).__name__


class ControllerView:
    """What a `Constraint` subclass sees: the loops by name, each with its parameters
    ``params[name]`` (an MX column, in the structure's order, `Problem.param_names`) and its
    realisation ``ss[name] = (A, B, C, D)`` (MX matrices); ``theta`` is every parameter."""

    def __init__(self, theta, loops: Sequence[str], params: dict, ss: dict):
        self.theta = theta
        self.loops = tuple(loops)
        self.params = dict(params)
        self.ss = dict(ss)

    def dc_gain(self, loop: str):
        """K(0) = D - C A^-1 B of a loop's controller (MX; A must be invertible there)."""
        import casadi as ca

        A, B, C, D = self.ss[loop]
        if A.shape[0] == 0:
            return D
        return D - ca.mtimes(C, ca.solve(A, B))


def _names(v, what: str) -> tuple[str, ...]:
    from .systems import signal_names

    return signal_names(v, what)


def _models(models) -> tuple[str, ...] | None:
    if models is None:
        return None
    return _names(models, "models")


def _number(x, what: str, *, lo=None, hi=None, lo_open=False, hi_open=False) -> float:
    if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise ModelError(f"{what} must be a number, got {x!r}")
    x = float(x)
    if math.isnan(x):
        raise ModelError(f"{what} must be a number, got NaN")
    if lo is not None and (x < lo or (lo_open and x == lo)):
        raise ModelError(f"{what} must be {'>' if lo_open else '>='} {lo:g}, got {x:g}")
    if hi is not None and (x > hi or (hi_open and x == hi)):
        raise ModelError(f"{what} must be {'<' if hi_open else '<='} {hi:g}, got {x:g}")
    return x


def _grid(grid) -> np.ndarray | None:
    if grid is None:
        return None
    from .channels import grid_from_spec

    return grid_from_spec(grid)


def _band(band):
    if band is None:
        return None
    try:
        lo, hi = (float(b) for b in band)
    except (TypeError, ValueError):
        raise ModelError(f"band must be a (low, high) pair in rad/s, got {band!r}") from None
    if not (0 <= lo < hi) or math.isnan(lo) or math.isnan(hi):
        raise ModelError(f"band must satisfy 0 <= low < high (rad/s), got {band!r}")
    return (lo, hi)


@dataclass(frozen=True, eq=False)
class Hinf:
    """The sampled largest singular value of the closed-loop channel ``inputs -> outputs``
    (exogenous inputs and performance outputs of the generalised plant, by name), maximised
    over ``grid`` (rad/s; a list, an array or ``{"logspace": [a, b, n]}`` in decades), times
    ``weight``, on the models ``models`` (names of the problem's plants; None = every model).

    ``grid=None`` chooses 400 log-spaced points two decades around the plant's and weights'
    natural frequencies (see `default_grid`); the result always reports the exact norm too.

    ``grid="exact"`` (or ``exact=True``) makes the term the *exact* H-infinity norm of the
    channel (no grid: a level-set method finds the peak, see `hinf_opt.compile.exact`); such a term
    still keeps a sampling grid (``grid=None``'s automatic one with ``grid="exact"``, or the
    grid given with ``exact=True``) for the solvers that sample (population methods, IPOPT),
    while the nonsmooth solver `BFGS`, `Problem.evaluate` and the result use the exact norm."""

    inputs: tuple
    outputs: tuple
    grid: object = None
    weight: float = 1.0
    models: tuple | None = None
    name: str = ""
    exact: bool = False

    def __post_init__(self):
        set_ = object.__setattr__
        if isinstance(self.grid, str):
            if self.grid != "exact":
                raise ModelError(f"Hinf grid must be frequencies, a logspace spec or 'exact', "
                                 f"got {self.grid!r}")
            set_(self, "grid", None)
            set_(self, "exact", True)
        set_(self, "exact", _flag(self.exact, "Hinf exact"))
        set_(self, "inputs", _names(self.inputs, "Hinf inputs"))
        set_(self, "outputs", _names(self.outputs, "Hinf outputs"))
        set_(self, "grid", _grid(self.grid))
        set_(self, "weight", _number(self.weight, "Hinf weight", lo=0, lo_open=True))
        set_(self, "models", _models(self.models))
        if not self.name:
            set_(self, "name", f"{','.join(self.inputs)}->{','.join(self.outputs)}")

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.outputs), len(self.inputs)

    def __le__(self, gamma) -> "NormBound":
        return NormBound((self,), upper=_number(gamma, "norm bound", lo=0, lo_open=True))

    def __ge__(self, gamma) -> "NormBound":
        return NormBound((self,), lower=_number(gamma, "norm bound", lo=0))

    def __lt__(self, gamma):
        return self.__le__(gamma)

    def __gt__(self, gamma):
        return self.__ge__(gamma)

    def as_exact(self) -> "Hinf":
        """The same term with the exact norm (its grid kept for the solvers that sample)."""
        return self if self.exact else replace(self, exact=True)

    def describe(self) -> str:
        w = "" if self.weight == 1 else f"{self.weight:g} x "
        on = "" if self.models is None else f" on {', '.join(self.models)}"
        if self.exact:
            return f"{w}||{self.name}||_inf (exact){on}"
        g = "auto grid" if self.grid is None else \
            f"{self.grid.size} frequencies {self.grid[0]:.3g}..{self.grid[-1]:.3g} rad/s"
        return f"{w}sigma-max({self.name}) over {g}{on}"


@dataclass(frozen=True, eq=False)
class NormBound(Constraint):
    """``max over terms (and their models) of the sampled norm <= upper`` (or ``>= lower``)."""

    terms: tuple
    upper: float | None = None
    lower: float | None = None

    def __post_init__(self):
        terms = tuple(self.terms) if isinstance(self.terms, (list, tuple)) else (self.terms,)
        if not terms or not all(isinstance(t, Hinf) for t in terms):
            raise ModelError("NormBound needs one or more Hinf terms")
        object.__setattr__(self, "terms", terms)
        if (self.upper is None) == (self.lower is None):
            raise ModelError("NormBound needs exactly one of upper, lower")

    def describe(self) -> str:
        names = ", ".join(t.name for t in self.terms)
        return (f"max sigma({names}) <= {self.upper:g}" if self.upper is not None else
                f"max sigma({names}) >= {self.lower:g}")


def damping_of(eigs):
    """zeta = -Re(l)/|l| (MATLAB damp); an eigenvalue at the origin has zeta = 0."""
    eigs = np.asarray(eigs)
    mag = np.abs(eigs)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(mag > 0, -eigs.real / np.where(mag > 0, mag, 1.0), 0.0)


@dataclass(frozen=True, eq=False)
class Damping(Constraint):
    """Damping ratio >= ``zeta`` (in [0, 1)) for the closed-loop modes of the loop (plant and
    controller states), or only for those with ``band[0] <= |Im(l)| <= band[1]`` (rad/s).
    Fixed modes (no loop moves them) are left out only with ``exclude_fixed=True``."""

    zeta: float
    band: tuple | None = None
    models: tuple | None = None
    exclude_fixed: bool = False
    exclude: object = None

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "zeta", _number(self.zeta, "Damping zeta", lo=0, hi=1, hi_open=True))
        set_(self, "band", _band(self.band))
        set_(self, "models", _models(self.models))
        set_(self, "exclude_fixed", _flag(self.exclude_fixed, "Damping exclude_fixed"))
        set_(self, "exclude", _exclude(self.exclude, "Damping exclude"))

    def fixed_mode_conflict(self, lam, in_weights: bool = False) -> str | None:
        """What a mode that no controller moves, at ``lam``, does to this floor: None if it
        meets it (or lies outside the band), else why the floor cannot be met."""
        inband = self.band is None or self.band[0] <= abs(lam.imag) <= self.band[1]
        if not inband or damping_of(lam) >= self.zeta - FEAS_TOL:
            return None
        return (f"has damping {damping_of(lam):.4g} < {self.zeta:g}: no controller moves it, "
                f"so {self.describe()} cannot be met; pass exclude_fixed=True to leave fixed "
                "modes out (they are then listed in the result)")

    def describe(self) -> str:
        b = "" if self.band is None else f" for modes with {self.band[0]:g} <= |Im| <= " \
                                         f"{self.band[1]:g} rad/s"
        return (f"damping >= {self.zeta:g}{b}" + (" (fixed modes excluded)" if
                                                   self.exclude_fixed else "") +
                _describe_exclude(self.exclude))


@dataclass(frozen=True, eq=False)
class Stable(Constraint):
    """Every closed-loop mode (weights' states included) has real part <= -``margin`` (> 0).
    Fixed modes are left out only with ``exclude_fixed=True`` (and then listed in the result)."""

    margin: float = 1e-6
    models: tuple | None = None
    exclude_fixed: bool = False
    exclude: object = None

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "margin", _number(self.margin, "Stable margin", lo=0, lo_open=True))
        set_(self, "models", _models(self.models))
        set_(self, "exclude_fixed", _flag(self.exclude_fixed, "Stable exclude_fixed"))
        set_(self, "exclude", _exclude(self.exclude, "Stable exclude"))

    def fixed_mode_conflict(self, lam, in_weights: bool = False) -> str | None:
        """What a mode that no controller moves, at ``lam``, does to stability: None if its
        real part is <= -margin, else why the closed loop cannot be strictly stable
        (``in_weights``: the mode lies in the weights' states)."""
        if lam.real <= -self.margin:
            return None
        return (f"has real part {lam.real:.4g} > -{self.margin:g}: no controller moves it, so "
                "the closed loop cannot be strictly stable; "
                + ("it lies in the weights' states: make the weights stable" if in_weights else
                   "pass Stable(exclude_fixed=True) to leave fixed modes out (they are then "
                   "listed in the result)"))

    def describe(self) -> str:
        return (f"closed loop stable, Re <= -{self.margin:g}" +
                (" (fixed modes excluded)" if self.exclude_fixed else "") +
                _describe_exclude(self.exclude))


@dataclass(frozen=True, eq=False)
class ControllerStable(Constraint):
    """Every controller pole has real part <= -``margin``; ``margin=None`` allows unstable
    controllers.  Where a structure guarantees it (lead-lag time constants > 0, poles given by
    positive parameters) this is a bound on the parameters; otherwise smooth Hurwitz conditions on
    the controller's characteristic polynomial (finite at repeated poles)."""

    margin: float | None = 1e-6

    def __post_init__(self):
        if self.margin is not None:
            object.__setattr__(self, "margin",
                               _number(self.margin, "ControllerStable margin", lo=0))

    def describe(self) -> str:
        return "controllers unrestricted" if self.margin is None else \
            f"controller poles Re <= -{self.margin:g}"


def _exclude(v, what):
    """None, a predicate of a complex eigenvalue, or a non-empty list of approximate
    eigenvalues (numbers, complex allowed) -> a tuple of complex."""
    if v is None or callable(v):
        return v
    if isinstance(v, (bool, np.bool_, str, bytes)):
        raise ModelError(f"{what} must be a predicate of an eigenvalue or a list of "
                         f"eigenvalues, got {v!r}")
    items = [v] if isinstance(v, (int, float, complex, np.number)) else v
    try:
        items = list(items)
    except TypeError:
        raise ModelError(f"{what} must be a predicate of an eigenvalue or a list of "
                         f"eigenvalues, got {type(v).__name__}") from None
    out = []
    for x in items:
        if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, complex, np.number)):
            raise ModelError(f"{what}: expected numbers (approximate eigenvalues), got {x!r}")
        x = complex(x)
        if not (math.isfinite(x.real) and math.isfinite(x.imag)):
            raise ModelError(f"{what}: eigenvalues must be finite, got {x!r}")
        out.append(x)
    if not out:
        raise ModelError(f"{what}: give at least one eigenvalue (or None)")
    return tuple(out)


def _describe_exclude(v) -> str:
    if v is None:
        return ""
    if callable(v):
        return f" (modes named by {getattr(v, '__name__', 'a predicate')} excluded)"
    return " (modes near " + ", ".join(f"{x.real:g}" if x.imag == 0 else f"{x:g}"
                                       for x in v) + " excluded)"


def _flag(v, what):
    if not isinstance(v, (bool, np.bool_)):
        raise ModelError(f"{what} must be True or False, got {v!r}")
    return bool(v)


def default_grid(plants, n: int = 400) -> np.ndarray:
    """Log-spaced frequencies two decades below and above the natural frequencies of the
    plants' modes (zero modes ignored), at least 1e-3..1e3 rad/s around 1 if there are none."""
    mags = []
    for gp in plants:
        if gp.n_states:
            m = np.abs(np.linalg.eigvals(gp.A))
            mags.extend(m[m > 1e-9])
    lo, hi = (min(mags), max(mags)) if mags else (1.0, 1.0)
    return np.logspace(np.log10(lo) - 2, np.log10(hi) + 2, n)


@dataclass
class Constraints:
    """The constraint terms of a problem, sorted by kind."""

    damping: list = field(default_factory=list)
    stable: list = field(default_factory=list)
    norms: list = field(default_factory=list)
    controller: ControllerStable | None = None
    custom: list = field(default_factory=list)  # other `Constraint` subclasses, in order

    def items(self, *, norms=None) -> list:
        """Every term, as a list `from_list` takes back: damping, stability, norm bounds
        (``norms`` instead, when given), the controllers' term, the other `Constraint`s."""
        return (self.damping + self.stable + list(self.norms if norms is None else norms) +
                [self.controller] + self.custom)

    @classmethod
    def from_list(cls, items: Sequence) -> "Constraints":
        out = cls()
        for i, c in enumerate(items):
            if isinstance(c, Damping):
                out.damping.append(c)
            elif isinstance(c, Stable):
                out.stable.append(c)
            elif isinstance(c, NormBound):
                out.norms.append(c)
            elif isinstance(c, ControllerStable):
                if out.controller is not None:
                    raise ModelError("constraints: more than one ControllerStable term")
                out.controller = c
            elif isinstance(c, Hinf):
                raise ModelError(f"constraints[{i}]: a bare Hinf term is an objective; write "
                                 "Hinf(...) <= gamma for a norm constraint")
            elif isinstance(c, Constraint):
                if type(c).rows is Constraint.rows:
                    raise ModelError(f"constraints[{i}]: {type(c).__name__} is a Constraint "
                                     "without rows(view): implement it (the rows c <= 0)")
                out.custom.append(c)
            else:
                raise ModelError(f"constraints[{i}]: expected Damping, Stable, "
                                 f"ControllerStable, Hinf(...) <= gamma or a Constraint "
                                 f"subclass, got {type(c).__name__}")
        if not out.stable:
            out.stable.append(Stable())
        if out.controller is None:
            out.controller = ControllerStable()
        return out
