"""Controller parameterisations: a free parameter vector ``theta`` -> a controller (Ak, Bk, Ck, Dk).

A *structure* describes a fixed-structure controller: its free parameters (names, bounds, which
ones are searched on a log scale, a default start point) and how a parameter vector becomes a
state-space realisation. The realisation is built once from elementary CasADi SX operations and
stored as a cached :class:`casadi.Function`; the symbolic (:meth:`Structure.ss_symbolic`) and the
numeric (:meth:`Structure.ss`) realisations both evaluate that one function, so they cannot
disagree, and CasADi can differentiate it.

Structures
----------
=========================  =====================================================================
``Polynomial(m, n)``       ``k (s^m + a1 s^(m-1) + ... + am) / (s^n + b1 s^(n-1) + ... + bn)``
``GainZerosPoles(...)``    ``k prod(s + z_i) prod(s^2 + 2 sigma s + sigma^2 + omega^2) / (poles)``
``LeadLag(stages)``        ``kG (T1 s + 1)(T2 s + 1) / ((T3 s + 1)(T4 s + 1))`` [x washout]
``StaticGain(p, m)``       ``Dk`` free (p x m), no states
``StateSpaceFixedOrder``   every entry of Ak, Bk, Ck (and optionally Dk) free
``Custom(params, tf=/ss=)`` a function of the parameters (CasADi SX) gives num/den or Ak..Dk
``Fixed(K)``               a given controller (no free parameters)
=========================  =====================================================================

(The thesis' own Eskom structures ``FirstOrder``, ``SecondOrder`` and ``Governor`` live with the
cases, in :mod:`hinf_opt.cases.thesis`.)

Ties and expressions
--------------------
:meth:`Structure.tie` makes a parameter follow an expression of the others
(``LeadLag(stages=2).tie(T2="T1", T4="T3")`` is two identical lead-lag stages, also spelt
``LeadLag(stages=2, tie_stages=True)``).

Controller stability
--------------------
:meth:`Structure.stability_conditions` gives smooth conditions for poles at real part <= -margin:
bounds where the structure guarantees it (lead-lag time constants, positive pole parameters),
Hurwitz conditions on the characteristic polynomial otherwise (finite at repeated poles, unlike
eigenvalue derivatives).

SISO structures are realised in the controllable canonical form of MATLAB's ``tf2ss``: with the
transfer function written as ``(n0 s^n + ... + nn) / (s^n + d1 s^(n-1) + ... + dn)`` (monic
denominator, numerator padded to degree n),
``Ak = [[-d1, ..., -dn], [I_(n-1), 0]]``, ``Bk = e1``, ``Ck = [n1 - n0 d1, ..., nn - n0 dn]``,
``Dk = n0``.

Bounds, fixing and log scales
-----------------------------
Every constructor takes bounds overrides as keyword arguments ``key=(lower, upper)``. A key is a
parameter name (``k``, ``T3``, ``zp1_im``) or a *group* name that stands for several parameters
(``T`` = every lead-lag time constant, ``p`` = every real pole, ``A`` = every entry of Ak, ...;
see :attr:`Structure.groups`). Groups are applied first and single names after them, so
``LeadLag(T=(1e-3, 10), T1=(0, 1))`` sets T1 to [0, 1] and the other time constants to
[1e-3, 10]. The same keys work in :meth:`Structure.bounds`, :meth:`Structure.fix`,
:meth:`Structure.with_log_scale` and :meth:`Structure.with_x0`, which all return a new structure
and leave the original unchanged. Bounds may be infinite (``math.inf``), never NaN or inverted;
a log scale needs a positive lower bound. Invalid input raises :class:`ValueError` naming the
parameter and the problem.

A fixed value is removed from the free vector ``theta``; it need not lie within the search bounds,
but it must be finite, and positive where the realisation divides by the parameter.

Serialisation
-------------
:meth:`Structure.to_dict` gives a JSON-ready dict (type name, constructor arguments, bounds,
log-scaled names, start values, fixed values; infinite bounds as ``None``) and :func:`from_dict`
rebuilds the structure. A hand-written dict may leave out everything but ``type``.
"""

from __future__ import annotations

import abc
import copy
import inspect
import math
import operator
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import reduce
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple, TypeVar

import casadi as ca
import numpy as np

if TYPE_CHECKING:  # python-control (and with it scipy.signal, matplotlib) only where used
    import control

__all__ = [
    "Custom",
    "Fixed",
    "GainZerosPoles",
    "LeadLag",
    "Param",
    "Polynomial",
    "StateSpaceFixedOrder",
    "StaticGain",
    "Structure",
    "TransferFunctionStructure",
    "from_dict",
]

_S = TypeVar("_S", bound="Structure")

Bounds = tuple[float, float]
"""A ``(lower, upper)`` pair; either may be infinite."""

_DIVIDES = (
    "the realisation divides by the denominator's leading coefficient, which contains this "
    "parameter as a factor"
)


class Param(NamedTuple):
    """Specification of one parameter, as a structure's constructor declares it: name, default
    bounds, default start value and, if the realisation divides by it, why it must stay > 0."""

    name: str
    lower: float
    upper: float
    start: float
    positive_reason: str | None = None  # why the parameter must stay > 0, if it must


_Param = Param


# --------------------------------------------------------------------------------------------
# symbolic polynomial helpers (coefficient lists, highest power first; entries SX or float)
# --------------------------------------------------------------------------------------------


def _polymul(a: Sequence[Any], b: Sequence[Any]) -> list[Any]:
    """Product of two polynomials given as coefficient lists."""
    out: list[Any] = [0.0] * (len(a) + len(b) - 1)
    for i, ai in enumerate(a):
        for j, bj in enumerate(b):
            out[i + j] = out[i + j] + ai * bj
    return out


def _polyprod(factors: Iterable[Sequence[Any]]) -> list[Any]:
    """Product of several polynomials (``[1.0]`` for none)."""
    return reduce(_polymul, factors, [1.0])


def _sx_matrix(rows: Sequence[Sequence[Any]], n_rows: int, n_cols: int) -> ca.SX:
    """An ``n_rows x n_cols`` SX matrix from nested lists of SX scalars and floats."""
    if n_rows == 0 or n_cols == 0:
        return ca.SX(n_rows, n_cols)
    return ca.SX(ca.vertcat(*[ca.horzcat(*row) for row in rows]))


def _controllable_canonical(
    num: Sequence[Any], den: Sequence[Any]
) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """MATLAB ``tf2ss`` realisation of the proper transfer function ``num / den``.

    The denominator is divided by its leading coefficient ``den[0]``, which must not vanish.
    """
    n = len(den) - 1
    lead = den[0]
    b = [c / lead for c in [0.0] * (len(den) - len(num)) + list(num)]
    d = [c / lead for c in den[1:]]
    shift = [[1.0 if j == i else 0.0 for j in range(n)] for i in range(n - 1)]
    a_rows = [[-di for di in d], *shift]
    b_rows = [[1.0 if i == 0 else 0.0] for i in range(n)]
    c_rows = [[b[i + 1] - b[0] * d[i] for i in range(n)]]
    return (
        _sx_matrix(a_rows, n, n),
        _sx_matrix(b_rows, n, 1),
        _sx_matrix(c_rows, 1, n),
        _sx_matrix([[b[0]]], 1, 1),
    )


# --------------------------------------------------------------------------------------------
# formatting helpers for describe()
# --------------------------------------------------------------------------------------------


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def _poly_str(monic: np.ndarray) -> str:
    """``s^2 + 9.243 s + 2.878`` for the monic coefficients ``[1, 9.243, 2.878]``."""
    n = len(monic) - 1
    powers = ["1" if p == 0 else "s" if p == 1 else f"s^{p}" for p in range(n, -1, -1)]
    text = powers[0]
    for c, power in zip(monic[1:], powers[1:], strict=True):
        if c == 0:
            continue
        term = _fmt(abs(c)) + ("" if power == "1" else f" {power}")
        text += (" - " if c < 0 else " + ") + term
    return text


