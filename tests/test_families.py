"""The seeded problem families, checked with independent computations.

Independent of hinf_opt's own evaluation: eigenvalues and left/right eigenvectors from
numpy/scipy, closed loops from python-control (`feedback`, evaluation at s = j w), the
Heffron-Phillips matrices from hand formulas (2 machines, one line) and from central finite
differences of the network equations.
"""

import math

import control
import numpy as np
import pytest
import scipy.linalg

from hinf_opt.cases import families as F
from hinf_opt.cases.families import power as FP  # the model's pieces, tested one by one
from hinf_opt.model.structures import LeadLag, StaticGain

W = np.array([0.3, 2.0, 5.0, 9.0, 30.0])  # rad/s


def _at(sys, w=W):
    return np.asarray(control.ss(sys)(1j * w))  # (ny, nu, nw)


def _em_modes(A, state_names):
    """Electromechanical modes by an independent participation computation (scipy's left and
    right eigenvectors): complex, > half the participation in angle/speed states."""
    lam, vl, vr = scipy.linalg.eig(A, left=True, right=True)
    P = np.abs(np.conj(vl) * vr)
    P /= P.sum(axis=0, keepdims=True)
    mech = np.array([s.split(".")[1].startswith(("delta", "omega")) for s in state_names])
    keep = (lam.imag > 1e-6) & (P[mech].sum(axis=0) > 0.5)
    return lam[keep]


def _pbh_ratio(A, C, lam):
    """sigma_min / sigma_max of [A - lam I; C]: ~0 iff the mode at lam is unobservable."""
    s = np.linalg.svd(np.vstack([A - lam * np.eye(A.shape[0]), C]), compute_uv=False)
    return s[-1] / s[0]


# ------------------------------------------------------------------------------- random_sof


@pytest.mark.parametrize("seed, n, m, p", [(0, 4, 1, 1), (1, 10, 2, 3), (2, 25, 4, 4),
                                           (3, 60, 3, 2)])
def test_sof_unstable_and_known_gain_stabilises(seed, n, m, p):
    inst = F.random_sof(seed, n, m, p)
    gp = inst.plant
    assert (gp.n_states, gp.n_u, gp.n_y, gp.n_w, gp.n_z) == (n, m, p, p + m, p + m)
    assert np.max(np.linalg.eigvals(gp.A).real) >= 0.1  # open-loop unstable
    np.testing.assert_allclose(np.sort_complex(inst.unstable_poles),
                               np.sort_complex(np.linalg.eigvals(gp.A)[
                                   np.linalg.eigvals(gp.A).real > 0]), rtol=1e-10)
    K0 = inst.known_gain
    assert K0.shape == (m, p)
    P22 = control.ss(gp.A, gp.B2, gp.C2, gp.D22)
    Kss = control.ss(np.zeros((0, 0)), np.zeros((0, p)), np.zeros((m, 0)), K0)
    cl = control.feedback(P22, Kss, sign=+1)  # u = K0 y
    ev = np.linalg.eigvals(cl.A)
    assert np.max(ev.real) < 0
    np.testing.assert_allclose(np.sort_complex(ev), np.sort_complex(inst.closed_loop_poles),
                               rtol=1e-6, atol=1e-9)
    # well-posed performance channels: D12 full column rank, D21 full row rank, D11 = D22 = 0
    assert np.linalg.matrix_rank(gp.D12) == m and np.linalg.matrix_rank(gp.D21) == p
    assert not np.any(gp.D11) and not np.any(gp.D22)
    np.testing.assert_array_equal(gp.D12.T @ gp.C1, 0)
    np.testing.assert_array_equal(gp.B1 @ gp.D21.T, 0)
    assert gp.exogenous[-p:] == tuple(f"v{i + 1}" for i in range(p))
    assert gp.performance[-m:] == tuple(f"zu{i + 1}" for i in range(m))
    assert inst.loop.measurements == gp.measurements and inst.loop.controls == gp.controls
    assert isinstance(inst.loop.structure, StaticGain)
    assert np.all(inst.loop.structure.upper >= 5 * np.abs(K0).max())
    assert np.all(inst.loop.structure.lower <= -5 * np.abs(K0).max())


