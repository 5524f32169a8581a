"""The fused, compiled objective kernel (hinf_opt.compile.fused) against the CasADi MX rows it replaces
and against python-control.

The kernel applies the MX rows' element-wise operations in the same order, so the candidate
outputs (objective, norm values, controller matrices) are expected bit for bit; the tests allow
1e-12 relative.  Jacobians come from CasADi's reverse mode on the per-frequency SX kernel
instead of the MX graph's, so they agree to rounding (1e-10 relative to the largest entry);
against central differences (h = 1e-6) 1e-5.  Against python-control's LFT and frequency
response: 1e-9 relative (both exact formulas in double precision on well-conditioned random
systems, as tests/test_modelling.py).
"""

import casadi as ca
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt import config
from hinf_opt.compile import fused
from hinf_opt.model.structures import Fixed, LeadLag, Polynomial, StateSpaceFixedOrder, StaticGain
from test_modelling import W, random_gp, reference_sigma

pytestmark = pytest.mark.skipif(fused.jit_mode() == "0", reason="HINF_OPT_JIT=0")


@pytest.fixture(autouse=True)
def _always_compile(monkeypatch):
    """These tests are about the compiled kernel: compile it whatever the problem's size."""
    monkeypatch.setitem(config.defaults, "jit", "1")


def compiled(prob):
    fz = fused.get(prob)
    if fz is None:
        pytest.skip(f"no compiled kernel: {fused.status()}")
    return fz


def mx_outputs(prob, U):
    """The MX route: CasADi's map of objective, norms and vec(Ak, Bk, Ck, Dk)."""
    return np.asarray(prob._batch.batch_map(U.shape[0])(U.T)).T


def check_against_mx(prob, U):
    fz = compiled(prob)
    out, loops = fz.batch(U)
    ref = mx_outputs(prob, U)
    np.testing.assert_allclose(out[:, :ref.shape[1]], ref, rtol=1e-12, atol=0)
    for mi, A in loops.items():  # the loop matrices against the MX loop-matrix function
        m = prob.models[mi]
        for j in range(min(5, U.shape[0])):
            a = np.asarray(prob.a_loop[m.name](U[j])).reshape(A.shape[1:], order="F")
            np.testing.assert_allclose(A[j], a, rtol=1e-12, atol=1e-12 * np.max(np.abs(a)))
    u = U[0]
    np.testing.assert_allclose(fz.rows(u), np.asarray(prob.sigma2(u)).ravel(), rtol=1e-12,
                               atol=0)
    idx = np.unique(np.r_[0, prob.n_sigma - 1, np.arange(0, prob.n_sigma, 7)])
    s2, J = fz.rows_jac(u, idx)
    rows = ca.vec(prob._objective_rows)
    Jmx = np.asarray(ca.Function("J", [prob.symbolic.u], [ca.jacobian(rows, prob.symbolic.u)])(u))
    np.testing.assert_allclose(s2, fz.rows(u, idx), rtol=1e-12, atol=0)
    assert np.max(np.abs(J - Jmx[idx])) <= 1e-10 * np.max(np.abs(Jmx[idx]))
    f, g = fz.value_and_grad(u)
    fr, gr = (np.asarray(x).ravel() for x in prob.value_and_grad(u))
    assert f == pytest.approx(fr[0], rel=1e-12)
    assert np.max(np.abs(g - gr)) <= 1e-10 * np.max(np.abs(gr))
    return fz


@pytest.mark.parametrize("name", ["smib", "wscc_3m9b",
                                  pytest.param("eskom_2pss", marks=pytest.mark.slow),
                                  pytest.param("eskom_pss_gov", marks=pytest.mark.slow),
                                  "ch3_siso"])
def test_thesis_cases_match_mx_rows(all_cases, name):
    case = all_cases[name]
    for v in case.variants():
        prob = case.problem(v)
        U = np.random.default_rng(5).uniform(size=(12, prob.n_params))
        check_against_mx(prob, U)


