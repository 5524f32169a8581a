"""The modelling layer: terms, any channel shape, many loops, fixed modes, bands, operating
points, norm constraints, structures (ties, custom, fixed), controller pole conditions.

Independent references: python-control (LFT interconnection, frequency responses, closed-loop
poles), numpy roots/eigenvalues, central finite differences.  Tolerances: sampled sigma-max vs
python-control 1e-9 relative (both exact formulas in double precision on well-conditioned random
systems); eigenvalues 1e-8 relative (matched by assignment; LAPACK on differently ordered but
similar matrices); derivatives vs central differences (h = 1e-6) 1e-5 relative to the row scale.
"""

import control
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

import hinf_opt as ho
from hinf_opt.compile.fixed_modes import loop_plant
from hinf_opt.model.structures import (Custom, Fixed, GainZerosPoles, LeadLag, Param, Polynomial,
                                       StateSpaceFixedOrder, StaticGain, from_dict,
                                       hurwitz_conditions)

W = np.logspace(-1.5, 2, 80)


def random_gp(seed, n=6, nw=4, nz=5, nu=4, ny=4, d22=False, dscale=0.3):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.3, 1.5)) * np.eye(n)
    B = rng.standard_normal((n, nw + nu))
    C = rng.standard_normal((nz + ny, n))
    D = dscale * rng.standard_normal((nz + ny, nw + nu))
    if not d22:
        D[nz:, nw:] = 0.0
    else:
        D[nz:, nw:] *= 0.3
    return ho.GeneralizedPlant(A, B, C, D, nw, nz)


def reference_sigma(gp, loops, controllers, inputs, outputs, w=W):
    """python-control: LFT of the generalised plant (reduced to the loops' signals) with the
    block-diagonal controller; largest singular value of the channel per frequency."""
    S_y = np.zeros((sum(len(lp.measurements) for lp in loops), gp.n_y))
    S_u = np.zeros((gp.n_u, sum(len(lp.controls) for lp in loops)))
    r = c = 0
    for lp in loops:
        for m in lp.measurements:
            S_y[r, gp.measurements.index(m)] = 1
            r += 1
        for u in lp.controls:
            S_u[gp.controls.index(u), c] = 1
            c += 1
    B = np.hstack([gp.B1, gp.B2 @ S_u])
    C = np.vstack([gp.C1, S_y @ gp.C2])
    D = np.block([[gp.D11, gp.D12 @ S_u], [S_y @ gp.D21, S_y @ gp.D22 @ S_u]])
    P = control.ss(gp.A, B, C, D)
    K = controllers[0] if len(controllers) == 1 else control.append(
        *[control.ss(k) for k in controllers])
    T = P.lft(control.ss(K), S_u.shape[1], S_y.shape[0])
    H = np.moveaxis(T.frequency_response(w).frdata, -1, 0)
    iz = [gp.performance.index(z) for z in outputs]
    iw = [gp.exogenous.index(x) for x in inputs]
    return np.linalg.svd(H[:, iz][:, :, iw], compute_uv=False)[:, 0], T


def rel(a, b):
    return np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12 * np.max(np.abs(b))))


def siso_loops(gp, structure_factory):
    return [ho.Loop(y, u, f"K{i + 1}", structure_factory(i))
            for i, (y, u) in enumerate(zip(gp.measurements, gp.controls))]


# ----- channels and loops ------------------------------------------------------------------------

@pytest.mark.parametrize("shape", [(4, 4), (5, 3), (3, 5), (8, 8)])
def test_wide_channels_against_python_control(shape):
    """4x4, 5x3, 3x5 and 8x8 channels (the compiled SVD path) with four SISO loops."""
    nz, nw = shape
    gp = random_gp(11, n=7, nw=max(nw, 4), nz=max(nz, 5), nu=4, ny=4)
    if shape == (8, 8):
        gp = random_gp(12, n=9, nw=8, nz=8, nu=4, ny=4)
    loops = siso_loops(gp, lambda i: GainZerosPoles(real_zeros=1, real_poles=1, k=(-2, 2)))
    ins, outs = list(gp.exogenous[:nw]), list(gp.performance[:nz])
    prob = ho.Problem(gp, loops, objective=ho.Hinf(ins, outs, grid=W))
    rng = np.random.default_rng(3)
    for _ in range(3):
        theta = prob.from_unit(rng.uniform(0.1, 0.9, prob.n_params))
        ref, _ = reference_sigma(gp, loops, prob.controllers(theta), ins, outs)
        assert rel(prob.sigma_rows(theta)[0], ref) < 1e-9
        assert prob.objective(theta) == pytest.approx(ref.max(), rel=1e-9)


