"""The base of every solver: one `Solver` class, whose `Solver.solve` is the template a solver
without a driver of its own runs (settings checked, the start, timing, Ctrl+C, the `Result`),
and whose checks the solvers with their own drivers share.

A solver is a dataclass of its settings that subclasses `Solver`:

* `check` validates the settings (raising `SettingError`, a `ValueError`); the seed's check,
  `check_seed`, is the base's;
* `settings` is what the `Result` records;
* `run(problem, run)` searches, keeping `run` (a `Run`: the best unit point so far, the
  evaluations, a history, the status) up to date as it goes, so that an interruption at any
  moment ends with the best design found so far.

`Solver.solve(problem, x0=None)` then does the rest, the same for every solver: ``x0`` a
start of the caller's (on a copy, `Problem.with_x0`), the wall time, Ctrl+C (the run ends with
status "interrupted" and what it found), and the common `Result`.  The multistart solvers
(`hinf_opt.solvers.multistart.Multistart`: IPOPT, BFGS) and PBIL override `solve` with their
own drivers (start points or generations, checkpoints, resume, worker processes) and use the
checks of the base.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .. import interrupts
from ..compile.protocol import SolverProblem
from ..io.validation import check_int

__all__ = ["Solver", "Run"]


@dataclass
class Run:
    """What a running solver has found so far (kept up to date by `Solver.run`)."""

    best_u: np.ndarray                  # the best unit point so far (the start before any)
    best_value: float = np.inf          # its value by the solver's own ranking
    evaluations: int = 0
    history: list = field(default_factory=list)
    status: str = "budget"              # the status of a run that was not interrupted
    message: str = ""
    extra: dict = field(default_factory=dict)

    def offer(self, U: np.ndarray, values: np.ndarray) -> None:
        """Count the rows of ``U`` as evaluated and keep the best of them by ``values``."""
        self.evaluations += U.shape[0]
        i = int(np.argmin(values))
        if values[i] < self.best_value:
            self.best_value, self.best_u = float(values[i]), np.array(U[i], copy=True)


class Solver:
    """The base of every solver (see the module docstring)."""

    name = "solver"
    seed = None

    def __post_init__(self):  # a dataclass solver checks its settings when it is made
        self.check()

    def check(self) -> None:
        """Validate the settings (a subclass checks its own, then calls `check_seed`)."""
        self.check_seed()

    def check_seed(self) -> None:
        """A seed is None (fresh entropy) or an integer >= 0."""
        if self.seed is not None:
            self.seed = check_int("seed", self.seed, 0)

    def settings(self) -> dict:
        """The settings the `Result` records."""
        return {}

    def message(self, run: Run) -> str:
        """The `Result`'s message for a run that ended (or was interrupted)."""
        return run.message

    def run(self, problem: SolverProblem, run: Run) -> None:
        raise NotImplementedError(f"{type(self).__name__}.run(problem, run)")

    def solve(self, problem: SolverProblem, x0=None):
        """Run the solver on ``problem`` (from ``x0`` if given, else the problem's start) and
        return the common `Result`; Ctrl+C ends the run with the best design found so far
        (status "interrupted")."""
        self.check()
        if x0 is not None:
            problem = problem.with_x0(x0)
        run = Run(best_u=problem.to_unit(problem.x0))
        t0 = time.perf_counter()
        interrupted = False
        with interrupts.handling():
            try:
                self.run(problem, run)
            except KeyboardInterrupt:
                interrupted = True
        return problem.make_result(
            problem.from_unit(run.best_u), solver=self.name,
            status="interrupted" if interrupted else run.status, message=self.message(run),
            evaluations=run.evaluations, wall_time_s=time.perf_counter() - t0, seed=self.seed,
            settings=self.settings(), history=run.history, extra=run.extra or None)
