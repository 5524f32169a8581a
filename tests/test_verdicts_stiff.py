"""Verdicts (feasible, exact norm) on stiff controllers and badly scaled plants, against
python-control's own interconnection of the matrices and two norm computations of our own
(tests/independent.py: a refined dense sweep and a Hamiltonian bisection, no ab13dd).

A companion-form controller (MATLAB tf2ss, the structures' realisation) with coefficients
from 1e-6 to 1e13 makes the closed loop's ||A||_1 reach 1e13-1e15 where its balanced norm is
1e3: a tolerance of 100 eps ||A||_1 counted a pole at -0.1 as on the imaginary axis, and 70 of
the 100 ch. 3 runs of the committed benchmark were reported infeasible with an infinite norm.

Tolerances: the exact norm 1e-6 relative (ab13dd's tolerance is 1e-10; the reference's two
methods agree to 1e-7); the verdict is compared where python-control's largest pole real
part is not within 1e-6 relative of the stability margin.
"""

import math

import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.model.structures import Polynomial, StaticGain
from independent import closed_loop, hinf_reference, poles



def _ch3_designs():
    """The three stable ch3_siso designs (pbil, cmaes, de, seed 0) of the benchmark run
    committed on 2026-12-16, kept in tests/data (the committed results are made again)."""
    import json
    from pathlib import Path

    data = json.loads((Path(__file__).resolve().parent / "data" / "ch3_designs.json")
                      .read_text())
    return [(solver, theta) for solver, theta in data["designs"]]


def _gzp_tf(theta):
    """GainZerosPoles(5, 1, 6, 1)'s transfer function from its roots (numpy.poly)."""
    th = np.asarray(theta, float)
    k, z, zr, zi, p, pr, pi = th[0], th[1:6], th[6], th[7], th[8:14], th[14], th[15]
    num = k * np.poly(np.concatenate([-z, [-zr + 1j * zi, -zr - 1j * zi]])).real
    den = np.poly(np.concatenate([-p, [-pr + 1j * pi, -pr - 1j * pi]])).real
    return control.tf(num, den)


def test_ch3_stable_designs_are_feasible_with_the_reference_norm():
    prob = ho.cases.load("ch3_siso").problem("thesis")
    t = prob.objective_terms[0]
    designs = _ch3_designs()
    assert len(designs) == 3
    for solver, theta in designs:
        K = _gzp_tf(theta)
        T = closed_loop(prob.plants[prob.model_names[0]], prob.loops, [K], t.inputs, t.outputs)
        assert np.max(poles(T).real) < -0.05  # stable (its slowest pole: -0.1, a weight's)
        ref, _ = hinf_reference(T)
        rep = prob.report(theta)
        assert math.isfinite(rep["hinf_exact"]), (solver, rep["unmet"])
        assert rep["hinf_exact"] == pytest.approx(ref, rel=1e-6)
        assert rep["feasible"], (solver, rep["unmet"])
        assert rep["certification"]["terms"][0]["status"] == "ok"


def _stiff_case(seed):
    """A random stable SISO plant with its states scaled by 10^U(-4, 4) (same transfer
    function) in a mixed-sensitivity plant, and a Polynomial controller of order 3 to 6 whose
    real roots lie within half a decade of 10^-2.5..10^-1.5 or 10^1.5..10^2.5 (companion
    coefficients from 1e-15 to 1e15)."""
    rng = np.random.default_rng([seed, 19])
    n = int(rng.integers(2, 6))
    A0 = rng.standard_normal((n, n))
    A0 -= (np.max(np.linalg.eigvals(A0).real) + rng.uniform(0.2, 1.0)) * np.eye(n)
    S = np.diag(10.0 ** rng.uniform(-4, 4, n))
    Si = np.linalg.inv(S)
    G = control.ss(Si @ A0 @ S, Si @ rng.standard_normal((n, 1)),
                   rng.standard_normal((1, n)) @ S, np.zeros((1, 1)))
    gp = ho.augment(G, W1=control.tf([0.5, 0.5], [1.0, 1e-3]), W3=0.1)
    m = int(rng.integers(0, 4))
    nk = int(rng.integers(max(m, 3), 7))
    c = 10.0 ** (rng.choice([-1, 1]) * rng.uniform(1.5, 2.5))  # slow or fast roots
    zeros = -c * 10.0 ** rng.uniform(-0.5, 0.5, m)
    polesk = -c * 10.0 ** rng.uniform(-0.5, 0.5, nk)
    a, b = np.atleast_1d(np.poly(zeros)), np.poly(polesk)
    k = float(rng.choice([-1, 1]) * 10.0 ** rng.uniform(-3, 1))
    s = Polynomial(m, nk, **({"a": (0.0, 1e20)} if m else {}), b=(0.0, 1e20),
                   k=(-100.0, 100.0))
    loop = ho.Loop("e1", gp.controls[0], "K", s)
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1", "z2"],
                                                   grid=np.logspace(-3, 3, 200)),
                      constraints=[ho.Stable(1e-6), ho.ControllerStable(None)])
    theta = np.concatenate([[k], a[1:], b[1:]])
    return gp, loop, prob, theta, control.tf(k * a, b)


