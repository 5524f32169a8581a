"""Reference designs: the thesis' classical lead-lag PSS (App. A) and the verified full-order
H-infinity bound, checked against python-control / slycot computations built independently."""

import math

import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.verify.analysis import damping
from hinf_opt.errors import ModelError
from hinf_opt.cases.reference import lead_lag_pss, loop_plant, mode_residues
from hinf_opt.cases.bounds import full_order_bound


@pytest.fixture(scope="module")
def smib():
    return ho.cases.load("smib")


def _siso_loop_ss(gp, meas, ctrl):
    """The loop's plant straight from the generalised plant's matrices, as python-control."""
    im, ic = gp.measurement_index(meas), gp.control_index(ctrl)
    return control.ss(gp.A, gp.B2[:, ic], gp.C2[im], gp.D22[np.ix_(im, ic)])


def _electromechanical(ev, band=(0.6, 20.0)):
    ev = ev[ev.imag > 1e-9]
    return ev[(np.abs(ev) >= band[0]) & (np.abs(ev) <= band[1])]


def test_lead_lag_pss_damps_the_smib_mode(smib):
    K, info = lead_lag_pss(smib, "pss")
    G = _siso_loop_ss(smib.generalized, "pss_in", "dVref")
    # independent closed loop: python-control feedback, u = +K y (sign=+1), numpy eigenvalues
    ev_open = np.linalg.eigvals(G.A)
    ev_cl = np.linalg.eigvals(control.feedback(G, control.tf(*K), sign=1).A)
    z_open = damping(_electromechanical(ev_open)).min()
    z_cl = damping(_electromechanical(ev_cl)).min()
    np.testing.assert_allclose(z_open, 0.0585, atol=5e-5)  # CASES.md: 0.0585 without PSS
    assert z_cl >= 0.25
    assert damping(ev_cl).min() >= 0.25  # and no other mode is left worse
    assert np.all(ev_cl.real < 0)
    # the report agrees with that closed loop
    np.testing.assert_allclose(info["min_damping"], damping(ev_cl).min(), rtol=1e-9)
    assert info["target_reached"] and info["stable"]
    np.testing.assert_allclose(info["achieved_damping"], info["target_damping"], atol=1e-6)
    np.testing.assert_allclose(info["mode"], -0.33966 + 5.79444j, atol=1e-4)
    assert info["open_loop_damping"] == pytest.approx(0.05852, abs=1e-5)


def test_lead_lag_pss_on_a_generalised_plant_and_loop(smib):
    K, info = lead_lag_pss(smib, "pss")
    K2, info2 = lead_lag_pss(smib.generalized, ho.Loop("pss_in", "dVref", "pss"))
    np.testing.assert_allclose(K2[0], K[0], rtol=1e-12)
    np.testing.assert_allclose(K2[1], K[1], rtol=1e-12)
    assert info2["min_damping"] == pytest.approx(info["min_damping"], rel=1e-12)


def test_lead_lag_stages_follow_the_thesis_formulas(smib):
    """App. A: phi_max = asin((a-1)/(a+1)) at w_max = 1/(T sqrt a) = the mode frequency; the
    compensator's phase there (python-control) is the phase to compensate, and is a maximum."""
    for stages in (1, 2, 3):
        K, info = lead_lag_pss(smib, "pss", stages=stages)
        a, T, wd = info["a"], info["T"], info["frequency"]
        assert info["stages"] == stages
        np.testing.assert_allclose(math.degrees(math.asin((a - 1) / (a + 1))),
                                   info["phase_per_stage_deg"], rtol=1e-12)
        np.testing.assert_allclose(1 / (T * math.sqrt(a)), wd, rtol=1e-12)
        Ktf = control.tf(*K)
        ph = [math.degrees(np.angle(Ktf(1j * w))) for w in (wd * 0.99, wd, wd * 1.01)]
        np.testing.assert_allclose(ph[1], info["phase_to_compensate_deg"], atol=1e-9)
        assert ph[1] > ph[0] and ph[1] > ph[2]
        assert control.tf(*K)(0).real == pytest.approx(info["gain"], rel=1e-12)


def test_phase_requirement_matches_residue_and_thesis_design(smib):
    """The residue (finite-difference limit (s - lambda) G(s)) sets the phase; the thesis'
    conventional PSS, designed by App. A, compensates the same requirement within 3 deg."""
    _, info = lead_lag_pss(smib, "pss")
    G = _siso_loop_ss(smib.generalized, "pss_in", "dVref")
    lam = info["mode"]
    d = 1e-6 * abs(lam)
    R_fd = d * complex(np.squeeze(G(lam + d)))
    np.testing.assert_allclose(R_fd, info["residue"], rtol=1e-4)
    np.testing.assert_allclose(info["phase_to_compensate_deg"],
                               180 - math.degrees(np.angle(R_fd)), atol=0.01)
    conv = smib.reference("conventional")[0]
    phase_conv = math.degrees(np.angle(complex(np.squeeze(conv(1j * info["frequency"])))))
    assert abs(phase_conv - info["phase_to_compensate_deg"]) < 3.0
    # Bode reading (the thesis' plot) and residue differ little for this light mode
    _, info_b = lead_lag_pss(smib, "pss", phase_from="bode")
    assert abs(info_b["phase_to_compensate_deg"] - info["phase_to_compensate_deg"]) < 2.0


