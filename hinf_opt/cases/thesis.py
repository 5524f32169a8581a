"""What belongs to the thesis case studies rather than to the generic tool: the thesis' own
controller structures (the Eskom PSS and speed governor of App. H/I, with the thesis' bounds),
the PBIL settings of its scripts, and its PBIL selection rules.

The shipped model files name these structures by type (``"FirstOrder"``, ``"SecondOrder"``,
``"Governor"``); importing `hinf_opt.cases` registers them.
"""

from __future__ import annotations

from typing import Iterable

from ..model.policies import damping_policy, filtered_objective_policy, register_policy
from ..model.structures import Bounds, GainZerosPoles, Param

__all__ = ["FirstOrder", "SecondOrder", "Governor", "thesis_pbil_settings", "POLICIES"]

_Param = Param

class FirstOrder(GainZerosPoles):
    """``k (s + a) / (s + b)``, parameters ``[k, a, b]`` (the Eskom two-PSS structure, App. H).

    Default bounds are the thesis' (approximately): ``k`` in [1e-5, 100], ``a`` and ``b`` in
    [1e-5, 20]; start ``k = 1, a = 1, b = 10``. Keyword arguments override bounds by name; the
    groups ``z`` and ``p`` mean ``a`` and ``b``. Sign convention as in :class:`GainZerosPoles`.
    """

    def __init__(self, *, log_scale: str | Iterable[str] = (), **bounds: Bounds) -> None:
        self._setup(
            gain=_Param("k", 1e-5, 100.0, 1.0),
            real_zeros=[_Param("a", 1e-5, 20.0, 1.0)],
            zero_pairs=[],
            real_poles=[_Param("b", 1e-5, 20.0, 10.0)],
            pole_pairs=[],
            args={},
            overrides=bounds,
            log_scale=log_scale,
        )


class SecondOrder(GainZerosPoles):
    """``k (s + a)(s + b) / ((s + c)(s + d))``, parameters ``[k, a, b, c, d]``.

    The Eskom PSS of the PSS + governor study (App. I). Default bounds: every parameter in
    [1e-5, 100]; start ``k = 1, a = 1, b = 2, c = 10, d = 20``. Groups: ``z`` (a, b) and
    ``p`` (c, d). Sign convention as in :class:`GainZerosPoles`.
    """

    def __init__(self, *, log_scale: str | Iterable[str] = (), **bounds: Bounds) -> None:
        self._setup(
            gain=_Param("k", 1e-5, 100.0, 1.0),
            real_zeros=[_Param("a", 1e-5, 100.0, 1.0), _Param("b", 1e-5, 100.0, 2.0)],
            zero_pairs=[],
            real_poles=[_Param("c", 1e-5, 100.0, 10.0), _Param("d", 1e-5, 100.0, 20.0)],
            pole_pairs=[],
            args={},
            overrides=bounds,
            log_scale=log_scale,
        )


class Governor(GainZerosPoles):
    """``k (s + a) / ((s + b)(s + c))``, parameters ``[k, a, b, c]`` (speed governor, App. I).

    The same transfer function as ``GainZerosPoles(real_zeros=1, real_poles=2)`` with the thesis'
    names. Default bounds: every parameter in [1e-5, 100]; start ``k = 1, a = 1, b = 10,
    c = 20``. Groups: ``z`` (a) and ``p`` (b, c). Sign convention as in :class:`GainZerosPoles`.
    """

    def __init__(self, *, log_scale: str | Iterable[str] = (), **bounds: Bounds) -> None:
        self._setup(
            gain=_Param("k", 1e-5, 100.0, 1.0),
            real_zeros=[_Param("a", 1e-5, 100.0, 1.0)],
            zero_pairs=[],
            real_poles=[_Param("b", 1e-5, 100.0, 10.0), _Param("c", 1e-5, 100.0, 20.0)],
            pole_pairs=[],
            args={},
            overrides=bounds,
            log_scale=log_scale,
        )



def thesis_pbil_settings(case, variant=None) -> dict:
    """The thesis script's PBIL settings of a case variant (bits, rates, population, ...)."""
    spec = case.problem_spec(variant).get("pbil", {})
    return {k: spec[k] for k in ("bits", "learning_rate", "mutation_prob", "mutation_shift",
                                 "population", "generations") if k in spec}


#: The thesis scripts' selection rules, by the names `PBIL(policy=...)` accepts:
#: "thesis_damping" (App. H/I: the largest minimum damping among samples with damping >= 0.01,
#: the norm ignored) and "thesis_filtered" (App. F: the lowest objective among samples with a
#: stable loop).
POLICIES = {"thesis_damping": damping_policy(0.01),
            "thesis_filtered": filtered_objective_policy(0.0, strict=True)}
for _name, _policy in POLICIES.items():
    register_policy(_name, _policy)
