"""SISO transfer-function structures: `TransferFunctionStructure` (realised in the
controllable canonical form), `Polynomial`, `GainZerosPoles` and `LeadLag`."""


from __future__ import annotations

import abc
import math
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import casadi as ca
import numpy as np

if TYPE_CHECKING:  # python-control (and with it scipy.signal, matplotlib) only where used
    import control

from .base import DIVIDES, Bounds, Param, Structure, checked_count
from .polynomials import (controllable_canonical, factor_strings, fmt_number, hurwitz_conditions,
                          poly_str, polymul, polyprod, sx_matrix)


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
        return controllable_canonical(num, den)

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
            rows = [sx_matrix([num], 1, len(num)), sx_matrix([den], 1, len(den))]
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
            num_s, den_s = (poly_str(c / c[0]) if len(c) > 1 else "" for c in (num, den))
            num_s, den_s = (f"({x})" if " " in x else x for x in (num_s, den_s))
        else:
            num_f, den_f = (factor_strings(np.roots(c)) for c in (num, den))
            num_s = "".join(num_f)
            den_s = f"({''.join(den_f)})" if len(den_f) > 1 else "".join(den_f)
        text = fmt_number(gain) + (f" {num_s}" if num_s else "")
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
        m = checked_count(num_order, "num_order")
        n = checked_count(den_order, "den_order")
        if m > n:
            raise ValueError(
                f"num_order ({m}) must not exceed den_order ({n}): the controller must be proper"
            )
        self._gain = bool(gain)
        self._m, self._n = m, n
        first = 1 if self._gain else 0
        params = [Param("k", 0.0, 20.0, 1.0)] if self._gain else []
        params += [Param(f"a{i}", 0.0, 1000.0, math.comb(m, i)) for i in range(first, m + 1)]
        params += [Param(f"b{i}", 0.0, 1000.0, math.comb(n, i) * 2.0**i) for i in range(1, n + 1)]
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
        nz = checked_count(real_zeros, "real_zeros")
        pz = checked_count(zero_pairs, "zero_pairs")
        np_ = checked_count(real_poles, "real_poles")
        pp = checked_count(pole_pairs, "pole_pairs")
        self._setup(
            gain=Param("k", 0.0, 100.0, 1.0),
            real_zeros=[Param(f"z{i}", 0.0, 100.0, float(i)) for i in range(1, nz + 1)],
            zero_pairs=[
                (Param(f"zp{i}_re", 0.0, 50.0, 1.0), Param(f"zp{i}_im", 0.0, 50.0, float(i)))
                for i in range(1, pz + 1)
            ],
            real_poles=[Param(f"p{i}", 0.0, 100.0, 10.0 * i) for i in range(1, np_ + 1)],
            pole_pairs=[
                (Param(f"pp{i}_re", 0.0, 50.0, 5.0), Param(f"pp{i}_im", 0.0, 50.0, 5.0 * i))
                for i in range(1, pp + 1)
            ],
            args={"real_zeros": nz, "zero_pairs": pz, "real_poles": np_, "pole_pairs": pp},
            overrides=bounds,
            log_scale=log_scale,
        )

    def _setup(
        self,
        *,
        gain: Param,
        real_zeros: Sequence[Param],
        zero_pairs: Sequence[tuple[Param, Param]],
        real_poles: Sequence[Param],
        pole_pairs: Sequence[tuple[Param, Param]],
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

        num = polyprod(factors(*self._zero_names))
        den = polyprod(factors(*self._pole_names))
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
        n = checked_count(stages, "stages", minimum=1)
        if not isinstance(tie_stages, bool):
            raise TypeError(f"tie_stages must be True or False, got {tie_stages!r}")
        fixed_tw = None if isinstance(washout, bool) or washout is None else float(washout)
        self._washout = fixed_tw is not None or washout is True
        self._stages = n
        params = [Param(f"T{i}", 0.0, 100.0, 1.0 / i) for i in range(1, n + 1)]
        params += [Param(f"T{n + i}", 1e-4, 100.0, 0.1 / i, DIVIDES) for i in range(1, n + 1)]
        params.append(Param("kG", 0.0, 20.0, 1.0))
        if self._washout:
            params.append(Param("Tw", 1.0, 20.0, 10.0, DIVIDES))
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
        num = polyprod([[p[f"T{i}"], 1.0] for i in range(1, n + 1)])
        den = polyprod([[p[f"T{i}"], 1.0] for i in range(n + 1, 2 * n + 1)])
        if self._washout:
            num = polymul(num, [p["Tw"], 0.0])
            den = polymul(den, [p["Tw"], 1.0])
        return [p["kG"] * c for c in num], den
