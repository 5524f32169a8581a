"""load_pst and load_compleib against .mat files written here with scipy.io.savemat.

Frequency responses are compared with python-control's own state space of the arrays written
(`control.ss(...).frequency_response`), to 1e-12 relative: the loaders copy float64 arrays, so
only rounding in python-control's evaluation separates the two.
"""

import struct

import control
import numpy as np
import pytest
import scipy.io

from hinf_opt.errors import ModelError
from hinf_opt.io.loaders import PST_STATE_KINDS, load_compleib, load_pst

W = np.array([0.05, 0.7, 3.0, 9.0, 40.0])  # rad/s


def _fr(sys, w=W):
    """python-control's own evaluation of the system at s = j w: (ny, nu, nw)."""
    return np.asarray(control.ss(sys)(1j * w))


def _pst_two_machine():
    """A 2-machine PST-style model: per machine delta, omega, E'q (code 3), Efd (code 10);
    machine 1 also has a PSS state (code 12). Built by hand: swing, flux decay, exciter."""
    wb, M, D = 377.0, np.array([10.0, 7.0]), np.array([1.0, 2.0])
    K1 = np.array([[1.2, -1.2], [-1.2, 1.2]])
    K2 = np.array([[0.9, 0.3], [-0.4, 1.1]])
    K3 = np.array([[2.1, -0.4], [-0.3, 1.8]])
    K4 = np.array([[1.1, -1.1], [-0.8, 0.8]])
    K5 = np.array([[-0.05, 0.05], [0.1, -0.1]])
    K6 = np.array([[0.5, 0.1], [0.1, 0.6]])
    Tdo, KA, TA = np.array([6.0, 5.0]), np.array([100.0, 150.0]), np.array([0.02, 0.03])
    # state order: m1: delta, omega, eqp, efd, pss1 ; m2: delta, omega, eqp, efd
    iD, iW, iE, iF = [0, 5], [1, 6], [2, 7], [3, 8]
    A = np.zeros((9, 9))
    for k in range(2):
        A[iD[k], iW[k]] = wb
        A[iW[k], iD] = -K1[k] / M[k]
        A[iW[k], iE] = -K2[k] / M[k]
        A[iW[k], iW[k]] -= D[k] / M[k]
        A[iE[k], iE] = -K3[k] / Tdo[k]
        A[iE[k], iD] = -K4[k] / Tdo[k]
        A[iE[k], iF[k]] = 1 / Tdo[k]
        A[iF[k], iD] = -KA[k] / TA[k] * K5[k]
        A[iF[k], iE] = -KA[k] / TA[k] * K6[k]
        A[iF[k], iF[k]] = -1 / TA[k]
    A[4, 1] = 20.0  # a PSS washout state on machine 1, feeding its exciter
    A[4, 4] = -0.1
    A[3, 4] = KA[0] / TA[0]
    b_vr = np.zeros((9, 2))
    b_vr[iF, [0, 1]] = KA / TA
    b_pm = np.zeros((9, 2))
    b_pm[iW, [0, 1]] = 1 / M
    c_spd = np.zeros((2, 9))
    c_spd[[0, 1], iW] = 1
    c_p = np.zeros((2, 9))
    c_p[:, iD] = K1
    c_p[:, iE] = K2
    rng = np.random.default_rng(7)
    c_v = rng.standard_normal((3, 9))
    c_ang = rng.standard_normal((3, 9))
    mac_state = np.array([[1, 1, 1], [2, 2, 1], [3, 3, 1], [4, 10, 1], [5, 12, 1],
                          [6, 1, 2], [7, 2, 2], [8, 3, 2], [9, 10, 2]], float)
    return {"a_mat": A, "b_vr": b_vr, "b_pm": b_pm, "c_spd": c_spd, "c_p": c_p, "c_v": c_v,
            "c_ang": c_ang, "mac_state": mac_state,
            "bus": np.array([[1, 1.02, 0], [2, 1.0, 0], [3, 0.98, 0]], float),
            "d_pvr": np.array([[0.01, 0.0], [0.0, 0.02]])}


def _save(tmp_path, name, data, **kw):
    p = tmp_path / name
    scipy.io.savemat(p, data, **kw)
    return p


# ------------------------------------------------------------------------------------- PST


