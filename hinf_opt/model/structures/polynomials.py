"""Polynomial arithmetic on CasADi expressions, the controllable canonical realisation
(MATLAB's tf2ss), characteristic polynomials and Hurwitz conditions, and the display of
polynomials and their factors."""


from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from functools import reduce
from typing import Any

import casadi as ca
import numpy as np



# --------------------------------------------------------------------------------------------
# symbolic polynomial helpers (coefficient lists, highest power first; entries SX or float)
# --------------------------------------------------------------------------------------------


def polymul(a: Sequence[Any], b: Sequence[Any]) -> list[Any]:
    """Product of two polynomials given as coefficient lists."""
    out: list[Any] = [0.0] * (len(a) + len(b) - 1)
    for i, ai in enumerate(a):
        for j, bj in enumerate(b):
            out[i + j] = out[i + j] + ai * bj
    return out


def polyprod(factors: Iterable[Sequence[Any]]) -> list[Any]:
    """Product of several polynomials (``[1.0]`` for none)."""
    return reduce(polymul, factors, [1.0])


def sx_matrix(rows: Sequence[Sequence[Any]], n_rows: int, n_cols: int) -> ca.SX:
    """An ``n_rows x n_cols`` SX matrix from nested lists of SX scalars and floats."""
    if n_rows == 0 or n_cols == 0:
        return ca.SX(n_rows, n_cols)
    return ca.SX(ca.vertcat(*[ca.horzcat(*row) for row in rows]))


def controllable_canonical(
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
        sx_matrix(a_rows, n, n),
        sx_matrix(b_rows, n, 1),
        sx_matrix(c_rows, 1, n),
        sx_matrix([[b[0]]], 1, 1),
    )


# --------------------------------------------------------------------------------------------
# formatting helpers for describe()
# --------------------------------------------------------------------------------------------


def fmt_number(x: float) -> str:
    return f"{x:.4g}"


def poly_str(monic: np.ndarray) -> str:
    """``s^2 + 9.243 s + 2.878`` for the monic coefficients ``[1, 9.243, 2.878]``."""
    n = len(monic) - 1
    powers = ["1" if p == 0 else "s" if p == 1 else f"s^{p}" for p in range(n, -1, -1)]
    text = powers[0]
    for c, power in zip(monic[1:], powers[1:], strict=True):
        if c == 0:
            continue
        term = fmt_number(abs(c)) + ("" if power == "1" else f" {power}")
        text += (" - " if c < 0 else " + ") + term
    return text


def factor_strings(roots: np.ndarray) -> list[str]:
    """``["(s + 7.69)^2", "(s^2 + 2 s + 5)"]`` for the given roots, repeated factors merged."""
    scale = np.maximum(np.abs(roots), np.finfo(float).tiny)
    is_real = np.abs(roots.imag) <= 1e-6 * scale
    factors = []
    for r in sorted(roots[is_real].real, key=abs):
        factors.append("s" if r == 0 else f"(s {'-' if r > 0 else '+'} {fmt_number(abs(r))})")
    for r in sorted(roots[~is_real & (roots.imag > 0)], key=abs):
        factors.append(f"({poly_str(np.array([1.0, -2.0 * r.real, abs(r) ** 2]))})")
    counts: dict[str, int] = {}
    for f in factors:
        counts[f] = counts.get(f, 0) + 1
    return [f if m == 1 else f"{f}^{m}" for f, m in counts.items()]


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
