"""Fuzzing the compiled evaluator against python-control and finite differences.

Random generalised plants (stable and open-loop unstable, SISO and MIMO, 1 to 30 states,
D22 = 0 or not) with random controllers (static gains, first-order lead-lags with
sign-indefinite gain, state-space controllers of order 1 to 3), a random channel (1x1 to 3x3,
so both the closed-form and the compiled-SVD sigma-max paths run).  For each:

* sampled sigma-max per frequency vs python-control's LFT interconnection: 1e-8 relative (both
  exact in double precision; conditioning of random loops costs a few digits at most);
* minimum damping and largest real part of the closed-loop modes (batched path) vs the
  eigenvalues of python-control's closed-loop A: 1e-6, skipped where the eigenproblem is
  ill-conditioned (eigenvector condition number > 1e8: eigenvalues are then only accurate to
  ~1e-8 cond);
* the verdict: feasible iff python-control's closed loop is strictly stable (margin 1e-6),
  skipped within 1e-9 of the boundary;
* the objective gradient vs central differences (h = 1e-6 in unit coordinates): 1e-4 relative,
  where the sampled maximum is unique (gap to the second largest sample > 1e-3 relative).

The quick tier runs 100 examples; the slow tier 1000 (`HINF_OPT_FUZZ` overrides); each asserts
that at least 90 % of its examples were compared and prints the skipped ones by reason (a
"fixed mode" model error is checked by an independent rank test before it counts as a skip).
The largest discrepancies are kept in ``WORST`` and printed at the end of the module (``-s``).
"""

import os

import control
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import hinf_opt as ho
from hinf_opt.model.structures import GainZerosPoles, StateSpaceFixedOrder, StaticGain

WORST = {"sigma": 0.0, "damping": 0.0, "gradient": 0.0, "cases": 0}
SKIPPED: dict = {}  # reason -> count of cases not compared


def _skip(reason):
    SKIPPED[reason] = SKIPPED.get(reason, 0) + 1


def _check_fixed_mode_claim(gp, loops, msg):
    """The mode a "fixed mode" error names is one, by an independent rank test: [A - l I, B2]
    or [A - l I; C2] of the loops' controls / measurements loses rank at it (numpy SVD,
    1e-8 relative after scaling B2's columns and C2's rows to unit length)."""
    import re

    m = re.search(r"fixed mode ([-+0-9.e]+)([-+][0-9.e]+)j", msg)
    assert m, msg
    lam = complex(float(m.group(1)), float(m.group(2)))
    ctrls = [u for lp in loops for u in lp.controls]
    meas = [y for lp in loops for y in lp.measurements]
    B2 = gp.B[:, [gp.n_w + gp.controls.index(u) for u in ctrls]]
    C2 = gp.C[[gp.n_z + gp.measurements.index(y) for y in meas]]
    B2 = B2 / np.maximum(np.linalg.norm(B2, axis=0), 1e-300)
    C2 = C2 / np.maximum(np.linalg.norm(C2, axis=1), 1e-300)[:, None]
    n = gp.A.shape[0]
    M = gp.A - lam * np.eye(n)
    s = np.linalg.norm(gp.A, 2)
    sc = np.linalg.svd(np.hstack([M / s, B2]), compute_uv=False)[-1]
    so = np.linalg.svd(np.vstack([M / s, C2]), compute_uv=False)[-1]
    assert min(sc, so) < 1e-8, (msg, sc, so)
GRID = np.logspace(-1.5, 1.5, 30)