def _factors(roots: np.ndarray) -> list[str]:
    """``["(s + 7.69)^2", "(s^2 + 2 s + 5)"]`` for the given roots, repeated factors merged."""
    scale = np.maximum(np.abs(roots), np.finfo(float).tiny)
    is_real = np.abs(roots.imag) <= 1e-6 * scale
    factors = []
    for r in sorted(roots[is_real].real, key=abs):
        factors.append("s" if r == 0 else f"(s {'-' if r > 0 else '+'} {_fmt(abs(r))})")
    for r in sorted(roots[~is_real & (roots.imag > 0)], key=abs):
        factors.append(f"({_poly_str(np.array([1.0, -2.0 * r.real, abs(r) ** 2]))})")
    counts: dict[str, int] = {}
    for f in factors:
        counts[f] = counts.get(f, 0) + 1
    return [f if m == 1 else f"{f}^{m}" for f, m in counts.items()]


# --------------------------------------------------------------------------------------------
# the base class
# --------------------------------------------------------------------------------------------


class Structure(abc.ABC):
    """A controller parameterisation (abstract base class).

    Subclasses declare their parameters (a list of :class:`Param`) and implement
    :meth:`realise` (SISO transfer functions: :class:`TransferFunctionStructure` and
    :meth:`~TransferFunctionStructure.polynomials`); :class:`Custom` wraps a function instead.
    Instances are immutable in practice: :meth:`fix`, :meth:`tie`, :meth:`bounds`,
    :meth:`with_log_scale` and :meth:`with_x0` return modified copies.

    Writing a new structure::

        class PSS1(TransferFunctionStructure):   # k (T s + 1) / (a T s + 1)
            def __init__(self, **bounds):
                super().__init__([Param("k", 0, 50, 1), Param("T", 1e-3, 10, 0.1),
                                  Param("a", 0.05, 1, 0.2, "the pole is -1/(a T)")],
                                 n_states=1, overrides=bounds)
            def polynomials(self, p):   # p: parameter name -> CasADi SX (or float if fixed)
                return [p["k"] * p["T"], p["k"]], [p["a"] * p["T"], 1.0]

    (or ``Custom(params, tf=lambda p: (num, den))``).  Override :meth:`stability_conditions`
    when the structure guarantees stable poles for parameters within simple bounds.

    Attributes
    ----------
    n_states, n_inputs, n_outputs : int
        Controller order and numbers of controller inputs (measurements) and outputs (controls).
    """

    _registry: ClassVar[dict[str, type[Structure]]] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        Structure._registry[cls.__name__] = cls

    def __init__(
        self,
        params: Sequence[Param],
        groups: Mapping[str, Sequence[str]] | None = None,
        *,
        n_states: int,
        n_inputs: int = 1,
        n_outputs: int = 1,
        args: Mapping[str, Any] | None = None,
        overrides: Mapping[str, Bounds] | None = None,
        log_scale: str | Iterable[str] = (),
    ) -> None:
        self.n_states = _count(n_states, "n_states")
        self.n_inputs = _count(n_inputs, "n_inputs", minimum=1)
        self.n_outputs = _count(n_outputs, "n_outputs", minimum=1)
        self._args = dict(args or {})
        params = [p if isinstance(p, Param) else Param(*p) for p in params]
        self._all = tuple(p.name for p in params)
        if len(set(self._all)) != len(self._all):
            raise ValueError(f"{type(self).__name__}: duplicate parameter names {self._all}")
        self._index = {name: i for i, name in enumerate(self._all)}
        self._groups = {g: tuple(names) for g, names in (groups or {}).items() if names}
        self._tied: dict[str, Any] = {}
        self._lower = np.array([p.lower for p in params], dtype=float)
        self._upper = np.array([p.upper for p in params], dtype=float)
        self._start = np.array([p.start for p in params], dtype=float)
        self._log = np.zeros(len(params), dtype=bool)
        self._positive_reason = tuple(p.positive_reason for p in params)
        self._fixed: dict[str, float] = {}
        self._functions: dict[str, ca.Function] = {}
        for name in self._all:
            self._check_bounds(name)
        self._set_bounds(overrides or {})
        self._set_log_scale(_as_names(log_scale), enabled=True)

    # ---- the parameter vector ---------------------------------------------------------------

    @property
    def names(self) -> list[str]:
        """Names of the free parameters, in the order of ``theta``."""
        return [n for n in self._all if n not in self._fixed and n not in self._tied]

    @property
    def n_params(self) -> int:
        """Number of free parameters (the length of ``theta``)."""
        return len(self.names)

    @property
    def tied(self) -> dict[str, Any]:
        """The tied parameters and the expressions they follow."""
        return dict(self._tied)

    @property
    def lower(self) -> np.ndarray:
        """Lower bounds of the free parameters."""
        return self._lower[self._free_mask()]

    @property
    def upper(self) -> np.ndarray:
        """Upper bounds of the free parameters."""
        return self._upper[self._free_mask()]

    @property
    def log_scale(self) -> np.ndarray:
        """``True`` where a free parameter is searched on a log scale (only where lower > 0)."""
        return self._log[self._free_mask()]

    @property
    def x0(self) -> np.ndarray:
        """A default start point within the bounds.

        Each parameter starts at its nominal value (the structure's default or the one set by
        :meth:`with_x0`) if that lies within its bounds, otherwise at the middle of the bounds
        (the geometric middle on a log scale), or at the finite bound if the other is infinite.
        """
        out = []
        for start, lo, hi, log in zip(
            self._start, self._lower, self._upper, self._log, strict=True
        ):
            if lo <= start <= hi:
                out.append(start)
            elif math.isfinite(lo) and math.isfinite(hi):
                out.append(math.sqrt(lo * hi) if log else 0.5 * (lo + hi))
            else:
                out.append(min(max(start, lo), hi))
        return np.array(out, dtype=float)[self._free_mask()]

    @property
    def fixed(self) -> dict[str, float]:
        """The fixed parameters and their values."""
        return dict(self._fixed)

    @property
    def groups(self) -> dict[str, list[str]]:
        """Group names accepted wherever a parameter name is, and the parameters they stand for."""
        return {g: list(names) for g, names in self._groups.items()}

    # ---- modified copies --------------------------------------------------------------------

    def fix(self: _S, **values: float) -> _S:
        """Return a copy with the given parameters (names or groups) fixed at the given values.

        A fixed parameter leaves ``theta``; fixing an already fixed parameter changes its value.
        """
        new = self._copy()
        new._set_fixed(values)
        return new

    def tie(self: _S, **expressions: str | Callable[[Mapping[str, Any]], Any]) -> _S:
        """Return a copy in which each named parameter follows an expression of the others.

        An expression is a parameter name (``tie(T2="T1")``: both stages of a lead-lag alike), a
        linear combination as text (``tie(T4="0.5*T3 + 0.1*T2")``), or a callable of the
        parameter dict (CasADi SX values, floats where fixed) returning an SX expression (such a
        structure cannot be saved with :meth:`to_dict`).  A tied parameter leaves ``theta``; its
        own bounds no longer apply, so make sure the expression stays where the realisation needs
        it (e.g. > 0 for a denominator time constant).
        """
        new = self._copy()
        for name, expr in expressions.items():
            if name not in self._index:
                raise ValueError(f"{self._title()} has no parameter {name!r} to tie; "
                                 f"parameters: {', '.join(self._all)}")
            new._require_free(name, "tie")
            if isinstance(expr, str):
                from .systems import parse_linear_combination

                try:
                    terms = parse_linear_combination(expr)
                except Exception as exc:
                    raise ValueError(f"{self._label(name)}: cannot read the tie expression "
                                     f"{expr!r} ({exc})") from None
                bad = [t for t in terms if t not in self._index or t == name]
                if bad:
                    raise ValueError(f"{self._label(name)}: tie expression {expr!r} names "
                                     f"{bad}, not other parameters of {self._title()}")
                chained = [t for t in terms if t in new._tied]
                if chained:
                    raise ValueError(f"{self._label(name)}: tie expression {expr!r} names tied "
                                     f"parameter(s) {chained}; tie to free or fixed ones")
            elif not callable(expr):
                raise ValueError(f"{self._label(name)}: a tie is a parameter name, a linear "
                                 f"expression or a callable, got {expr!r}")
            if any(isinstance(e, str) and name in _tie_names(e) for e in new._tied.values()):
                raise ValueError(f"{self._label(name)}: another parameter is tied to it")
            new._tied[name] = expr
        return new

    def bounds(self: _S, **ranges: Bounds) -> _S:
        """Return a copy with new ``(lower, upper)`` bounds for the given names or groups."""
        new = self._copy()
        new._set_bounds(ranges)
        return new

    def with_log_scale(self: _S, *names: str, enabled: bool = True) -> _S:
        """Return a copy that searches the given parameters (names or groups) on a log scale.

        ``enabled=False`` switches them back to a linear scale.
        """
        new = self._copy()
        new._set_log_scale(names, enabled=enabled)
        return new

    def with_x0(self: _S, **values: float) -> _S:
        """Return a copy whose default start point has the given values (within the bounds)."""
        new = self._copy()
        new._set_start(values, within_bounds=True)
        return new

    # ---- realisations -----------------------------------------------------------------------

    @property
    def is_fixed(self) -> bool:
        """A structure without free parameters is a given controller."""
        return False

    def stability_conditions(self, p: Mapping[str, Any], margin: float) -> list[tuple[Any, bool]]:
        """Conditions ``g(p) <= 0`` that together put every controller pole at real part
        <= -``margin``, each with a flag saying whether the parameters' bounds already guarantee
        it.  Default: Hurwitz conditions on the characteristic polynomial of Ak shifted by the
        margin (polynomial in the entries, so finite and smooth at repeated poles); transfer
        function structures use their denominator."""
        if self.n_states == 0:
            return []
        A = self.realise(p)[0]
        return [(g, False) for g in hurwitz_conditions(charpoly(A), margin)]

    def stability_function(self, margin: float) -> tuple[ca.Function | None, list[str]]:
        """``theta -> g`` of the conditions the bounds do not guarantee (None if all are), and a
        description of each condition kept."""
        def build():
            theta = ca.SX.sym("theta", self.n_params)
            conds = self.stability_conditions(self._parameters(theta), margin)
            kept = [ca.SX(g) for g, sure in conds if not sure]
            return ca.Function("stability", [theta], [ca.vertcat(*kept) if kept else
                                                      ca.SX(0, 1)])
        f = self._cached(f"stab{margin!r}", build)
        if f.size1_out(0) == 0:
            return None, []
        return f, [f"{self._title()} pole condition {i + 1}" for i in range(f.size1_out(0))]

    @property
    def ss_function(self) -> ca.Function:
        """The cached CasADi function ``theta -> (Ak, Bk, Ck, Dk)`` (SX, differentiable)."""
        return self._cached("ss", self._build_ss_function)

    def ss_symbolic(self, theta: ca.SX | ca.MX) -> tuple[Any, Any, Any, Any]:
        """Symbolic realisation ``(Ak, Bk, Ck, Dk)`` for a CasADi SX or MX column ``theta``.

        Sizes are ``(n_states, n_states)``, ``(n_states, n_inputs)``, ``(n_outputs, n_states)``
        and ``(n_outputs, n_inputs)``; they are empty where ``n_states`` is 0. The result calls
        :attr:`ss_function`: for SX the expressions are inlined, for MX they are one call node
        of that SX function (CasADi differentiates both).
        """
        if not isinstance(theta, (ca.SX, ca.MX)):
            raise TypeError(
                f"theta must be a casadi SX or MX column, not {type(theta).__name__}; "
                "use ss() for numbers"
            )
        if theta.shape != (self.n_params, 1):
            raise ValueError(
                f"theta must be a {self.n_params}x1 column for {self._title()}, "
                f"got {theta.shape[0]}x{theta.shape[1]}"
            )
        a, b, c, d = self.ss_function(theta)
        return a, b, c, d

    def ss(
        self, theta: Sequence[float] | np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Numeric realisation ``(Ak, Bk, Ck, Dk)`` as numpy arrays (see :meth:`ss_symbolic`)."""
        a, b, c, d = self.ss_function(self._numeric(theta))
        return a.full(), b.full(), c.full(), d.full()

    def to_control(self, theta: Sequence[float] | np.ndarray) -> control.StateSpace:
        """The controller as a :class:`control.StateSpace`."""
        import control

        return control.ss(*self.ss(theta))

    def tf(self, theta: Sequence[float] | np.ndarray) -> control.TransferFunction:
        """The controller as a :class:`control.TransferFunction`."""
        import control

        return control.ss2tf(self.to_control(theta))

    def describe(self, theta: Sequence[float] | np.ndarray) -> str:
        """A human-readable description of the controller at ``theta``."""
        matrices = self.ss(theta)
        with np.printoptions(precision=4):
            parts = [f"{n} =\n{m}" for n, m in zip(("Ak", "Bk", "Ck", "Dk"), matrices, strict=True)]
        return "\n".join(parts if self.n_states else parts[3:])

    # ---- serialisation ----------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready description; :func:`from_dict` rebuilds the structure from it."""

        def finite_or_none(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "type": type(self).__name__,
            "args": dict(self._args),
            "bounds": {
                n: [finite_or_none(lo), finite_or_none(hi)]
                for n, lo, hi in zip(self._all, self._lower, self._upper, strict=True)
            },
            "log_scale": [n for n, log in zip(self._all, self._log, strict=True) if log],
            "x0": {n: float(v) for n, v in zip(self._all, self._start, strict=True)},
            "fixed": dict(self._fixed),
            "tied": self._tied_dict(),
        }

    def _tied_dict(self) -> dict[str, str]:
        out = {}
        for n, e in self._tied.items():
            if not isinstance(e, str):
                raise ValueError(f"{self._label(n)} is tied by a callable, which cannot be saved;"
                                 " tie by a name or a linear expression to save the structure")
            out[n] = e
        return out

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self._args.items())
        fixed = f", fixed={self._fixed!r}" if self._fixed else ""
        tied = f", tied={ {k: (v if isinstance(v, str) else '<fn>') for k, v in self._tied.items()} !r}" \
            if self._tied else ""
        return f"{type(self).__name__}({args}) <free: {', '.join(self.names)}{fixed}{tied}>"

    # ---- to implement -----------------------------------------------------------------------

    @abc.abstractmethod
    def realise(self, p: Mapping[str, Any]) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        """``(Ak, Bk, Ck, Dk)`` as SX matrices from every parameter by name (SX or float)."""

    # ---- internals --------------------------------------------------------------------------

    def _title(self) -> str:
        return type(self).__name__

    def _label(self, name: str) -> str:
        return f"{self._title()} parameter {name!r}"

    def _free_mask(self) -> np.ndarray:
        return np.array([n not in self._fixed and n not in self._tied for n in self._all],
                        dtype=bool)

    def _copy(self: _S) -> _S:
        new = copy.copy(self)
        new._lower = self._lower.copy()
        new._upper = self._upper.copy()
        new._start = self._start.copy()
        new._log = self._log.copy()
        new._fixed = dict(self._fixed)
        new._tied = dict(self._tied)
        new._functions = {}
        return new

    def _cached(self, key: str, build: Callable[[], ca.Function]) -> ca.Function:
        if key not in self._functions:
            self._functions[key] = build()
        return self._functions[key]

    def _parameters(self, theta: ca.SX) -> dict[str, Any]:
        """Every parameter by name: an entry of ``theta`` if free, a float if fixed, the tie
        expression's value if tied."""
        free = iter(range(self.n_params))
        p = {n: self._fixed[n] if n in self._fixed else theta[next(free)] for n in self._all
             if n not in self._tied}
        for n, e in self._tied.items():
            if isinstance(e, str):
                from .systems import parse_linear_combination

                p[n] = sum(c * p[t] for t, c in parse_linear_combination(e).items())
            else:
                p[n] = e(dict(p))
        return {n: p[n] for n in self._all}

    def _build_ss_function(self) -> ca.Function:
        theta = ca.SX.sym("theta", self.n_params)
        return ca.Function(
            "ss",
            [theta],
            list(self.realise(self._parameters(theta))),
            ["theta"],
            ["Ak", "Bk", "Ck", "Dk"],
        )

    def _numeric(self, theta: Sequence[float] | np.ndarray) -> ca.DM:
        t = np.asarray(theta, dtype=float)
        if t.size != self.n_params or (t.ndim == 2 and t.shape[1] != 1) or t.ndim > 2:
            raise ValueError(
                f"theta must have {self.n_params} entries ({', '.join(self.names)}) for "
                f"{self._title()}, got shape {t.shape}"
            )
        return ca.DM(t.reshape(-1))

    def _expand(self, mapping: Mapping[str, Any]) -> dict[str, Any]:
        """Resolve names and groups to parameter names: groups first, then single names."""
        out: dict[str, Any] = {}
        for key, value in mapping.items():
            if key in self._groups and key not in self._index:
                out.update(dict.fromkeys(self._groups[key], value))
            elif key not in self._index:
                raise ValueError(
                    f"{self._title()} has no parameter or group {key!r}; parameters: "
                    f"{', '.join(self._all)}; groups: {', '.join(self._groups) or 'none'}"
                )
        for key, value in mapping.items():
            if key in self._index:
                out[key] = value
        return out

    def _at_least(self, name: str, value: float) -> bool:
        """Whether the parameter is surely >= value (its lower bound, or its fixed value)."""
        if name in self._fixed:
            return self._fixed[name] >= value
        if name in self._tied:
            return False
        return bool(self._lower[self._index[name]] >= value)

    def _at_most(self, name: str, value: float) -> bool:
        if name in self._fixed:
            return self._fixed[name] <= value
        if name in self._tied:
            return False
        return bool(self._upper[self._index[name]] <= value)

    def _require_free(self, name: str, action: str) -> None:
        if name in self._fixed:
            raise ValueError(f"cannot {action} {self._label(name)}: it is fixed")
        if name in self._tied:
            raise ValueError(f"cannot {action} {self._label(name)}: it is tied")

    def _set_bounds(self, ranges: Mapping[str, Bounds]) -> None:
        for name, pair in self._expand(ranges).items():
            self._require_free(name, "set bounds on")
            try:
                lo, hi = (float(x) for x in pair)
            except (TypeError, ValueError):
                raise ValueError(
                    f"{self._label(name)}: bounds must be a (lower, upper) pair of numbers, "
                    f"got {pair!r}"
                ) from None
            i = self._index[name]
            self._lower[i], self._upper[i] = lo, hi
            self._check_bounds(name)

    def _set_fixed(self, values: Mapping[str, float]) -> None:
        for name, value in self._expand(values).items():
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"{self._label(name)}: fixed value {value!r} is not finite")
            reason = self._positive_reason[self._index[name]]
            if reason is not None and v <= 0:
                raise ValueError(f"{self._label(name)}: fixed value {v:g} must be > 0: {reason}")
            self._fixed[name] = v

    def _set_start(self, values: Mapping[str, float], *, within_bounds: bool) -> None:
        """Set nominal start values; :attr:`x0` moves a value outside the bounds inside."""
        for name, value in self._expand(values).items():
            self._require_free(name, "set a start value for")
            i = self._index[name]
            v = float(value)
            if not math.isfinite(v):
                raise ValueError(f"{self._label(name)}: start value {value!r} is not finite")
            if within_bounds and not self._lower[i] <= v <= self._upper[i]:
                raise ValueError(
                    f"{self._label(name)}: start value {v:g} is outside the bounds "
                    f"[{self._lower[i]:g}, {self._upper[i]:g}]"
                )
            self._start[i] = v

    def _set_log_scale(self, names: Iterable[str], *, enabled: bool) -> None:
        for name in self._expand(dict.fromkeys(names, enabled)):
            self._require_free(name, "set the scale of")
            self._log[self._index[name]] = enabled
            self._check_bounds(name)

    def _check_bounds(self, name: str) -> None:
        i = self._index[name]
        lo, hi = self._lower[i], self._upper[i]
        label = self._label(name)
        if math.isnan(lo) or math.isnan(hi):
            raise ValueError(f"{label}: bounds ({lo:g}, {hi:g}) contain NaN")
        if lo > hi:
            raise ValueError(f"{label}: lower bound {lo:g} is above upper bound {hi:g}")
        reason = self._positive_reason[i]
        if reason is not None and lo <= 0:
            raise ValueError(f"{label}: lower bound {lo:g} must be > 0 (e.g. 1e-4): {reason}")
        if self._log[i] and lo <= 0:
            raise ValueError(f"{label}: a log scale needs a lower bound > 0, got {lo:g}")