def test_stiff_controllers_and_badly_scaled_plants_against_python_control():
    stable = unstable = 0
    spread = []
    for seed in range(16):
        gp, loop, prob, theta, K = _stiff_case(seed)
        coef = np.abs(np.asarray(K.den[0][0]))
        spread.append(coef.max() / coef.min())
        T = closed_loop(gp, [loop], [K], ["w1"], ["z1", "z2"])
        lam = poles(T)
        worst = float(np.max(lam.real))
        if abs(worst + 1e-6) <= 1e-6 * max(1.0, abs(lam[np.argmax(lam.real)])):
            continue  # at the stability margin: no verdict to compare
        ref, _ = hinf_reference(T)
        rep = prob.report(theta)
        ok = worst < -1e-6
        assert rep["feasible"] == ok, (seed, worst, rep["unmet"])
        if ok:
            stable += 1
            assert rep["hinf_exact"] == pytest.approx(ref, rel=1e-6), seed
        else:
            unstable += 1
            assert rep["hinf_exact"] == math.inf, seed
    assert min(spread) > 1e3 and max(spread) > 1e12  # stiff companion forms
    assert stable >= 5 and unstable >= 3, (stable, unstable)


def _decoupled():
    """Two plants that share nothing: loop 1 (y1 -> u1) on a stable first-order lag that the
    channel w1 -> z1 sees, loop 2 (y2 -> u2) on an unstable mode (+1) the channel never
    sees."""
    A = np.diag([-1.0, 1.0])
    B = np.array([[1.0, 1.0, 0.0], [0.0, 0.0, 1.0]])   # [w1, u1, u2]
    C = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])  # [z1, y1, y2]
    D = np.zeros((3, 3))
    gp = ho.GeneralizedPlant(A, B, C, D, 1, 1, exogenous=("w1",), controls=("u1", "u2"),
                             performance=("z1",), measurements=("y1", "y2"))
    loops = [ho.Loop("y1", "u1", "K1", StaticGain(1, 1, D=(-5, 5))),
             ho.Loop("y2", "u2", "K2", StaticGain(1, 1, D=(-5, 5)))]
    return gp, loops


def test_an_unstable_mode_the_channel_does_not_see_makes_the_norm_infinite():
    gp, loops = _decoupled()
    prob = ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1"], grid=np.logspace(-2, 2, 50)),
                      constraints=[ho.Stable(1e-6)])
    assert not prob.excluded_fixed  # loop 2 moves the unstable mode: nothing is fixed
    bad = [-0.5, 0.5]  # loop 2's gain +0.5 leaves the mode at +1.5
    T = closed_loop(gp, loops, [np.array([[v]]) for v in bad])
    assert np.max(poles(T).real) == pytest.approx(1.5)
    rep = prob.report(bad)
    assert not rep["feasible"]
    assert rep["hinf_exact"] == math.inf and rep["hinf_band"] == math.inf
    assert rep["certification"]["terms"][0]["status"] == "unstable"
    good = [-0.5, -3.0]  # mode at -2: stable; the channel's norm is 1/1.5
    T = closed_loop(gp, loops, [np.array([[v]]) for v in good], ["w1"], ["z1"])
    ref, _ = hinf_reference(T)
    rep = prob.report(good)
    assert rep["feasible"] and rep["hinf_exact"] == pytest.approx(ref, rel=1e-9)
    assert ref == pytest.approx(1 / 1.5, rel=1e-9)