def make_case(seed, n, nw, nz, nu, ny, unstable, d22, kind):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) / np.sqrt(n)
    shift = np.max(np.linalg.eigvals(A).real)
    A -= (shift + (-0.3 if unstable else rng.uniform(0.2, 1.0))) * np.eye(n)
    B = rng.standard_normal((n, nw + nu))
    C = rng.standard_normal((nz + ny, n))
    D = 0.2 * rng.standard_normal((nz + ny, nw + nu))
    if not d22:
        D[nz:, nw:] = 0.0
    else:
        D[nz:, nw:] *= 0.1
    gp = ho.GeneralizedPlant(A, B, C, D, nw, nz)
    if kind == "static":
        s = StaticGain(nu, ny, D=(-1, 1))
        loops = [ho.Loop(gp.measurements, gp.controls, "K", s)]
    elif kind == "leadlag":
        k = min(nu, ny)
        loops = [ho.Loop(gp.measurements[i], gp.controls[i], f"K{i}",
                         GainZerosPoles(real_zeros=1, real_poles=1, k=(-1, 1), z=(0.1, 5),
                                        p=(0.5, 20))) for i in range(k)]
    else:
        order = int(rng.integers(1, 4))
        s = StateSpaceFixedOrder(order, nu, ny, A=(-3, 0.5), B=(-1, 1), C=(-1, 1),
                                 D=(-0.3, 0.3))
        loops = [ho.Loop(gp.measurements, gp.controls, "K", s)]
    return gp, loops, rng


def reference(gp, loops, Ks, ins, outs):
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
    P = control.ss(gp.A, np.hstack([gp.B1, gp.B2 @ S_u]), np.vstack([gp.C1, S_y @ gp.C2]),
                   np.block([[gp.D11, gp.D12 @ S_u], [S_y @ gp.D21, S_y @ gp.D22 @ S_u]]))
    K = Ks[0] if len(Ks) == 1 else control.append(*[control.ss(k) for k in Ks])
    with np.errstate(all="ignore"):
        T = P.lft(control.ss(K), S_u.shape[1], S_y.shape[0])
    H = np.moveaxis(T.frequency_response(GRID).frdata, -1, 0)
    iz = [gp.performance.index(z) for z in outs]
    iw = [gp.exogenous.index(x) for x in ins]
    return np.linalg.svd(H[:, iz][:, :, iw], compute_uv=False)[:, 0], np.asarray(T.A)


def check(seed, n, nw, nz, nu, ny, unstable, d22, kind, cw, cz):
    gp, loops, rng = make_case(seed, n, nw, nz, nu, ny, unstable, d22, kind)
    ins, outs = list(gp.exogenous[:cw]), list(gp.performance[:cz])
    try:
        prob = ho.Problem(gp, loops, objective=ho.Hinf(ins, outs, grid=GRID),
                          constraints=[ho.Stable(1e-6), ho.ControllerStable(None)])
    except ho.ModelError as exc:  # a fixed unstable mode: a stated model error, checked
        assert "fixed mode" in str(exc)
        _check_fixed_mode_claim(gp, loops, str(exc))
        _skip("a fixed unstable mode (confirmed by the rank test)")
        return
    u = rng.uniform(0.05, 0.95, prob.n_params)
    theta = prob.from_unit(u)
    Ks = prob.controllers(theta)
    ref, Acl = reference(gp, loops, Ks, ins, outs)
    ours = prob.sigma_rows(theta)[0]
    if not np.all(np.isfinite(ref)) or np.max(ref) > 1e8:
        _skip("a near-singular loop (sigma > 1e8)")
        return  # nothing meaningful to compare
    err = np.max(np.abs(ours - ref) / np.maximum(ref, 1e-12 * ref.max()))
    WORST["sigma"] = max(WORST["sigma"], err)
    assert err < 1e-8
    # modes: batched path vs python-control's closed-loop eigenvalues
    r = prob.evaluate_unit_batch(u[None])
    lam, V = np.linalg.eig(Acl)
    cond = np.linalg.cond(V) if lam.size else 1.0
    if cond < 1e8 and lam.size:
        zeta = -lam.real / np.maximum(np.abs(lam), 1e-300)
        dz = abs(r["min_damping"][0] - np.min(zeta))
        dr = abs(r["max_real"][0] - np.max(lam.real)) / max(1.0, np.max(np.abs(lam)))
        WORST["damping"] = max(WORST["damping"], dz, dr)
        assert dz < 1e-6 and dr < 1e-6
        edge = abs(np.max(lam.real) + 1e-6)
        if edge > 1e-9:
            assert prob.evaluate(theta).feasible == bool(np.max(lam.real) < -1e-6)
    # gradient where the sampled max is unique
    srt = np.sort(ours)
    if srt.size > 1 and srt[-1] - srt[-2] > 1e-3 * srt[-1] and 0.1 < u.min() and u.max() < 0.9:
        f, g = (np.asarray(x).ravel() for x in prob.value_and_grad(u))
        h = 1e-6
        fd = np.array([(float(prob.objective_fn(u + h * e)) -
                        float(prob.objective_fn(u - h * e))) / (2 * h) for e in np.eye(u.size)])
        scale = max(np.max(np.abs(fd)), 1e-8 * abs(f[0]))
        gerr = np.max(np.abs(g - fd)) / scale
        WORST["gradient"] = max(WORST["gradient"], gerr)
        assert gerr < 1e-4
    WORST["cases"] += 1


