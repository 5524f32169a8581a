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

import inspect
import math
from collections.abc import Mapping
from typing import Any

from .base import Bounds, Param, Structure  # noqa: F401  (Bounds: re-exported)
from .custom import Custom, Fixed
from .state_space import StateSpaceFixedOrder, StaticGain
from .polynomials import charpoly, hurwitz_conditions  # noqa: F401  (re-exported)
from .transfer import GainZerosPoles, LeadLag, Polynomial, TransferFunctionStructure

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
