"""The damping a constraint constrains, per constraint, beside the all-mode figure.

A band-limited floor (zeta >= 0.15 for 0.6 <= |Im| <= 16 rad/s) on a plant with a lightly
damped mode outside the band (zeta 0.12 at 0.2 rad/s, nearly unmoved): the design is feasible, the result
says so per constraint (the in-band damping, independently: numpy eigenvalues of
python-control's closed loop filtered by the band), and the all-mode minimum (0.12) is shown
apart, under its own name.  Older result files (no per-constraint rows) still load.
"""

import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.verify.result import compare
from hinf_opt.model.structures import StaticGain
from independent import closed_loop, poles

ZETA_OUT = 0.12


def _problem():
    wn = 0.2
    slow = control.tf([0.02 * wn ** 2], [1, 2 * ZETA_OUT * wn, wn ** 2])  # outside the band
    fast = control.tf([4.0], [1.0, 0.4, 4.0])                      # 2 rad/s, in the band
    G = control.ss(control.parallel(slow, fast))
    gp = ho.augment(G, W1=control.tf([0.5, 1.0], [1.0, 0.05]), W3=0.1)
    loop = ho.Loop("e1", gp.controls[0], "K", StaticGain(1, 1, D=(-2, 0)))
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1", "z2"],
                                                   grid=np.logspace(-1, 1.5, 60)),
                      constraints=[ho.Damping(0.15, band=(0.6, 16.0)), ho.Stable(1e-6)])
    return gp, loop, prob


def test_band_limited_damping_is_reported_per_constraint_and_all_modes_apart():
    gp, loop, prob = _problem()
    theta = [-0.6]
    r = prob.make_result(theta, solver="given", status="given", message="", evaluations=0,
                         wall_time_s=0.0)
    T = closed_loop(gp, [loop], [np.array([[theta[0]]])])
    lam = poles(T)
    z = -lam.real / np.abs(lam)
    plant_modes = lam[np.abs(lam + 0.05) > 1e-9]  # the weight W1's pole at -0.05 aside
    zp = -plant_modes.real / np.abs(plant_modes)
    inband = (np.abs(lam.imag) >= 0.6) & (np.abs(lam.imag) <= 16.0)
    assert z[inband].min() >= 0.15  # met, independently
    assert zp.min() == pytest.approx(ZETA_OUT, abs=5e-3)  # the slow mode, barely moved
    assert zp.min() < 0.15
    assert r.feasible
    (row,) = r.damping
    assert row["floor"] == 0.15 and row["band"] == [0.6, 16.0] and row["met"]
    assert row["min_damping"] == pytest.approx(z[inband].min(), abs=1e-9)
    assert r.min_damping_all_modes == pytest.approx(zp.min(), abs=1e-9)
    assert r.min_damping == r.min_damping_all_modes  # the older name, the same number
    s = r.summary()
    assert f"damping in 0.6..16 rad/s {row['min_damping']:.4f} (floor 0.15)" in s
    assert f"min damping (all loop modes) {r.min_damping_all_modes:.4f}" in s
    table = compare([r])
    assert "zeta/floor" in table and f"{row['min_damping']:.4f}/0.15" in table
    # saved and loaded: the schema knows the fields
    r2 = ho.Result.from_dict(r.to_dict())
    assert r2.damping == r.damping and r2.min_damping_all_modes == r.min_damping_all_modes


def test_an_unmet_band_floor_says_so():
    _, _, prob = _problem()
    r = prob.make_result([-0.2], solver="given", status="given", message="", evaluations=0,
                         wall_time_s=0.0)
    (row,) = r.damping
    assert not row["met"] and row["min_damping"] < 0.15 and not r.feasible
    assert "NOT MET" in r.summary()


def test_an_older_result_file_loads():
    _, _, prob = _problem()
    r = prob.make_result([-0.6], solver="given", status="given", message="", evaluations=0,
                         wall_time_s=0.0)
    d = r.to_dict()
    del d["damping"], d["min_damping_all_modes"]  # what an older version wrote
    old = ho.Result.from_dict(d)
    assert old.damping == [] and old.min_damping_all_modes == old.min_damping
    assert old.constrained_damping() is None
    assert "min damping (all loop modes)" in old.summary()
    assert "-" in compare([old]).splitlines()[1]


