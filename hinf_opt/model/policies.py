"""Selection policies of PBIL: how a generation's samples are ranked, and the registry of named
policies.  A model file's case names one (the thesis scripts' rules, registered by
`hinf_opt.cases.thesis`), so this lives beside the model layer: loading a model imports no solver.
`hinf_opt.solvers.pbil` uses them (and re-exports them under their old names)."""

from __future__ import annotations

from typing import Callable, Dict, Mapping, Optional, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Policy", "SELECTION_POLICIES", "feasibility_ranking", "damping_policy",
           "filtered_objective_policy", "register_policy", "resolve_policy"]

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]
#: A selection policy: ``policy(objective, violation, extras) -> indices``, best first.  It may
#: return fewer indices than samples (only the acceptable ones, possibly none).
Policy = Callable[[FloatArray, FloatArray, Mapping[str, FloatArray]], ArrayLike]


def feasibility_ranking(
    objective: ArrayLike,
    violation: ArrayLike,
    extras: Optional[Mapping[str, ArrayLike]] = None,
    *,
    tol: float = 0.0,
) -> IndexArray:
    """Rank samples by Deb's feasibility rules, best first.

    1. A feasible sample (``violation <= tol``) beats an infeasible one;
    2. among feasible samples the lower objective wins;
    3. among infeasible samples the lower violation wins (the objective is ignored).

    A *failed* sample -- NaN violation, or a feasible violation with a non-finite (NaN or
    infinite) objective -- ranks after every other sample.  Ties keep the input order (stable),
    so an incumbent placed first wins ties.

    Parameters
    ----------
    objective, violation : array_like, shape (m,)
    extras : mapping, optional
        Ignored (present for the policy signature).
    tol : float, default 0
        Feasibility tolerance on the violation.

    Returns
    -------
    numpy.ndarray of intp, shape (m,)
        A permutation of ``range(m)``.
    """
    obj = np.asarray(objective, dtype=float).ravel()
    vio = np.asarray(violation, dtype=float).ravel()
    if obj.shape != vio.shape:
        raise ValueError(f"objective {obj.shape} and violation {vio.shape} differ in shape")
    vio = np.where(vio < 0.0, 0.0, vio)  # NaN stays NaN
    bad_vio = np.isnan(vio)
    feasible = ~bad_vio & (vio <= tol)
    failed = bad_vio | (feasible & ~np.isfinite(obj))
    feasible &= ~failed
    cls = np.where(failed, 2, np.where(feasible, 0, 1))
    val = np.where(feasible, obj, np.where(failed, 0.0, vio))
    return np.lexsort((val, cls)).astype(np.intp)


def damping_policy(min_damping: float = 0.01, key: str = "damping") -> Policy:
    """Selection by the largest minimum damping (thesis App. H.3, ``coordopt.m``).

    A sample is acceptable when ``extras[key] >= min_damping``; acceptable samples are ranked by
    decreasing ``extras[key]``; the objective is not used.  The script initialises ``dmax = 0.01``
    in each generation and keeps a sample when ``opdamp >= dmax``.

    Parameters
    ----------
    min_damping : float, default 0.01
        Acceptance threshold.
    key : str, default "damping"
        Name of the per-sample quantity in ``extras``.

    Returns
    -------
    Policy
    """

    def policy(objective: FloatArray, violation: FloatArray,
               extras: Mapping[str, FloatArray]) -> IndexArray:
        if key not in extras:
            raise KeyError(f"damping_policy needs extras[{key!r}] (per-sample minimum damping)")
        d = np.asarray(extras[key], dtype=float).ravel()
        idx = np.flatnonzero(np.isfinite(d) & (d >= min_damping))
        return idx[np.argsort(-d[idx], kind="stable")]

    policy.__name__ = f"damping_policy(min_damping={min_damping!r}, key={key!r})"
    return policy


def filtered_objective_policy(
    threshold: float = 0.0,
    key: str = "damping",
    *,
    strict: bool = True,
    upper: Optional[float] = None,
) -> Policy:
    """Lowest objective among samples whose ``extras[key]`` passes a threshold.

    Thesis App. F.3 (``pbiloptconst.m``: ``opdamp > 0``, ``strict=True``, ``threshold=0``) and
    App. E.2.3 (``simulation.m``: ``opdamp >= plantmindamp``, ``strict=False``,
    ``threshold=plantmindamp``).  Samples with a non-finite objective are not acceptable.

    Parameters
    ----------
    threshold : float, default 0
    key : str, default "damping"
    strict : bool, default True
        ``>`` rather than ``>=``.
    upper : float, optional
        Also require ``extras[key] < upper``.

    Returns
    -------
    Policy
    """

    def policy(objective: FloatArray, violation: FloatArray,
               extras: Mapping[str, FloatArray]) -> IndexArray:
        if key not in extras:
            raise KeyError(f"filtered_objective_policy needs extras[{key!r}]")
        d = np.asarray(extras[key], dtype=float).ravel()
        obj = np.asarray(objective, dtype=float).ravel()
        with np.errstate(invalid="ignore"):
            ok = (d > threshold) if strict else (d >= threshold)
            if upper is not None:
                ok &= d < upper
        ok &= np.isfinite(obj)
        idx = np.flatnonzero(ok)
        return idx[np.argsort(obj[idx], kind="stable")]

    op = ">" if strict else ">="
    policy.__name__ = f"filtered_objective_policy({key} {op} {threshold!r}, upper={upper!r})"
    return policy


#: Named selection policies (`hinf_opt.cases.thesis` registers the thesis scripts' rules as
#: "thesis_damping" and "thesis_filtered").
SELECTION_POLICIES: Dict[str, Policy] = {
    "feasibility": feasibility_ranking,
}


def register_policy(name: str, policy: Policy) -> None:
    """Make ``policy`` available by ``name`` wherever a policy name is accepted."""
    if not callable(policy):
        raise TypeError(f"policy must be callable, got {policy!r}")
    SELECTION_POLICIES[str(name)] = policy


def resolve_policy(policy: Union[str, Policy, None]) -> Tuple[Policy, Optional[str]]:
    """Return ``(callable, name)``; ``name`` is None for a caller-supplied callable."""
    if policy is None:
        policy = "feasibility"
    if isinstance(policy, str):
        try:
            return SELECTION_POLICIES[policy], policy
        except KeyError:
            raise ValueError(f"unknown selection policy {policy!r}; "
                             f"known: {sorted(SELECTION_POLICIES)}") from None
    if not callable(policy):
        raise TypeError(f"policy must be a name or a callable, got {policy!r}")
    return policy, None
