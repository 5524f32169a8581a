"""A new constraint kind as one subclass of `ho.Constraint`, written here and nowhere else: a
bound on the controllers' DC gain.  Every solver meets it (IPOPT's rows, BFGS's rows and their
gradients, PBIL's batch violation), the verdict reports it when it is not met, and the designs
are checked against python-control's DC gain of the result's own controllers."""

import casadi as ca
import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.cases.families import random_sof
from hinf_opt.verify.reporting import unmet_constraints


class DCGainBound(ho.Constraint):
    """|K(0)_ij| <= kmax for every entry of every loop's DC gain (rows |K_ij| / kmax - 1)."""

    def __init__(self, kmax: float):
        self.kmax = float(kmax)

    def rows(self, view):
        out = []
        for name in view.loops:
            K0 = view.dc_gain(name)
            out += [ca.fabs(K0[i, j]) / self.kmax - 1.0
                    for i in range(K0.shape[0]) for j in range(K0.shape[1])]
        return out

    def describe(self):
        return f"|K(0)| <= {self.kmax:g}"


def _problem(constraints=()):
    sof = random_sof(1, 6, 2, 2)
    gp = sof.plant
    return ho.Problem(gp, [sof.loop], objective=ho.Hinf(gp.exogenous, gp.performance,
                                                        grid="exact"),
                      constraints=[ho.Stable(1e-3), *constraints])


def _dc_gain(result) -> float:
    """The largest |K(0)| entry of the result's (single) controller, by python-control from
    its state-space matrices as the result stores them."""
    c = result.controllers[0]
    D = np.atleast_2d(np.asarray(c["D"], float))
    if len(c["A"]) == 0:  # a static gain: K(s) = D
        K = control.dcgain(control.ss([], [], [], D))
    else:
        K = control.dcgain(control.ss(c["A"], c["B"], c["C"], D))
    return float(np.max(np.abs(np.atleast_1d(K))))


def test_a_new_constraint_kind_is_met_by_every_solver_and_reported_when_not():
    free = ho.BFGS(starts=2, seed=0).solve(_problem())
    assert free.feasible
    k_free = _dc_gain(free)
    assert k_free == pytest.approx(float(np.max(np.abs(free.theta))), rel=1e-12)  # K = theta
    kmax = 0.6 * k_free  # the bound binds: the free design violates it
    prob = _problem([DCGainBound(kmax)])
    assert len(prob.constraints.custom) == 1
    # the free design is infeasible here, the verdict says why
    ev = prob.evaluate(free.theta)
    assert not ev.feasible and ev.violation > 0
    msgs = unmet_constraints(prob, free.theta)
    assert any(m.startswith(f"|K(0)| <= {kmax:g}") and "not met" in m for m in msgs), msgs
    for solver in (ho.BFGS(starts=2, seed=0),
                   ho.IpoptMultistart(starts=2, seed=0, processes=1),
                   ho.PBIL.hybrid(population=20, generations=15, seed=0, progress=False,
                                  polish_starts=2, polish_options={"processes": 1})):
        r = solver.solve(prob)
        assert r.feasible, (type(solver).__name__, r.unmet)
        assert float(np.max(np.abs(r.theta))) <= kmax * (1 + 1e-6)
        # independently: python-control's DC gain of the result's stored controller
        assert _dc_gain(r) <= kmax * (1 + 1e-6)
        # the constrained optimum costs more than the free one (the bound binds)
        assert r.hinf_exact >= free.hinf_exact * (1 - 1e-6)


def test_the_rows_and_their_gradient_are_the_subclass_s():
    """The rows the solvers see are the subclass's, with exact (AD) gradients: against numpy
    and central differences at a random point."""
    prob = _problem([DCGainBound(2.0)])
    rng = np.random.default_rng(3)
    u = rng.uniform(0.1, 0.9, prob.n_params)
    fn, labels = prob.custom_fn()
    assert labels == [f"|K(0)| <= 2 [{i}]" for i in range(4)]
    theta = prob.from_unit(u)
    got = np.asarray(fn(u), float).ravel()
    want = np.abs(theta) / 2.0 - 1.0  # the SOF's parameters are the gains, row-major
    assert np.allclose(np.sort(got), np.sort(want), rtol=1e-12, atol=1e-12)
    # the oracle (BFGS's view): the same rows with their Jacobian
    from hinf_opt.compile.exact import oracle

    orc = oracle(prob.exact())
    pt = orc.evaluate(u)
    c = pt.c[-4:]
    assert np.allclose(c, got, rtol=1e-12, atol=1e-12)
    h = 1e-6
    for k in range(prob.n_params):
        e = np.zeros(prob.n_params)
        e[k] = h
        fd = (np.asarray(fn(u + e), float).ravel() - np.asarray(fn(u - e), float).ravel()) / (2 * h)
        assert np.allclose(pt.J[-4:, k], fd, rtol=1e-6, atol=1e-8)


def test_a_constraint_subclass_without_rows_or_with_foreign_symbols_is_an_error():
    class NoRows(ho.Constraint):
        pass

    with pytest.raises(ho.ModelError, match="NoRows is a Constraint without rows"):
        _problem([NoRows()])

    class Foreign(ho.Constraint):
        def rows(self, view):
            return ca.MX.sym("z") - 1.0

    prob = _problem([Foreign()])  # declaring checks nothing symbolic; compiling does
    with pytest.raises(ho.ModelError, match="must be expressions of the ControllerView"):
        prob.evaluate(prob.x0)


def test_variants_keep_the_constraint_and_describe_it():
    c = DCGainBound(3.0)
    prob = _problem([c])
    for q in (prob.exact(), prob.with_objective(prob.objective_terms),
              prob.with_structures({}), ):
        assert q.constraints.custom == [c]
    assert "subject to: |K(0)| <= 3" in prob.describe()
    assert "|K(0)| <= 3" in prob.settings()["constraints"]


def test_one_constraint_of_a_new_kind_may_be_given_alone():
    sof = random_sof(1, 6, 2, 2)
    gp = sof.plant
    p = ho.Problem(gp, [sof.loop], objective=ho.Hinf(gp.exogenous, gp.performance),
                   constraints=DCGainBound(2.0))
    assert [c.describe() for c in p.constraints.items()
            if isinstance(c, DCGainBound)] == ["|K(0)| <= 2"]