def test_a_mode_on_the_band_edge_is_in_the_solvers_rows():
    """A solver may push a lightly damped mode onto a band's edge; the rows it meets count a
    mode within 1e-6 (relative) of the edge as in the band, so that a design that meets them
    cannot fail the verdict's test (inclusive edges) by rounding; a mode clearly outside is not
    constrained."""
    from hinf_opt.compile.modes import BAND_TOL, ModeSpec, mode_values

    spec = ModeSpec(0.2, 0.0, (0.6, 16.0))
    poor = -1.0 + 16.0j  # damping 0.062 < 0.2
    good = -5.0 + 5.0j   # damping 0.707, in the band
    g_poor = poor.real + 0.2 * abs(poor)
    g_good = good.real + 0.2 * abs(good)
    for im, counted in ((16.0, True), (16.0 * (1 + 0.5 * BAND_TOL), True),
                        (16.0 * (1 - 0.5 * BAND_TOL), True), (16.0 * (1 + 1e-4), False)):
        lam = np.array([poor.real + 1j * im, poor.real - 1j * im, good, np.conj(good)])
        vals = mode_values(lam, spec, 2)
        if counted:
            assert vals[0] == pytest.approx(poor.real + 0.2 * abs(poor.real + 1j * im))
            assert vals[0] > 0
        else:
            assert vals[0] == pytest.approx(g_good) and vals[1] == -1.0
    assert g_poor > 0 > g_good
    # the low edge likewise (just below it: counted; clearly below: not)
    for f, counted in ((1 - 0.5 * BAND_TOL, True), (1 - 1e-4, False)):
        lam = np.array([-0.05 + 0.6j * f, -0.05 - 0.6j * f])
        assert (mode_values(lam, spec, 1)[0] > 0) == counted


def _pieces(lam, zeta, band, ratio=False):
    """Independent: per mode with Im >= 0, (g = Re + zeta |l|, depth in the widened band +
    FEAS_TOL, which edge is nearer: -1 the low one, +1 the top) (numpy only); ``ratio``: g
    and depth divided by |l|."""
    from hinf_opt.compile.modes import BAND_TOL
    from hinf_opt.model.terms import FEAS_TOL

    lo, hi = band[0] * (1 - BAND_TOL), band[1] * (1 + BAND_TOL)
    up = lam[lam.imag >= 0]
    a = np.abs(up.imag)
    d_lo = a - lo if lo > 0 else np.full(a.shape, np.inf)
    s = np.abs(up) if ratio else 1.0
    return (up.real + zeta * np.abs(up)) / s, (np.minimum(d_lo, hi - a) + FEAS_TOL) / s, \
        np.where(d_lo <= hi - a, -1, 1)


def _discrete_reference(lam, zeta, band, m):
    """The discrete rows, independently: g of the in-band modes (Im >= 0), the largest first,
    padded with -1 to ``m`` rows."""
    up = lam[(lam.imag >= 0) & (np.abs(lam.imag) >= band[0]) & (np.abs(lam.imag) <= band[1])]
    ref = np.sort(up.real + zeta * np.abs(up))[::-1]
    return np.concatenate([ref, -np.ones(m)])[:m]


def _continuous_reference(lam, zeta, band):
    """The continuous rows, independently: min(g, depth) per mode, the largest first."""
    g, depth, _ = _pieces(lam, zeta, band)
    return np.sort(np.minimum(g, depth))[::-1]


