"""The one Solver base: a new solver is a subclass with ``check``, ``settings`` and ``run``;
the template does the start, the timing, Ctrl+C and the Result for it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.solvers.base import Run, Solver


@dataclass
class RandomSearch(Solver):
    batches: int = 3
    size: int = 8
    seed: int | None = 0
    stop_after: int | None = None  # a Ctrl+C after this many batches
    name = "random"

    def check(self):
        if self.batches < 1:
            raise ValueError("batches must be >= 1")
        self.check_seed()

    def settings(self):
        return {"batches": self.batches, "size": self.size, "seed": self.seed}

    def run(self, problem, run: Run):
        rng = np.random.default_rng(self.seed)
        for k in range(self.batches):
            if self.stop_after is not None and k == self.stop_after:
                raise KeyboardInterrupt
            U = rng.uniform(size=(self.size, problem.n_params))
            r = problem.evaluate_unit_batch(U)
            val = np.where(r["violation"] <= 0, r["objective"], 1e12 * (1 + r["violation"]))
            run.offer(U, val)
            run.history.append({"batch": k, "best": run.best_value})
        run.message = f"{run.evaluations} random points"


def _problem():
    from hinf_opt.cases.families import random_sof

    sof = random_sof(7, 4, 2, 2)
    gp = sof.plant
    return ho.Problem(gp, [sof.loop], objective=ho.Hinf(gp.exogenous, gp.performance),
                      constraints=[ho.Stable(1e-3)])


def test_a_solver_written_on_the_base_gets_the_common_result():
    p = _problem()
    r = RandomSearch(seed=4).solve(p)
    assert isinstance(r, ho.Result) and r.solver == "random" and r.status == "budget"
    assert r.evaluations == 24 and len(r.history) == 3 and r.message == "24 random points"
    assert r.settings["solver"] == {"batches": 3, "size": 8, "seed": 4}
    again = RandomSearch(seed=4).solve(p)
    assert again.theta == r.theta  # the seed reproduces the run
    # the best of the batches is the Result's design
    assert r.history[-1]["best"] == min(h["best"] for h in r.history)
    ev = p.evaluate(r.theta)
    if ev.violation <= 0:
        assert r.history[-1]["best"] == pytest.approx(ev.objective, rel=1e-9)
    with pytest.raises(ValueError, match="seed"):
        RandomSearch(seed=-1).solve(p)


def test_ctrl_c_ends_a_base_solver_with_what_it_found():
    p = _problem()
    full = RandomSearch(seed=4).solve(p)
    cut = RandomSearch(seed=4, stop_after=2).solve(p)
    assert cut.status == "interrupted" and cut.evaluations == 16 and len(cut.history) == 2
    # the same first two batches as the full run: its best over them
    assert cut.history == full.history[:2]
    nothing = RandomSearch(seed=4, stop_after=0).solve(p)  # interrupted before any point
    assert nothing.status == "interrupted" and nothing.evaluations == 0
    assert np.allclose(nothing.theta, p.x0)  # the start is what it has


def test_a_start_of_the_caller_leaves_the_problem_as_it_was():
    p = _problem()
    x0 = np.array(p.x0)
    th = p.from_unit(np.full(p.n_params, 0.2))
    r = RandomSearch(seed=4, stop_after=0).solve(p, x0=th)
    assert np.allclose(r.theta, th) and np.array_equal(p.x0, x0)


def test_every_solver_is_a_solver():
    """Each shipped solver is a `Solver` whose `check` (run when it is made) validates its
    settings, the seed among them."""
    for cls in (ho.IpoptMultistart, ho.BFGS, ho.PBIL, ho.CMAES, ho.DifferentialEvolution):
        assert issubclass(cls, Solver), cls
        s = cls()
        s.seed = -1
        with pytest.raises(ValueError, match="seed"):
            s.check()
        with pytest.raises(ValueError, match="seed"):
            cls(seed=-1)