def test_wide_channel_gradient_matches_finite_differences():
    gp = random_gp(5, n=6, nw=4, nz=5)
    loops = siso_loops(gp, lambda i: GainZerosPoles(real_zeros=1, real_poles=1, k=(-2, 2)))
    prob = ho.Problem(gp, loops, objective=ho.Hinf(gp.exogenous, gp.performance[:4], grid=W))
    u0 = np.random.default_rng(8).uniform(0.2, 0.8, prob.n_params)
    f, g = (np.asarray(x).ravel() for x in prob.value_and_grad(u0))
    h = 1e-6
    fd = np.array([(float(prob.objective_fn(u0 + h * e)) - float(prob.objective_fn(u0 - h * e)))
                   / (2 * h) for e in np.eye(prob.n_params)])
    assert np.allclose(g, fd, rtol=1e-5, atol=1e-7 * abs(f[0]))
    # and the epigraph rows' Jacobian through the callback (what IPOPT uses)
    import casadi as ca

    u = ca.MX.sym("u", prob.n_params)
    rows = prob.nlp(u).rows
    J = np.asarray(ca.Function("J", [u], [ca.jacobian(rows, u)])(u0))
    R = ca.Function("R", [u], [rows])
    Jfd = np.column_stack([(np.asarray(R(u0 + h * e)) - np.asarray(R(u0 - h * e))).ravel()
                           / (2 * h) for e in np.eye(prob.n_params)])
    assert np.max(np.abs(J - Jfd)) <= 1e-5 * np.max(np.abs(J))


@pytest.mark.parametrize("d22", [False, True])
def test_four_loops_householder_lft_against_python_control(d22):
    """Four loops close through the complex Householder solve of (I - P22 K) per frequency."""
    gp = random_gp(21, n=8, nw=2, nz=3, nu=4, ny=4, d22=d22)
    loops = siso_loops(gp, lambda i: GainZerosPoles(real_zeros=1, real_poles=2, k=(-1, 1)))
    prob = ho.Problem(gp, loops, objective=[ho.Hinf(["w1"], ["z1", "z2"], grid=W),
                                            ho.Hinf(["w1", "w2"], ["z3"], grid=W)])
    rng = np.random.default_rng(4)
    for _ in range(3):
        theta = prob.from_unit(rng.uniform(0.1, 0.9, prob.n_params))
        Ks = prob.controllers(theta)
        rows = prob.sigma_rows(theta)
        for k, (ins, outs) in enumerate([(["w1"], ["z1", "z2"]), (["w1", "w2"], ["z3"])]):
            ref, _ = reference_sigma(gp, loops, Ks, ins, outs)
            assert rel(rows[k], ref) < 1e-9


def test_state_space_controller_of_order_ten():
    """K(jw) of a 10th-order state-space controller by a per-frequency solve (the old
    Faddeev-LeVerrier polynomials lost ~1e-9 here): objective vs python-control to 1e-9."""
    gp = random_gp(2, n=5, nw=1, nz=2, nu=1, ny=1)
    s = StateSpaceFixedOrder(10, 1, 1, A=(-3, 3), B=(-1, 1), C=(-1, 1), D=(-0.2, 0.2))
    loops = [ho.Loop("y1", "u1", "K", s)]
    prob = ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1", "z2"], grid=W),
                      constraints=[ho.ControllerStable(None)])
    rng = np.random.default_rng(0)
    theta = prob.from_unit(rng.uniform(size=prob.n_params))
    A, B, C, D = s.ss(theta)
    A = A - (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(10)  # a stable controller
    theta = np.concatenate([A.ravel(), B.ravel(), C.ravel(), D.ravel()])
    prob2 = ho.Problem(gp, [ho.Loop("y1", "u1", "K", s.bounds(A=(-50, 50)))],
                       objective=ho.Hinf(["w1"], ["z1", "z2"], grid=W))
    ref, _ = reference_sigma(gp, loops, [control.ss(A, B, C, D)], ["w1"], ["z1", "z2"])
    assert rel(prob2.sigma_rows(theta)[0], ref) < 1e-9


# ----- fixed modes -------------------------------------------------------------------------------

def two_machines(k12=1.2, damping=(0.05, 0.08), m=(1.0, 1.3)):
    """delta' = omega, M omega' = -K (delta1 - delta2) - D omega + u + w: absolute angles give
    the reference mode at 0 (delta1 = delta2, omega = 0), unobservable from the speeds."""
    K = np.array([[k12, -k12], [-k12, k12]])
    Mi = np.diag(1 / np.array(m))
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ K, -Mi @ np.diag(damping)]])
    B2 = np.vstack([np.zeros((2, 2)), Mi])
    B1 = B2.copy()
    C2 = np.hstack([np.zeros((2, 2)), np.eye(2)])  # speeds
    C1 = np.vstack([C2, np.zeros((2, 4))])
    D12 = np.vstack([np.zeros((2, 2)), 0.1 * np.eye(2)])
    return ho.GeneralizedPlant.from_blocks(A, B1, B2, C1, C2, D12=D12, exogenous=["w1", "w2"],
                                           controls=["u1", "u2"], performance=["z1", "z2", "z3",
                                                                               "z4"],
                                           measurements=["spd1", "spd2"],
                                           state_names=["d1", "d2", "w1s", "w2s"])


