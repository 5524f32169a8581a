"""Certified designs: exact norms beside the sampled objective, the reasons when they differ,
and grid refinement.

Independent references: python-control's `control.norm` (slycot ab13dd through python-control's
own closed-loop interconnection) and dense frequency sampling.  Tolerance: the certification
tolerance 1e-3 relative; exact norms 1e-6 relative (ab13dd's own tolerance is 1e-10; the two
closed loops are assembled differently).
"""

import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.structures import GainZerosPoles, LeadLag

# the DC-gaming basin PBIL.hybrid finds on the thesis SMIB setting: a controller pole at
# -0.001 rad/s, far below the grid's 1.023 rad/s (sampled 1.1225, exact 772.5 at DC)
SMIB_DC = [1.1928074336655916, 0.9491138284087, 2.066901436619084, 3.4982340502533753,
           0.0010000195682911843]


def smib_closed_loop_norm(theta):
    case = ho.cases.load("smib")
    k, a1, a2, b1, b2 = theta
    K = control.tf([k, k * a1, k * a2], [1, b1, b2])
    cl = case.closed_loop([K])
    ch = cl.channel(case.channels("thesis")[0])
    return control.norm(control.ss(ch.A, ch.B, ch.C, ch.D), p="inf", tol=1e-10)


def test_smib_dc_gaming_design_is_not_certified():
    p = ho.cases.load("smib").problem("thesis")
    r = p.make_result(SMIB_DC, solver="given", status="given", message="", evaluations=0,
                      wall_time_s=0.0)
    assert r.feasible  # every constraint holds and the loop is stable ...
    assert not r.certified and not r.success  # ... but the number is not what it says
    assert r.objective == pytest.approx(1.1225, abs=2e-3)
    assert r.hinf_exact == pytest.approx(smib_closed_loop_norm(SMIB_DC), rel=1e-6)
    assert r.hinf_exact > 700
    row = r.certification["terms"][0]
    assert row["status"] == "peak_at_dc" and "DC" in row["reason"]
    assert "NOT CERTIFIED" in r.summary()


def test_refinement_leaves_the_dc_gaming_basin():
    p = ho.cases.load("smib").problem("thesis")
    r = ho.PBIL.hybrid(seed=0, progress=False, refine=3).solve(p)
    log = r.extra["refinement"]
    assert log[0]["objective"] == pytest.approx(1.1225, abs=2e-3) and not log[0]["certified"]
    assert r.certified and r.objective < 1.0
    assert r.hinf_exact == pytest.approx(smib_closed_loop_norm(r.theta), rel=1e-6)
    assert r.hinf_exact <= r.objective * (1 + 1e-3)


def resonant_problem(grid):
    """A lightly damped resonance (zeta 0.02 at 3.3 rad/s) that a 12-point grid misses."""
    G = control.tf([3.3 ** 2], [1, 2 * 0.02 * 3.3, 3.3 ** 2])
    gp = ho.augment(G, W1=control.tf([0.5, 1.0], [1.0, 0.05]), W3=0.5)
    loop = ho.Loop("e1", gp.controls[0], "K",
                   GainZerosPoles(real_zeros=1, real_poles=1, k=(0.01, 2), z=(0.1, 10),
                                  p=(1, 50)))
    return ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1", "z2"], grid=grid))


def test_refinement_on_a_grid_that_misses_the_peak():
    coarse = np.logspace(-1, 1, 12)
    p = resonant_problem(coarse)
    r0 = ho.IpoptMultistart(starts=3, seed=0).solve(p)
    assert not r0.certified
    assert r0.certification["terms"][0]["status"] == "between_grid_points"
    r = ho.IpoptMultistart(starts=3, seed=0, refine=4).solve(p)
    assert r.certified
    # independently: python-control's closed-loop norm of the design
    K = control.tf(r.controllers[0]["num"], r.controllers[0]["den"])
    cl = ho.ClosedLoop(p.plants["nominal"], p.loops, [K])
    ch = cl.channel((["w1"], ["z1", "z2"]))
    exact = control.norm(control.ss(ch.A, ch.B, ch.C, ch.D), p="inf", tol=1e-10)
    assert r.objective == pytest.approx(exact, rel=1e-3)
    assert len(r.extra["refinement"]) >= 2
    assert r.extra["refinement"][-1]["grid_sizes"][0] > 12


def test_no_authority_at_dc_is_diagnosed():
    """With a washout the controller has no DC gain, so W1 S at DC is the open loop's: the
    report says the peak sits where no controller of this structure has authority."""
    G = control.tf([1.0], [1.0, 1.0])
    gp = ho.augment(G, W1=control.tf([10.0], [1.0, 0.1]), W3=0.1)
    loop = ho.Loop("e1", gp.controls[0], "K", LeadLag(stages=1, washout=5.0))
    p = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1", "z2"],
                                                 grid=np.logspace(0, 2, 50)))
    rep = p.report(p.x0)
    row = rep["certification"]["terms"][0]
    assert row["status"] == "dc_no_authority", row
    assert rep["hinf_exact"] == pytest.approx(100.0, rel=1e-6)  # |W1(0)| |S(0)| = 100 x 1
    assert not rep["certified"]