def test_the_continuous_band_row_does_not_jump_at_the_edge_and_keeps_the_feasible_set():
    """The nonsmooth solver's band rows (`ModeSpec(continuous=True)`): min(g, depth) for every
    mode.  A poorly damped mode moved across the band's top edge: the discrete row jumps by g
    (about 2.2 rad/s here), the continuous one changes by at most the move; and on random
    spectra the two forms agree on feasibility (row <= FEAS_TOL) wherever no mode sits exactly
    on the widened edge, with the continuous values equal to an independent numpy reference."""
    from hinf_opt.compile.modes import ModeSpec, mode_values
    from hinf_opt.model.terms import FEAS_TOL

    band = (0.6, 16.0)
    cont, disc = ModeSpec(0.2, 0.0, band, continuous=True), ModeSpec(0.2, 0.0, band)
    good = -5.0 + 5.0j
    ims = np.linspace(15.9, 16.1, 2001)
    step = ims[1] - ims[0]
    rows = {}
    for name, spec in (("cont", cont), ("disc", disc)):
        rows[name] = np.array([mode_values(np.array([-1 + 1j * im, -1 - 1j * im, good,
                                                     np.conj(good)]), spec, 2)[0]
                               for im in ims])
    assert np.max(np.abs(np.diff(rows["cont"]))) <= 1.0001 * step
    assert np.max(np.abs(np.diff(rows["disc"]))) > 2.0  # the jump the continuous form removes
    assert np.all((rows["cont"] <= FEAS_TOL) == (rows["disc"] <= FEAS_TOL))
    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(2, 12))
        A = rng.standard_normal((n, n)) * rng.uniform(0.5, 20) - rng.uniform(0, 6) * np.eye(n)
        lam = np.linalg.eigvals(A)
        zeta = float(rng.uniform(0.05, 0.5))
        b = (float(rng.choice([0.0, rng.uniform(0.1, 2)])), float(rng.uniform(2, 30)))
        m = (n + 1) // 2
        c = mode_values(lam, ModeSpec(zeta, 0.0, b, continuous=True), m)
        d = mode_values(lam, ModeSpec(zeta, 0.0, b), m)
        ref = _continuous_reference(lam, zeta, b)[:m]
        assert np.allclose(c, ref, rtol=1e-12, atol=1e-12 * np.max(np.abs(lam)))
        assert (c[0] <= FEAS_TOL) == (d[0] <= FEAS_TOL)


@pytest.mark.parametrize("seed,ratio", [(0, False), (1, False), (2, True), (3, True)])
def test_the_continuous_band_rows_derivatives_match_finite_differences(seed, ratio):
    """d(row)/d vec(A) of the continuous band rows, every piece (the damping g, the depth at
    the low and at the top edge), in rad/s and in the ratio form, against central differences
    of the rows of numpy's eigenvalues; the band's edges are put next to modes so that depth
    pieces are active."""
    from hinf_opt.compile.modes import ModeSpec, eig_left_right, mode_jacobian, mode_values

    rng = np.random.default_rng(seed)
    n = 8
    active = {"g": 0, -1: 0, 1: 0}  # rows checked per active piece
    for _ in range(40):
        A = rng.standard_normal((n, n)) * 3
        lam = np.linalg.eigvals(A)
        ims = np.sort(np.abs(lam.imag[lam.imag > 1e-3]))
        if ims.size < 2:
            continue
        band = (float(ims[0]) * (1 - 2e-3), float(ims[-1]) * (1 + 2e-3))
        spec = ModeSpec(0.3, 0.0, band, ratio=ratio, continuous=True)
        lam, vl, vr = eig_left_right(A)
        vals, J = mode_jacobian(lam, vl, vr, spec)
        g, depth, edge = _pieces(lam, 0.3, band, ratio)
        assert np.allclose(vals, np.sort(np.minimum(g, depth))[::-1][:vals.size], rtol=1e-12,
                           atol=1e-12 * np.max(np.abs(lam)))
        rows = np.minimum(g, depth)
        ks = [int(np.argmin(np.abs(rows - v))) for v in vals]  # each row's mode
        tie = 1e-3 / (np.max(np.abs(lam)) if ratio else 1.0)
        if np.min(np.abs(g[ks] - depth[ks])) < tie or \
                np.min(np.abs(np.diff(np.sort(vals)))) < tie:
            continue  # a row at its own kink (g = depth) or tied with another: not smooth
        for k in ks:
            active["g" if g[k] <= depth[k] else int(edge[k])] += 1
        h = 1e-6
        fd = np.zeros_like(J)
        for k in range(n * n):
            E = np.zeros(n * n)
            E[k] = h
            Ep = E.reshape(n, n, order="F")
            fd[:, k] = (mode_values(np.linalg.eigvals(A + Ep), spec) -
                        mode_values(np.linalg.eigvals(A - Ep), spec)) / (2 * h)
        assert np.linalg.norm(J - fd) <= 1e-6 * np.linalg.norm(fd)
    assert min(active.values()) >= 1, active  # every piece was checked