def speed_loops(gp, ctrl=None):
    return [ho.Loop(f"spd{i}", f"u{i}", f"pss{i}", ctrl or GainZerosPoles(
        real_zeros=1, real_poles=1, k=(-5, 0), z=(0.1, 5), p=(5, 20))) for i in (1, 2)]


def test_reference_mode_is_found_fixed_and_excluded_only_on_request():
    gp = two_machines()
    loops = speed_loops(gp)
    from hinf_opt.model.closed_loop import reduced_blocks

    lp = loop_plant(reduced_blocks(gp, loops), gp.state_names)
    fixed = [f for f in lp.fixed if f.kind != "structural"]
    assert len(fixed) == 1 and abs(fixed[0].eigenvalue) < 1e-12
    assert fixed[0].kind == "unobservable" and fixed[0].measure < 1e-12
    obj = ho.Hinf(["w1", "w2"], ["z1", "z2"], grid=W)
    with pytest.raises(ho.ModelError, match="fixed mode.*exclude_fixed=True"):
        ho.Problem(gp, loops, objective=obj, constraints=[ho.Stable(1e-4)])
    prob = ho.Problem(gp, loops, objective=obj,
                      constraints=[ho.Stable(1e-4, exclude_fixed=True),
                                   ho.Damping(0.1, exclude_fixed=True)])
    assert len(prob.excluded_fixed) == 1
    # the mode really is fixed: python-control's closed loop has it for any controller
    rng = np.random.default_rng(1)
    for _ in range(4):
        theta = prob.from_unit(rng.uniform(size=prob.n_params))
        _, T = reference_sigma(gp, loops, prob.controllers(theta), ["w1"], ["z1"])
        lam_full = np.linalg.eigvals(T.A)
        assert np.min(np.abs(lam_full)) < 1e-9
        # and the problem's (deflated) loop modes are exactly the others
        ours = prob.loop_eigenvalues(theta)
        rest = np.delete(lam_full, np.argmin(np.abs(lam_full)))
        i, j = linear_sum_assignment(np.abs(ours[:, None] - rest[None, :]))
        assert np.max(np.abs(ours[i] - rest[j]) / np.maximum(1, np.abs(rest[j]))) < 1e-8


def test_excluded_reference_mode_design_is_feasible_and_listed():
    gp = two_machines()
    loops = speed_loops(gp)
    prob = ho.Problem(gp, loops, objective=ho.Hinf(["w1", "w2"], ["z1", "z2"], grid=W),
                      constraints=[ho.Stable(1e-4, exclude_fixed=True),
                                   ho.Damping(0.05, exclude_fixed=True)])
    theta = prob.check_theta([-2.0, 1.0, 10.0, -2.0, 1.0, 10.0])
    r = prob.make_result(theta, solver="given", status="given", message="", evaluations=0,
                         wall_time_s=0.0)
    assert r.feasible and np.isfinite(r.hinf_exact)
    assert len(r.fixed_modes) == 1 and r.fixed_modes[0]["kind"] == "unobservable"
    # the exact norm (reference mode split off the channel) vs python-control's dense sampling
    ref, _ = reference_sigma(gp, loops, prob.controllers(theta), ["w1", "w2"], ["z1", "z2"],
                             w=np.logspace(-3, 3, 4000))
    assert r.hinf_exact >= ref.max() * (1 - 1e-9)
    assert r.hinf_exact <= ref.max() * 1.01