def _as_names(names: str | Iterable[str]) -> tuple[str, ...]:
    """Accept one name or an iterable of names."""
    return (names,) if isinstance(names, str) else tuple(names)


def _count(value: int, what: str, minimum: int = 0) -> int:
    """Validate an integer argument: ``TypeError`` if it is none, ``ValueError`` if too small."""
    if isinstance(value, bool):
        raise TypeError(f"{what} must be an integer, got {value!r}")
    try:
        n = operator.index(value)
    except TypeError:
        raise TypeError(f"{what} must be an integer, got {value!r}") from None
    if n < minimum:
        raise ValueError(f"{what} must be >= {minimum}, got {n}")
    return n


def _tie_names(expr: str) -> list[str]:
    from .systems import parse_linear_combination

    try:
        return list(parse_linear_combination(expr))
    except Exception:
        return []


def _det(M: list[list[Any]]) -> Any:
    """Determinant by Laplace expansion with memoised minors: a polynomial in the entries (no
    division), so smooth and finite everywhere; fine up to order ~10."""
    n = len(M)
    memo: dict[tuple[int, frozenset], Any] = {}

    def minor(row: int, cols: frozenset) -> Any:
        if row == n:
            return 1.0
        key = (row, cols)
        if key not in memo:
            acc: Any = 0.0
            for sign_i, c in enumerate(sorted(cols)):
                a = M[row][c]
                if isinstance(a, (int, float)) and a == 0:
                    continue
                t = a * minor(row + 1, cols - {c})
                acc = acc + t if sign_i % 2 == 0 else acc - t
            memo[key] = acc
        return memo[key]

    return minor(0, frozenset(range(n)))


