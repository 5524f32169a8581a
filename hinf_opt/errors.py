"""Exceptions with messages that say what is wrong and where."""

from __future__ import annotations


class HinfOptError(Exception):
    """Base class of every error hinf_opt raises on purpose."""


class ModelError(HinfOptError, ValueError):
    """Bad model data: names the source (file), the field and the problem."""

    def __init__(self, problem: str, *, source: str | None = None, field: str | None = None):
        self.problem = problem
        self.source = source
        self.field = field
        where = []
        if source:
            where.append(str(source))
        if field:
            where.append(f"field '{field}'")
        prefix = (": ".join(where) + ": ") if where else ""
        super().__init__(prefix + problem)


class SignalError(HinfOptError, KeyError):
    """An unknown or duplicate signal name."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class IllPosedLoopError(HinfOptError, ValueError):
    """The feedback interconnection is ill-posed: I - P22(inf) K(inf) is singular."""


class UnstableClosedLoopError(HinfOptError, ValueError):
    """A norm was asked for a closed loop that is not stable."""

    def __init__(self, message: str, eigenvalues=None):
        super().__init__(message)
        self.eigenvalues = eigenvalues
