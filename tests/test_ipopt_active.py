"""IPOPT on an active set of frequency rows (solvers/ipopt.py `_Solver`) and the mode rows as a
callback of vec(A) (modes.ModeRows).

Checks: the active set is a strict subset of the rows yet every returned design's objective is
the full problem's (all rows, recomputed independently by `Problem.objective`); the accepted
point has no row outside the final set above the set's maximum; ModeRows' values and chained
Jacobian equal ModeBlock's (the callback it replaces in the NLP) to 1e-12, and its Jacobian
matches central differences (h = 1e-7 on A, 1e-5 relative).
"""

import casadi as ca
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.compile.modes import ModeRows, ModeSpec
from hinf_opt.solvers.ipopt import IpoptMultistart, _Solver


@pytest.fixture(scope="module")
def smib():
    return ho.cases.load("smib").problem("thesis")


def test_active_rows_give_the_full_problems_answer(smib):
    ms = IpoptMultistart(starts=2, seed=1, processes=1)
    s = _Solver(smib, ms)
    assert s.use_active
    for i, u0 in enumerate(ms.start_points(smib)):
        o = s.run(u0, i)
        assert o["active_rows"] < smib.n_sigma
        theta = np.asarray(o["theta"])
        assert o["objective"] == pytest.approx(smib.objective(theta), rel=1e-12)
        assert o["feasible"] and o["objective"] < 1.2


def test_peaks_and_padding(smib):
    s = _Solver(smib, IpoptMultistart(starts=1, seed=0, processes=1))
    s2 = s.all_rows(smib.to_unit(smib.x0))
    idx = s._peaks(s2)
    k = int(np.argmax(s2))
    assert k in idx and np.all(np.diff(idx) > 0)
    assert set(range(max(0, k - s.WINDOW), min(s2.size, k + s.WINDOW + 1))) <= set(idx)
    padded = s._pad(idx, s2)
    assert padded.size % s.BUCKET == 0 and set(idx) <= set(padded)