CASE = dict(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), nw=st.integers(1, 3),
            nz=st.integers(1, 3), nu=st.integers(1, 3), ny=st.integers(1, 3),
            unstable=st.booleans(), d22=st.booleans(),
            kind=st.sampled_from(["static", "leadlag", "statespace"]),
            cw=st.integers(1, 3), cz=st.integers(1, 3))


def _run(**kw):
    kw["cw"] = min(kw["cw"], kw["nw"])
    kw["cz"] = min(kw["cz"], kw["nz"])
    check(**kw)


QUICK = int(os.environ.get("HINF_OPT_FUZZ", "100"))
FULL = int(os.environ.get("HINF_OPT_FUZZ", "1000"))


def _fuzz(n_examples):
    """Run ``n_examples`` hypothesis examples; assert that at least 90 % were compared (a
    detector that flags too much would otherwise empty the test silently) and report the
    skipped ones by reason."""
    before, skipped0 = WORST["cases"], dict(SKIPPED)

    @settings(max_examples=n_examples, deadline=None, suppress_health_check=list(HealthCheck))
    @given(**CASE)
    def run(**kw):
        _run(**kw)

    run()
    compared = WORST["cases"] - before
    skipped = {k: v - skipped0.get(k, 0) for k, v in SKIPPED.items() if v > skipped0.get(k, 0)}
    print(f"\nfuzz: {compared} of {compared + sum(skipped.values())} cases compared; skipped: "
          + (", ".join(f"{v} {k}" for k, v in skipped.items()) or "none"))
    assert compared >= 0.9 * n_examples, (compared, skipped)


def test_evaluator_against_python_control():
    _fuzz(QUICK)


@pytest.mark.slow
def test_evaluator_against_python_control_1000():
    _fuzz(FULL)


def teardown_module(module):
    print(f"\nfuzz: {WORST['cases']} cases compared; largest discrepancies: sigma "
          f"{WORST['sigma']:.2e}, modes {WORST['damping']:.2e}, gradient {WORST['gradient']:.2e}"
          f"; skipped: {SKIPPED or 'none'}")


def test_a_fixed_mode_error_is_checked_not_taken_on_trust():
    """The skip path: a plant with an unstable mode the control cannot reach (rotated, so no
    sparsity shows it) is refused with a "fixed mode" error, which the rank test confirms; a
    message naming a mode that is not fixed fails the check."""
    c, s = np.cos(0.7), np.sin(0.7)
    Q = np.array([[c, -s], [s, c]])
    A = Q @ np.diag([0.4, -1.0]) @ Q.T
    B = Q @ np.array([[1.0, 0.0], [0.0, 1.0]])  # [w, u]: u reaches only the stable mode
    C = np.array([[1.0, 0.0], [1.0, 1.0]]) @ Q.T
    gp = ho.GeneralizedPlant(A, B, C, np.zeros((2, 2)), 1, 1)
    loops = [ho.Loop(gp.measurements, gp.controls, "K", StaticGain(1, 1, D=(-1, 1)))]
    with pytest.raises(ho.ModelError, match="fixed mode") as exc:
        ho.Problem(gp, loops, objective=ho.Hinf(["w1"], ["z1"], grid=GRID),
                   constraints=[ho.Stable(1e-6)])
    _check_fixed_mode_claim(gp, loops, str(exc.value))
    with pytest.raises(AssertionError):
        _check_fixed_mode_claim(gp, loops, "model 'nominal': fixed mode -1+0j (unobservable)")
