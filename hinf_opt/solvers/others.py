"""Honest competitors through the same problem and Result: CMA-ES (``cma``, with IPOP restarts)
and scipy's differential evolution.  Both search the unit box and handle constraints by a
penalty that ranks every infeasible candidate behind every feasible one (Deb-style): value =
objective if feasible, else BIG * (1 + violation)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import Solver
from .refine import refinable
from . import ipopt_class
from ..io.validation import SettingError, check_int, check_real

__all__ = ["CMAES", "DifferentialEvolution"]

BIG = 1e12


def _penalised(problem, U, run):
    U = U[:, :problem.n_params]  # CMA-ES pads one-parameter problems with a dummy coordinate
    r = problem.evaluate_unit_batch(U)
    f, v = r["objective"], r["violation"]
    val = np.where((v <= 0) & np.isfinite(f), f, BIG * (1 + np.where(np.isfinite(v), v, 1e6)))
    run.offer(U, val)
    return val


@refinable(resolver=ipopt_class)
@dataclass
class CMAES(Solver):
    """CMA-ES from the ``cma`` package with IPOP restarts (population doubled each restart).

    ``cma`` does not run in one dimension (its bound handling fails there: "not yet initialized
    (dimension needed)"), so a one-parameter problem is searched in two: the parameter and a
    dummy coordinate that the objective ignores (started at 0.5, kept in [0, 1] like the
    parameter).  The population size is still that of the real problem (4 + 3 ln p)."""

    evaluations: int = 3000
    population: int | None = None
    sigma0: float = 0.3
    restarts: int = 4
    seed: int | None = 0
    refine: int | bool = 0
    name = "cmaes"

    def check(self):
        self.evaluations = check_int("evaluations", self.evaluations, 1)
        self.population = check_int("population", self.population, 2, allow_none=True)
        self.sigma0 = check_real("sigma0", self.sigma0, lo=0, lo_open=True)
        self.restarts = check_int("restarts", self.restarts, 0)
        self.check_seed()

    def settings(self):
        return {"evaluations": self.evaluations, "population": self.population,
                "sigma0": self.sigma0, "restarts": self.restarts, "seed": self.seed}

    def message(self, run):
        return f"CMA-ES, {run.evaluations} evaluations"

    def run(self, problem, run):
        import cma

        rng = np.random.default_rng(self.seed)
        p = problem.n_params
        popsize = self.population or 4 + int(3 * np.log(p))
        if self.evaluations < popsize:  # not even one generation would run
            raise SettingError("evaluations", f"an integer >= the population ({popsize}) for "
                               f"this {p}-parameter problem", self.evaluations)
        pad = 1 if p == 1 else 0  # cma needs two dimensions: a dummy the objective ignores
        x0 = np.concatenate([problem.to_unit(problem.x0), np.full(pad, 0.5)])
        for k in range(self.restarts + 1):
            left = self.evaluations - run.evaluations
            if left < popsize:
                break
            es = cma.CMAEvolutionStrategy(
                x0, self.sigma0, {"bounds": [0, 1], "popsize": popsize, "verbose": -9,
                                  "seed": int(rng.integers(1, 2**31 - 1)),
                                  "maxfevals": left})
            while not es.stop() and run.evaluations + popsize <= self.evaluations:
                X = np.array(es.ask())
                es.tell(list(X), list(_penalised(problem, X, run)))
                run.history.append({"restart": k, "evaluations": run.evaluations,
                                    "best": run.best_value})
            x0 = rng.uniform(size=p + pad)
            popsize *= 2


@refinable(resolver=ipopt_class)
@dataclass
class DifferentialEvolution(Solver):
    """scipy.optimize.differential_evolution (vectorised, no polish) within a budget."""

    evaluations: int = 3000
    popsize: int = 15
    seed: int | None = 0
    strategy: str = "best1bin"
    refine: int | bool = 0
    name = "de"

    def check(self):
        self.evaluations = check_int("evaluations", self.evaluations, 1)
        self.popsize = check_int("popsize", self.popsize, 1)
        self.check_seed()

    def settings(self):
        return {"evaluations": self.evaluations, "popsize": self.popsize, "seed": self.seed,
                "strategy": self.strategy}

    def message(self, run):
        return f"differential evolution, {run.evaluations} evaluations"

    def run(self, problem, run):
        from scipy.optimize import differential_evolution

        p = problem.n_params
        npop = self.popsize * p
        if self.evaluations < 2 * npop:  # the initial population and one generation
            raise SettingError("evaluations", f"an integer >= 2 x popsize x parameters "
                               f"({2 * npop}) for this {p}-parameter problem", self.evaluations)
        maxiter = max(1, self.evaluations // npop - 1)

        def fun(X):  # scipy passes (p, S) when vectorized
            return _penalised(problem, np.atleast_2d(X.T), run)

        differential_evolution(fun, [(0.0, 1.0)] * p, popsize=self.popsize, maxiter=maxiter,
                               tol=0, atol=0, polish=False, vectorized=True,
                               updating="deferred", seed=np.random.default_rng(self.seed),
                               strategy=self.strategy)