def test_sof_gains_are_sign_indefinite_and_sizes_optional():
    signs = set()
    for seed in range(6):
        signs |= set(np.sign(F.random_sof(seed, 8, 2, 2).known_gain).ravel())
    assert {-1.0, 1.0} <= signs
    inst = F.random_sof(0, 6, 2, 1, n_w=1, n_z=2)  # no process disturbance, no zx outputs
    assert inst.plant.exogenous == ("v1",) and inst.plant.performance == ("zu1", "zu2")


def test_sof_determinism_and_errors():
    a, b = F.random_sof(11, 12, 2, 3), F.random_sof(11, 12, 2, 3)
    for k in "ABCD":
        np.testing.assert_array_equal(getattr(a.plant, k), getattr(b.plant, k))
    np.testing.assert_array_equal(a.known_gain, b.known_gain)
    assert not np.array_equal(a.plant.A, F.random_sof(12, 12, 2, 3).plant.A)
    with pytest.raises(ValueError, match="n_states must be in 4..60, got 3"):
        F.random_sof(0, 3, 1, 1)
    with pytest.raises(ValueError, match="n_inputs must be in 1..4, got 5"):
        F.random_sof(0, 8, 5, 1)
    with pytest.raises(ValueError, match="n_w must be in 2..22, got 1"):
        F.random_sof(0, 8, 1, 2, n_w=1)
    with pytest.raises(TypeError, match="seed must be a non-negative int"):
        F.random_sof(-1, 8, 1, 1)


# ------------------------------------------------------------------------------ power_system


def test_two_machine_k_matrices_match_hand_derivation():
    """Two machines behind x'_d joined by one lossless line (no loads): Y_red = [[1, -1],
    [-1, 1]] / (j X) with X = x'_d1 + x_line + x'_d2, and the K matrices in closed form."""
    xdp, xd, x_line = np.array([0.3, 0.25]), np.array([1.8, 1.6]), 0.4
    X = xdp.sum() + x_line
    y = 1 / (1j * x_line)
    Yr, _ = FP._reduce(np.array([[y, -y], [-y, y]]), np.array([0, 1]), xdp)
    np.testing.assert_allclose(Yr, np.array([[1, -1], [-1, 1]]) / (1j * X), rtol=1e-12)
    Eq, delta = np.array([1.15, 1.05]), np.array([0.0, -0.5])
    K = FP._k_matrices(Yr, Eq, delta, xd, xdp)
    d12 = delta[0] - delta[1]
    c, s = math.cos(d12), math.sin(d12)
    np.testing.assert_allclose(K["Pe"], [Eq[0] * Eq[1] * s / X, -Eq[0] * Eq[1] * s / X],
                               rtol=1e-12)
    k1 = Eq[0] * Eq[1] * c / X
    np.testing.assert_allclose(K["K1"], [[k1, -k1], [-k1, k1]], rtol=1e-12)
    np.testing.assert_allclose(K["K2"], [[Eq[1] * s / X, Eq[0] * s / X],
                                         [-Eq[1] * s / X, -Eq[0] * s / X]], rtol=1e-12)
    np.testing.assert_allclose(K["Id"], [(Eq[0] - Eq[1] * c) / X, (Eq[1] - Eq[0] * c) / X],
                               rtol=1e-12)
    dd = xd - xdp
    np.testing.assert_allclose(K["K3"], [[1 + dd[0] / X, -dd[0] * c / X],
                                         [-dd[1] * c / X, 1 + dd[1] / X]], rtol=1e-12)
    # Id_2 = (E'q2 - E'q1 cos(delta_2 - delta_1)) / X: dId_2/ddelta_2 = -E'q1 sin(delta_12) / X
    np.testing.assert_allclose(K["K4"], [[dd[0] * Eq[1] * s / X, -dd[0] * Eq[1] * s / X],
                                         [dd[1] * Eq[0] * s / X, -dd[1] * Eq[0] * s / X]],
                               rtol=1e-12)
    for i, j in ((0, 1), (1, 0)):
        # V_i exp(-j delta_i) = (1 - a) E'q_i + a E'q_j exp(j (delta_j - delta_i)), a = x'd_i / X
        a, dji = xdp[i] / X, delta[j] - delta[i]
        Vq = (1 - a) * Eq[i] + a * Eq[j] * math.cos(dji)
        Vd = a * Eq[j] * math.sin(dji)
        Vt = math.hypot(Vq, Vd)
        np.testing.assert_allclose(K["Vt"][i], Vt, rtol=1e-12)
        k5 = (Vq * a * Eq[j] * math.sin(dji) - Vd * a * Eq[j] * math.cos(dji)) / Vt
        np.testing.assert_allclose(K["K5"][i, [i, j]], [k5, -k5], rtol=1e-12)
        np.testing.assert_allclose(K["K6"][i, [i, j]], [
            Vq * (1 - a) / Vt, (Vq * a * math.cos(dji) + Vd * a * math.sin(dji)) / Vt],
            rtol=1e-12)
    # the state matrix, assembled by hand from the documented equations
    par = {"wb": 377.0, "M": np.array([8.0, 6.0]), "D": np.array([1.0, 0.5]),
           "Tdo": np.array([6.0, 5.0]), "KA": np.array([100.0, 150.0]),
           "TA": np.array([0.02, 0.04])}
    A, B, C_spd, C_pe = FP._state_matrices(K, par, 1.0, True)
    Ah = np.zeros((8, 8))
    for k in range(2):
        d, w, e, f = 4 * k, 4 * k + 1, 4 * k + 2, 4 * k + 3
        Ah[d, w] = 377.0
        Ah[w, [0, 4]] = -K["K1"][k] / par["M"][k]
        Ah[w, [2, 6]] = -K["K2"][k] / par["M"][k]
        Ah[w, w] -= par["D"][k] / par["M"][k]
        Ah[e, [2, 6]] = -K["K3"][k] / par["Tdo"][k]
        Ah[e, [0, 4]] = -K["K4"][k] / par["Tdo"][k]
        Ah[e, f] = 1 / par["Tdo"][k]
        g = par["KA"][k] / par["TA"][k]
        Ah[f, [0, 4]] = -g * K["K5"][k]
        Ah[f, [2, 6]] = -g * K["K6"][k]
        Ah[f, f] = -1 / par["TA"][k]
    np.testing.assert_allclose(A, Ah, rtol=1e-14)
    np.testing.assert_array_equal(B[[3, 7], [0, 1]], par["KA"] / par["TA"])
    np.testing.assert_array_equal(B[[1, 5], [2, 3]], 1 / par["M"])


