"""The exact objective and the spectral constraint functions (`hinf_opt.compile.exact`), checked against
independent code.

References: closed loops built here from the plant's blocks with numpy (u = K y, D11 = D22 = 0),
their H-infinity norms from python-control (`control.norm(sys, inf)`, slycot's ab13dd with its
own balancing) and from a dense frequency sweep; eigenvalues from numpy; gradients by central
finite differences in unit coordinates.

Tolerances: values 1e-6 relative (ab13dd's own tolerance is 1e-10; both sides run a level-set
method, so they agree to ~1e-9 where the peak is found and differ by %s where one misses it);
gradients 1e-4 relative to the gradient's norm (central differences with h = 1e-5 in unit
coordinates have truncation error O(h^2 |f'''|) ~ 1e-8 at smooth points; points where two peaks or
two modes are within 1e-3 of each other, where the function is not differentiable, are skipped).
"""

import math

import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt import cases
from hinf_opt.compile.exact import exact_norm, level_set_norm, oracle
from hinf_opt.cases.families import random_sof

SOF = [(0, 4, 1, 1), (1, 6, 2, 2), (2, 8, 3, 2), (3, 10, 2, 3), (4, 5, 1, 2), (5, 9, 3, 3)]


def _sof_problem(seed, n, m, p, *, damping=None):
    sof = random_sof(seed, n, m, p)
    gp = sof.plant
    cons = [ho.Stable(1e-3)] + ([ho.Damping(damping)] if damping else [])
    prob = ho.Problem(gp, [sof.loop], objective=ho.Hinf(gp.exogenous, gp.performance,
                                                        grid="exact"), constraints=cons)
    return sof, prob


def _closed_loop(sof, K):
    """u = K y on x' = A x + B1 w + B2 u, z = C1 x + D12 u, y = C2 x + D21 w: numpy only."""
    A, B, C, D = (np.asarray(x, float) for x in
                  (sof.plant.A, sof.plant.B, sof.plant.C, sof.plant.D))
    nw = len(sof.plant.exogenous)
    nz = len(sof.plant.performance)
    B1, B2 = B[:, :nw], B[:, nw:]
    C1, C2 = C[:nz], C[nz:]
    D12, D21 = D[:nz, nw:], D[nz:, :nw]
    assert np.allclose(D[:nz, :nw], 0) and np.allclose(D[nz:, nw:], 0)
    return (A + B2 @ K @ C2, B1 + B2 @ K @ D21, C1 + D12 @ K @ C2, D12 @ K @ D21)


def _gains(sof, rng, k):
    """k gains near the known stabilising one (every one stabilising)."""
    out = []
    while len(out) < k:
        K = sof.known_gain * (1 + 0.3 * rng.standard_normal(sof.known_gain.shape))
        A = _closed_loop(sof, K)[0]
        if np.max(np.linalg.eigvals(A).real) < -1e-2 and np.all(np.abs(K) < sof.loop.structure.upper.max()):
            out.append(K)
    return out


def _theta_of(prob, K):
    """theta for gain K: StaticGain's parameters D<row>_<col>, row by row."""
    names = prob.loops[0].structure.names
    assert len(names) == K.size and (K.size == 1 or names[1] == "D1_2" or K.shape[1] == 1)
    return np.asarray(K, float).ravel()