def test_unstable_weight_is_a_model_error():
    G = control.tf([1.0], [1.0, 1.0, 4.0])
    with pytest.raises(ho.ModelError, match="W1.*pole at 1.*stable weight"):
        ho.augment(ho.Plant.from_control(G), W1=control.tf([1.0], [1.0, -1.0]), W3=1.0)
    # an unstable state that never enters the loop (as a weight's would), in a plant built by
    # hand: caught when the problem is built, not as a run whose every candidate fails
    A = np.diag([-1.0, 1.0])
    gp = ho.GeneralizedPlant.from_blocks(A, [[1.0], [1.0]], [[1.0], [0.0]], [[1.0, 1.0]],
                                         [[1.0, 0.0]])
    with pytest.raises(ho.ModelError, match="fixed mode 1.*cannot be strictly stable"):
        ho.Problem(gp, [ho.Loop("y1", "u1", "K", StaticGain(1, 1))],
                   objective=ho.Hinf(["w1"], ["z1"], grid=W))


def test_pole_on_the_imaginary_axis_is_not_feasible_with_zero_damping_floor():
    """G = 1/(s^2 + 1) with u = K e (e = w - y): the closed-loop poles solve s^2 + 1 + K = 0, on
    the imaginary axis for K > -1 and real, one unstable, for K < -1.  Damping(0) alone would
    pass the poles on the axis; strict stability (always required) fails every K."""
    G = control.ss(control.tf([1.0], [1.0, 0.0, 1.0]))
    gp = ho.augment(ho.Plant.from_control(G), W1=0.5, W3=1.0)
    loops = [ho.Loop("e1", gp.controls[0], "K", StaticGain(1, 1, D=(-3, 3)))]
    grid = np.logspace(-1, 1, 50) * 1.01  # 1 rad/s (the open-loop pole) is not on the grid
    prob = ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1", "z2"], grid=grid),
                      constraints=[ho.Damping(0.0)])
    for k in (-2.0, 0.0, 0.5, 2.0):
        ev = prob.evaluate([k])
        lam = np.linalg.eigvals(control.feedback(G, k).A)  # independent: python-control
        assert np.max(lam.real) >= -1e-12
        assert not ev.feasible and ev.violation > 0
    with pytest.raises(ho.ModelError, match="pole on the imaginary axis at a grid frequency"):
        ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1"], grid=[0.5, 1.0, 2.0]))


def test_negative_damping_floor_is_rejected():
    with pytest.raises(ho.ModelError, match=r"Damping zeta must be >= 0"):
        ho.Damping(-0.5)
    with pytest.raises(ho.ModelError, match="min_damping"):
        ho.cases.load("smib").problem("thesis", min_damping=-0.5)
    with pytest.raises(ho.ModelError, match="margin must be > 0"):
        ho.Stable(0.0)


def test_damping_band_only_counts_modes_in_the_band():
    gp = two_machines()
    loops = speed_loops(gp)
    theta = np.array([0.0, 1.0, 10.0, 0.0, 1.0, 10.0])  # no PSS action: the swing mode as is
    base = dict(objective=ho.Hinf(["w1"], ["z1"], grid=W))
    stab = ho.Stable(1e-6, exclude_fixed=True)
    lam = ho.Problem(gp, loops, constraints=[stab], **base).loop_eigenvalues(theta)
    swing = lam[np.argmax(np.abs(lam.imag))]
    z = -swing.real / abs(swing)
    wide = ho.Problem(gp, loops, constraints=[stab, ho.Damping(0.2, exclude_fixed=True)], **base)
    inband = ho.Problem(gp, loops, constraints=[stab, ho.Damping(
        0.2, band=(0.5 * abs(swing.imag), 2 * abs(swing.imag)), exclude_fixed=True)], **base)
    outband = ho.Problem(gp, loops, constraints=[stab, ho.Damping(
        0.2, band=(3 * abs(swing.imag), 10 * abs(swing.imag)), exclude_fixed=True)], **base)
    assert wide.evaluate(theta).violation == pytest.approx(0.2 - z, rel=1e-9)
    assert inband.evaluate(theta).violation == pytest.approx(0.2 - z, rel=1e-9)
    assert outband.evaluate(theta).violation == 0.0


