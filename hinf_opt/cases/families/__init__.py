"""Seeded generators of problem families (for benchmarks and examples).

Every generator takes a ``seed`` (a non-negative int; it is mixed with the family and the sizes,
so one seed gives unrelated problems of different sizes) and returns identical arrays for the
same seed and arguments. Each redraws (deterministically) until its guarantees hold, and
records how many draws it took.

========================  ========================================================================
``random_sof``            static-output-feedback H-infinity problems (COMPleib class): open-loop
                          unstable MIMO plants, 4..60 states, 1..4 inputs and outputs, built
                          around a known stabilising static gain
``power_system``          multi-machine small-signal models (2..16 machines): swing equation,
                          flux decay, fast static exciter (multi-machine Heffron-Phillips model
                          linearised from a random connected network and a solved power flow),
                          one `Plant` per operating point
``power_system_problem``  the PSS tuning problem on it, as plain data: one weighted generalised
                          plant per operating point, one speed -> voltage-reference loop per
                          machine, the channel, a frequency grid and a damping specification
========================  ========================================================================
"""

from __future__ import annotations

from .power import (EM_DAMPING, EM_FREQUENCY_HZ, INTER_AREA_HZ, OPERATING_POINTS,
                    OTHER_MODES_MAX_REAL, PowerSystem, power_system)
from .pss_problem import PSS_BOUNDS, power_system_problem
from .sof import SOFInstance, random_sof

__all__ = ["random_sof", "SOFInstance", "power_system", "PowerSystem", "power_system_problem",
           "OPERATING_POINTS", "PSS_BOUNDS", "EM_FREQUENCY_HZ", "INTER_AREA_HZ", "EM_DAMPING",
           "OTHER_MODES_MAX_REAL"]