@pytest.mark.slow  # quick tier under 2 minutes: moved to the slow tier
def test_thesis_evaluations_unchanged(all_cases):
    """Objective and controller poles of whole candidates: compiled route vs the MX route
    (HINF_OPT_JIT=0's), 1e-12 relative (bit for bit in fact).  Min damping, largest real part
    and violation come from eigenvalues of loop matrices that the compiled route assembles in C
    (no FMA) where numpy's matmul uses OpenBLAS (FMA): entries differ in the last bit, the
    eigenvalues by about cond x 1e-16 (observed up to 1.5e-12 relative, 2e-13 absolute, on
    the thesis cases): 1e-10 relative, 1e-13 absolute."""
    rng = np.random.default_rng(7)
    for name in ("smib", "wscc_3m9b", "eskom_2pss"):
        case = all_cases[name]
        p1, p2 = case.problem(), case.problem()
        compiled(p1)
        fused.disable(p2)
        U = rng.uniform(size=(40, p1.n_params))
        a, b = p1.evaluate_unit_batch(U), p2.evaluate_unit_batch(U)
        for k in ("objective", "controller_max_real"):
            np.testing.assert_allclose(a[k], b[k], rtol=1e-12, atol=0, err_msg=k)
        for k in ("min_damping", "violation", "max_real"):
            np.testing.assert_allclose(a[k], b[k], rtol=1e-10, atol=1e-13, err_msg=k)


def structures_problem(d22):
    gp = random_gp(31, n=7, nw=3, nz=4, nu=4, ny=4, d22=d22)
    ys, us = gp.measurements, gp.controls
    import control

    ssb = {n: (-2.0, 2.0) for n in StateSpaceFixedOrder(2, 1, 1).names}
    ssb.update({"A1_1": (-3.0, -1.0), "A2_2": (-3.0, -1.0)})
    loops = [ho.Loop(ys[0], us[0], "poly", Polynomial(2, 2, k=(0.1, 1), a1=(0.5, 2),
                                                     a2=(0.5, 2), b1=(1, 3), b2=(0.5, 2))),
             ho.Loop(ys[1], us[1], "ll", LeadLag(stages=1, washout=5.0, T1=(0.05, 2),
                                                 T2=(0.05, 2), kG=(0.1, 2))),
             ho.Loop([ys[2]], [us[2]], "ss", StateSpaceFixedOrder(2, 1, 1, **ssb)),
             ho.Loop(ys[3], us[3], "fixed", Fixed(control.tf([1.0], [0.5, 1.0])))]
    return gp, loops


@pytest.mark.parametrize("d22", [pytest.param(False, marks=pytest.mark.slow),
                                 pytest.param(True, marks=pytest.mark.slow)])
def test_structures_and_channels_against_python_control(d22):
    """Polynomial, lead-lag, state-space and fixed loops; 1x1, 2x1, 1x3 and 2x2 channels (the
    closed form), a weighted term, a norm constraint: compiled rows vs python-control."""
    gp, loops = structures_problem(d22)
    terms = [ho.Hinf(["w1"], ["z1"], grid=W), ho.Hinf(["w1"], ["z2", "z3"], grid=W[::2]),
             ho.Hinf(["w1", "w2", "w3"], ["z4"], grid=W, weight=0.5),
             ho.Hinf(["w2", "w3"], ["z1", "z4"], grid=W)]
    prob = ho.Problem(gp, loops, objective=terms,
                      constraints=[ho.Hinf(["w1"], ["z4"], grid=W) <= 50.0])
    rng = np.random.default_rng(2)
    U = rng.uniform(0.1, 0.9, size=(6, prob.n_params))
    fz = check_against_mx(prob, U)
    out, _ = fz.batch(U)
    for j in range(3):
        theta = prob.from_unit(U[j])
        Ks = prob.controllers(theta)
        refs = []
        for t in terms:
            s, _ = reference_sigma(gp, loops, Ks, t.inputs, t.outputs, w=t.grid)
            refs.append(t.weight * s)
        rows = np.sqrt(fz.rows(U[j]))
        np.testing.assert_allclose(rows, np.concatenate(refs), rtol=1e-9)
        assert out[j, 0] == pytest.approx(max(r.max() for r in refs), rel=1e-9)
        s, _ = reference_sigma(gp, loops, Ks, ["w1"], ["z4"])
        assert out[j, 1] == pytest.approx(s.max(), rel=1e-9)