@pytest.mark.parametrize("seed,n,m,p", SOF)
def test_exact_value_matches_python_control(seed, n, m, p):
    sof, prob = _sof_problem(seed, n, m, p)
    orc = oracle(prob)
    rng = np.random.default_rng(seed)
    for K in _gains(sof, rng, 4):
        u = prob.to_unit(_theta_of(prob, K))
        pt = orc.evaluate(u)
        A, B, C, D = _closed_loop(sof, K)
        ref = control.norm(control.ss(A, B, C, D), "inf")
        assert pt.stable and math.isfinite(pt.f)
        assert abs(pt.f - ref) <= 1e-6 * ref, (pt.f, ref)
        # the loop modes' spectral abscissa is numpy's
        assert abs(pt.max_real - np.max(np.linalg.eigvals(A).real)) <= \
            1e-9 * max(1.0, np.max(np.abs(np.linalg.eigvals(A))))
        # a dense sweep never exceeds the exact value (it is a maximum over all w)
        w = np.logspace(-3, 3, 2000)
        s = max(np.linalg.svd(C @ np.linalg.solve(1j * x * np.eye(n) - A, B) + D,
                              compute_uv=False)[0] for x in w)
        assert s <= pt.f * (1 + 1e-9)
        # and the peak frequency reported is where sigma_max reaches the value
        wpk = pt.peaks[0][2] if pt.peaks else None
        if wpk is not None and math.isfinite(wpk):
            T = C @ np.linalg.solve(1j * wpk * np.eye(n) - A, B) + D
            assert abs(np.linalg.svd(T, compute_uv=False)[0] - pt.f) <= 1e-6 * pt.f


def test_problem_evaluate_uses_the_exact_norm():
    sof, prob = _sof_problem(1, 6, 2, 2)
    K = _gains(sof, np.random.default_rng(5), 1)[0]
    th = _theta_of(prob, K)
    ev = prob.evaluate(th)
    A, B, C, D = _closed_loop(sof, K)
    ref = control.norm(control.ss(A, B, C, D), "inf")
    assert abs(ev.objective - ref) <= 1e-6 * ref
    assert abs(prob.objective(th) - ref) <= 1e-6 * ref


def test_unstable_loop_is_inf_and_stability_gradient_is_numpys():
    sof, prob = _sof_problem(0, 4, 1, 1)
    orc = oracle(prob)
    u = prob.to_unit(np.zeros(prob.n_params))  # K = 0: the open loop, unstable by construction
    pt = orc.evaluate(u)
    assert not pt.stable and pt.f == math.inf
    assert pt.max_real >= 0.1 - 1e-9
    h = 1e-6
    fd = np.array([(orc.evaluate(np.clip(u + h * e, 0, 1), objective=False).max_real -
                    orc.evaluate(np.clip(u - h * e, 0, 1), objective=False).max_real) / (2 * h)
                   for e in np.eye(prob.n_params)])
    assert np.linalg.norm(pt.g_max_real - fd) <= 1e-5 * np.linalg.norm(fd)


def _fd_check(orc, u, h=1e-5):
    pt = orc.evaluate(u)
    g = pt.g
    fd = np.zeros_like(g)
    for i in range(u.size):
        e = np.zeros_like(u)
        e[i] = h
        fp, fm = orc.evaluate(u + e).f, orc.evaluate(u - e).f
        fd[i] = (fp - fm) / (2 * h)
    return pt, g, fd


@pytest.mark.parametrize("seed,n,m,p", SOF[:4] + SOF[5:])
def test_exact_gradient_matches_finite_differences(seed, n, m, p):
    sof, prob = _sof_problem(seed, n, m, p)
    orc = oracle(prob)
    checked = 0
    for K in _gains(sof, np.random.default_rng(seed + 10), 6):
        u = prob.to_unit(_theta_of(prob, K))
        if np.any(u < 1e-4) or np.any(u > 1 - 1e-4):
            continue
        A, B, C, D = _closed_loop(sof, K)
        # skip points with two near-equal peaks (the norm is not differentiable there)
        w = np.logspace(-3, 3, 600)
        s = np.array([np.linalg.svd(C @ np.linalg.solve(1j * x * np.eye(n) - A, B) + D,
                                    compute_uv=False)[:2] for x in w])
        top = s[:, 0]
        loc = [i for i in range(1, w.size - 1) if top[i] >= top[i - 1] and top[i] >= top[i + 1]]
        peaks = sorted(top[loc], reverse=True)
        if (len(peaks) > 1 and peaks[1] > peaks[0] * (1 - 1e-2)) or \
                s[np.argmax(top), 1] > (1 - 1e-2) * top.max():  # repeated top singular value
            continue
        pt, g, fd = _fd_check(orc, u)
        assert np.linalg.norm(g - fd) <= 1e-4 * np.linalg.norm(fd), (g, fd)
        checked += 1
    assert checked >= 2


