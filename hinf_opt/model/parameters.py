"""The parameter vector of a tuning problem: every loop's free structure parameters, with
bounds, and the unit coordinates the solvers search in.

``theta = lower + (upper - lower) u`` for u in [0, 1], or ``theta = 10**(log10 lower + (log10
upper - log10 lower) u)`` where a parameter has ``log_scale`` (which needs lower > 0, so a
sign-indefinite parameter is always linear).
"""

from __future__ import annotations

from typing import Sequence

import casadi as ca
import numpy as np

from ..errors import ModelError

__all__ = ["ParameterSpace"]


class ParameterSpace:
    """Names, bounds, scales and default start of the concatenated loop parameters."""

    def __init__(self, loops: Sequence, x0=None):
        self.names = [f"{lp.name}.{n}" for lp in loops for n in lp.structure.names]
        def cat(xs):
            return np.concatenate(xs) if xs else np.zeros(0)

        self.lower = cat([np.asarray(lp.structure.lower, float) for lp in loops]).astype(float)
        self.upper = cat([np.asarray(lp.structure.upper, float) for lp in loops]).astype(float)
        self.log_scale = cat([np.asarray(lp.structure.log_scale, bool)
                              for lp in loops]).astype(bool)
        self.sizes = [lp.structure.n_params for lp in loops]
        bad = np.flatnonzero(~(self.lower <= self.upper))
        if bad.size:
            i = bad[0]
            raise ModelError(f"inverted bounds for {self.names[i]}: lower {self.lower[i]} > "
                             f"upper {self.upper[i]}")
        if not (np.all(np.isfinite(self.lower)) and np.all(np.isfinite(self.upper))):
            i = int(np.flatnonzero(~(np.isfinite(self.lower) & np.isfinite(self.upper)))[0])
            raise ModelError(f"bounds of {self.names[i]} must be finite for tuning (the solvers "
                             f"search inside them); got [{self.lower[i]:g}, {self.upper[i]:g}]")
        bad = np.flatnonzero(self.log_scale & ~(self.lower > 0))
        if bad.size:
            raise ModelError(f"{self.names[bad[0]]}: a log scale needs a lower bound > 0")
        default = cat([np.asarray(lp.structure.x0, float) for lp in loops])
        self.x0 = self.check(default if x0 is None else x0, "x0")

    @property
    def n(self) -> int:
        return len(self.names)

    def check(self, theta, what: str = "theta") -> np.ndarray:
        """A finite parameter vector within the bounds, or a `ModelError` saying what is wrong."""
        try:
            theta = np.asarray(theta, float).ravel()
        except (TypeError, ValueError):
            raise ModelError(f"{what} must be a vector of {self.n} numbers, got "
                             f"{type(theta).__name__}") from None
        if theta.size != self.n:
            raise ModelError(f"{what} has {theta.size} entries, the problem has {self.n} "
                             f"parameters ({', '.join(self.names)})")
        if not np.all(np.isfinite(theta)):
            raise ModelError(f"{what} contains NaN or Inf")
        tol = 1e-12 * np.maximum(1.0, np.abs(self.upper - self.lower))
        out = np.flatnonzero((theta < self.lower - tol) | (theta > self.upper + tol))
        if out.size:
            i = out[0]
            raise ModelError(f"{what}: {self.names[i]} = {theta[i]:g} is outside its bounds "
                             f"[{self.lower[i]:g}, {self.upper[i]:g}]")
        return theta

    def _log_parts(self):
        ls = self.log_scale
        lo = np.where(ls, np.log10(np.where(ls, self.lower, 1.0)), 0.0)
        hi = np.where(ls, np.log10(np.where(ls, self.upper, 1.0)), 0.0)
        return lo, hi

    def from_unit(self, u) -> np.ndarray:
        u = np.asarray(u, float)
        lin = self.lower + (self.upper - self.lower) * u
        llo, lhi = self._log_parts()
        return np.where(self.log_scale, 10.0 ** (llo + (lhi - llo) * u), lin)

    def to_unit(self, theta) -> np.ndarray:
        theta = np.asarray(theta, float)
        span = np.where(self.upper > self.lower, self.upper - self.lower, 1.0)
        lin = (theta - self.lower) / span
        llo, lhi = self._log_parts()
        lspan = np.where(lhi > llo, lhi - llo, 1.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            lg = (np.log10(np.where(self.log_scale, np.maximum(theta, 1e-300), 1.0)) - llo) / lspan
        return np.clip(np.where(self.log_scale, lg, lin), 0.0, 1.0)

    def symbolic(self, u):
        """theta(u) as a CasADi expression of the unit coordinates ``u`` (MX)."""
        llo, lhi = self._log_parts()
        lin = ca.DM(self.lower) + ca.DM(self.upper - self.lower) * u
        logv = 10 ** (ca.DM(llo) + ca.DM(lhi - llo) * u)
        mask = ca.DM(self.log_scale.astype(float))
        return (1 - mask) * lin + mask * logv

    def split(self, theta) -> list[np.ndarray]:
        theta = np.asarray(theta, float)
        return np.split(theta, np.cumsum(self.sizes)[:-1]) if self.sizes else []

    def split_symbolic(self, theta):
        return ca.vertsplit(theta, [0, *np.cumsum(self.sizes).astype(int).tolist()]) \
            if self.n else [ca.MX(0, 1) for _ in self.sizes]
