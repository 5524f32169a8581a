"""The examples in examples/ solved end to end and checked independently with python-control.

Four machines: the tuned PSS set is closed around each operating point's plant with
python-control (`lft` of the generalised plant with the block-diagonal controller); its
eigenvalues must be strictly stable apart from the reference mode (within 1e-9 of 0), the modes
in the band must have damping >= 0.15 (1e-6 tolerance, the feasibility tolerance), and the
norm from python-control's frequency response (dense grid + 1-D refinement of the peak; slycot's
ab13dd, which our reports use, is not involved) must equal the result's `hinf_exact` to 1e-6.
SOF: the closed loop A + B2 K C2 (python-control `feedback`) is stable for both solvers.
"""

import sys
from pathlib import Path

import control
import numpy as np
import pytest

import hinf_opt as ho

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
sys.path.insert(0, str(EXAMPLES))

pytestmark = pytest.mark.skipif(not EXAMPLES.is_dir(), reason="examples/ not in this checkout")


def sampled_peak(sys, lo=-3.0, hi=3.0, n=20000):
    """The H-infinity norm by python-control's frequency response: a dense log grid, then a
    bounded 1-D maximisation around the best point (independent of slycot's ab13dd, and
    unaffected by modes the channel cannot see, such as the reference mode)."""
    from scipy.optimize import minimize_scalar

    def smax(lw):
        H = sys.frequency_response(np.atleast_1d(10.0 ** lw)).frdata[:, :, 0]
        return np.linalg.svd(H, compute_uv=False)[0]

    w = np.logspace(lo, hi, n)
    H = np.moveaxis(sys.frequency_response(w).frdata, -1, 0)
    s = np.linalg.svd(H, compute_uv=False)[:, 0]
    k = int(np.argmax(s))
    a, b = np.log10(w[max(k - 1, 0)]), np.log10(w[min(k + 1, n - 1)])
    r = minimize_scalar(lambda x: -smax(x), bounds=(a, b), method="bounded",
                        options={"xatol": 1e-10})
    return max(s[k], -r.fun)


def closed_loop_with_control(gp, loops, controllers):
    S_y = np.zeros((len(loops), gp.n_y))
    S_u = np.zeros((gp.n_u, len(loops)))
    for i, lp in enumerate(loops):
        S_y[i, gp.measurements.index(lp.measurements[0])] = 1
        S_u[gp.controls.index(lp.controls[0]), i] = 1
    P = control.ss(gp.A, np.hstack([gp.B1, gp.B2 @ S_u]), np.vstack([gp.C1, S_y @ gp.C2]),
                   np.block([[gp.D11, gp.D12 @ S_u], [S_y @ gp.D21, S_y @ gp.D22 @ S_u]]))
    K = control.append(*[control.ss(k) for k in controllers])
    return P.lft(K, len(loops), len(loops))


@pytest.mark.slow
def test_four_machine_example_checked_with_python_control():
    import four_machine

    prob = four_machine.build(grid_points=150)
    sqp = ho.IpoptMultistart(starts=2, seed=1).solve(prob)
    ga = ho.PBIL.hybrid(population=16, generations=12, seed=1, progress=False,
                        polish_starts=0).solve(prob)
    for r in (sqp, ga):
        assert r.feasible, r.unmet
        assert len(r.fixed_modes) == 2 and all(f["kind"] == "unobservable"
                                               for f in r.fixed_modes)
        norms = []
        for gp in prob.plants.values():
            T = closed_loop_with_control(gp, prob.loops, r.transfer_functions())
            lam = np.linalg.eigvals(T.A)
            ref = lam[np.argmin(np.abs(lam))]
            assert abs(ref) < 1e-9  # the reference mode, untouched by every PSS
            rest = np.delete(lam, np.argmin(np.abs(lam)))
            assert np.max(rest.real) < -1e-4 * (1 - 1e-6)
            inband = rest[(np.abs(rest.imag) >= 0.6) & (np.abs(rest.imag) <= 16)]
            assert np.min(-inband.real / np.abs(inband)) >= 0.15 - 1e-6
            iw = [gp.exogenous.index(s) for s in prob.objective_terms[0].inputs]
            iz = [gp.performance.index(s) for s in prob.objective_terms[0].outputs]
            ch = control.ss(T.A, T.B[:, iw], T.C[iz], T.D[np.ix_(iz, iw)])
            norms.append(sampled_peak(ch))
        assert r.hinf_exact == pytest.approx(max(norms), rel=1e-6)
        assert r.models["light"]["hinf_exact"] == pytest.approx(norms[0], rel=1e-6)


@pytest.mark.slow
def test_sof_example_both_solvers_return_a_stable_loop():
    import sof_unstable

    prob = sof_unstable.build(3)
    gp = prob.plants["nominal"]
    assert np.max(np.linalg.eigvals(gp.A).real) > 0  # open-loop unstable
    sqp = ho.IpoptMultistart(starts=3, seed=1).solve(prob)
    ga = ho.PBIL.hybrid(population=20, generations=15, seed=1, progress=False,
                        polish_starts=0).solve(prob)
    for r in (sqp, ga):
        assert r.feasible, r.unmet
        K = np.array(r.controllers[0]["D"])
        P22 = control.ss(gp.A, gp.B2, gp.C2, gp.D22)
        lam = np.linalg.eigvals(control.feedback(P22, K, sign=+1).A)
        assert np.max(lam.real) < -1e-3 * (1 - 1e-6)
        assert np.isfinite(r.hinf_exact)
    # the global search really used negative gains (a log search over [floor, b] could not)
    assert np.any(np.array(ga.controllers[0]["D"]) < 0)