def test_damping_rows_and_jacobian_match_numpy_and_finite_differences():
    sof, prob = _sof_problem(1, 6, 2, 2, damping=0.3)
    orc = oracle(prob)
    rng = np.random.default_rng(3)
    checked = 0
    for K in _gains(sof, rng, 6):
        u = prob.to_unit(_theta_of(prob, K))
        pt = orc.evaluate(u, objective=False)
        A = _closed_loop(sof, K)[0]
        lam = np.linalg.eigvals(A)
        # the first Damping row is the damping abscissa: max Re(l) + 0.3 |l| over the modes
        labels = orc._row_labels()
        i = next(k for k, s in enumerate(labels) if "amping" in s)
        ref = np.max(lam.real + 0.3 * np.abs(lam))
        assert abs(pt.c[i] - ref) <= 1e-8 * max(1.0, np.max(np.abs(lam)))
        up = lam[lam.imag >= 0]  # one of each conjugate pair
        vals = np.sort(up.real + 0.3 * np.abs(up))[::-1]
        if vals.size > 1 and vals[0] - vals[1] < 1e-3 * np.max(np.abs(lam)):
            continue  # two modes active: not differentiable
        h = 1e-6
        fd = np.array([(orc.evaluate(u + h * e, objective=False).c[i] -
                        orc.evaluate(u - h * e, objective=False).c[i]) / (2 * h)
                       for e in np.eye(u.size)])
        assert np.linalg.norm(pt.J[i] - fd) <= 1e-5 * max(np.linalg.norm(fd), 1e-8)
        checked += 1
    assert checked >= 2


def test_smib_exact_matches_python_control():
    from hinf_opt.model.channels import Channel

    case = cases.load("smib")
    prob = case.problem(exact=True)
    sampled = case.problem()
    assert all(t.exact for t in prob.objective_terms)
    assert not any(t.exact for t in sampled.objective_terms)
    assert sampled.exact().min_damping == sampled.min_damping  # the shorthand's fields kept
    rng = np.random.default_rng(2)
    checked = 0
    for _ in range(20):
        theta = prob.from_unit(rng.uniform(size=prob.n_params))
        ev = prob.evaluate(theta)
        cl = case.closed_loop(prob.controllers(theta))
        if np.max(np.linalg.eigvals(cl.A).real) >= 0:
            assert ev.objective == math.inf
            continue
        ref = 0.0
        for t in prob.objective_terms:
            pl = cl.channel(Channel(t.inputs, t.outputs))
            ref = max(ref, t.weight * control.norm(control.ss(pl.A, pl.B, pl.C, pl.D), "inf"))
        assert abs(ev.objective - ref) <= 1e-6 * ref
        checked += 1
    assert checked >= 5


def test_level_set_norm_agrees_with_ab13dd():
    rng = np.random.default_rng(11)
    converged = 0
    for _ in range(40):
        n = int(rng.integers(2, 9))
        A = rng.standard_normal((n, n))
        A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.05, 1.0)) * np.eye(n)
        B = rng.standard_normal((n, 2))
        C = rng.standard_normal((2, n))
        D = 0.1 * rng.standard_normal((2, 2))
        v1, _ = exact_norm(A, B, C, D)
        out = level_set_norm(A, B, C, D)
        if out is None:  # not converged: the oracle falls back on ab13dd
            continue
        v2, w2, _ = out
        converged += 1
        ref = control.norm(control.ss(A, B, C, D), "inf")
        assert v1 == pytest.approx(ref, rel=1e-6)
        assert v2 >= ref * (1 - 1e-6)
        assert v2 <= ref * (1 + 1e-6) or abs(np.linalg.svd(
            C @ np.linalg.solve(1j * w2 * np.eye(n) - A, B) + D, compute_uv=False)[0] - v2) \
            <= 1e-8 * v2  # above ab13dd only where it found a higher, real peak
    assert converged >= 30