# ----- operating points and norm constraints -----------------------------------------------------

def test_two_operating_points_objective_is_the_max_over_models():
    plants = {"light": two_machines(k12=0.8), "heavy": two_machines(k12=2.0,
                                                                    damping=(0.02, 0.03))}
    loops = speed_loops(plants["light"])
    obj = ho.Hinf(["w1", "w2"], ["z1", "z2"], grid=W)
    cons = [ho.Stable(1e-4, exclude_fixed=True), ho.Damping(0.1, exclude_fixed=True)]
    prob = ho.Problem(plants, loops, objective=obj, constraints=cons)
    rng = np.random.default_rng(2)
    U = rng.uniform(size=(6, prob.n_params))
    r = prob.evaluate_unit_batch(U)
    for i in range(6):
        theta = prob.from_unit(U[i])
        refs = [reference_sigma(gp, loops, prob.controllers(theta), ["w1", "w2"],
                                ["z1", "z2"])[0].max() for gp in plants.values()]
        assert r["objective"][i] == pytest.approx(max(refs), rel=1e-9)
        singles = [ho.Problem(gp, loops, objective=obj, constraints=cons).evaluate(theta)
                   for gp in plants.values()]
        assert r["violation"][i] == pytest.approx(sum(e.violation for e in singles), rel=1e-9,
                                                  abs=1e-14)
        assert r["min_damping"][i] == pytest.approx(min(e.min_damping for e in singles),
                                                    rel=1e-12)
    # a term restricted to one model sees only that model
    only = ho.Problem(plants, loops, objective=ho.Hinf(["w1"], ["z1"], grid=W, models="heavy"),
                      constraints=cons)
    theta = prob.from_unit(U[0])
    ref = reference_sigma(plants["heavy"], loops, prob.controllers(theta), ["w1"], ["z1"])[0]
    assert only.objective(theta) == pytest.approx(ref.max(), rel=1e-9)
    with pytest.raises(ho.ModelError, match="unknown model 'medium'"):
        ho.Problem(plants, loops, objective=ho.Hinf(["w1"], ["z1"], grid=W, models="medium"))


def test_norm_constraint_violation():
    gp = two_machines()
    loops = speed_loops(gp)
    cons = [ho.Stable(1e-4, exclude_fixed=True), ho.Hinf(["w2"], ["z2"], grid=W) <= 0.5]
    prob = ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1"], grid=W), constraints=cons)
    theta = np.array([-2.0, 1.0, 10.0, -2.0, 1.0, 10.0])
    ref = reference_sigma(gp, loops, prob.controllers(theta), ["w2"], ["z2"])[0].max()
    ev = prob.evaluate(theta)
    assert ev.violation == pytest.approx(max(0.0, ref - 0.5), rel=1e-9)
    assert ev.feasible == (ref <= 0.5)


# ----- structures --------------------------------------------------------------------------------

def test_tied_lead_lag_stages():
    s = LeadLag(stages=2, washout=10.0, tie_stages=True)
    assert s.names == ["T1", "T3", "kG"]
    num, den = s.num_den([0.5, 0.05, 3.0])
    ref = control.tf([3.0 * 10.0, 0], [10.0, 1]) * control.tf([0.5, 1], [0.05, 1]) ** 2
    assert np.allclose(np.polyval(num, 2j) / np.polyval(den, 2j),
                       ref(2j), rtol=1e-12)
    back = from_dict(s.to_dict())
    assert back.names == s.names and np.allclose(back.num_den([0.5, 0.05, 3.0])[0], num)
    t = LeadLag(stages=2).tie(T4="0.5*T3")
    assert t.names == ["T1", "T2", "T3", "kG"]
    assert from_dict(t.to_dict()).tied == {"T4": "0.5*T3"}
    with pytest.raises(ValueError, match="names.*not other parameters"):
        LeadLag(stages=2).tie(T4="2*Tq")
    with pytest.raises(ValueError, match="cannot set bounds on.*tied"):
        s.bounds(T2=(0, 1))


