"""hinf_opt: fixed-structure (sub-optimal) H-infinity controller tuning.

Plants with named signals -> generalised plant (augw) -> N controller loops -> closed loop ->
sampled sigma-max objective + damping constraints -> IPOPT multistart or PBIL.

The problem, solver and result layers load on first use (PEP 562: ``ho.Problem``,
``ho.PBIL``, ...), so that ``hinf-opt cases`` and ``import hinf_opt`` stay light.
"""

import importlib

from . import cases, structures, terms
from .analysis import Channel, ClosedLoop, hinf_norm
from .closed_loop import Loop
from .errors import (HinfOptError, IllPosedLoopError, ModelError, SignalError,
                     UnstableClosedLoopError)
from .terms import Constraint, ControllerStable, ControllerView, Damping, Hinf, NormBound, Stable
from .systems import GeneralizedPlant, Plant
from .weights import augment

__version__ = "0.1.0"

_LAZY = {"Problem": ".problem", "TuningProblem": ".problem", "Result": ".result",
         "compare": ".result", "IpoptMultistart": ".solvers", "BFGS": ".solvers", "PBIL": ".solvers",
         "CMAES": ".solvers", "DifferentialEvolution": ".solvers", "solve": ".solvers"}
_MODULES = {"analysis", "config", "native", "result", "solvers", "fused", "problem", "batch", "exact"}

__all__ = ["analysis", "cases", "config", "native", "result", "structures", "solvers", "Channel", "ClosedLoop",
           "hinf_norm", "Loop", "HinfOptError", "IllPosedLoopError", "ModelError",
           "SignalError", "UnstableClosedLoopError", "Problem", "TuningProblem", "Hinf",
           "Damping", "Stable", "ControllerStable", "NormBound", "Constraint", "ControllerView",
           "terms", "Result", "compare",
           "GeneralizedPlant", "Plant", "augment", "IpoptMultistart", "BFGS", "PBIL", "CMAES",
           "DifferentialEvolution", "solve"]


def __getattr__(name):
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
    elif name in _MODULES:
        value = importlib.import_module("." + name, __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