def test_pst_two_machine_names_and_response(tmp_path):
    data = _pst_two_machine()
    data["c_state"] = 0.0  # a scalar left in the workspace: must be ignored, not loaded
    m = load_pst(_save(tmp_path, "two.mat", data))
    P = m.plant
    assert P.name == "two"
    assert P.input_names == ("vr1", "vr2", "pm1", "pm2")
    assert P.output_names == ("spd1", "spd2", "p1", "p2", "v1", "v2", "v3", "ang1", "ang2",
                              "ang3")
    assert P.state_names == ("mac1.delta", "mac1.omega", "mac1.eqprime", "mac1.exc_Efd",
                             "mac1.pss1", "mac2.delta", "mac2.omega", "mac2.eqprime",
                             "mac2.exc_Efd")
    assert m.machines == (1, 2) and m.exciter_machines == (1, 2) and m.buses == (1, 2, 3)
    assert m.inputs == ("b_vr", "b_pm") and m.outputs == ("c_spd", "c_p", "c_v", "c_ang")
    assert m.feedthrough == ("d_pvr",)
    assert "c_state" in m.ignored
    assert [r["kind"] for r in m.states] == [PST_STATE_KINDS[c] for c in
                                             data["mac_state"][:, 1].astype(int)]
    B = np.hstack([data["b_vr"], data["b_pm"]])
    C = np.vstack([data["c_spd"], data["c_p"], data["c_v"], data["c_ang"]])
    D = np.zeros((10, 4))
    D[2:4, 0:2] = data["d_pvr"]
    ref = _fr(control.ss(data["a_mat"], B, C, D))
    got = _fr(P.to_control())
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_array_equal(P.A, data["a_mat"])


def test_pst_selected_groups_and_no_feedthrough(tmp_path):
    data = _pst_two_machine()
    m = load_pst(_save(tmp_path, "two.mat", data), inputs=["b_vr"], outputs=["c_spd"],
                 feedthrough=False, name="sel")
    assert m.plant.input_names == ("vr1", "vr2") and m.plant.output_names == ("spd1", "spd2")
    assert m.plant.name == "sel"
    ref = _fr(control.ss(data["a_mat"], data["b_vr"], data["c_spd"], 0))
    np.testing.assert_allclose(_fr(m.plant.to_control()), ref, rtol=1e-12, atol=1e-14)
    assert m.ignored["d_pvr"] in ("feedthrough=False", "c_p or b_vr not loaded")


def test_pst_exciter_columns_follow_machines(tmp_path):
    """Three machines, machine 2 without exciter: b_vr's two columns are machines 1 and 3, from
    the exciter state codes, or from exc_con/mac_con (external numbers) when saved."""
    n = 8  # m1: delta, omega, efd ; m2: delta, omega ; m3: delta, omega, efd
    ms = np.array([[1, 1, 1], [2, 2, 1], [3, 10, 1], [4, 1, 2], [5, 2, 2], [6, 1, 3],
                   [7, 2, 3], [8, 10, 3]], float)
    rng = np.random.default_rng(3)
    A = rng.standard_normal((n, n))
    data = {"a_mat": A, "b_vr": rng.standard_normal((n, 2)), "b_pm": rng.standard_normal((n, 3)),
            "c_spd": rng.standard_normal((3, n)), "c_p": rng.standard_normal((3, n)),
            "c_v": rng.standard_normal((4, n)), "mac_state": ms}
    m = load_pst(_save(tmp_path, "codes.mat", data))
    assert m.plant.input_names[:2] == ("vr1", "vr3")
    assert m.exciter_machines == (1, 3)
    # with exc_con naming machines by external number (order in exc_con does not matter)
    data["mac_con"] = np.array([[10, 1], [20, 2], [30, 3]], float)
    data["exc_con"] = np.array([[0, 30], [0, 10]], float)
    m = load_pst(_save(tmp_path, "con.mat", data))
    assert m.plant.input_names[:2] == ("vr1", "vr3") and m.machine_numbers == (10, 20, 30)
    data["exc_con"] = np.array([[0, 30], [0, 40]], float)
    with pytest.raises(ModelError, match="exc_con.*machine 40"):
        load_pst(_save(tmp_path, "badcon.mat", data))


def test_pst_per_machine_columns_including_infinite_bus(tmp_path):
    """PSTess writes b_pm with one column per machine, infinite-bus machines (no states) too."""
    ms = np.array([[1, 1, 1], [2, 2, 1], [3, 1, 2], [4, 2, 2]], float)
    rng = np.random.default_rng(4)
    data = {"a_mat": rng.standard_normal((4, 4)), "b_vr": rng.standard_normal((4, 2)),
            "b_pm": rng.standard_normal((4, 3)), "c_spd": rng.standard_normal((2, 4)),
            "c_p": rng.standard_normal((2, 4)), "c_v": rng.standard_normal((2, 4)),
            "mac_state": ms}
    with pytest.raises(ModelError, match="b_pm': has 3 columns, expected one per machine"):
        load_pst(_save(tmp_path, "ib0.mat", data))  # without mac_con, machine 3 is unknown
    data["mac_con"] = np.array([[1, 1], [2, 2], [3, 3]], float)
    m = load_pst(_save(tmp_path, "ib.mat", data))
    assert m.plant.input_names == ("vr1", "vr2", "pm1", "pm2", "pm3")
    data["b_pm"] = rng.standard_normal((4, 5))
    with pytest.raises(ModelError, match=r"ib2.mat: field 'b_pm': has 5 columns, expected one "
                                         "per machine"):
        load_pst(_save(tmp_path, "ib2.mat", data))