@pytest.mark.parametrize("seed,unstable", [(0, False), (1, True), (2, False)])
def test_lead_lag_value_and_gradient(seed, unstable):
    """A two-stage lead-lag with washout on a SISO plant (stable, or open-loop unstable), the
    closed loop from python-control's own LFT of the plant and the controller's transfer
    function."""
    from hinf_opt.model.closed_loop import Loop
    from hinf_opt.model.structures import LeadLag

    sof = random_sof(seed, 5, 1, 1)
    gp = sof.plant
    if not unstable:  # the same plant around its stabilising gain: open-loop stable
        gp = ho.GeneralizedPlant.from_blocks(
            gp.A + gp.B2 @ sof.known_gain @ gp.C2, gp.B1, gp.B2, gp.C1, gp.C2, None, gp.D12,
            gp.D21, None, exogenous=gp.exogenous, controls=gp.controls,
            performance=gp.performance, measurements=gp.measurements)
    k0 = float(sof.known_gain[0, 0])
    s_ = LeadLag(stages=2, washout=None if unstable else 5.0,
                 kG=(min(0.0, 3 * k0), max(0.0, 3 * k0)) if unstable else (-0.5, 0.5),
                 T=(0.01, 2.0))
    loop = Loop(tuple(gp.measurements), tuple(gp.controls), name="K", structure=s_)
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(gp.exogenous, gp.performance, grid="exact"),
                      constraints=[ho.Stable(1e-3)])
    orc = oracle(prob)
    P = control.ss(gp.A, gp.B, gp.C, gp.D)
    rng = np.random.default_rng(seed)
    values = grads = 0
    for _ in range(60):
        if unstable:  # near the known gain: lead-lag stages close to 1, kG close to k0
            T = rng.uniform(0.05, 1.5, size=2)
            theta = np.concatenate([T * rng.uniform(0.8, 1.25, 2), T, [k0 * rng.uniform(0.7, 1.3)]])
            u = prob.to_unit(theta)
        else:
            u = rng.uniform(0.05, 0.95, size=prob.n_params)
            theta = prob.from_unit(u)
        K = control.ss(prob.controllers(theta)[0])
        T = P.lft(K, nu=1, ny=1)  # u = K y on the last input and output
        pt = orc.evaluate(u)
        if np.max(np.linalg.eigvals(T.A).real) >= -1e-6:
            assert pt.f == math.inf or not pt.stable
            continue
        ref = control.norm(T, "inf")
        assert abs(pt.f - ref) <= 1e-6 * ref
        values += 1
        if grads < 3 and math.isfinite(pt.peaks[0][2]):
            # a simple peak: the second-highest local maximum well below
            w = np.logspace(-3, 4, 1500)
            top = np.abs(np.array([np.linalg.svd(np.atleast_2d(T(1j * x)),
                                                 compute_uv=False)[0] for x in w]))
            loc = sorted([top[i] for i in range(1, w.size - 1)
                          if top[i] >= top[i - 1] and top[i] >= top[i + 1]], reverse=True)
            if len(loc) > 1 and loc[1] > 0.99 * loc[0]:
                continue
            _, g, fd = _fd_check(orc, u)
            if np.linalg.norm(fd) <= 1e-4 * pt.f:  # a peak at w = 0 the washout pins
                assert np.linalg.norm(g) <= 1e-4 * pt.f
                continue
            assert np.linalg.norm(g - fd) <= 1e-4 * np.linalg.norm(fd), (g, fd)
            grads += 1
    assert values >= 5 and grads >= 2


def test_exact_norm_with_a_start_frequency_is_the_same_norm():
    """ab13dd started at a given frequency (the oracle passes the last peak) returns the norm it
    returns from its own start, and python-control's, on seeded random stable systems; hints
    at the peak, near it, at 0, at infinity and far off."""
    rng = np.random.default_rng(11)
    done = 0
    while done < 25:
        n, m, p = rng.integers(2, 9), rng.integers(1, 4), rng.integers(1, 4)
        A = rng.standard_normal((n, n))
        A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.05, 1.0)) * np.eye(n)
        B, C = rng.standard_normal((n, m)), rng.standard_normal((p, n))
        D = rng.standard_normal((p, m)) * rng.uniform(0, 0.5)
        v0, w0 = exact_norm(A, B, C, D)
        ref = control.norm(control.ss(A, B, C, D), "inf")
        assert v0 == pytest.approx(ref, rel=1e-6)
        for hint in (w0, 1.3 * w0 if math.isfinite(w0) else 5.0, 0.0, math.inf, 1e3):
            v, w = exact_norm(A, B, C, D, hint=hint)
            assert v == pytest.approx(v0, rel=1e-8), (hint, v, v0)
        done += 1