def charpoly(A: ca.SX) -> list[Any]:
    """Characteristic polynomial det(sI - A) (monic, highest power first) of a small SX matrix,
    by the Faddeev-LeVerrier recursion (exact polynomial algebra in the entries; used only for
    the pole conditions of small state-space controllers)."""
    n = A.shape[0]
    M = ca.SX.eye(n)
    c: list[Any] = [1.0]
    for k in range(1, n + 1):
        AM = ca.mtimes(A, M)
        ck = -ca.trace(AM) / k
        c.append(ck)
        M = AM + ck * ca.SX.eye(n)
    return c


def hurwitz_conditions(den: Sequence[Any], margin: float) -> list[Any]:
    """Conditions ``g <= 0`` for every root of ``den`` (highest power first) to have real part
    <= -``margin``: the polynomial q(s) = den(s - margin) / lead has non-negative coefficients
    and non-negative Hurwitz determinants Delta_(n-1), Delta_(n-3), ... (Lienard-Chipart).
    Polynomial in the coefficients, so finite at repeated roots."""
    n = len(den) - 1
    if n <= 0:
        return []
    lead = den[0]
    c = [d / lead for d in den] if not (isinstance(lead, (int, float)) and lead == 1.0) \
        else list(den)
    m = float(margin or 0.0)
    if m:
        # q(s) = sum_k c_k (s - m)^(n-k)
        q: list[Any] = [0.0] * (n + 1)
        for k, ck in enumerate(c):
            deg = n - k
            for j in range(deg + 1):  # binomial expansion of (s - m)^deg: s^j term
                coef = math.comb(deg, j) * (-m) ** (deg - j)
                q[n - j] = q[n - j] + ck * coef
        c = q
    conds = [-c[i] for i in range(1, n + 1)]
    if n >= 3:
        def a(i):
            return c[i] if 0 <= i <= n else 0.0

        H = [[a(2 * (j + 1) - (i + 1)) for j in range(n)] for i in range(n)]
        for k in range(n - 1, 1, -2):
            conds.append(-_det([row[:k] for row in H[:k]]))
    return conds