def test_washout_is_included_and_compensated(smib):
    K, info = lead_lag_pss(smib, "pss", washout=10.0)
    Ktf = control.tf(*K)
    assert abs(complex(np.squeeze(Ktf(0)))) < 1e-12  # washout: no DC gain
    total = math.degrees(np.angle(complex(np.squeeze(Ktf(1j * info["frequency"])))))
    np.testing.assert_allclose(total, info["phase_to_compensate_deg"]
                               + info["washout_phase_deg"], atol=1e-9)
    assert info["target_reached"]


def test_loop_plant_with_other_loops_closed_matches_closed_loop():
    case = ho.cases.load("eskom_2pss")
    K1, K2 = case.reference("thesis")
    G1 = loop_plant(case, loop="pss1", controllers={"pss2": K2}).to_control()
    ev = np.linalg.eigvals(control.feedback(G1, K1, sign=1).A)
    ev_ref = case.closed_loop([K1, K2]).eigenvalues()
    assert ev.size == ev_ref.size
    for e in ev_ref:
        assert np.min(np.abs(ev - e)) <= 1e-7 * max(1.0, abs(e))


def test_mode_residues_sum_to_the_transfer_function(smib):
    G = loop_plant(smib, loop="pss")
    ev, R = mode_residues(G)
    s = 0.3 + 2.0j
    np.testing.assert_allclose(np.sum(R / (s - ev)) + G.D[0, 0],
                               complex(np.squeeze(G.to_control()(s))), rtol=1e-9)


def test_lead_lag_errors_name_the_argument(smib):
    with pytest.raises(ModelError, match="no loop named 'nope'"):
        lead_lag_pss(smib, "nope")
    with pytest.raises(ModelError, match="phase_from"):
        lead_lag_pss(smib, "pss", phase_from="nyquist")
    with pytest.raises(ModelError, match="band"):
        lead_lag_pss(smib, "pss", band=(100.0, 200.0))
    with pytest.raises(ModelError, match="loops"):
        lead_lag_pss(smib.generalized, "pss")


@pytest.fixture(scope="module")
def ch3_bound():
    case = ho.cases.load("ch3_siso")
    return case, full_order_bound(case)


def test_full_order_bound_ch3_is_verified_by_python_control(ch3_bound):
    case, r = ch3_bound
    gp, ch, lp = case.generalized, case.channels()[0], case.loops[0]
    iw, iz = gp.exogenous_index(ch.inputs), gp.performance_index(ch.outputs)
    im, ic = gp.measurement_index(lp.measurements), gp.control_index(lp.controls)
    P = control.ss(gp.A, np.hstack([gp.B1[:, iw], gp.B2[:, ic]]),
                   np.vstack([gp.C1[iz], gp.C2[im]]),
                   np.block([[gp.D11[np.ix_(iz, iw)], gp.D12[np.ix_(iz, ic)]],
                             [gp.D21[np.ix_(im, iw)], gp.D22[np.ix_(im, ic)]]]))
    cl = P.lft(r["controller"], 1, 1)
    assert np.all(np.linalg.eigvals(cl.A).real < 0)
    np.testing.assert_allclose(r["verified"], control.norm(cl, p="inf", tol=1e-10), rtol=1e-6)
    # CASES.md: 0.7466 on [z1; z3] (the regularised problems in thesis_targets: 0.74660-0.74673)
    np.testing.assert_allclose(r["verified"], 0.7466, rtol=1.5e-3)
    assert r["regularization"] and "D12" in r["regularization"]
    # our ClosedLoop with the same controller gives the same norm
    np.testing.assert_allclose(case.closed_loop([r["controller"]]).hinf_norm(ch).value,
                               r["verified"], rtol=1e-6)


def test_full_order_bound_refuses_without_regularisation(smib):
    with pytest.raises(ModelError, match="D12"):
        full_order_bound(smib, regularize=False)


def test_full_order_bound_reports_imaginary_axis_zeros():
    # P12 = (s^2 + 1)/(s + 1)^2: zeros at +-j, which no regularisation of D12 removes
    gp = ho.GeneralizedPlant.from_blocks(
        A=[[-2.0, -1.0], [1.0, 0.0]], B1=[[1.0], [0.0]], B2=[[1.0], [0.0]],
        C1=[[-2.0, 0.0]], C2=[[1.0, 1.0]], D11=[[0.0]], D12=[[1.0]], D21=[[1.0]], D22=[[0.0]],
        exogenous=["w"], controls=["u"], performance=["z"], measurements=["y"])
    with pytest.raises(ModelError, match="imaginary axis"):
        full_order_bound(gp, (["w"], ["z"]), ho.Loop("y", "u"))