def test_mode_rows_for_several_specs_equal_mode_jacobian_chained():
    from hinf_opt.compile.modes import ModeSpec, eig_left_right, mode_jacobian, mode_rows_theta

    rng = np.random.default_rng(5)
    specs = [ModeSpec(0.2, 0.0, (0.5, 3.0)), ModeSpec(0.0, 1e-3, None),
             ModeSpec(0.15, 0.0, None, True), ModeSpec(0.3, 0.0, (10.0, 20.0))]
    for n in (1, 2, 5, 9):
        A = rng.standard_normal((n, n)) * 2
        Ja = rng.standard_normal((n * n, 4))
        lam, vl, vr = eig_left_right(A)
        m = (n + 1) // 2
        got = mode_rows_theta(lam, vl, vr, specs, m, Ja)
        for spec, (vals, J) in zip(specs, got):
            v0, J0 = mode_jacobian(lam, vl, vr, spec, m)
            assert np.array_equal(vals, v0)
            assert np.allclose(J, J0 @ Ja, rtol=1e-12, atol=1e-12 * np.abs(J0 @ Ja).max(initial=1))


def test_objective_pieces_are_local_peaks_with_their_gradients():
    """`Oracle.pieces_at`: besides the peak, the other local peaks of sigma_max(T(jw))
    tracked from earlier points.  Each piece's value is sigma_max of the numpy-built closed
    loop at its frequency and at most the norm; the largest is the norm; each gradient
    equals central differences of sigma_max at that (fixed) frequency, which is the
    derivative of the local peak's value (the frequency is stationary there)."""
    from hinf_opt.compile.exact import Oracle

    sof, prob = _sof_problem(2, 8, 3, 2)
    orc = Oracle(prob)
    rng = np.random.default_rng(0)
    nw = len(sof.plant.exogenous)

    def sig(K, w):
        A, B, C, D = _closed_loop(sof, K)
        T = C @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - A, B) + D
        return np.linalg.svd(T, compute_uv=False)[0]

    checked = 0
    for K in _gains(sof, rng, 10):
        u = prob.to_unit(_theta_of(prob, K))
        for t in range(5):
            uu = u + 0.001 * t
            pt = orc.pieces_at(orc.evaluate(uu))
            if pt.F is None:
                continue
            Kt = np.asarray(prob.from_unit(uu), float).reshape(K.shape)
            ref = control.norm(control.ss(*_closed_loop(sof, Kt)), "inf")
            assert pt.f == pytest.approx(ref, rel=1e-6)
            assert np.max(pt.F) == pt.f and np.all(pt.F <= pt.f * (1 + 1e-12))
            freqs = dict(orc._tracked[id(orc.obj_pieces[0])])
            for Fk, Gk, key in zip(pt.F[1:], pt.G[1:], pt.keys[1:]):
                w = freqs[key]
                assert Fk == pytest.approx(sig(Kt, w), rel=1e-9)
                h = 1e-6
                fd = []
                for e in np.eye(uu.size):
                    Kp = np.asarray(prob.from_unit(uu + h * e), float).reshape(K.shape)
                    Km = np.asarray(prob.from_unit(uu - h * e), float).reshape(K.shape)
                    fd.append((sig(Kp, w) - sig(Km, w)) / (2 * h))
                assert np.linalg.norm(Gk - fd) <= 1e-5 * max(np.linalg.norm(fd), 1e-8)
                checked += 1
    assert checked >= 5
    assert nw >= 1