def test_k_matrices_match_finite_differences():
    ps = F.power_system(1, 4, operating_points=("heavy",))
    op = ps.operating_points["heavy"]
    Yr, Eq, delta = op["Y_reduced"], op["Eq"], op["delta"]
    xd, xdp = ps.machines["xd"], ps.machines["xdp"]
    h = 1e-6

    def outs(e, d):
        _, _, Pe, Id, V = FP._stator(Yr, e, d, xdp)
        return np.concatenate([Pe, (xd - xdp) * Id + e, np.abs(V)])

    J = np.zeros((12, 8))
    for j in range(4):
        dd = np.zeros(4)
        dd[j] = h
        J[:, j] = (outs(Eq, delta + dd) - outs(Eq, delta - dd)) / (2 * h)
        J[:, 4 + j] = (outs(Eq + dd, delta) - outs(Eq - dd, delta)) / (2 * h)
    Jk = np.block([[op["K1"], op["K2"]], [op["K4"], op["K3"]], [op["K5"], op["K6"]]])
    np.testing.assert_allclose(J, Jk, rtol=0, atol=1e-7 * np.abs(Jk).max())
    # the power flow holds: terminal voltages at their set points, powers in dispatch shares
    np.testing.assert_allclose(op["Vt"], ps.machines["V_set"], rtol=1e-9)
    share = ps.machines["S"] * ps.machines["dispatch"]
    np.testing.assert_allclose(op["P"] / op["P"].sum(), share / share.sum(), rtol=1e-9)


