"""hinf_opt: fixed-structure (sub-optimal) H-infinity controller tuning.

Plants with named signals -> generalised plant (augw) -> N controller loops -> closed loop ->
sampled sigma-max objective + damping constraints -> IPOPT multistart or PBIL.
"""

from . import analysis, cases, native, result, structures, terms
from .analysis import Channel, ClosedLoop, hinf_norm
from .closed_loop import Loop
from .errors import (HinfOptError, IllPosedLoopError, ModelError, SignalError,
                     UnstableClosedLoopError)
from .problem import Problem, TuningProblem
from .terms import ControllerStable, Damping, Hinf, NormBound, Stable
from .result import Result, compare
from .systems import GeneralizedPlant, Plant
from .weights import augment
from . import solvers  # noqa: E402  (solvers import problem/result)
from .solvers import CMAES, PBIL, DifferentialEvolution, IpoptMultistart, solve

__version__ = "0.1.0"

__all__ = ["analysis", "cases", "native", "result", "structures", "solvers", "Channel", "ClosedLoop",
           "hinf_norm", "Loop", "HinfOptError", "IllPosedLoopError", "ModelError",
           "SignalError", "UnstableClosedLoopError", "Problem", "TuningProblem", "Hinf",
           "Damping", "Stable", "ControllerStable", "NormBound", "terms", "Result", "compare",
           "GeneralizedPlant", "Plant", "augment", "IpoptMultistart", "PBIL", "CMAES",
           "DifferentialEvolution", "solve"]