def test_an_ipopt_status_never_claims_feasibility_the_verdict_denies():
    """A fixed mode excluded from the stability constraint but seen by the objective channel:
    every design is feasible by the sampled constraints and the sampled objective is finite,
    but the exact norm is infinite, so the verdict is infeasible; the status must say so."""
    A = np.diag([-1.0, 0.5])  # the mode +0.5: excited by w1, seen by z1, not reached by u1
    B = np.array([[1.0, 1.0], [1.0, 0.0]])  # [w1, u1]
    C = np.array([[1.0, 1.0], [1.0, 1.0]])  # [z1, y1]
    c, s = np.cos(0.5), np.sin(0.5)  # rotated: no sparsity tells the mode apart
    Q = np.array([[c, -s], [s, c]])
    gp = ho.GeneralizedPlant(Q @ A @ Q.T, Q @ B, C @ Q.T, np.zeros((2, 2)), 1, 1)
    loop = ho.Loop("y1", "u1", "K", StaticGain(1, 1, D=(-5, 5)))
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1"], grid=np.logspace(-2, 2, 40)),
                      constraints=[ho.Stable(1e-6, exclude_fixed=True)])
    assert [f["kind"] for f in prob.excluded_fixed] == ["uncontrollable"]
    r = ho.IpoptMultistart(starts=2, seed=0, processes=1).solve(prob)
    assert all(h["feasible"] for h in r.history)  # the solver's own (sampled) check
    assert not r.feasible and r.hinf_exact == math.inf
    assert r.status == "infeasible"
    assert not r.status.startswith("feasible") and r.status not in ("success", "acceptable")


def test_a_nearly_hidden_stable_mode_stays_in_the_exact_norm():
    """Only the excluded modes on the axis are split off a channel for its exact norm.  The
    channel w1 -> z1 is 1e-3/(s + 1) + 1e-5/(s + 0.1) (norm 1.1e-3, at DC) beside a reference
    mode at 0 it cannot see; the mode at -0.1 has a PBH measure of 1e-8 (its output row is
    1e-8 of the other's) yet gives 1/11 of the norm.  Splitting off every mode the PBH test
    calls hidden gave 1.0e-3 (on the four-machine example: 2.2e-6 above python-control's
    norm, washout modes of measure 1e-8 split off)."""
    A = np.diag([0.0, -1.0, -0.1, -2.0])
    B = np.array([[1.0, 0.0], [1e-3, 0.0], [1e3, 0.0], [0.0, 1.0]])  # [w1, u1]
    C = np.array([[0.0, 1.0, 1e-8, 0.0], [0.0, 0.0, 0.0, 1.0]])      # [z1, y1]
    Q, _ = np.linalg.qr(np.random.default_rng(0).standard_normal((4, 4)))  # no sparsity
    gp = ho.GeneralizedPlant(Q @ A @ Q.T, Q @ B, C @ Q.T, np.zeros((2, 2)), 1, 1)
    loop = ho.Loop("y1", "u1", "K", StaticGain(1, 1, D=(-1, 1)))
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1"], grid=np.logspace(-2, 2, 40)),
                      constraints=[ho.Stable(1e-6, exclude_fixed=True)])
    (f,) = prob.excluded_fixed
    assert abs(complex(*f["eigenvalue"])) < 1e-12
    T = closed_loop(gp, [loop], [np.array([[0.5]])], ["w1"], ["z1"])
    dc = np.abs(np.asarray(T(1e-9j))).item()
    assert dc == pytest.approx(1.1e-3, rel=1e-6)
    rep = prob.report([0.5])
    assert rep["feasible"] and rep["hinf_exact"] == pytest.approx(dc, rel=1e-6)