def test_an_exact_verdict_does_not_depend_on_earlier_evaluations():
    """ab13dd is started at the last peak frequency inside a solver's run; a verdict
    (`Problem.evaluate` with exact terms) starts afresh, so the same design gives the same
    numbers bit for bit whatever was evaluated before."""
    sof, prob = _sof_problem(2, 8, 3, 2)
    rng = np.random.default_rng(1)
    Ks = _gains(sof, rng, 4)
    th = _theta_of(prob, Ks[0])
    first = prob.evaluate(th)
    orc = oracle(prob)
    for K in Ks[1:]:
        orc.evaluate(prob.to_unit(_theta_of(prob, K)))
        prob.evaluate(_theta_of(prob, K))
    again = prob.evaluate(th)
    assert again.objective == first.objective and again.violation == first.violation


def test_seen_states_keeps_the_reachable_and_observed_ones():
    """States 0 -> 1 -> 2 with input at 0 and output at 2; state 3 fed by 1 but unobserved;
    state 4 feeds 2 but is unreachable: 0, 1, 2 are kept; all kept -> None."""
    from hinf_opt.compile.exact import seen_states

    SA = np.zeros((5, 5), bool)
    SA[1, 0] = SA[2, 1] = SA[3, 1] = SA[2, 4] = True
    SB = np.zeros((5, 1), bool)
    SB[0, 0] = True
    SC = np.zeros((1, 5), bool)
    SC[0, 2] = True
    assert seen_states(SA, SB, SC).tolist() == [0, 1, 2]
    assert seen_states(SA[:3, :3], SB[:3], SC[:, :3]) is None


@pytest.mark.parametrize("name, variant", [("smib", "thesis"), ("wscc_3m9b", "constrained")])
def test_the_oracle_on_the_states_a_channel_sees_equals_the_full_loop(name, variant):
    """The thesis channels do not see some closed-loop states (weights on other outputs): the
    oracle drops them (`_Piece.keep`).  Its value equals python-control's norm of the full
    closed-loop channel (built independently by `Case.closed_loop`) to 1e-6, and its gradient
    central differences of that norm to 1e-5, at random stable points."""
    from hinf_opt.model.channels import Channel
    from hinf_opt.compile.exact import oracle

    case = cases.load(name)
    prob = case.problem(variant, exact=True)
    orc = oracle(prob)
    n_full = case.closed_loop(prob.controllers(prob.x0)).A.shape[0]
    assert all(pc.keep is not None and pc.keep.size < n_full
               for pc in orc.obj_pieces)  # something is dropped
    rng = np.random.default_rng(5)

    def full_norm(u):
        cl = case.closed_loop(prob.controllers(prob.from_unit(u)))
        if np.max(np.linalg.eigvals(cl.A).real) >= 0:
            return math.inf
        return max(t.weight * control.norm(control.ss(*(lambda s: (s.A, s.B, s.C, s.D))(
            cl.channel(Channel(t.inputs, t.outputs)))), "inf") for t in prob.objective_terms)

    checked = 0
    for _ in range(12):
        u = rng.uniform(0.1, 0.9, prob.n_params)
        pt = orc.evaluate(u)
        ref = full_norm(u)
        if not math.isfinite(ref):
            continue
        assert abs(pt.f - ref) <= 1e-6 * ref
        h = 1e-6
        fd = np.array([(full_norm(u + h * e) - full_norm(u - h * e)) / (2 * h)
                       for e in np.eye(prob.n_params)])
        if np.all(np.isfinite(fd)) and len(pt.peaks) == 1:
            assert np.allclose(pt.g, fd, rtol=1e-5, atol=1e-5 * max(1.0, np.abs(fd).max()))
            checked += 1
        if checked >= 3:
            break
    assert checked >= 2


def _copy_state(orc):
    return dict(orc._hints), {k: list(v) for k, v in orc._tracked.items()}, orc._key


def _set_state(orc, st):
    orc._hints, orc._tracked, orc._key = dict(st[0]), {k: list(v) for k, v in st[1].items()}, \
        st[2]