def test_custom_structures_tf_and_ss():
    tf = Custom([Param("k", 0, 5, 1), Param("T", 1e-3, 10, 0.1)],
                tf=lambda p: ([p["k"] * p["T"], p["k"]], [0.2 * p["T"], 1.0]), name="PSS1")
    assert tf.n_states == 1 and tf.names == ["k", "T"]
    A, B, C, D = tf.ss([2.0, 0.5])
    K = control.ss(A, B, C, D)
    assert K(3j) == pytest.approx(2.0 * (0.5 * 3j + 1) / (0.1 * 3j + 1), rel=1e-12)
    ss = Custom([Param("a", 0.1, 5, 1), Param("g", -1, 1, 0.5)],
                ss=lambda p: ([[-p["a"]]], [[1.0]], [[p["g"]]], [[0.0]]))
    assert ss.n_states == 1
    assert control.ss(*ss.ss([2.0, 0.5]))(1j) == pytest.approx(0.5 / (1j + 2.0), rel=1e-12)
    with pytest.raises(ValueError, match="cannot be saved"):
        tf.to_dict()


def test_fixed_loop_with_a_python_control_controller():
    gp = random_gp(3, n=5, nw=1, nz=2, nu=2, ny=2)
    avr = control.tf([2.0], [0.1, 1.0])
    loops = [ho.Loop("y1", "u1", "avr", avr),
             ho.Loop("y2", "u2", "pss", GainZerosPoles(real_zeros=1, real_poles=1, k=(-1, 1)))]
    assert isinstance(loops[0].structure, Fixed)
    prob = ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1", "z2"], grid=W))
    assert prob.param_names == ["pss.k", "pss.z1", "pss.p1"]
    theta = prob.from_unit(np.array([0.7, 0.3, 0.6]))
    ref, _ = reference_sigma(gp, loops, prob.controllers(theta), ["w1"], ["z1", "z2"])
    assert rel(prob.sigma_rows(theta)[0], ref) < 1e-9


