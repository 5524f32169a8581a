"""The thesis problems solved end to end by the IPOPT multistart (issue: tuning core).

Reference values: CASES.md / PITFALLS.md (best known SMIB 0.8892 at min damping 0.274; the thesis'
own SMIB SQP design 3.2139 misses its floor; 3M9B constrained at 0.2494: thesis SQP 1.3895, best
known 1.3616)."""

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.solvers import IpoptMultistart
from independent import closed_loop, hinf_reference


@pytest.fixture(scope="module")
def smib_result():
    p = ho.cases.load("smib").problem("thesis")
    return p, IpoptMultistart(starts=24, seed=1).solve(p)


@pytest.mark.slow
def test_smib_multistart_beats_thesis_and_reaches_090(smib_result):
    p, r = smib_result
    assert r.feasible and r.min_damping >= 0.274 - 1e-6
    assert r.objective <= 0.90
    # the design is a real one: its peak is in band and the exact norm agrees with the grid
    assert 1.0 < r.peak_frequency < 31.6
    assert r.hinf_exact == pytest.approx(r.objective, rel=1e-3)
    # and every start's outcome is kept
    assert len(r.history) == 25
    assert all(h["status"] in ("success", "acceptable", "stalled", "iteration_limit")
               for h in r.history)
    within = sum(h["feasible"] and h["objective"] <= 0.8892 * 1.01 for h in r.history)
    assert within >= 3


@pytest.mark.slow
def test_smib_iteration_limit_and_stalls_are_reported_not_called_success(smib_result):
    _, r = smib_result
    # the start the design came from (by its parameters), and how IPOPT itself ended it
    (start,) = [h for h in r.history if np.allclose(h["theta"], r.theta, rtol=0, atol=1e-12)]
    converged = start["ipopt_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level") \
        and start["status"] in ("success", "acceptable")
    # "success"/"acceptable" only when IPOPT converged on that start; a design the verdict
    # accepts but IPOPT did not converge on is named by the start's ending, never success
    assert (r.status in ("success", "acceptable")) == converged
    assert r.feasible and (converged or r.status.endswith(start["status"]))
    assert r.success == converged
    # no feasible start had a lower objective than the design's
    assert r.objective <= min(h["objective"] for h in r.history if h["feasible"]) + 1e-12


@pytest.mark.slow
def test_wscc_constrained_at_sqp_damping_beats_thesis_sqp():
    p = ho.cases.load("wscc_3m9b").problem("constrained", min_damping=0.2494)
    r0 = IpoptMultistart(starts=24, seed=1).solve(p)
    assert r0.feasible and r0.min_damping >= 0.2494 - 1e-6
    assert r0.objective <= 1.3895  # on the thesis' own terms (its grid)
    # certified (grid refined until sampled = exact): the design's true norm beats the thesis
    # SQP design's true norm, 2.1322 at DC (CASES.md; its sampled 1.3895 games the grid)
    r = IpoptMultistart(starts=24, seed=1, refine=3).solve(p)
    assert r.feasible and r.certified
    # the exact norm independently: python-control's closed loop of the case's matrices, the
    # reference's own sweep and bisection, max over the variant's channels
    case = ho.cases.load("wscc_3m9b")
    exact = max(hinf_reference(closed_loop(case.generalized, case.loops,
                                           r.transfer_functions(), ch.inputs, ch.outputs))[0]
                for ch in case.channels("constrained"))
    assert r.hinf_exact == pytest.approx(exact, rel=1e-6)
    assert exact <= r.objective * (1 + 1e-3)  # what "certified" claims, checked
    sqp = case.analyse("sqp", "constrained")
    assert sqp["hinf_exact"] == pytest.approx(2.1322, rel=1e-3)  # CASES.md
    assert exact < sqp["hinf_exact"]


def test_wscc_thesis_sqp_design_value():
    p = ho.cases.load("wscc_3m9b").problem("constrained", min_damping=0.2494)
    # the fitted thesis SQP controller 0.7572(s^2+1.113s+1.8)/(s^2+1.988s+2.171) is not a lead-lag
    # (complex zeros): check it through the analysis path instead
    a = ho.cases.load("wscc_3m9b").analyse("sqp", "constrained")
    assert a["objective"] == pytest.approx(1.38945, rel=1e-4)
    assert p.min_damping == 0.2494