def test_mode_rows_match_mode_block(smib):
    m = smib.models[0]
    specs = smib.mode_specs_nlp(m.name)
    fun = smib.a_loop[m.name]
    n = int(round(np.sqrt(fun.size1_out(0))))
    rows = ModeRows("r", n, specs + [ModeSpec(0.1, 0.0, (1.0, 8.0), True)], fd_hessian=False)
    block = smib.mode_block(m.name, specs + [ModeSpec(0.1, 0.0, (1.0, 8.0), True)],
                            fd_hessian=False)
    u = ca.MX.sym("u", smib.n_params)
    f_rows = ca.Function("a", [u], [rows(fun(u)), ca.jacobian(rows(fun(u)), u)])
    f_block = ca.Function("b", [u], [block(u), ca.jacobian(block(u), u)])
    rng = np.random.default_rng(3)
    for _ in range(4):
        u0 = rng.uniform(size=smib.n_params)
        v1, J1 = (np.asarray(x) for x in f_rows(u0))
        v2, J2 = (np.asarray(x) for x in f_block(u0))
        np.testing.assert_allclose(v1, v2, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(J1, J2, rtol=1e-12, atol=1e-12 * np.max(np.abs(J2)))
        a0 = np.asarray(fun(u0)).ravel()
        A = a0.reshape(n, n, order="F")
        lam = np.linalg.eigvals(A)
        if np.min(np.abs(lam[:, None] - lam[None, :]) + np.eye(n) * 1e9) < 1e-3:
            continue  # nearly repeated modes: differences are not meaningful
        a = ca.MX.sym("a", n * n)
        J = np.asarray(ca.Function("j", [a], [ca.jacobian(rows(a), a)])(a0))
        val = ca.Function("v", [a], [rows(a)])
        h = 1e-7
        fd = np.column_stack([(np.asarray(val(a0 + h * e)) - np.asarray(val(a0 - h * e))).ravel()
                              / (2 * h) for e in np.eye(n * n)])
        assert np.max(np.abs(J - fd)) <= 1e-5 * max(1.0, np.max(np.abs(J)))


def test_max_iter_holds_for_the_whole_start(smib):
    """max_iter bounds the iterations of a start over all its active-set solves (this start
    takes 5 solves and 126 iterations unbounded), and the start's evaluation count includes
    the full-row checks (at least one per iteration)."""
    ms = IpoptMultistart(starts=8, seed=2, processes=1)
    u0 = ms.start_points(smib)[1]
    for cap in (20, 40):
        s = _Solver(smib, IpoptMultistart(starts=1, seed=2, processes=1, max_iter=cap))
        o = s.run(u0, 0)
        assert o["iterations"] <= cap + o["solves"]  # IPOPT's count includes iteration 0
        assert o["status"] == "iteration_limit"
        assert o["evaluations"] >= 3 * cap
        assert o["objective"] == pytest.approx(smib.objective(np.asarray(o["theta"])),
                                               rel=1e-12)


def test_max_evaluations_holds_for_a_start(smib):
    """A start stops before it passes max_evaluations (counted as reported: every evaluation
    of the rows, their Jacobian and all rows, plus the final one), at its best feasible
    iterate, whose objective is the full problem's."""
    ms = IpoptMultistart(starts=8, seed=2, processes=1)
    u0 = ms.start_points(smib)[1]
    free = _Solver(smib, ms).run(u0, 0)
    assert free["evaluations"] > 300  # unbounded, this start takes 465
    for cap in (60, 200):
        s = _Solver(smib, IpoptMultistart(starts=1, seed=2, processes=1, max_evaluations=cap))
        o = s.run(u0, 0)
        assert o["status"] == "evaluation_limit"
        assert cap * 0.5 <= o["evaluations"] <= cap
        assert o["objective"] == pytest.approx(smib.objective(np.asarray(o["theta"])),
                                               rel=1e-12)
    with pytest.raises(ValueError, match="max_evaluations"):
        IpoptMultistart(max_evaluations=0)


def test_exact_hessian_runs_on_the_active_set(smib):
    """hessian="exact" (central differences of the rows' and modes' Jacobians) on the
    active-set row block: it failed to build its NLP ("Derivatives cannot be calculated for
    jac_rows32").  Its start descends from x0 to a strictly stable design whose reported
    objective is the full problem's."""
    ms = IpoptMultistart(starts=1, seed=2, processes=1, hessian="exact", max_iter=40)
    s = _Solver(smib, ms)
    u0 = smib.to_unit(smib.x0)
    o = s.run(u0, 0)
    theta = np.asarray(o["theta"])
    assert o["feasible"] and o["iterations"] > 5
    assert o["objective"] == pytest.approx(smib.objective(theta), rel=1e-12)
    assert o["objective"] < 0.9 * smib.objective(smib.x0)


def test_wide_channel_svds_only_at_the_active_rows_change_nothing():
    """On a 4 x 4 channel (the SVD callback) IPOPT's row block asks for the active rows' SVDs
    only: the start's iterates, objective and evaluation count are those of the unrestricted
    block, bit for bit, and the restricted callback's rows equal the full ones there."""
    from hinf_opt.bench import problems as BP

    p = BP.get("sof/n8m2p2/s2").build()
    ms = IpoptMultistart(starts=2, seed=1, processes=1, max_iter=40)
    u0 = ms.start_points(p)[1]
    fast = _Solver(p, ms)
    assert fast.svd_ranges and fast.fz is None
    full = _Solver(p, ms)
    full.svd_ranges = []
    a, b = fast.run(u0, 0), full.run(u0, 0)
    assert a["active_rows"] < p.n_sigma
    for k in ("objective", "iterations", "evaluations", "theta", "status"):
        assert a[k] == b[k], k
    # the callback on a subset of frequencies
    _, _, cb = fast.svd_ranges[0]
    allrows = fast.all_rows(u0)
    keep = np.array([0, 7, 150, 299])
    with cb.only(keep):
        part = fast.all_rows(u0)
    assert np.array_equal(part[keep], allrows[keep])
    assert np.all(part[np.setdiff1d(np.arange(300), keep)] == 0.0)


def test_the_polish_solves_the_best_endings_again():
    """``polish=k``: the best k endings solved again with tighter tolerances (each keeps the
    better of the two, the other recorded); it used to fail building its tighter copy."""
    p = ho.cases.load("smib").problem("thesis")
    r = ho.IpoptMultistart(starts=2, polish=1, processes=1, seed=0, max_iter=60).solve(p)
    marked = [h for h in r.history if "polished_from" in h or "polish_attempt" in h]
    assert len(marked) == 1 and r.feasible
    h = marked[0]
    if "polished_from" in h:  # the polished ending replaced the start's: no worse
        assert h["objective"] <= h["polished_from"] * (1 + 1e-9)


def _sof_sampled(seed=0, n=4):
    from hinf_opt.cases.families import random_sof

    sof = random_sof(seed, n, 1, 1)
    gp = sof.plant
    return ho.Problem(gp, [sof.loop], objective=ho.Hinf(gp.exogenous, gp.performance,
                                                       grid=np.logspace(-2, 2, 40)),
                      constraints=[ho.Stable(1e-3)])


def test_ipopt_perturbed_starts_are_bfgs_rule_around_the_best_ending_and_resume():
    """``IpoptMultistart(perturbed=k)``: k more starts per round after the given ones, drawn
    as `multistart.perturbed_starts` draws them (the seeded stream, BFGS's default
    coordinates) around the best ending so far; the first round is the run without them bit
    for bit (so it never ends worse); deterministic; interrupted in the second round, it
    resumes to the uninterrupted run; without them the settings are those of the versions
    before (old checkpoints still resume)."""
    from hinf_opt.solvers.bfgs import spread_coordinates
    from hinf_opt.solvers.multistart import perturbed_starts

    prob = _sof_sampled()
    kw = dict(starts=3, seed=5, processes=1, perturbed=2, perturb_rounds=2, perturb_gain=0.0)
    a = IpoptMultistart(**kw).solve(prob)
    first = IpoptMultistart(starts=3, seed=5, processes=1).solve(prob)
    assert "perturbed" not in IpoptMultistart(starts=3).settings()
    n0 = len(first.history)
    assert [h["theta"] for h in a.history[:n0]] == [h["theta"] for h in first.history]
    assert a.objective <= first.objective
    assert n0 < len(a.history) <= n0 + 4
    # the second round's start points: the shared rule from the first round's outcomes
    U = perturbed_starts(prob, first.history, 0, k=2, radius=0.15, rounds=2, gain=0.0,
                         seed=5, coords=spread_coordinates(prob))
    for h, u in zip(a.history[n0:n0 + 2], U):
        assert np.allclose(h["theta0"], prob.from_unit(u), rtol=1e-12, atol=1e-12)
    assert [h["theta"] for h in IpoptMultistart(**kw).solve(prob).history] == \
        [h["theta"] for h in a.history]
    seen = []

    def ck(build):
        seen.append(1)
        if len(seen) == n0 + 1:
            raise KeyboardInterrupt

    part = IpoptMultistart(**kw).solve(prob, checkpoint=ck)
    assert part.status == "interrupted" and len(part.history) == n0 + 1
    full = IpoptMultistart(**kw).solve(prob, resume=part.checkpoint)
    assert [h["theta"] for h in full.history] == [h["theta"] for h in a.history]
    for bad in ({"perturbed": -1}, {"perturb_radius": 0.0}, {"perturb_rounds": 0},
                {"perturb_gain": float("nan")}):
        with pytest.raises(ho.ModelError):
            IpoptMultistart(**bad)