def test_hurwitz_conditions_agree_with_roots():
    """g <= 0 for every condition iff every root has real part <= -margin (500 random
    polynomials of degree 1..6, margins 0..0.5; points within 1e-6 of the boundary skipped)."""
    import casadi as ca

    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(500):
        deg = int(rng.integers(1, 7))
        roots = rng.uniform(-3, 0.5, deg) + 0j
        k = int(rng.integers(0, deg // 2 + 1))
        for j in range(k):
            roots[2 * j] = complex(roots[2 * j].real, rng.uniform(0.1, 4))
            roots[2 * j + 1] = np.conj(roots[2 * j])
        den = np.real(np.poly(roots)) * rng.uniform(0.5, 2)
        m = float(rng.choice([0.0, 0.1, 0.5]))
        if abs(np.max(roots.real) + m) < 1e-6:
            continue
        g = np.array([float(ca.DM(x)) if not isinstance(x, float) else x
                      for x in hurwitz_conditions(list(den), m)])
        assert (np.all(g <= 1e-12 * np.max(np.abs(den)) ** 2)) == (np.max(roots.real) <= -m)
        checked += 1
    assert checked > 400


def test_pole_conditions_are_finite_at_repeated_poles():
    """At a double controller pole the eigenvalue derivative is infinite; the pole conditions
    (polynomial in the parameters) have a finite Jacobian there."""
    import casadi as ca

    s = Polynomial(0, 2, b1=(-10, 10), b2=(-10, 10))
    f, _ = s.stability_function(1e-6)
    th = ca.MX.sym("t", 3)
    J = ca.Function("J", [th], [ca.jacobian(f(th), th)])
    Jv = np.asarray(J([1.0, 2.0, 1.0]))  # den s^2 + 2 s + 1 = (s + 1)^2
    assert np.all(np.isfinite(Jv)) and np.max(np.abs(Jv)) < 10
    # guaranteed structures add no condition at all
    assert LeadLag(stages=2).stability_function(1e-6)[0] is None
    assert GainZerosPoles(real_zeros=1, real_poles=1, p=(1e-3, 10)).stability_function(
        1e-6)[0] is None
    assert GainZerosPoles(real_zeros=1, real_poles=1).stability_function(1e-6)[0] is not None


# ----- errors -------------------------------------------------------------------------------------

def test_problem_input_errors():
    gp = two_machines()
    loops = speed_loops(gp)
    obj = ho.Hinf(["w1"], ["z1"], grid=W)
    with pytest.raises(ho.ModelError, match="plants: expected a GeneralizedPlant"):
        ho.Problem("smib", loops, objective=obj)
    with pytest.raises(ho.ModelError, match="objective: expected one or more Hinf"):
        ho.Problem(gp, loops, objective=[])
    with pytest.raises(ho.SignalError, match="unknown exogenous input 'w9'"):
        ho.Problem(gp, loops, objective=ho.Hinf(["w9"], ["z1"], grid=W),
                   constraints=[ho.Stable(exclude_fixed=True)])
    with pytest.raises(ho.ModelError, match="bare Hinf term is an objective"):
        ho.Problem(gp, loops, objective=obj, constraints=[ho.Hinf(["w1"], ["z2"])])
    with pytest.raises(ho.ModelError, match="band must satisfy"):
        ho.Damping(0.1, band=(5, 1))
    with pytest.raises(ho.ModelError, match="Hinf weight must be > 0"):
        ho.Hinf(["w1"], ["z1"], weight=-1)
    with pytest.raises(ho.ModelError, match="loops\\[0\\]: expected a Loop"):
        ho.Problem(gp, ["pss"], objective=obj)


# ----- inputs from python-control ----------------------------------------------------------------

def test_python_control_objects_as_inputs():
    G = control.tf([[[1.0, 2.0]], [[0.5]]], [[[1.0, 1.0, 4.0]], [[1.0, 3.0]]])  # 2x1
    gp = ho.augment(G, W1=0.1, W3=control.tf([1.0, 1.0], [0.01, 1.0]))
    assert gp.n_w == 2 and gp.n_u == 1 and gp.n_y == 2
    P = control.ss(np.asarray(gp.A), gp.B, gp.C, gp.D)
    gp2 = ho.GeneralizedPlant.from_control(
        control.ss(P.A, P.B, P.C, P.D, inputs=list(gp.exogenous) + list(gp.controls),
                   outputs=list(gp.performance) + list(gp.measurements)),
        exogenous=list(gp.exogenous), performance=len(gp.performance))
    assert gp2.measurements == gp.measurements and gp2.controls == gp.controls
    assert np.allclose(gp2.frequency_response([0.3, 3.0]), gp.frequency_response([0.3, 3.0]))
    with pytest.raises(ho.ModelError, match="leading signals"):
        ho.GeneralizedPlant.from_control(P, exogenous=["zz"], performance=1)
    with pytest.raises(ho.ModelError, match="python-control"):
        ho.GeneralizedPlant.from_control("P", exogenous=1, performance=1)
    lp = ho.Loop(("e1", "e2"), gp.controls, "K", control.ss([], [], [], [[0.2, -0.1]]))
    assert isinstance(lp.structure, Fixed) and lp.structure.n_inputs == 2


def test_one_ill_posed_candidate_does_not_abort_a_batch():
    """D22 = 0.5: the gain K = 1/D22 = 2 makes I - D22 K singular (no unique loop solution at
    infinite frequency).  In a batch it is marked infeasible; the others are evaluated."""
    A = np.array([[-1.0]])
    gp = ho.GeneralizedPlant.from_blocks(A, [[1.0]], [[1.0]], [[1.0]], [[1.0]], D22=[[0.5]])
    loops = [ho.Loop("y1", "u1", "K", StaticGain(1, 1, D=(-4, 4)))]
    prob = ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1"], grid=W))
    thetas = np.array([[-1.0], [2.0], [0.5]])
    r = prob.evaluate_batch(thetas)
    assert np.isinf(r["violation"][1]) and np.isinf(r["objective"][1])
    for i in (0, 2):
        k = thetas[i, 0]
        # y = x + 0.5 u, u = k y -> y = x / (1 - 0.5 k); closed-loop pole -1 + k / (1 - 0.5 k)
        pole = -1 + k / (1 - 0.5 * k)
        assert r["max_real"][i] == pytest.approx(pole, rel=1e-12)
        assert np.isfinite(r["objective"][i])
    assert not prob.evaluate([2.0]).feasible and prob.evaluate([2.0]).ill_posed
    r = prob.make_result([2.0], solver="given", status="given", message="", evaluations=0,
                         wall_time_s=0.0)
    assert not r.feasible and "ill-posed" in r.unmet[0]
