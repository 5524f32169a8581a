"""What a solver sees of a problem: the typed `SolverProblem` protocol.

A solver takes any object with these members (a `hinf_opt.Problem` has them, its compiled form
built at the first use of a compiled one) and nothing else: `tests/test_architecture.py` reads
every ``problem.<member>`` in ``hinf_opt/solvers/`` and fails on a member not listed here.  The
compile layer's own functions of a problem (`hinf_opt.compile.exact.oracle`, the fused kernel)
are the other way in.

====================================  ===============================================================
the search space                      ``n_params``, ``param_names``, ``lower``, ``upper``,
                                      ``log_scale``, ``x0``, ``to_unit(theta)``, ``from_unit(u)``
what is asked                         ``objective_terms``, ``terms`` (objective and norm-bound terms),
                                      ``constraints`` (the `Constraints` by kind), ``loops``
evaluations                           ``evaluate(theta)``, ``evaluate_unit_batch(U)``
the NLP (IPOPT)                       ``nlp(u, ...)``, ``sigma2`` (the squared rows, a CasADi
                                      function of u), ``symbolic`` (the rows' layout)
variants                              ``exact()``, ``with_x0(theta)``, ``with_structures(...)``,
                                      ``with_objective(terms)``
the result                            ``make_result(theta, ...)``
====================================  ===============================================================
"""

from __future__ import annotations

from typing import Any, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

__all__ = ["SolverProblem", "MEMBERS"]


@runtime_checkable
class SolverProblem(Protocol):
    """The members a solver may use of a problem (see the module docstring)."""

    # the search space
    n_params: int
    param_names: Sequence[str]
    lower: np.ndarray
    upper: np.ndarray
    log_scale: np.ndarray
    x0: np.ndarray

    def to_unit(self, theta) -> np.ndarray: ...
    def from_unit(self, u) -> np.ndarray: ...

    # what is asked
    objective_terms: Sequence[Any]
    terms: Sequence[Any]
    constraints: Any
    loops: Sequence[Any]

    # evaluations
    def evaluate(self, theta) -> Any: ...
    def evaluate_unit_batch(self, U) -> Mapping[str, np.ndarray]: ...

    # the NLP
    def nlp(self, u, *, ratio: bool = False, fd_hessian: bool = True,
            continuous: bool = False) -> Any: ...
    sigma2: Any
    symbolic: Any

    # variants
    def exact(self) -> "SolverProblem": ...
    def with_x0(self, x0) -> "SolverProblem": ...
    def with_structures(self, structures, *, x0=None) -> "SolverProblem": ...
    def with_objective(self, terms) -> "SolverProblem": ...

    # the result
    def make_result(self, theta, *, solver: str, status: str, message: str, evaluations: int,
                    wall_time_s: float, seed=None, settings=None, history=None,
                    extra=None) -> Any: ...


#: every member's name
MEMBERS = frozenset(n for c in (SolverProblem,) for n in
                    list(getattr(c, "__annotations__", {})) +
                    [k for k, v in vars(c).items() if callable(v) and not k.startswith("_")])
