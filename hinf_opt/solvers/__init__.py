"""Solvers: all take a Problem (or its single-model shorthand, TuningProblem) and return the
common Result.

The solver modules load on first use (PEP 562), so that importing a submodule such as
``hinf_opt.solvers.pbil`` (the thesis' PBIL policies) does not load IPOPT's process pool.
"""

import importlib

__all__ = ["IpoptMultistart", "BFGS", "PBIL", "CMAES", "DifferentialEvolution", "solve"]

_WHERE = {"IpoptMultistart": ".ipopt", "CMAES": ".others", "DifferentialEvolution": ".others",
          "PBIL": ".pbil", "BFGS": ".bfgs"}


def __getattr__(name):
    if name in _WHERE:
        value = getattr(importlib.import_module(_WHERE[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))


def ipopt_class():
    """`IpoptMultistart`, imported on first use: the sampled solver that re-solves a refined
    grid for every refinable solver (`refine.refinable`)."""
    from .ipopt import IpoptMultistart

    return IpoptMultistart


def solve(problem, solver):
    """Run ``solver`` (an object with ``solve(problem)``) on ``problem``."""
    return solver.solve(problem)
