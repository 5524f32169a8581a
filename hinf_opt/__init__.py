"""hinf_opt: fixed-structure (sub-optimal) H-infinity controller tuning.

Plants with named signals -> generalised plant (augw) -> N controller loops -> closed loop ->
sampled sigma-max objective + damping constraints -> IPOPT multistart or PBIL.

The problem, solver and result layers load on first use (PEP 562: ``ho.Problem``,
``ho.PBIL``, ...), so that ``hinf-opt cases`` and ``import hinf_opt`` stay light.
"""

import importlib

from .model import problem as _problem
# The package's top level wires the layers: a Problem (model layer) is compiled and checked by
# the layers above it, which it does not import; they load at the first use.
_problem.provide("compile", lambda: importlib.import_module(".compile.compiled", __name__))
_problem.provide("verify", lambda: importlib.import_module(".verify.reporting", __name__))

from . import cases  # noqa: E402
from .model import structures, terms
from .model.channels import Channel
from .verify.analysis import ClosedLoop, hinf_norm
from .model.closed_loop import Loop
from .errors import (HinfOptError, IllPosedLoopError, ModelError, SignalError,
                     UnstableClosedLoopError)
from .model.terms import (Constraint, ControllerStable, ControllerView, Damping, Hinf, NormBound,
                          Stable)
from .model.systems import GeneralizedPlant, Plant
from .model.weights import augment

__version__ = "0.1.0"


_LAZY = {"Problem": ".model.problem", "TuningProblem": ".model.tuning_problem",
         "Result": ".verify.result", "compare": ".verify.result", "IpoptMultistart": ".solvers",
         "BFGS": ".solvers", "PBIL": ".solvers", "CMAES": ".solvers",
         "DifferentialEvolution": ".solvers", "solve": ".solvers"}
# submodules reachable as attributes (``ho.analysis``, ``ho.exact``, ...), loaded on first use
_MODULES = {"analysis": ".verify.analysis", "config": ".config", "native": ".compile.native",
            "result": ".verify.result", "solvers": ".solvers", "fused": ".compile.fused",
            "problem": ".model.problem", "batch": ".compile.batch", "exact": ".compile.exact"}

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
        value = importlib.import_module(_MODULES[name], __name__)
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))