def test_rows_jacobian_against_finite_differences():
    gp, loops = structures_problem(True)
    prob = ho.Problem(gp, loops, objective=[ho.Hinf(["w1", "w2"], ["z1", "z2"], grid=W)])
    fz = compiled(prob)
    u0 = np.random.default_rng(9).uniform(0.2, 0.8, prob.n_params)
    idx = np.arange(0, prob.n_sigma, 3)
    _, J = fz.rows_jac(u0, idx)
    h = 1e-6
    Jfd = np.column_stack([(fz.rows(u0 + h * e, idx) - fz.rows(u0 - h * e, idx)) / (2 * h)
                           for e in np.eye(prob.n_params)])
    assert np.max(np.abs(J - Jfd)) <= 1e-5 * np.max(np.abs(J))


def test_wide_channels_keep_the_mx_rows():
    """A 3x3 channel has no fused form: the problem keeps the MX rows (compiled SVD)."""
    gp = random_gp(11, n=7, nw=4, nz=5, nu=4, ny=4)
    loops = [ho.Loop(y, u, f"K{i}", StaticGain(1, 1))
             for i, (y, u) in enumerate(zip(gp.measurements, gp.controls))]
    prob = ho.Problem(gp, loops, objective=ho.Hinf(gp.exogenous[:3], gp.performance[:3], grid=W))
    assert fused.get(prob) is None and "fused form" in fused.status()
    r = prob.evaluate_unit_batch(np.full((3, prob.n_params), 0.5))
    assert np.all(np.isfinite(r["objective"]))


def test_private_build_directory(tmp_path, monkeypatch):
    """Nothing is written outside a private temporary directory, which is removed."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    gp, loops = structures_problem(False)
    prob = ho.Problem(gp, loops, objective=[ho.Hinf(["w1"], ["z1"], grid=W)])
    compiled(prob)
    assert list(tmp_path.iterdir()) == []


def test_large_plant_response_by_schur_form():
    """Above 64 states `freqresp` goes through one Schur form (triangular solves per
    frequency); it must agree with the LU route (both backward stable; the random stable A is
    well conditioned on the grid, observed 5e-14): 1e-10 relative, and the chunks respect the
    memory budget."""
    from hinf_opt.model.systems import freqresp, _freqresp_chunks, _freqresp_schur

    rng = np.random.default_rng(1)
    n = 80
    A = rng.standard_normal((n, n)) / np.sqrt(n) - 1.5 * np.eye(n)
    B, C, D = (rng.standard_normal(s) for s in ((n, 3), (4, n), (4, 3)))
    w = np.logspace(-1, 2, 300)
    ref = _freqresp_chunks(A, B, C, D, w, 32)
    np.testing.assert_allclose(freqresp(A, B, C, D, w), ref, rtol=1e-10)
    np.testing.assert_allclose(_freqresp_schur(A, B, C, D, w, budget=2e5), ref, rtol=1e-10)


def test_a_hanging_or_failing_compiler_ends_in_the_mx_rows_once(tmp_path, monkeypatch):
    """A compiler that hangs is stopped after COMPILE_TIMEOUT and the problem keeps the MX rows
    (no second attempt for that problem); a failing one likewise; results are the MX route's.
    No clock: the hanging compiler sleeps 30 s, so "TimeoutExpired" in the status (not the
    "failed" of a compiler that ended without output) says the timeout stopped it."""
    started = tmp_path / "started"
    hang = tmp_path / "hang-cc"
    hang.write_text(f"#!/bin/sh\necho $$ >> '{started}'\nsleep 30\n")
    hang.chmod(0o755)
    monkeypatch.setitem(config.defaults, "jit", "1")
    monkeypatch.setattr(fused, "COMPILE_TIMEOUT", 1)
    gp, loops = structures_problem(False)
    for cc, why in ((str(hang), "TimeoutExpired"), ("false", "failed")):
        monkeypatch.setenv("CC", cc)
        prob = ho.Problem(gp, loops, objective=[ho.Hinf(["w1"], ["z1"], grid=W)])
        U = np.random.default_rng(4).uniform(0.2, 0.8, size=(8, prob.n_params))
        assert fused.get(prob) is None and why in fused.status()
        assert fused.get(prob) is None  # remembered: no second attempt
        ref = ho.Problem(gp, loops, objective=[ho.Hinf(["w1"], ["z1"], grid=W)])
        fused.disable(ref)
        np.testing.assert_array_equal(prob.evaluate_unit_batch(U)["objective"],
                                      ref.evaluate_unit_batch(U)["objective"])
    assert len(started.read_text().split()) == 1  # the hanging compiler ran, once