@pytest.mark.parametrize("seed, machines", [(0, 2), (1, 4), (2, 8)])
def test_power_system_modes_and_reference_mode(seed, machines):
    ops = ("light", "nominal", "heavy", "weak") if machines == 4 else ("light", "heavy")
    ps = F.power_system(seed, machines, operating_points=ops)
    n = machines
    for op, G in ps.plants.items():
        assert G.n_states == 4 * n
        assert G.input_names == tuple([f"vref{k + 1}" for k in range(n)]
                                      + [f"pm{k + 1}" for k in range(n)])
        assert G.output_names == tuple(f"spd{k + 1}" for k in range(n))
        assert G.state_names == ps.plants[ops[0]].state_names
        assert G.state_names[:4] == ("mac1.delta", "mac1.omega", "mac1.eqp", "mac1.efd")
        A, C = G.A, G.C
        lam = np.linalg.eigvals(A)
        # reference mode: an eigenvalue at 0 (to rounding), its eigenvector "every angle +1",
        # unobservable from the speeds (PBH: sigma_min/sigma_max < 1e-12; the next smallest
        # mode, for contrast, is observable: ratio > 1e-8)
        ref = lam[np.argmin(np.abs(lam))]
        assert abs(ref) < 1e-8
        assert ps.reference_eigenvalue[op] == pytest.approx(ref, abs=1e-8)
        ones = np.array([1.0 if s.endswith(".delta") else 0.0 for s in G.state_names])
        assert np.abs(A @ ones).max() < 1e-12 * np.abs(A).max()
        assert _pbh_ratio(A, C, ref) < 1e-12
        em = _em_modes(A, G.state_names)
        assert len(em) == n - 1
        for mode in em:
            assert _pbh_ratio(A, C, mode) > 1e-8
        f = em.imag / (2 * np.pi)
        z = -em.real / np.abs(em)
        assert np.all((f >= F.EM_FREQUENCY_HZ[0]) & (f <= F.EM_FREQUENCY_HZ[1])), f
        assert np.all((z >= F.EM_DAMPING[0]) & (z <= F.EM_DAMPING[1])), z
        near_em = np.min(np.abs(lam[:, None] - np.concatenate([em, em.conj()])[None]), axis=1)
        others = lam[(np.abs(lam - ref) > 1e-9) & (near_em > 1e-8 * np.abs(lam))]
        assert len(others) == 4 * n - 1 - 2 * (n - 1)
        assert np.all(others.real < F.OTHER_MODES_MAX_REAL)
        table_em = np.array([r["eigenvalue"] for r in ps.electromechanical(op)])
        np.testing.assert_allclose(np.sort_complex(table_em), np.sort_complex(em), rtol=1e-8)
        for r in ps.electromechanical(op):
            if r["kind"] == "inter-area":
                assert F.INTER_AREA_HZ[0] <= r["frequency_hz"] <= F.INTER_AREA_HZ[1]
    if n >= 4:
        assert any(r["kind"] == "inter-area" for r in ps.electromechanical(ops[0]))
    if "weak" in ops:  # one tie circuit out: same loading as heavy, a slower inter-area mode
        assert ps.operating_points["weak"]["load"] == ps.operating_points["heavy"]["load"]

        def inter_area(op):
            return min(r["frequency_hz"] for r in ps.electromechanical(op)
                       if r["kind"] == "inter-area")

        assert inter_area("weak") < inter_area("heavy") - 0.01
    assert not np.allclose(ps.plants["light"].A, ps.plants["heavy"].A)


def test_reference_mode_off_removes_exactly_the_zero_eigenvalue():
    a = F.power_system(3, 4, operating_points=("heavy",))
    b = F.power_system(3, 4, operating_points=("heavy",), reference_mode=False)
    assert b.reference_eigenvalue["heavy"] is None
    Ga, Gb = a["heavy"], b["heavy"]
    assert Gb.n_states == Ga.n_states - 1 and Gb.state_names[:3] == (
        "mac1.omega", "mac1.eqp", "mac1.efd")
    assert Gb.state_names[3] == "mac2.delta_rel1"
    la, lb = np.linalg.eigvals(Ga.A), np.linalg.eigvals(Gb.A)
    assert np.min(np.abs(lb)) > 1e-3
    la = np.delete(la, np.argmin(np.abs(la)))
    scale = np.abs(la).max()
    assert max(np.min(np.abs(la - x)) for x in lb) < 1e-9 * scale
    # the same input-output behaviour (the reference mode is unobservable and uncontrollable
    # from pm/vref to the speeds)
    np.testing.assert_allclose(_at(Gb.to_control()), _at(Ga.to_control()), rtol=1e-8,
                               atol=1e-10)


