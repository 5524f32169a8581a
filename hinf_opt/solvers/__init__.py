"""Solvers: all take a TuningProblem and return the common Result."""

from .ipopt import IpoptMultistart
from .others import CMAES, DifferentialEvolution
from .pbil import PBIL

__all__ = ["IpoptMultistart", "PBIL", "CMAES", "DifferentialEvolution", "solve"]


def solve(problem, solver):
    """Run ``solver`` (an object with ``solve(problem)``) on ``problem``."""
    return solver.solve(problem)
