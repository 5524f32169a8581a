"""hinf_opt: fixed-structure (sub-optimal) H-infinity controller tuning.

Plants with named signals -> generalised plant (augw) -> N controller loops -> closed loop ->
sampled sigma-max objective + damping constraints -> IPOPT multistart or PBIL.
"""

from . import analysis, cases
from .analysis import Channel, ClosedLoop, hinf_norm
from .closed_loop import Loop
from .errors import (HinfOptError, IllPosedLoopError, ModelError, SignalError,
                     UnstableClosedLoopError)
from .systems import GeneralizedPlant, Plant
from .weights import augment

__version__ = "0.1.0"

__all__ = ["analysis", "cases", "Channel", "ClosedLoop", "hinf_norm", "Loop", "HinfOptError",
           "IllPosedLoopError", "ModelError", "SignalError", "UnstableClosedLoopError",
           "GeneralizedPlant", "Plant", "augment"]