def test_speed_pss_adds_damping_and_cannot_move_the_reference_mode():
    """u = +K y: a conventional PSS kG Tw s/(Tw s + 1) ((0.2 s + 1)/(0.02 s + 1))^2 with kG = 10
    on every machine raises the least electromechanical damping (python-control feedback)."""
    ps = F.power_system(0, 4, operating_points=("light", "heavy"))
    pss = control.ss(control.tf([10.0, 0], [10.0, 1]) * control.tf([0.2, 1], [0.02, 1]) ** 2
                     * 10.0)
    for G in ps.plants.values():
        P = control.ss(G.A, G.B[:, :4], G.C, 0)
        cl = control.feedback(P, control.append(*[pss] * 4), sign=+1)
        lam = np.linalg.eigvals(cl.A)
        assert np.min(np.abs(lam)) < 1e-8  # the reference mode is still there
        em = _em_modes(G.A, G.state_names)
        zeta_open = np.min(-em.real / np.abs(em))
        band = lam[(np.abs(lam) > 0.6) & (np.abs(lam) < 16) & (lam.imag > 0)]
        assert np.min(-band.real / np.abs(band)) > zeta_open + 0.03


def test_power_system_determinism_options_and_errors():
    a = F.power_system(7, 3, electrical_power=True)
    b = F.power_system(7, 3, electrical_power=True)
    for op in a.plants:
        for k in "ABCD":
            np.testing.assert_array_equal(getattr(a[op], k), getattr(b[op], k))
    assert a["light"].output_names[3:] == ("pe1", "pe2", "pe3")
    # pe = K1 ddelta + K2 dE'q
    G, K = a["light"], a.operating_points["light"]
    iD = [G.state_names.index(f"mac{k}.delta") for k in (1, 2, 3)]
    iE = [G.state_names.index(f"mac{k}.eqp") for k in (1, 2, 3)]
    np.testing.assert_array_equal(G.C[3:][:, iD], K["K1"])
    np.testing.assert_array_equal(G.C[3:][:, iE], K["K2"])
    assert not np.array_equal(a["light"].A, F.power_system(8, 3)["light"].A)
    custom = F.power_system(0, 2, operating_points={"peak": {"load": 0.8, "exciter_gain": 1.5}})
    assert list(custom.plants) == ["peak"] and custom.operating_points["peak"]["load"] == 0.8
    with pytest.raises(ValueError, match="machines must be in 2..16, got 1"):
        F.power_system(0, 1)
    with pytest.raises(ValueError, match="unknown operating point 'stormy'"):
        F.power_system(0, 2, operating_points=("light", "stormy"))
    with pytest.raises(ValueError, match="unknown key"):
        F.power_system(0, 2, operating_points={"x": {"loading": 0.5}})
    with pytest.raises(ValueError, match="load must be in"):
        F.power_system(0, 2, operating_points={"x": {"load": 3.0}})


# ---------------------------------------------------------------------- power_system_problem