def test_the_oracles_band_rows_in_either_form_are_those_of_python_controls_loop():
    """The nonsmooth solver's oracle with a band's rows in the continuous form
    (`Oracle.band_rows(True)`): on the plant above (a mode outside the band), over the gain's
    range, the rows equal the independent min(g, depth) of python-control's closed-loop poles
    (relative 1e-9 of the largest mode), and their gradient in the unit coordinate equals
    central differences of the rows; by default (and after band_rows(False)) the rows are g of
    the in-band modes, padded with -1."""
    from hinf_opt.compile.exact import oracle

    gp, loop, prob = _problem()
    orc = oracle(prob)
    rows0 = [i for i, s in enumerate(orc.labels) if s.startswith("damping >= 0.15")]
    for flip in (None, False):
        if flip is not None:
            orc.band_rows(True)
            orc.band_rows(flip)
        u = prob.to_unit([-0.6])
        lam = poles(closed_loop(gp, [loop], [np.array([[-0.6]])]))
        ref = _discrete_reference(lam, 0.15, (0.6, 16.0), len(rows0))
        c = orc.evaluate(u, objective=False).c[rows0]
        assert np.allclose(c, ref, rtol=0, atol=1e-9 * np.max(np.abs(lam)))
    orc.band_rows(True)
    labels = orc.labels
    rows = [i for i, s in enumerate(labels) if s.startswith("damping >= 0.15")]
    checked = 0
    for k in np.linspace(-1.95, -0.05, 9):
        u = prob.to_unit([k])
        pt = orc.evaluate(u, objective=False)
        lam = poles(closed_loop(gp, [loop], [np.array([[k]])]))
        ref = _continuous_reference(lam, 0.15, (0.6, 16.0))[:len(rows)]
        assert np.allclose(pt.c[rows], ref, rtol=0, atol=1e-9 * np.max(np.abs(lam)))
        h = 1e-6
        fd = (orc.evaluate(u + h, objective=False).c[rows] -
              orc.evaluate(u - h, objective=False).c[rows]) / (2 * h)
        smooth = np.min(np.abs(np.diff(ref))) > 1e-4 if ref.size > 1 else True
        checked += smooth
        if smooth:
            assert np.allclose(pt.J[rows, 0], fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))
    assert checked >= 5


def test_a_mode_parked_just_outside_the_band_is_flagged():
    """A design can meet a band-limited floor by leaving an under-damped mode just outside the
    band; the result lists such modes (within 1 % of an edge, below the floor) per row and the
    summary says so; a mode far outside (the slow one) and the modes inside are not listed;
    the flag survives saving and loading."""
    gp, loop, prob = _problem()
    theta = [-0.6]
    lam = poles(closed_loop(gp, [loop], [np.array([[theta[0]]])]))
    fast = lam[np.argmax(np.abs(lam.imag))]  # the 2 rad/s mode, damping well below 0.5
    zf = -fast.real / abs(fast)
    assert zf < 0.5
    hi = abs(fast.imag) / 1.002  # the band ends 0.2 % below it
    tight = ho.Problem(gp, [loop], objective=prob.objective_terms[0],
                       constraints=[ho.Damping(0.5, band=(0.6, hi)), ho.Stable(1e-6)])
    r = tight.make_result(theta, solver="given", status="given", message="", evaluations=0,
                          wall_time_s=0.0)
    (row,) = r.damping
    assert len(row["edge_modes"]) == 1
    re_, im, z = row["edge_modes"][0]
    assert re_ == pytest.approx(fast.real, rel=1e-9) and im == pytest.approx(abs(fast.imag),
                                                                          rel=1e-9)
    assert z == pytest.approx(zf, rel=1e-9)
    s = r.summary()
    assert "just outside the band" in s and "0.2 % above" in s
    assert ho.Result.from_dict(r.to_dict()).damping[0]["edge_modes"] == row["edge_modes"]
    # the problem above: no mode near its band's edges, nothing flagged
    r0 = prob.make_result(theta, solver="given", status="given", message="", evaluations=0,
                          wall_time_s=0.0)
    assert r0.damping[0]["edge_modes"] == [] and "just outside" not in r0.summary()


