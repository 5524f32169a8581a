"""The structure base: `Param` (one parameter's declaration), `Structure` (parameters,
bounds, fixing, ties, log scales, start values, the cached CasADi realisation, serialisation)."""


from __future__ import annotations

import abc
import copy
import math
import operator
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any, ClassVar, NamedTuple, TypeVar

import casadi as ca
import numpy as np

if TYPE_CHECKING:  # python-control (and with it scipy.signal, matplotlib) only where used
    import control

from .polynomials import charpoly, hurwitz_conditions


_S = TypeVar("_S", bound="Structure")

Bounds = tuple[float, float]
"""A ``(lower, upper)`` pair; either may be infinite."""

DIVIDES = (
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
        self.n_states = checked_count(n_states, "n_states")
        self.n_inputs = checked_count(n_inputs, "n_inputs", minimum=1)
        self.n_outputs = checked_count(n_outputs, "n_outputs", minimum=1)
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
                from ..systems import parse_linear_combination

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

    def ss_stack(self, thetas) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Realisations at many parameter points at once: stacks ``(S, ...)`` of ``Ak, Bk, Ck,
        Dk`` for ``thetas`` of shape ``(S, n_params)``, equal to :meth:`ss` point by point (one
        mapped call instead of S)."""
        t = np.asarray(thetas, dtype=float)
        if t.ndim != 2 or t.shape[1] != self.n_params:
            raise ValueError(f"thetas must have shape (S, {self.n_params}) for {self._title()}, "
                             f"got {t.shape}")
        S = t.shape[0]
        if S == 0 or self.n_params == 0:
            one = self.ss(np.zeros(self.n_params))
            return tuple(np.repeat(m[None], S, axis=0) for m in one)
        outs = self.ss_function(ca.DM(t.T))
        stacks = []
        for m in outs:
            m = np.asarray(m.full() if hasattr(m, "full") else m, float)
            w = m.shape[1] // S
            stacks.append(m.reshape(m.shape[0], S, w).transpose(1, 0, 2) if w else
                          np.zeros((S, m.shape[0], 0)))
        return tuple(stacks)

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
                from ..systems import parse_linear_combination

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


def checked_count(value: int, what: str, minimum: int = 0) -> int:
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
    from ..systems import parse_linear_combination

    try:
        return list(parse_linear_combination(expr))
    except Exception:
        return []