def test_pst_states_after_the_machines_and_other_devices(tmp_path):
    """States past mac_state (an SVC, say) are x<i>; another b_/c_ group is named from its
    variable; line-flow names ending in a digit get an underscore."""
    data = _pst_two_machine()
    A = np.zeros((10, 10))
    A[:9, :9] = data["a_mat"]
    A[9, 9] = -5.0
    data["a_mat"] = A
    for k in ("b_vr", "b_pm"):
        data[k] = np.vstack([data[k], np.zeros((1, 2))])
    for k in ("c_spd", "c_p", "c_v", "c_ang"):
        data[k] = np.hstack([data[k], np.zeros((data[k].shape[0], 1))])
    data["b_svc"] = np.eye(10)[:, [9]]
    data["c_pf1"] = np.ones((2, 10))
    m = load_pst(_save(tmp_path, "svc.mat", data))
    assert m.plant.state_names[-1] == "x10"
    assert "svc1" in m.plant.input_names
    assert m.plant.output_names[-2:] == ("pf1_1", "pf1_2")


@pytest.mark.parametrize("mutate, field, message", [
    (lambda d: d.pop("a_mat"), "a_mat", "variable missing"),
    (lambda d: d.pop("b_vr"), "b_vr", "variable missing.*inputs="),
    (lambda d: d.pop("mac_state"), "mac_state", "variable missing"),
    (lambda d: d.update(a_mat=d["a_mat"][:, :8]), "a_mat", "must be square"),
    (lambda d: d.update(b_vr=d["b_vr"][:8]), "b_vr", "has 8 rows, expected 9"),
    (lambda d: d.update(c_spd=d["c_spd"][:, :8]), "c_spd", "has 8 columns, expected 9"),
    (lambda d: d.update(c_spd=np.vstack([d["c_spd"], d["c_spd"], d["c_spd"]])), "c_spd",
     "has 6 rows, expected one per machine"),
    (lambda d: d["c_p"].__setitem__((1, 3), np.nan), "c_p", r"NaN or Inf \(first at row 2, "
                                                            "column 4"),
    (lambda d: d.update(a_mat=d["a_mat"] + 1e-3j), "a_mat", "complex"),
    (lambda d: d.update(c_v="not a matrix"), "c_v", "not a numeric matrix"),
    (lambda d: d.update(mac_state=d["mac_state"][:, :2]), "mac_state", "expected 3"),
    (lambda d: d["mac_state"].__setitem__((2, 1), 2.5), "mac_state", "positive integers"),
    (lambda d: d["mac_state"].__setitem__((2, 0), 7), "mac_state", "count 1, 2"),
    (lambda d: d["mac_state"].__setitem__((3, 1), 3), "mac_state", "twice"),
    (lambda d: d.update(d_pvr=np.zeros((3, 2))), "d_pvr", "feedthrough=False"),
])
def test_pst_errors_name_file_and_variable(tmp_path, mutate, field, message):
    data = _pst_two_machine()
    mutate(data)
    p = _save(tmp_path, "bad.mat", data)
    with pytest.raises(ModelError, match=message) as info:
        load_pst(p)
    assert info.value.source == str(p) and info.value.field == field
    assert str(p) in str(info.value) and f"field '{field}'" in str(info.value)


def test_pst_explicit_group_missing_or_wrong_prefix(tmp_path):
    p = _save(tmp_path, "two.mat", _pst_two_machine())
    with pytest.raises(ModelError, match="field 'b_pr': variable missing"):
        load_pst(p, inputs=["b_vr", "b_pr"])
    with pytest.raises(ModelError, match="'c_spd' is not a b_"):
        load_pst(p, inputs=["c_spd"])


def test_unreadable_files(tmp_path):
    with pytest.raises(ModelError, match="file does not exist"):
        load_pst(tmp_path / "nope.mat")
    junk = tmp_path / "junk.mat"
    junk.write_text("this is not a MAT-file at all\n" * 20)
    with pytest.raises(ModelError, match="junk.mat: not a readable MATLAB .mat file"):
        load_compleib(junk)
    # a MATLAB v7.3 (HDF5) header: 116 text bytes, 8 subsystem bytes, version 0x0200, 'IM'
    v73 = tmp_path / "v73.mat"
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5"
    v73.write_bytes(text.ljust(116, b" ") + b"\0" * 8 + struct.pack("<H", 0x0200) + b"IM"
                    + b"\0" * 512)
    with pytest.raises(ModelError, match=r"v7.3 \(HDF5\).*-v7"):
        load_pst(v73)