def test_ipopts_band_rows_in_the_continuous_form_are_those_of_python_controls_loop():
    """IPOPT's NLP with ``band_rows="continuous"`` (``Problem.nlp(continuous=True)``): on the
    plant above, over the gain's range, its mode rows equal the independent min(g, depth) of
    python-control's closed-loop poles (relative 1e-9 of the largest mode) and their Jacobian
    equals central differences where the rows are apart; the default NLP keeps the in-band
    modes' g only.  A run with the option ends feasible and at the default's objective (the
    optimum is not at the band's edge), and its settings name the option only when it is used
    (older checkpoints keep their settings)."""
    import casadi as ca

    gp, loop, prob = _problem()
    u = ca.MX.sym("u", 1)
    funs = {}
    for cont in (False, True):
        parts = prob.nlp(u, continuous=cont)
        (expr, _, _), = [c for c in parts.constraints if c[1].startswith("modes of")]
        # (parts kept: its CasADi callbacks must outlive the functions built on them)
        funs[cont] = (ca.Function("g", [u], [expr]), ca.Function("J", [u], [ca.jacobian(expr, u)]),
                      parts)
    checked = 0
    for k in np.linspace(-1.95, -0.05, 9):
        x = prob.to_unit([k])
        lam = poles(closed_loop(gp, [loop], [np.array([[k]])]))
        g_c = np.asarray(funs[True][0](x)).ravel()
        m = g_c.size // 2  # the damping rows, then the stability margin's (the band covers
        g_c = g_c[:m]      # not every mode)
        ref = _continuous_reference(lam, 0.15, (0.6, 16.0))[:g_c.size]
        assert np.allclose(g_c, ref, rtol=0, atol=1e-9 * np.max(np.abs(lam)))
        g_d = np.asarray(funs[False][0](x)).ravel()[:m]
        ref_d = _discrete_reference(lam, 0.15, (0.6, 16.0), m)
        assert np.allclose(g_d, ref_d, rtol=0, atol=1e-9 * np.max(np.abs(lam)))
        h = 1e-6
        fd = (np.asarray(funs[True][0](x + h)).ravel()[:m] -
              np.asarray(funs[True][0](x - h)).ravel()[:m]) / (2 * h)
        if np.min(np.abs(np.diff(ref[:m + 1]))) > 1e-4:
            checked += 1
            J = np.asarray(funs[True][1](x)).ravel()[:m]
            assert np.allclose(J, fd, rtol=1e-5, atol=1e-7 * np.max(np.abs(fd)))
    assert checked >= 5
    base = ho.IpoptMultistart(starts=2, seed=0, processes=1)
    assert "band_rows" not in base.settings()
    cont = ho.IpoptMultistart(starts=2, seed=0, processes=1, band_rows="continuous")
    assert cont.settings()["band_rows"] == "continuous"
    r0, r1 = base.solve(prob), cont.solve(prob)
    assert r0.feasible and r1.feasible
    assert r1.objective == pytest.approx(r0.objective, rel=1e-6)
    from hinf_opt.solvers.refine import _ipopt_options  # the refinement re-solves alike

    assert _ipopt_options(cont, ho.IpoptMultistart)["band_rows"] == "continuous"
    with pytest.raises(ho.ModelError):
        ho.IpoptMultistart(band_rows="smooth")
