"""Solvers on a one-parameter problem (``cma`` itself does not run in one dimension).

The plant is x' = -x + w + u, y = x, z = (x, u), tuned by a static gain u = K y: the closed loop
is T(s) = (1, K) / (s + 1 - K), stable for K < 1, largest at s = 0, so the sampled norm on a grid
from w0 = 1e-3 rad/s is sqrt(1 + K^2) / (1 - K) to (w0 / (1 - K))^2 / 2 relative (2e-6 at K = 0.5), smallest at K = -1 (1/sqrt(2)),
by hand: d/dK [(1 + K^2) / (1 - K)^2] = 0 gives K = -1.  Tolerances: the optimum's value
5e-6 relative (the grid's 1e-3 rad/s start contributes 1e-7; a derivative-free search near a
smooth minimum gets the value to the square of its step); K itself 3e-3 (the square root of
that)."""

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.model.structures import StaticGain

GRID = np.logspace(-3, 2, 60)


def one_gain_problem():
    gp = ho.GeneralizedPlant.from_blocks([[-1.0]], [[1.0]], [[1.0]], [[1.0], [0.0]], [[1.0]],
                                         D12=[[0.0], [1.0]])
    loops = [ho.Loop("y1", "u1", "K", StaticGain(1, 1, D=(-4, 4)))]
    return ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1", "z2"], grid=GRID))


def analytic(k):
    return np.sqrt(1 + k ** 2) / (1 - k)


def test_the_reference_formula_is_the_problems_objective():
    prob = one_gain_problem()
    assert prob.n_params == 1
    for k in (-3.0, -1.0, 0.0, 0.5):
        assert prob.objective([k]) == pytest.approx(analytic(k), rel=1e-5)


@pytest.mark.parametrize("seed", range(8))
def test_cmaes_solves_a_one_parameter_problem(seed):
    """Before the fix: ValueError "not yet initialized (dimension needed)" from cma's bound
    handling in one dimension, for seeds 1, 4, 5 and 7 of these eight (when the step size
    reaches its limits); the others ran by luck."""
    prob = one_gain_problem()
    restarts = 2
    r = ho.CMAES(evaluations=400, restarts=restarts, seed=seed).solve(prob)
    assert r.feasible
    assert r.names == ["K.D1_1"] and len(r.theta) == 1
    assert r.theta[0] == pytest.approx(-1.0, abs=3e-3)
    assert r.objective == pytest.approx(1 / np.sqrt(2), rel=5e-6)
    assert r.evaluations <= 400
    assert max(h["restart"] for h in r.history) >= 1  # the restarts ran too
    again = ho.CMAES(evaluations=400, restarts=restarts, seed=seed).solve(prob)
    assert np.array_equal(again.theta, r.theta)  # the seed decides the run, dummy included


def test_differential_evolution_on_the_same_problem():
    prob = one_gain_problem()
    r = ho.DifferentialEvolution(evaluations=600, seed=3).solve(prob)
    assert r.feasible and r.theta[0] == pytest.approx(-1.0, abs=3e-3)
