"""Weighting functions and the mixed-sensitivity augmentation (MATLAB augtf / python-control augw).

``augment(G, W1, W2, W3)`` returns the generalised plant with inputs ``[w; u]`` and outputs
``[W1 e; W2 u; W3 y; e]``, ``e = w - G u``.  A loop of the thesis with sign -1 on the plant output
(``u = -K y``) is ``u = +K e`` here.
"""

from __future__ import annotations

import warnings
from typing import Sequence

import numpy as np

from ..errors import ModelError
from .systems import GeneralizedPlant, Plant

__all__ = ["weight", "diag_weight", "augment"]


def weight(spec, *, field: str = "weight", source=None):
    """A SISO weight as a `control.TransferFunction` from a number, (num, den), a dict with
    ``num``/``den`` or a python-control system."""
    import control

    if spec is None:
        return None
    if isinstance(spec, (control.TransferFunction, control.StateSpace)):
        sys = control.tf(spec)
    elif isinstance(spec, (int, float, np.floating, np.integer)):
        sys = control.tf([float(spec)], [1.0])
    elif isinstance(spec, dict):
        if "num" not in spec or "den" not in spec:
            raise ModelError("a weight needs 'num' and 'den'", source=source, field=field)
        sys = _tf(spec["num"], spec["den"], field, source)
    elif isinstance(spec, (tuple, list)) and len(spec) == 2:
        sys = _tf(spec[0], spec[1], field, source)
    else:
        raise ModelError(f"cannot make a weight from {spec!r}", source=source, field=field)
    if sys.ninputs != 1 or sys.noutputs != 1:
        raise ModelError("a weight must be SISO (diag_weight builds the matrix)", source=source,
                         field=field)
    poles = np.atleast_1d(sys.poles())
    if poles.size and np.max(poles.real) >= 0:
        p = poles[int(np.argmax(poles.real))]
        raise ModelError(f"the weight has a pole at {p:.4g}, not in the open left half-plane: "
                         "no controller can stabilise a weight (its states are not in the loop); "
                         "use a stable weight (e.g. a pole at -1e-3 instead of an integrator)",
                         source=source, field=field)
    return sys


def _tf(num, den, field, source):
    import control

    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    if not (np.all(np.isfinite(num)) and np.all(np.isfinite(den))):
        raise ModelError("weight coefficients contain NaN or Inf", source=source, field=field)
    den = np.trim_zeros(den, "f")
    if den.size == 0:
        raise ModelError("weight denominator is zero", source=source, field=field)
    if np.trim_zeros(num, "f").size > den.size:
        raise ModelError("weight is improper (numerator degree > denominator degree)",
                         source=source, field=field)
    return control.tf(num, den)


def diag_weight(spec, n: int, *, field: str = "weight", source=None):
    """An n x n diagonal weight: one SISO spec repeated, or a list of n SISO specs."""
    import control

    if spec is None:
        return None
    specs = spec if _is_per_channel(spec, n) else [spec] * n
    parts = [control.ss(weight(s, field=f"{field}[{i}]", source=source)) for i, s in
             enumerate(specs)]
    return control.append(*parts) if len(parts) > 1 else parts[0]


def _is_per_channel(spec, n) -> bool:
    """A list is per channel when each element is itself a weight spec (dict/system/number)."""
    import control

    if not isinstance(spec, (list, tuple)) or len(spec) != n:
        return False
    kinds = (dict, control.TransferFunction, control.StateSpace)
    if all(isinstance(s, kinds) for s in spec):
        return True
    # (num, den) pairs per channel: each element a 2-sequence of sequences
    return all(isinstance(s, (list, tuple)) and len(s) == 2 and
               all(isinstance(p, (list, tuple, np.ndarray)) for p in s) for s in spec)


def augment(G, W1=None, W2=None, W3=None, *, exogenous: Sequence[str] | None = None,
            name: str | None = None) -> GeneralizedPlant:
    """The augw/augtf generalised plant of G with weights W1 (on e), W2 (on u), W3 (on y).

    Each weight is a SISO spec applied to every channel, or a list with one spec per channel.
    Signals: exogenous ``w1..w{ny}``, controls = G's input names, performance ``z1..``,
    measurements ``e1..e{ny}``.
    """
    import control

    if isinstance(G, (control.StateSpace, control.TransferFunction)):
        G = Plant.from_control(G, name=name or "")
    elif not isinstance(G, Plant):
        raise ModelError(f"augment: G must be a hinf_opt.Plant or a python-control system, got "
                         f"{type(G).__name__}")
    ny, nu = G.n_outputs, G.n_inputs
    w1 = diag_weight(W1, ny, field="W1", source=G.source)
    w2 = diag_weight(W2, nu, field="W2", source=G.source)
    w3 = diag_weight(W3, ny, field="W3", source=G.source)
    if w1 is None and w2 is None and w3 is None:
        raise ModelError("augment needs at least one of W1, W2, W3")
    with warnings.catch_warnings():  # augw uses control.connect internally
        warnings.simplefilter("ignore", FutureWarning)
        P = control.augw(G.to_control(), w1, w2, w3)
    nz = P.noutputs - ny
    g_states = list(G.state_names)
    n_extra = P.nstates - G.n_states
    # augw realises [G; weights]; name the weight states generically
    states = _augw_state_names(P, G, g_states, n_extra)
    return GeneralizedPlant(
        np.asarray(P.A), np.asarray(P.B), np.asarray(P.C), np.asarray(P.D), ny, nz,
        state_names=states,
        exogenous=tuple(exogenous) if exogenous else tuple(f"w{i + 1}" for i in range(ny)),
        controls=G.input_names,
        performance=tuple(f"z{i + 1}" for i in range(nz)),
        measurements=tuple(f"e{i + 1}" for i in range(ny)),
        name=name if name is not None else G.name, source=G.source,
        damping_states=G.state_names if set(G.state_names) <= set(states) else None)


def _augw_state_names(P, G, g_states, n_extra):
    """Name P's states: the plant's own where P's state equals one of G's, else weight_k."""
    # python-control's augw builds an interconnection whose state vector is the concatenation of
    # its subsystems' states; locate G's block by matching A sub-blocks.
    n = G.n_states
    A = np.asarray(P.A)
    for start in range(0, P.nstates - n + 1):
        if np.allclose(A[start:start + n, start:start + n], G.A, rtol=0, atol=0):
            names, k = [], 0
            for i in range(P.nstates):
                if start <= i < start + n:
                    names.append(g_states[i - start])
                else:
                    k += 1
                    names.append(f"weight_x{k}")
            return tuple(names)
    return tuple(f"x{i + 1}" for i in range(P.nstates))