# --------------------------------------------------------------------------------------------
# SISO transfer-function structures
# --------------------------------------------------------------------------------------------


class TransferFunctionStructure(Structure):
    """A SISO structure defined by numerator and denominator polynomials in the parameters.

    Subclasses implement :meth:`polynomials`; the realisation is the controllable canonical form
    (MATLAB ``tf2ss``) of that proper transfer function.
    """

    @abc.abstractmethod
    def polynomials(self, p: Mapping[str, Any]) -> tuple[list[Any], list[Any]]:
        """Numerator and denominator coefficients, highest power first (SX or float)."""

    def realise(self, p: Mapping[str, Any]) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        num, den = self.polynomials(p)
        if len(den) - 1 != self.n_states:
            raise ValueError(f"{self._title()}: the denominator has degree {len(den) - 1} but "
                             f"n_states is {self.n_states}")
        if len(num) > len(den):
            raise ValueError(f"{self._title()}: improper (numerator degree {len(num) - 1} > "
                             f"denominator degree {len(den) - 1})")
        return _controllable_canonical(num, den)

    def stability_conditions(self, p: Mapping[str, Any], margin: float) -> list[tuple[Any, bool]]:
        den = self.polynomials(p)[1]
        if len(den) <= 1:
            return []
        return [(g, False) for g in hurwitz_conditions(den, margin)]

    @property
    def num_den_function(self) -> ca.Function:
        """The cached CasADi function ``theta -> (num, den)`` (row vectors, highest power first)."""

        def build() -> ca.Function:
            theta = ca.SX.sym("theta", self.n_params)
            num, den = self.polynomials(self._parameters(theta))
            rows = [_sx_matrix([num], 1, len(num)), _sx_matrix([den], 1, len(den))]
            return ca.Function("num_den", [theta], rows, ["theta"], ["num", "den"])

        return self._cached("num_den", build)

    def num_den(self, theta: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Numerator and denominator coefficients (highest power first) as numpy arrays.

        These are the structure's own polynomials: the denominator is not normalised (a lead-lag
        denominator is ``[T3 T4, T3 + T4, 1]``).
        """
        num, den = self.num_den_function(self._numeric(theta))
        return num.full().ravel(), den.full().ravel()

    def tf(self, theta: Sequence[float] | np.ndarray) -> control.TransferFunction:
        """The controller as a :class:`control.TransferFunction` built from :meth:`num_den`."""
        import control

        return control.tf(*self.num_den(theta))

    def describe(self, theta: Sequence[float] | np.ndarray, form: str = "poly") -> str:
        """The transfer function as text, with a gain in front and 4 significant digits.

        Parameters
        ----------
        theta : array_like
            Free parameter values.
        form : {"poly", "zpk"}
            ``"poly"``: monic polynomials,
            ``1.931 (s^2 + 9.243 s + 2.878)/(s^2 + 7.821 s + 19.07)``.
            ``"zpk"``: factors of the roots, ``0.5 (s + 7.69)^2/(s + 4.35)^2``, a complex pair
            as a quadratic factor.
        """
        if form not in ("poly", "zpk"):
            raise ValueError(f"form must be 'poly' or 'zpk', got {form!r}")
        num, den = self.num_den(theta)
        nonzero = np.flatnonzero(num)
        if nonzero.size == 0:
            return "0"
        num = num[nonzero[0] :]
        gain = num[0] / den[0]
        if form == "poly":
            num_s, den_s = (_poly_str(c / c[0]) if len(c) > 1 else "" for c in (num, den))
            num_s, den_s = (f"({x})" if " " in x else x for x in (num_s, den_s))
        else:
            num_f, den_f = (_factors(np.roots(c)) for c in (num, den))
            num_s = "".join(num_f)
            den_s = f"({''.join(den_f)})" if len(den_f) > 1 else "".join(den_f)
        text = _fmt(gain) + (f" {num_s}" if num_s else "")
        return text + (f"/{den_s}" if den_s else "")


class Polynomial(TransferFunctionStructure):
    """Numerator and denominator coefficients: ``k (s^m + a1 s^(m-1) + ... + am) / (s^n + b1 ...)``.

    Parameters
    ----------
    num_order, den_order : int
        Degrees ``m <= n`` of numerator and denominator; the controller order is ``n``.
    gain : bool
        ``True``: parameters ``[k, a1..am, b1..bn]`` with a monic numerator times a gain ``k``.
        ``False``: parameters ``[a0..am, b1..bn]``, numerator ``a0 s^m + a1 s^(m-1) + ... + am``.
    log_scale : str or iterable of str
        Parameters (names or groups) searched on a log scale.
    **bounds : (float, float)
        Bounds overrides by parameter name or group: ``a`` (numerator coefficients) and ``b``
        (denominator coefficients).

    Notes
    -----
    Default bounds: ``k`` in [0, 20] (the thesis' SMIB script), every coefficient in [0, 1000].
    Non-negative coefficients are necessary for a Hurwitz polynomial (sufficient up to degree 2);
    1000 admits roots up to about 30 rad/s in a quadratic. Default start: ``k = 1``, numerator
    ``(s + 1)^m``, denominator ``(s + 2)^n``.

    The thesis' SMIB PSS is ``Polynomial(2, 2)`` with ``theta = [k, a1, a2, b1, b2]``, the script's
    ``x(1) [1 x(2) x(3)] / [1 x(4) x(5)]``.
    """

    def __init__(
        self,
        num_order: int,
        den_order: int,
        gain: bool = True,
        *,
        log_scale: str | Iterable[str] = (),
        **bounds: Bounds,
    ) -> None:
        m = _count(num_order, "num_order")
        n = _count(den_order, "den_order")
        if m > n:
            raise ValueError(
                f"num_order ({m}) must not exceed den_order ({n}): the controller must be proper"
            )
        self._gain = bool(gain)
        self._m, self._n = m, n
        first = 1 if self._gain else 0
        params = [_Param("k", 0.0, 20.0, 1.0)] if self._gain else []
        params += [_Param(f"a{i}", 0.0, 1000.0, math.comb(m, i)) for i in range(first, m + 1)]
        params += [_Param(f"b{i}", 0.0, 1000.0, math.comb(n, i) * 2.0**i) for i in range(1, n + 1)]
        super().__init__(
            params,
            {
                "a": [p.name for p in params if p.name.startswith("a")],
                "b": [p.name for p in params if p.name.startswith("b")],
            },
            n_states=n,
            n_inputs=1,
            n_outputs=1,
            args={"num_order": m, "den_order": n, "gain": self._gain},
            overrides=bounds,
            log_scale=log_scale,
        )

    def polynomials(self, p: Mapping[str, Any]) -> tuple[list[Any], list[Any]]:
        den = [1.0] + [p[f"b{i}"] for i in range(1, self._n + 1)]
        if self._gain:
            num = [p["k"] * c for c in [1.0] + [p[f"a{i}"] for i in range(1, self._m + 1)]]
        else:
            num = [p[f"a{i}"] for i in range(self._m + 1)]
        return num, den


class GainZerosPoles(TransferFunctionStructure):
    """Gain times factors: ``k prod(s + z) prod(s^2 + 2 sig s + sig^2 + om^2) / (same for poles)``.

    Sign convention: a real-root parameter ``z`` is the root ``s = -z`` and a pair ``(sig, om)``
    the roots ``s = -sig +- j om``, so a **positive** parameter is a **left-half-plane** root.
    Parameter order: ``k``, the real zeros ``z1..``, the zero pairs ``zp1_re, zp1_im, ..``, the real
    poles ``p1..``, the pole pairs ``pp1_re, pp1_im, ..``.

    Parameters
    ----------
    real_zeros, zero_pairs, real_poles, pole_pairs : int
        Numbers of real zeros, complex zero pairs, real poles and complex pole pairs. The
        controller must be proper: ``real_zeros + 2 zero_pairs <= real_poles + 2 pole_pairs``.
    log_scale : str or iterable of str
        Parameters (names or groups) searched on a log scale.
    **bounds : (float, float)
        Bounds overrides by parameter name or group: ``z``, ``zp_re``, ``zp_im``, ``p``,
        ``pp_re``, ``pp_im`` (all parameters of that kind).

    Notes
    -----
    Default bounds: ``k`` in [0, 100]; real roots in [0, 100] rad/s; pair parts ``sig`` and ``om``
    in [0, 50] (``sig >= 0``: closed left half-plane; ``om >= 0`` removes the sign symmetry).
    Default start: a lead network with distinct roots (which breaks the permutation symmetry
    between equal factors): real zeros 1, 2, ..; real poles 10, 20, ..; zero pairs 1 +- j(1, 2, ..);
    pole pairs 5 +- j(5, 10, ..); ``k = 1``.

    The thesis' chapter-3 PBIL controller (App. E.2.2) has one complex zero pair and 5 real zeros
    over one complex pole pair and 6 real poles (7 zeros, 8 poles, 16 parameters):
    ``GainZerosPoles(real_zeros=5, zero_pairs=1, real_poles=6, pole_pairs=1)``. The script's
    ``xZ(1), xZ(2)`` are ``zp1_re, zp1_im``; ``xZ(3..6)`` and ``xZ(16)`` are ``z1..z5``;
    ``xZ(7), xZ(8)`` are ``pp1_re, pp1_im``; ``xZ(9..14)`` are ``p1..p6``; ``xZ(15)`` is ``k``.
    """

    def __init__(
        self,
        real_zeros: int = 0,
        zero_pairs: int = 0,
        real_poles: int = 0,
        pole_pairs: int = 0,
        *,
        log_scale: str | Iterable[str] = (),
        **bounds: Bounds,
    ) -> None:
        nz = _count(real_zeros, "real_zeros")
        pz = _count(zero_pairs, "zero_pairs")
        np_ = _count(real_poles, "real_poles")
        pp = _count(pole_pairs, "pole_pairs")
        self._setup(
            gain=_Param("k", 0.0, 100.0, 1.0),
            real_zeros=[_Param(f"z{i}", 0.0, 100.0, float(i)) for i in range(1, nz + 1)],
            zero_pairs=[
                (_Param(f"zp{i}_re", 0.0, 50.0, 1.0), _Param(f"zp{i}_im", 0.0, 50.0, float(i)))
                for i in range(1, pz + 1)
            ],
            real_poles=[_Param(f"p{i}", 0.0, 100.0, 10.0 * i) for i in range(1, np_ + 1)],
            pole_pairs=[
                (_Param(f"pp{i}_re", 0.0, 50.0, 5.0), _Param(f"pp{i}_im", 0.0, 50.0, 5.0 * i))
                for i in range(1, pp + 1)
            ],
            args={"real_zeros": nz, "zero_pairs": pz, "real_poles": np_, "pole_pairs": pp},
            overrides=bounds,
            log_scale=log_scale,
        )

    def _setup(
        self,
        *,
        gain: _Param,
        real_zeros: Sequence[_Param],
        zero_pairs: Sequence[tuple[_Param, _Param]],
        real_poles: Sequence[_Param],
        pole_pairs: Sequence[tuple[_Param, _Param]],
        args: Mapping[str, Any],
        overrides: Mapping[str, Bounds],
        log_scale: str | Iterable[str],
    ) -> None:
        """Declare the parameters; the groups are the kinds of root parameter that occur."""
        n_zeros = len(real_zeros) + 2 * len(zero_pairs)
        n_poles = len(real_poles) + 2 * len(pole_pairs)
        if n_zeros > n_poles:
            raise ValueError(
                f"{type(self).__name__}: {n_zeros} zeros over {n_poles} poles is not proper; "
                "the number of zeros must not exceed the number of poles"
            )
        # (real-root names, (re, im) pair names) of the numerator and of the denominator
        self._zero_names = ([p.name for p in real_zeros], [(a.name, b.name) for a, b in zero_pairs])
        self._pole_names = ([p.name for p in real_poles], [(a.name, b.name) for a, b in pole_pairs])
        groups = {
            "z": [p.name for p in real_zeros],
            "zp_re": [re.name for re, _ in zero_pairs],
            "zp_im": [im.name for _, im in zero_pairs],
            "p": [p.name for p in real_poles],
            "pp_re": [re.name for re, _ in pole_pairs],
            "pp_im": [im.name for _, im in pole_pairs],
        }
        self._gain_name = gain.name
        params = [gain, *real_zeros, *(q for pair in zero_pairs for q in pair)]
        params += [*real_poles, *(q for pair in pole_pairs for q in pair)]
        super().__init__(
            params,
            groups,
            n_states=n_poles,
            n_inputs=1,
            n_outputs=1,
            args=args,
            overrides=overrides,
            log_scale=log_scale,
        )

    def polynomials(self, p: Mapping[str, Any]) -> tuple[list[Any], list[Any]]:
        def factors(real: list[str], pairs: list[tuple[str, str]]) -> list[list[Any]]:
            out: list[list[Any]] = [[1.0, p[z]] for z in real]
            for re, im in pairs:
                out.append([1.0, 2.0 * p[re], p[re] * p[re] + p[im] * p[im]])
            return out

        num = _polyprod(factors(*self._zero_names))
        den = _polyprod(factors(*self._pole_names))
        return [p[self._gain_name] * c for c in num], den

    def stability_conditions(self, p: Mapping[str, Any], margin: float) -> list[tuple[Any, bool]]:
        """A real pole parameter ``p`` is the pole -p and a pair (sig, om) the poles -sig +- j om:
        the conditions are margin - p <= 0 and margin - sig <= 0, guaranteed where the lower
        bound (or the fixed value) is at least the margin."""
        out = []
        real, pairs = self._pole_names
        for name in list(real) + [re for re, _ in pairs]:
            out.append((margin - p[name], self._at_least(name, margin)))
        return out


class LeadLag(TransferFunctionStructure):
    """Lead-lag stages in time constants: ``kG (T1 s + 1)(T2 s + 1) / ((T3 s + 1)(T4 s + 1))``.

    With ``N = stages``, the numerator time constants are ``T1..TN`` and the denominator ones
    ``T(N+1)..T(2N)``; the parameter order is ``[T1, .., T(2N), kG]`` and then ``Tw`` if the
    washout is free.  ``tie_stages=True`` makes every stage equal to the first
    (``T2..TN`` follow ``T1``, ``T(N+2)..T(2N)`` follow ``T(N+1)``): free ``[T1, T(N+1), kG]``. For ``stages=2`` this is the thesis' 3-machine script (App. F.3):
    ``kG*conv([x 1],[y 1])/conv([xp 1],[yp 1])`` with ``[x, y, xp, yp, kG]`` = ``theta``.

    Parameters
    ----------
    stages : int
        Number of lead-lag stages (>= 1); the controller order is ``stages`` (+ 1 with washout).
    washout : None, bool or float
        ``None`` or ``False``: no washout. ``True``: a washout ``Tw s / (Tw s + 1)`` with a free
        ``Tw``. A number: the washout with ``Tw`` fixed at that value.
    log_scale : str or iterable of str
        Parameters (names or groups) searched on a log scale.
    **bounds : (float, float)
        Bounds overrides by parameter name or group: ``T`` (all lead-lag time constants),
        ``T_num`` (numerator ones) and ``T_den`` (denominator ones).

    Notes
    -----
    Default bounds: ``kG`` in [0, 20]; numerator time constants in [0, 100] s (a time constant
    of 0 removes a zero); denominator time constants in [1e-4, 100] s; ``Tw`` in [1, 20] s.
    The thesis allows [0, 100] for all four time constants, but the realisation divides by the
    denominator's leading coefficient ``T(N+1) ... T(2N) (Tw)``, which vanishes when one of them
    reaches 0 (the controller then drops order). Denominator time constants and ``Tw`` must
    therefore have a positive lower bound: 1e-4 s puts the fastest pole at 1e4 rad/s, far above
    any power-system mode. A non-positive lower bound for them raises :class:`ValueError`.
    Default start: numerator ``T_i = 1/i`` s, denominator ``T_i = 0.1/i`` s (a phase lead with
    distinct roots), ``kG = 1``, ``Tw = 10`` s.
    """

    def __init__(
        self,
        stages: int = 2,
        washout: bool | float | None = None,
        *,
        tie_stages: bool = False,
        log_scale: str | Iterable[str] = (),
        **bounds: Bounds,
    ) -> None:
        n = _count(stages, "stages", minimum=1)
        if not isinstance(tie_stages, bool):
            raise TypeError(f"tie_stages must be True or False, got {tie_stages!r}")
        fixed_tw = None if isinstance(washout, bool) or washout is None else float(washout)
        self._washout = fixed_tw is not None or washout is True
        self._stages = n
        params = [_Param(f"T{i}", 0.0, 100.0, 1.0 / i) for i in range(1, n + 1)]
        params += [_Param(f"T{n + i}", 1e-4, 100.0, 0.1 / i, _DIVIDES) for i in range(1, n + 1)]
        params.append(_Param("kG", 0.0, 20.0, 1.0))
        if self._washout:
            params.append(_Param("Tw", 1.0, 20.0, 10.0, _DIVIDES))
        t_num = [f"T{i}" for i in range(1, n + 1)]
        t_den = [f"T{i}" for i in range(n + 1, 2 * n + 1)]
        super().__init__(
            params,
            {"T": t_num + t_den, "T_num": t_num, "T_den": t_den},
            n_states=n + int(self._washout),
            n_inputs=1,
            n_outputs=1,
            args={"stages": n, "washout": self._washout,
                  **({"tie_stages": True} if tie_stages else {})},
            overrides=bounds,
            log_scale=log_scale,
        )
        if fixed_tw is not None:
            self._set_fixed({"Tw": fixed_tw})
        if tie_stages and n > 1:
            for i in range(2, n + 1):
                self._tied[f"T{i}"] = "T1"
                self._tied[f"T{n + i}"] = f"T{n + 1}"

    def stability_conditions(self, p: Mapping[str, Any], margin: float) -> list[tuple[Any, bool]]:
        """The poles are -1/T for the denominator time constants (and the washout's Tw), all
        > 0 by their bounds: real part <= -margin is margin T - 1 <= 0, guaranteed where the
        upper bound is at most 1/margin."""
        n = self._stages
        names = [f"T{n + i}" for i in range(1, n + 1)] + (["Tw"] if self._washout else [])
        lim = math.inf if margin <= 0 else 1.0 / margin
        return [(margin * p[t] - 1.0, self._at_most(t, lim) or self._tied_to_safe(t, lim))
                for t in names]

    def _tied_to_safe(self, name: str, lim: float) -> bool:
        e = self._tied.get(name)
        return isinstance(e, str) and e in self._index and e not in self._tied and \
            self._at_most(e, lim)

    def polynomials(self, p: Mapping[str, Any]) -> tuple[list[Any], list[Any]]:
        n = self._stages
        num = _polyprod([[p[f"T{i}"], 1.0] for i in range(1, n + 1)])
        den = _polyprod([[p[f"T{i}"], 1.0] for i in range(n + 1, 2 * n + 1)])
        if self._washout:
            num = _polymul(num, [p["Tw"], 0.0])
            den = _polymul(den, [p["Tw"], 1.0])
        return [p["kG"] * c for c in num], den


# --------------------------------------------------------------------------------------------
# MIMO structures
# --------------------------------------------------------------------------------------------


def _entries(letter: str, n_rows: int, n_cols: int) -> list[str]:
    """Row-major entry names ``D1_1, D1_2, ..`` of a matrix."""
    return [f"{letter}{i + 1}_{j + 1}" for i in range(n_rows) for j in range(n_cols)]


def _matrix_from(p: Mapping[str, Any], letter: str, n_rows: int, n_cols: int) -> ca.SX:
    names = _entries(letter, n_rows, n_cols)
    rows = [[p[names[i * n_cols + j]] for j in range(n_cols)] for i in range(n_rows)]
    return _sx_matrix(rows, n_rows, n_cols)


class StaticGain(Structure):
    """A free static gain matrix ``u = Dk y`` (no states), as in COMPleib static output feedback.

    Parameters
    ----------
    n_outputs, n_inputs : int
        Numbers of controller outputs (rows of Dk) and inputs (columns).
    log_scale : str or iterable of str
        Parameters (names or the group ``D``) searched on a log scale.
    **bounds : (float, float)
        Bounds overrides by entry name (``D1_2`` is row 1, column 2) or the group ``D``.

    Notes
    -----
    Parameters: the entries of Dk, row-major. Default bounds [-100, 100] for every entry (use
    ``D=(-math.inf, math.inf)`` for an unconstrained problem); start ``Dk = 0``.
    """

    def __init__(
        self,
        n_outputs: int,
        n_inputs: int,
        *,
        log_scale: str | Iterable[str] = (),
        **bounds: Bounds,
    ) -> None:
        p = _count(n_outputs, "n_outputs", minimum=1)
        m = _count(n_inputs, "n_inputs", minimum=1)
        names = _entries("D", p, m)
        super().__init__(
            [_Param(name, -100.0, 100.0, 0.0) for name in names],
            {"D": names},
            n_states=0,
            n_inputs=m,
            n_outputs=p,
            args={"n_outputs": p, "n_inputs": m},
            overrides=bounds,
            log_scale=log_scale,
        )

    def realise(self, p: Mapping[str, Any]) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        m, q = self.n_inputs, self.n_outputs
        return ca.SX(0, 0), ca.SX(0, m), ca.SX(q, 0), _matrix_from(p, "D", q, m)


class StateSpaceFixedOrder(Structure):
    """A full state-space controller of fixed order: every entry of Ak, Bk, Ck (and Dk) free.

    Parameters
    ----------
    order : int
        Controller order (>= 1; use :class:`StaticGain` for order 0).
    n_outputs, n_inputs : int
        Numbers of controller outputs and inputs.
    feedthrough : bool
        ``True``: Dk is free; ``False``: Dk = 0 (a strictly proper controller).
    log_scale : str or iterable of str
        Parameters (names or groups) searched on a log scale.
    **bounds : (float, float)
        Bounds overrides by entry name (``A2_1`` is row 2, column 1 of Ak) or the groups ``A``,
        ``B``, ``C``, ``D``.

    Notes
    -----
    Parameter order: the entries of Ak, then Bk, Ck and Dk, each row-major. The realisation is
    not unique (any similarity transform gives the same controller), so the optimum is never
    isolated. Default bounds [-100, 100] for every entry; start ``Ak = -diag(1, 2, .., order)``
    (stable, distinct poles to break the symmetry between states), ``Bk = Ck = 0.1``, ``Dk = 0``.
    """

    def __init__(
        self,
        order: int,
        n_outputs: int,
        n_inputs: int,
        feedthrough: bool = True,
        *,
        log_scale: str | Iterable[str] = (),
        **bounds: Bounds,
    ) -> None:
        n = _count(order, "order", minimum=1)
        p = _count(n_outputs, "n_outputs", minimum=1)
        m = _count(n_inputs, "n_inputs", minimum=1)
        self._feedthrough = bool(feedthrough)
        a = _entries("A", n, n)
        starts = [-(1.0 + i // n) if i % (n + 1) == 0 else 0.0 for i in range(n * n)]
        params = [_Param(name, -100.0, 100.0, s) for name, s in zip(a, starts, strict=True)]
        groups = {"A": a, "B": _entries("B", n, m), "C": _entries("C", p, n)}
        params += [_Param(name, -100.0, 100.0, 0.1) for name in groups["B"] + groups["C"]]
        if self._feedthrough:
            groups["D"] = _entries("D", p, m)
            params += [_Param(name, -100.0, 100.0, 0.0) for name in groups["D"]]
        super().__init__(
            params,
            groups,
            n_states=n,
            n_inputs=m,
            n_outputs=p,
            args={"order": n, "n_outputs": p, "n_inputs": m, "feedthrough": self._feedthrough},
            overrides=bounds,
            log_scale=log_scale,
        )

    def realise(self, p: Mapping[str, Any]) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
        n, m, q = self.n_states, self.n_inputs, self.n_outputs
        d = _matrix_from(p, "D", q, m) if self._feedthrough else ca.SX(q, m)
        return _matrix_from(p, "A", n, n), _matrix_from(p, "B", n, m), _matrix_from(p, "C", q, n), d


# --------------------------------------------------------------------------------------------
# serialisation
# --------------------------------------------------------------------------------------------


def from_dict(d: Mapping[str, Any]) -> Structure:
    """Rebuild a structure from :meth:`Structure.to_dict` output (or a hand-written subset).

    Parameters
    ----------
    d : mapping
        ``type`` (class name) and optionally ``args`` (constructor arguments), ``bounds``
        (name or group -> ``[lower, upper]``, ``None`` for an infinite bound), ``log_scale``
        (names), ``x0`` (name -> start value), ``fixed`` (name -> value) and ``tied``
        (name -> expression).
    """
    kind = d.get("type")
    cls = Structure._registry.get(kind) if isinstance(kind, str) else None
    if cls is None or inspect.isabstract(cls):
        known = sorted(n for n, c in Structure._registry.items() if not inspect.isabstract(c))
        raise ValueError(f"unknown structure type {kind!r}; known: {', '.join(known)}")
    if cls is Fixed:
        return Fixed.from_dict(d)
    s = cls(**d.get("args", {}))
    bounds = {
        name: (-math.inf if lo is None else lo, math.inf if hi is None else hi)
        for name, (lo, hi) in d.get("bounds", {}).items()
    }
    pre = set(s._tied)  # ties the constructor made (LeadLag(tie_stages=True))
    s = s.bounds(**{k: v for k, v in bounds.items() if k not in pre})
    s = s.with_log_scale(*[n for n in d.get("log_scale", ()) if n not in pre])
    s._set_start({k: v for k, v in d.get("x0", {}).items() if k not in pre},
                 within_bounds=False)
    tied = {k: v for k, v in dict(d.get("tied", {})).items() if k not in pre}
    return s.fix(**d.get("fixed", {})).tie(**tied)


# --------------------------------------------------------------------------------------------
# structures from functions, and given controllers
# --------------------------------------------------------------------------------------------


class Custom(Structure):
    """A structure from a function of the parameters: the documented way to write a new one
    without a class.

    Parameters
    ----------
    params : sequence of :class:`Param` (or (name, lower, upper, start) tuples)
    tf : callable ``p -> (num, den)``
        SISO: numerator and denominator coefficients (highest power first) from the parameter
        dict ``p`` (CasADi SX values, floats where fixed); realised as MATLAB's ``tf2ss``.
    ss : callable ``p -> (Ak, Bk, Ck, Dk)``
        Or a state-space realisation (SX matrices or nested lists of SX/floats).
    n_states, n_inputs, n_outputs : int
        Order and shape; for ``tf`` the order is the denominator's degree (found by calling it).
    name : str
        Shown in reports.
    stability : callable ``(p, margin) -> [(g, guaranteed), ...]``, optional
        Structure-specific controller stability conditions (g <= 0 wanted); by default
        Hurwitz conditions on the characteristic polynomial.
    log_scale : sequence of str
        Parameters that the solvers' unit coordinates scale logarithmically.
    **bounds : (float, float)
        Bounds overrides by parameter name.

    Notes
    -----
    A Custom structure built from Python functions cannot be saved with :meth:`to_dict`.
    """

    def __init__(self, params, *, tf=None, ss=None, n_states=None, n_inputs=1, n_outputs=1,
                 name="Custom", stability=None, log_scale=(), **bounds):
        if (tf is None) == (ss is None):
            raise ValueError("Custom needs exactly one of tf= (num, den) or ss= (Ak, Bk, Ck, Dk)")
        for f, what in ((tf, "tf"), (ss, "ss")):
            if f is not None and not callable(f):
                raise ValueError(f"Custom {what}= must be a callable of the parameter dict")
        self._tf, self._ss, self._name, self._stability = tf, ss, str(name), stability
        params = [p if isinstance(p, Param) else Param(*p) for p in params]
        if n_states is None:
            probe = {p.name: ca.SX.sym(p.name) for p in params}
            if tf is not None:
                n_states = len(tf(probe)[1]) - 1
                n_inputs = n_outputs = 1
            else:
                n_states = ca.SX(self._matrix(ss(probe)[0])).shape[0]
        super().__init__(params, None, n_states=n_states, n_inputs=n_inputs,
                         n_outputs=n_outputs, args={"name": self._name}, overrides=bounds,
                         log_scale=log_scale)

    @staticmethod
    def _matrix(m):
        if isinstance(m, (ca.SX, ca.DM)):
            return m
        rows = [list(r) for r in m] if len(m) else []
        if not rows:
            return ca.SX(0, 0)
        return ca.SX(ca.vertcat(*[ca.horzcat(*r) for r in rows]))

    def _title(self) -> str:
        return self._name

    def realise(self, p):
        if self._tf is not None:
            num, den = self._tf(p)
            return _controllable_canonical(list(num), list(den))
        A, B, C, D = (self._matrix(m) for m in self._ss(p))
        n, m, q = self.n_states, self.n_inputs, self.n_outputs
        if n == 0:
            A, B, C = ca.SX(0, 0), ca.SX(0, m), ca.SX(q, 0)
        for M, shape, what in ((A, (n, n), "Ak"), (B, (n, m), "Bk"), (C, (q, n), "Ck"),
                               (D, (q, m), "Dk")):
            if tuple(M.shape) != shape:
                raise ValueError(f"{self._name}: ss() returned {what} of shape {M.shape}, "
                                 f"expected {shape}")
        return ca.SX(A), ca.SX(B), ca.SX(C), ca.SX(D)

    def stability_conditions(self, p, margin):
        if self._stability is not None:
            return list(self._stability(p, margin))
        if self._tf is not None:
            den = list(self._tf(p)[1])
            return [(g, False) for g in hurwitz_conditions(den, margin)] if len(den) > 1 else []
        return super().stability_conditions(p, margin)

    def to_dict(self):
        raise ValueError(f"structure {self._name!r} is a Custom structure built from Python "
                         "functions and cannot be saved; write a Structure subclass to save it")


class Fixed(Structure):
    """A given controller with no free parameters (an existing AVR, governor or PSS that is not
    tuned): a python-control system, (num, den), a number, or (A, B, C, D)."""

    def __init__(self, controller, *, name: str = "Fixed"):
        from .systems import controller_ss

        A, B, C, D = controller_ss(controller)
        self._mats = tuple(np.asarray(m, float) for m in (A, B, C, D))
        self._label_name = str(name)
        super().__init__([], None, n_states=A.shape[0], n_inputs=D.shape[1],
                         n_outputs=D.shape[0], args={"name": self._label_name})

    @property
    def is_fixed(self) -> bool:
        return True

    def _title(self) -> str:
        return self._label_name

    def realise(self, p):
        A, B, C, D = self._mats
        n, m, q = self.n_states, self.n_inputs, self.n_outputs
        if n == 0:
            return ca.SX(0, 0), ca.SX(0, m), ca.SX(q, 0), ca.SX(ca.DM(D))
        return ca.SX(ca.DM(A)), ca.SX(ca.DM(B)), ca.SX(ca.DM(C)), ca.SX(ca.DM(D))

    def stability_conditions(self, p, margin):
        A = self._mats[0]
        if A.size == 0:
            return []
        ok = bool(np.max(np.linalg.eigvals(A).real) <= -margin)
        return [(float(np.max(np.linalg.eigvals(A).real)) + margin, ok)]

    def to_dict(self):
        A, B, C, D = self._mats
        return {"type": "Fixed", "args": {"name": self._label_name},
                "A": A.tolist(), "B": B.tolist(), "C": C.tolist(), "D": D.tolist()}

    @classmethod
    def from_dict(cls, d):
        return cls((d["A"], d["B"], d["C"], d["D"]), **d.get("args", {}))