def test_power_system_problem_channels_weights_and_loops():
    pr = F.power_system_problem(2, 3, control_weight=0.05)
    model = pr["model"]
    n = 3
    num, den = pr["weights"]["speed"]["num"], pr["weights"]["speed"]["den"]
    Wj = np.polyval(num, 1j * W) / np.polyval(den, 1j * W)
    # band-pass: small at 0.01 rad/s and beyond 1000 rad/s relative to the band
    w_mid = np.polyval(num, 5j) / np.polyval(den, 5j)
    assert abs(np.polyval(num, 0.01j) / np.polyval(den, 0.01j)) < 1e-3 * abs(w_mid)
    assert abs(np.polyval(num, 1e3j) / np.polyval(den, 1e3j)) < 0.05 * abs(w_mid)
    for op, gp in pr["plants"].items():
        G = model[op]
        assert gp.exogenous == ("pm1", "pm2", "pm3") and gp.controls == ("vref1", "vref2",
                                                                          "vref3")
        assert gp.performance == ("zspd1", "zspd2", "zspd3", "zu1", "zu2", "zu3")
        assert gp.measurements == ("spd1", "spd2", "spd3")
        assert gp.damping_states == G.state_names
        Pj = _at(gp.to_control())  # (6 + 3, 6, nw)
        # the formula: G(jw) = C (jw I - A)^-1 B by numpy, W(jw) from the weight polynomials
        Gj = np.stack([G.C @ np.linalg.solve(1j * w * np.eye(G.n_states) - G.A, G.B)
                       for w in W], axis=-1)
        G_vref, G_pm = Gj[:, :n], Gj[:, n:]
        # rtol 1e-8: python-control's evaluation of the 21-state generalised plant and numpy's
        # solve of the 12-state model differ by rounding amplified by lightly damped modes
        tol = {"rtol": 1e-8, "atol": 1e-10 * np.abs(Gj).max()}
        np.testing.assert_allclose(Pj[:3, :3], Wj * G_pm, **tol)
        np.testing.assert_allclose(Pj[:3, 3:], Wj * G_vref, **tol)
        np.testing.assert_allclose(Pj[3:6, :3], 0, atol=1e-15)
        np.testing.assert_allclose(Pj[3:6, 3:], 0.05 * np.eye(3)[:, :, None] * np.ones(len(W)),
                                   atol=1e-15)
        np.testing.assert_allclose(Pj[6:, :3], G_pm, **tol)
        np.testing.assert_allclose(Pj[6:, 3:], G_vref, **tol)
        # the open-loop objective, sampled independently on the problem's grid
        g = pr["grid"]
        Wg = np.abs(np.polyval(num, 1j * g) / np.polyval(den, 1j * g))
        Hg = np.stack([G.C[:, :] @ np.linalg.solve(1j * w * np.eye(G.n_states) - G.A,
                                                   G.B[:, n:]) for w in g])
        ol = np.max(Wg * np.linalg.svd(Hg, compute_uv=False)[:, 0])
        assert pr["open_loop_objective"][op] == pytest.approx(ol, rel=1e-9)
        assert pr["fixed_modes"][op] == [model.reference_eigenvalue[op]]
    assert max(pr["open_loop_objective"].values()) == pytest.approx(1.0, rel=1e-12)
    assert pr["channel"] == {"inputs": ("pm1", "pm2", "pm3"),
                             "outputs": ("zspd1", "zspd2", "zspd3", "zu1", "zu2", "zu3")}
    assert pr["damping"] == {"zeta_min": 0.15, "band": (0.6, 16.0)}
    assert pr["grid"][0] == pytest.approx(0.1) and pr["grid"][-1] == pytest.approx(100.0)
    assert [lp.name for lp in pr["loops"]] == ["pss1", "pss2", "pss3"]
    for k, lp in enumerate(pr["loops"], start=1):
        assert lp.measurements == (f"spd{k}",) and lp.controls == (f"vref{k}",)
        s = lp.structure
        assert isinstance(s, LeadLag) and s.names == ["T1", "T2", "T3", "T4", "kG"]
        assert s.fixed == {"Tw": 10.0}
        np.testing.assert_array_equal(s.lower, [0.01, 0.01, 0.01, 0.01, 0.0])
        np.testing.assert_array_equal(s.upper, [3.0, 3.0, 1.0, 1.0, 50.0])


def test_power_system_problem_default_channel_and_determinism():
    a = F.power_system_problem(4, 2)
    b = F.power_system_problem(4, 2)
    assert a["channel"] == {"inputs": ("pm1", "pm2"), "outputs": ("zspd1", "zspd2")}
    for op in a["plants"]:
        for k in "ABCD":
            np.testing.assert_array_equal(getattr(a["plants"][op], k),
                                          getattr(b["plants"][op], k))
    with pytest.raises(ValueError, match="zeta_min"):
        F.power_system_problem(0, 2, zeta_min=1.5)
