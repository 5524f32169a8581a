"""Structures from functions (`Custom`) and given controllers (`Fixed`)."""


from __future__ import annotations


import casadi as ca
import numpy as np

from .base import Param, Structure
from .polynomials import controllable_canonical, hurwitz_conditions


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
            return controllable_canonical(list(num), list(den))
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
        from ..systems import controller_ss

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