# -------------------------------------------------------------------------------- COMPleib


def _sof_blocks(seed=0, nx=5, nw=3, nu=2, nz=4, ny=2):
    rng = np.random.default_rng(seed)
    return {"A": rng.standard_normal((nx, nx)), "B1": rng.standard_normal((nx, nw)),
            "B": rng.standard_normal((nx, nu)), "C1": rng.standard_normal((nz, nx)),
            "C": rng.standard_normal((ny, nx)), "D11": rng.standard_normal((nz, nw)),
            "D12": rng.standard_normal((nz, nu)), "D21": rng.standard_normal((ny, nw)),
            "nx": float(nx), "nw": float(nw), "nu": float(nu), "nz": float(nz),
            "ny": float(ny)}


def test_compleib_blocks_names_and_response(tmp_path):
    d = _sof_blocks()
    gp = load_compleib(_save(tmp_path, "AC99.mat", d))
    assert gp.name == "AC99"
    assert gp.exogenous == ("w1", "w2", "w3") and gp.controls == ("u1", "u2")
    assert gp.performance == ("z1", "z2", "z3", "z4") and gp.measurements == ("y1", "y2")
    for ours, theirs in [("B1", "B1"), ("B2", "B"), ("C1", "C1"), ("C2", "C"), ("D11", "D11"),
                         ("D12", "D12"), ("D21", "D21")]:
        np.testing.assert_array_equal(getattr(gp, ours), d[theirs])
    np.testing.assert_array_equal(gp.D22, np.zeros((2, 2)))
    P = control.ss(d["A"], np.hstack([d["B1"], d["B"]]), np.vstack([d["C1"], d["C"]]),
                   np.block([[d["D11"], d["D12"]], [d["D21"], np.zeros((2, 2))]]))
    ref = _fr(P)
    np.testing.assert_allclose(_fr(gp.to_control()), ref, rtol=1e-12,
                               atol=1e-12 * np.abs(ref).max())
    # closed loop u = K y (COMPleib's sign): T_zw from python-control's lft vs the formula
    K = np.array([[0.3, -0.2], [0.1, 0.4]])
    T = gp.to_control().lft(control.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), K),
                            nu=2, ny=2)
    Acl = d["A"] + d["B"] @ K @ d["C"]
    Bcl = d["B1"] + d["B"] @ K @ d["D21"]
    Ccl = d["C1"] + d["D12"] @ K @ d["C"]
    Dcl = d["D11"] + d["D12"] @ K @ d["D21"]
    ref = _fr(control.ss(Acl, Bcl, Ccl, Dcl))
    np.testing.assert_allclose(_fr(T), ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())


def test_compleib_optional_d22(tmp_path):
    d = _sof_blocks()
    d["D22"] = np.array([[0.5, 0.0], [0.0, -0.25]])
    gp = load_compleib(_save(tmp_path, "d22.mat", d))
    np.testing.assert_array_equal(gp.D22, d["D22"])


@pytest.mark.parametrize("mutate, field, message", [
    (lambda d: d.pop("D21"), "D21", "variable missing"),
    (lambda d: d.pop("B"), "B", "variable missing"),
    (lambda d: d.update(A=d["A"][:4]), "A", "must be square"),
    (lambda d: d.update(B=d["B"][:4]), "B", "has shape 4x2, expected 5x2"),
    (lambda d: d.update(C1=d["C1"][:, :3]), "C1", "has shape 4x3, expected 4x5"),
    (lambda d: d.update(D12=d["D12"][:, :1]), "D12", "has shape 4x1, expected 4x2"),
    (lambda d: d.update(D22=np.zeros((2, 3))), "D22", "has shape 2x3, expected 2x2"),
    (lambda d: d["C"].__setitem__((0, 0), np.inf), "C", "NaN or Inf"),
    (lambda d: d.update(B1=d["B1"] * (1 + 1j)), "B1", "complex"),
    (lambda d: d.update(nx=6.0), "nx", r"is \[6.0\] but the matrices give 5"),
])
def test_compleib_errors_name_file_and_variable(tmp_path, mutate, field, message):
    d = _sof_blocks()
    mutate(d)
    p = _save(tmp_path, "bad.mat", d)
    with pytest.raises(ModelError, match=message) as info:
        load_compleib(p)
    assert info.value.source == str(p) and info.value.field == field