def _same_point(a, b):
    for name in ("f", "g", "c", "J", "max_real", "g_max_real", "stable"):
        x, y = getattr(a, name), getattr(b, name)
        assert np.array_equal(np.asarray(x), np.asarray(y)), name
    assert a.peaks == b.peaks


def _two_term_problem():
    """Two exact Hinf terms on different channels of an open-loop unstable 3 x 3 SOF plant: an
    objective with two pieces."""
    sof = random_sof(5, 9, 3, 3)
    gp = sof.plant
    w, z = list(gp.exogenous), list(gp.performance)
    prob = ho.Problem(gp, [sof.loop], objective=[ho.Hinf(w[:1], z, grid="exact"),
                                                 ho.Hinf(w[1:], z[:2], grid="exact")],
                      constraints=[ho.Stable(1e-3)])
    return sof, prob


@pytest.mark.parametrize("which", ["sof_siso", "sof_mimo", "two_terms", "smib", "3m9b"])
def test_the_cutoff_bound_is_below_the_norm_and_changes_nothing_else(which):
    """`Oracle.evaluate(cutoff=)`: the lower bound it offers (sigma_max at each piece's last
    peak frequency) is never above the exact objective, its rows are the full evaluation's bit
    for bit, it leaves the warm-start state alone, and a cutoff that declines gives the same
    point as no cutoff, bit for bit.  No bound is offered before any peak is known."""
    rng = np.random.default_rng(3)
    if which.startswith("sof") or which == "two_terms":
        sof, prob = (_sof_problem(0, 4, 1, 1) if which == "sof_siso" else
                     _sof_problem(5, 9, 3, 3, damping=0.1) if which == "sof_mimo" else
                     _two_term_problem())
        U = [prob.to_unit(_theta_of(prob, K)) for K in _gains(sof, rng, 6)]
    else:
        name, variant = ("smib", "thesis") if which == "smib" else ("wscc_3m9b", "constrained")
        prob = cases.load(name).problem(variant).exact()
        x0 = prob.to_unit(prob.x0)
        U = [np.clip(x0 + 0.01 * rng.standard_normal(x0.size), 0, 1) for _ in range(10)]
    orc = oracle(prob)
    orc.reset()
    asked = []
    first = orc.evaluate(U[0], cutoff=lambda low, c: asked.append(low) or True)
    assert not asked and not first.bounded  # no peak known yet: no bound, the full point
    checked = 0
    for u in U[1:]:
        st = _copy_state(orc)
        low = orc.evaluate(u, cutoff=lambda lo_, c: True)
        if not first.stable:
            continue
        assert _copy_state(orc) == st  # the bound moves no warm start
        declined = orc.evaluate(u, cutoff=lambda lo_, c: False)
        after = _copy_state(orc)
        _set_state(orc, st)
        full = orc.evaluate(u)
        assert _copy_state(orc) == after
        _same_point(declined, full)
        if not full.stable:
            assert not low.bounded
            continue
        assert low.bounded and low.g is None and low.J is None
        assert np.array_equal(low.c, full.c) and low.max_real == full.max_real
        assert low.f <= full.f, (low.f, full.f)
        checked += 1
    assert checked >= 3


def test_no_cutoff_where_the_problem_has_norm_bounds():
    """A norm bound's row needs the exact norm: the cutoff is not asked."""
    sof = random_sof(1, 6, 2, 2)
    gp = sof.plant
    w, z = list(gp.exogenous), list(gp.performance)
    prob = ho.Problem(gp, [sof.loop], objective=ho.Hinf(w, z, grid="exact"),
                      constraints=[ho.Stable(1e-3),
                                   ho.NormBound(ho.Hinf(w[:1], z[:1], grid="exact"), 100.0)])
    Ks = _gains(sof, np.random.default_rng(0), 3)
    orc = oracle(prob)
    orc.reset()
    asked = []
    for K in Ks:
        q = orc.evaluate(prob.to_unit(_theta_of(prob, K)),
                         cutoff=lambda low, c: asked.append(low) or True)
        assert not q.bounded
    assert not asked
