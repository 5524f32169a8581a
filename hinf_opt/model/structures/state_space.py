"""MIMO structures: `StaticGain` (a free gain matrix) and `StateSpaceFixedOrder` (free
Ak, Bk, Ck and optionally Dk)."""


from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import casadi as ca

from .base import Bounds, Param, Structure, checked_count
from .polynomials import sx_matrix


# --------------------------------------------------------------------------------------------
# MIMO structures
# --------------------------------------------------------------------------------------------


def _entries(letter: str, n_rows: int, n_cols: int) -> list[str]:
    """Row-major entry names ``D1_1, D1_2, ..`` of a matrix."""
    return [f"{letter}{i + 1}_{j + 1}" for i in range(n_rows) for j in range(n_cols)]


def _matrix_from(p: Mapping[str, Any], letter: str, n_rows: int, n_cols: int) -> ca.SX:
    names = _entries(letter, n_rows, n_cols)
    rows = [[p[names[i * n_cols + j]] for j in range(n_cols)] for i in range(n_rows)]
    return sx_matrix(rows, n_rows, n_cols)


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
        p = checked_count(n_outputs, "n_outputs", minimum=1)
        m = checked_count(n_inputs, "n_inputs", minimum=1)
        names = _entries("D", p, m)
        super().__init__(
            [Param(name, -100.0, 100.0, 0.0) for name in names],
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
        n = checked_count(order, "order", minimum=1)
        p = checked_count(n_outputs, "n_outputs", minimum=1)
        m = checked_count(n_inputs, "n_inputs", minimum=1)
        self._feedthrough = bool(feedthrough)
        a = _entries("A", n, n)
        starts = [-(1.0 + i // n) if i % (n + 1) == 0 else 0.0 for i in range(n * n)]
        params = [Param(name, -100.0, 100.0, s) for name, s in zip(a, starts, strict=True)]
        groups = {"A": a, "B": _entries("B", n, m), "C": _entries("C", p, n)}
        params += [Param(name, -100.0, 100.0, 0.1) for name in groups["B"] + groups["C"]]
        if self._feedthrough:
            groups["D"] = _entries("D", p, m)
            params += [Param(name, -100.0, 100.0, 0.0) for name in groups["D"]]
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
