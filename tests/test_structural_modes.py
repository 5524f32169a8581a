"""Held modes: modes no controller of the loops' structures moves, which the plant-only PBH test
cannot see (`hinf_opt.compile.structural_modes`).

The cases:

* a generated 3-machine power system (`families.power_system_problem`, washout PSS) whose
  absolute-angle reference mode is perturbed as in a model exported by a toolbox: machine 1's
  self-synchronising coefficient 1e-4 low, so the synchronising matrix's rows no longer sum to
  zero and the reference eigenvalue sits at about +0.003 in both models (it is at 0 to rounding,
  and unobservable from the speeds, in the generated model).  Before held modes every design was
  "unstable" under ``Stable(1e-4, exclude_fixed=True)`` (0 of 200 random designs feasible, the
  largest real part +0.0023 or more in every one);
* a small plant with an integrator (a controllable and observable eigenvalue at 0) under a
  washout lead-lag: K(0) = 0 for every parameter, so the closed loop keeps the eigenvalue 0.

Independent references: python-control's own LFT of the generalised plant with the controllers'
transfer functions (closed-loop poles), numpy eigenvalues of closed loops built here, and the
modal (residue) decomposition of the closed-loop channel by numpy eigenvectors.  Tolerances are
relative to the quantities compared and given where used.
"""

import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.cases.families import power_system_problem
from hinf_opt.compile.modes import ModeSpec, damping_of
from hinf_opt.model.structures import LeadLag
from hinf_opt.model.systems import GeneralizedPlant

MARGIN = 1e-4


# ----------------------------------------------------------------------------- the power system

def exported_like(gp):
    """The plant with machine 1's self-synchronising coefficient 1e-4 low."""
    A = gp.A.copy()
    A[gp.state_names.index("mac1.omega"), gp.state_names.index("mac1.delta")] *= 1 - 1e-4
    return GeneralizedPlant(A, gp.B, gp.C, gp.D, gp.n_w, gp.n_z, state_names=gp.state_names,
                            exogenous=gp.exogenous, controls=gp.controls,
                            performance=gp.performance, measurements=gp.measurements,
                            name=gp.name, damping_states=gp.damping_states)


@pytest.fixture(scope="module")
def power():
    d = power_system_problem(1, 3, grid_points=100)
    plants = {op: exported_like(gp) for op, gp in d["plants"].items()}
    return d, plants


def power_problem(power, **stable):
    d, plants = power
    ch, dm = d["channel"], d["damping"]
    return ho.Problem(plants, d["loops"],
                      objective=ho.Hinf(ch["inputs"], ch["outputs"], grid=d["grid"]),
                      constraints=[ho.Damping(dm["zeta_min"], band=dm["band"],
                                              exclude_fixed=True),
                                   ho.Stable(MARGIN, **stable)])


@pytest.fixture(scope="module")
def held(power):
    """The problem with both terms excluding fixed modes (built once; tests only read it)."""
    return power_problem(power, exclude_fixed=True)


def reference_eigenvalue(gp):
    lam = np.linalg.eigvals(gp.A)
    return lam[np.argmin(np.abs(lam))]


def control_poles(gp, loops, controllers):
    """Closed-loop poles by python-control's LFT (no hinf_opt code on the way)."""
    yi = [gp.measurements.index(lp.measurements[0]) for lp in loops]
    ui = [gp.controls.index(lp.controls[0]) for lp in loops]
    B = np.hstack([gp.B1, gp.B2[:, ui]])
    C = np.vstack([gp.C1, gp.C2[yi]])
    D = np.block([[gp.D11, gp.D12[:, ui]], [gp.D21[yi], gp.D22[np.ix_(yi, ui)]]])
    K = control.append(*[control.ss(control.tf(c["num"], c["den"])) for c in controllers])
    T = control.ss(gp.A, B, C, D).lft(K, len(ui), len(yi))
    return np.linalg.eigvals(T.A)


def test_the_perturbed_model_is_what_the_test_says(power, held):
    """The premise: the reference eigenvalue is +0.001..+0.01 (unstable) in both models, and
    the PBH test alone finds no fixed mode (it is no longer unobservable)."""
    d, plants = power
    for gp in plants.values():
        assert 1e-3 < reference_eigenvalue(gp).real < 1e-2
    for m in held.models:
        assert [f for f in m.loop.fixed if f.kind != "structural"] == []


def test_the_reference_mode_is_held_and_listed_with_why(power, held):
    prob = held
    d, plants = power
    assert set(prob.held_modes) == {"light", "heavy"}
    for op, gp in plants.items():
        (h,) = prob.held_modes[op]
        assert h.kind == "unmovable"
        assert abs(h.eigenvalue - reference_eigenvalue(gp)) <= 1e-9  # the open-loop place
        assert h.ratio <= 1e-3 and h.sampled_shift < h.eigenvalue.real + MARGIN
        assert "no controller of the loops' structures moves it" in h.why
        assert h.excluded_from == (prob.constraints.stable[0].describe(),)
    listed = [f for f in prob.excluded_fixed if f["kind"] == "unmovable"]
    assert sorted(f["model"] for f in listed) == ["heavy", "light"]
    assert all(f["why"] and f["radius"] > 0 for f in listed)


@pytest.mark.parametrize("seed, machines", [(0, 2), (0, 3), (1, 4)])
def test_the_reference_mode_is_held_on_other_generated_models(seed, machines):
    """The same perturbation on other draws (in the last two the first-order bound exceeds the
    distance Stable needs, 0.0275 vs 0.0116 and 0.0063 vs 0.0049, while no sampled design
    moves the mode more than half of it)."""
    d = power_system_problem(seed, machines, grid_points=50)
    plants = {op: exported_like(gp) for op, gp in d["plants"].items()}
    prob = power_problem((d, plants), exclude_fixed=True)
    for op, gp in plants.items():
        (h,) = prob.held_modes[op]
        assert h.kind == "unmovable" and abs(h.eigenvalue - reference_eigenvalue(gp)) <= 1e-9


def test_the_held_mode_stays_within_its_radius(power, held):
    """Independent of the detection's own samples: 40 other random designs, closed loops of the
    loop plant built here with numpy; the eigenvalue nearest the held place stays within the
    radius, and the next one at least twice the radius away (the mask picks the right one)."""
    prob = held
    rng = np.random.default_rng(12345)
    for m in prob.models:
        (h,) = prob.held_modes[m.name]
        lp = m.loop
        for u in rng.uniform(size=(40, prob.n_params)):
            ks = [lp_.structure.ss(th) for lp_, th in
                  zip(prob.loops, prob.split(prob.from_unit(u)))]
            K = control.append(*[control.ss(*k) for k in ks])
            Ak, Bk, Ck, Dk = K.A, K.B, K.C, K.D
            Acl = np.block([[lp.A + lp.B2 @ Dk @ lp.C2, lp.B2 @ Ck], [Bk @ lp.C2, Ak]])
            d = np.sort(np.abs(np.linalg.eigvals(Acl) - h.eigenvalue))
            assert d[0] <= h.radius and d[1] >= 2 * h.radius


def test_a_feasible_design_is_found_and_reported_feasible(power, held):
    """Before: every design unstable.  After: CMA-ES finds a feasible design; python-control's
    closed loop has every pole at Re <= -1e-4 but one, the held reference mode, within its
    radius of the open-loop place; the band's modes have damping >= 0.15."""
    prob = held
    U = np.random.default_rng(0).uniform(size=(200, prob.n_params))
    assert np.sum(prob.evaluate_unit_batch(U)["violation"] <= 1e-6) > 0
    r = ho.CMAES(evaluations=600, seed=1).solve(prob)
    assert r.feasible and not r.unmet
    assert np.isfinite(r.hinf_exact)
    assert sorted(f["model"] for f in r.fixed_modes) == ["heavy", "light"]
    d, plants = power
    for op, gp in plants.items():
        (h,) = prob.held_modes[op]
        poles = control_poles(gp, prob.loops, r.controllers)
        bad = poles[poles.real > -MARGIN]
        assert bad.size == 1 and abs(bad[0] - h.eigenvalue) <= h.radius
        band = poles[(np.abs(poles.imag) >= 0.6) & (np.abs(poles.imag) <= 16)]
        assert np.min(damping_of(band)) >= 0.15 - 1e-6
    for row in r.certification["terms"]:  # the exact norm is of the channel without it
        assert row["held_part"] <= 1e-3 * row["exact"]


@pytest.mark.slow
def test_ipopt_finds_a_feasible_design_too(power, held):
    """The NLP path (mode callbacks with the held eigenvalue masked), about 10 s."""
    prob = held
    r = ho.IpoptMultistart(starts=2, seed=1).solve(prob)
    assert r.feasible and not r.unmet and np.isfinite(r.hinf_exact)


def test_without_exclusion_a_held_mode_that_violates_a_term_is_an_error(power):
    """Damping excludes fixed modes, Stable does not: the held mode fails Stable for every
    design, so building the problem says so (as for the PBH test's fixed modes)."""
    with pytest.raises(ho.ModelError, match=r"violates closed loop stable, Re <= -0.0001 and "
                                            r"no controller of the loops' structures moves it"):
        power_problem(power)  # Stable without exclude_fixed (Damping has it: detection runs)


@pytest.mark.parametrize("exclude", [[0.0], [0.003], lambda lam: abs(lam) < 0.05])
def test_a_user_names_the_mode(power, exclude):
    """exclude= names it (a list of approximate eigenvalues, or a predicate) without
    exclude_fixed on Stable."""
    prob = power_problem(power, exclude=exclude)
    for op in ("light", "heavy"):
        (h,) = prob.held_modes[op]
        assert h.kind == "named" and "named by closed loop stable" in h.why
    U = np.random.default_rng(0).uniform(size=(200, prob.n_params))
    assert np.sum(prob.evaluate_unit_batch(U)["violation"] <= 1e-6) > 0


def test_naming_a_mode_the_loops_move_is_an_error(power):
    """The least damped electromechanical mode of the heavy model, named in a Damping term:
    the loops move it, so it cannot be left out by its place."""
    d, plants = power
    lam = np.linalg.eigvals(plants["heavy"].A)
    band = lam[(lam.imag >= 0.6) & (lam.imag <= 16)]
    worst = complex(band[np.argmin(damping_of(band))])
    with pytest.raises(ho.ModelError, match="moves with the controllers"):
        ho.Problem(plants, d["loops"], objective=ho.Hinf(d["channel"]["inputs"],
                                                         d["channel"]["outputs"], grid=d["grid"]),
                   constraints=[ho.Damping(0.15, band=(0.6, 16), exclude=[worst]),
                                ho.Stable(MARGIN, exclude_fixed=True)])


@pytest.mark.parametrize("bad, message", [
    ("x", "must be a predicate of an eigenvalue or a list of eigenvalues"),
    ([], "give at least one eigenvalue"),
    ([True], "expected numbers"),
    ([float("nan")], "must be finite"),
])
def test_bad_exclude_values(bad, message):
    with pytest.raises(ho.ModelError, match=message):
        ho.Stable(1e-4, exclude=bad)


def test_an_ambiguous_or_far_eigenvalue_is_an_error(power, held):
    """Halfway between the two closest modes of the light model's loop plant names neither
    clearly; 1e6 is near no mode."""
    lam = np.linalg.eigvals(held.models[0].loop.A)
    lam = lam[lam.imag >= 0]
    d = np.abs(lam[:, None] - lam[None, :]) + np.diag(np.full(lam.size, np.inf))
    i, j = np.unravel_index(np.argmin(d), d.shape)
    with pytest.raises(ho.ModelError, match="about as near"):
        power_problem(power, exclude=[(lam[i] + lam[j]) / 2])
    with pytest.raises(ho.ModelError, match="no mode of model"):
        power_problem(power, exclude=[1e6])


def test_the_ipopt_mode_rows_leave_the_held_mode_out(power, held):
    """The NLP's mode callbacks: the largest stability row is the largest Re + margin over the
    loop matrix's eigenvalues (numpy) but the held one, and its derivative matches central
    differences (h = 1e-6 in unit coordinates; 1e-4 relative: the row is smooth there)."""
    import casadi as ca

    prob = held
    u = prob.to_unit(prob.x0)
    for m in prob.models:
        (h,) = prob.held_modes[m.name]
        block = prob.mode_block(m.name, [ModeSpec(0.0, MARGIN, None, False)])
        rows = np.asarray(block(u)).ravel()
        n = int(round(np.sqrt(prob.a_loop[m.name].size1_out(0))))
        A = np.asarray(prob.a_loop[m.name](u)).reshape(n, n, order="F")
        lam = np.linalg.eigvals(A)
        keep = np.abs(lam - h.eigenvalue) > h.radius
        assert keep.sum() == lam.size - 1
        assert rows.max() == pytest.approx(np.max(lam[keep].real) + MARGIN, rel=1e-9)
        x = ca.MX.sym("u", prob.n_params)
        J = np.asarray(ca.Function("J", [x], [ca.jacobian(block(x), x)])(u))
        top = int(np.argmax(rows))
        fd = np.array([(np.asarray(block(u + 1e-6 * e)).ravel().max() -
                        np.asarray(block(u - 1e-6 * e)).ravel().max()) / 2e-6
                       for e in np.eye(prob.n_params)])
        np.testing.assert_allclose(J[top], fd, rtol=1e-4, atol=1e-4 * np.max(np.abs(fd)))


# -------------------------------------------------------------- a washout's zero pins a mode

def integrator_plant():
    """x1' = u (an integrator: the eigenvalue 0, controllable and observable), plus a lightly
    damped oscillator; y = x1 + x2; one washout lead-lag."""
    A = np.array([[0.0, 0, 0], [0, 0, 1], [0, -4.0, -0.04]])
    gp = ho.GeneralizedPlant.from_blocks(A, [[0.0], [0.0], [1.0]], [[1.0], [0.0], [1.0]],
                                         [[0.0, 1.0, 0.0], [0, 0, 0]], [[1.0, 1.0, 0.0]],
                                         D12=[[0.0], [0.1]])
    pss = LeadLag(stages=1, washout=5.0, kG=(-20.0, 20.0), T1=(0.01, 3.0), T2=(0.01, 1.0))
    return gp, [ho.Loop("y1", "u1", "K", pss)]


def integrator_problem(exclude_fixed=True):
    gp, loops = integrator_plant()
    prob = ho.Problem(gp, loops,
                      objective=ho.Hinf(["w1"], ["z1", "z2"], grid=np.logspace(-1, 2, 100)),
                      constraints=[ho.Damping(0.1, band=(1, 3), exclude_fixed=exclude_fixed),
                                   ho.Stable(1e-3, exclude_fixed=exclude_fixed)])
    return gp, prob


def test_the_plant_only_test_cannot_see_it():
    from hinf_opt.compile.fixed_modes import pbh_measures

    gp, prob = integrator_problem()
    lp = prob.models[0].loop
    assert [f for f in lp.fixed if f.kind != "structural"] == []
    c, o = pbh_measures(lp.A, lp.B2, lp.C2, [0.0])[0]
    assert min(c, o) > 0.1  # controllable and observable
    rank = np.linalg.matrix_rank  # and by an independent rank test
    assert rank(np.hstack([lp.A, lp.B2])) == rank(np.vstack([lp.A, lp.C2])) == lp.n


def test_a_washout_pins_the_integrator_mode():
    """Every design keeps the eigenvalue 0 (numpy, closed loops built here from the structure's
    transfer function via python-control); it is held as a structure zero; a feasible design
    is found and reported feasible, with a finite exact norm."""
    gp, prob = integrator_problem()
    (h,) = prob.held_modes["nominal"]
    assert h.kind == "structure zero" and abs(h.eigenvalue) < 1e-12
    assert "zero at s = 0" in h.why
    rng = np.random.default_rng(7)
    for u in rng.uniform(size=(20, prob.n_params)):
        K = prob.loops[0].structure.tf(prob.from_unit(u))
        G = control.ss(gp.A, gp.B2, gp.C2, gp.D22)
        cl = control.feedback(G, K, sign=+1)  # u = +K y
        assert np.min(np.abs(cl.poles())) < 1e-9
    r = ho.CMAES(evaluations=400, seed=1).solve(prob)
    assert r.feasible and np.isfinite(r.hinf_exact)
    assert [f["kind"] for f in r.fixed_modes] == ["structure zero"]


def test_the_exact_norm_is_of_the_channel_without_the_held_mode():
    """The report splits the held mode off the closed-loop channel: the rest's response equals
    the full response minus the mode's residue term R / (jw - l) (numpy eigenvectors of the
    closed loop), to 1e-8 relative, so the reported norm is that of the rest."""
    from hinf_opt.compile.structural_modes import EigenvalueMask, split_off

    gp, prob = integrator_problem()
    theta = np.array([0.5, 0.2, -1.0])  # T1, T2, kG
    cl = prob.numeric_closed_loop(theta)
    ch = cl.channel((("w1",), ("z1", "z2")))
    (h,) = prob.held_modes["nominal"]
    (A2, B2, C2, D2), part = split_off(ch.A, ch.B, ch.C, ch.D, EigenvalueMask([h]))
    assert A2.shape[0] == ch.A.shape[0] - 1
    lam, V = np.linalg.eig(ch.A)
    j = int(np.argmin(np.abs(lam - h.eigenvalue)))
    W = np.linalg.inv(V)
    R = np.outer(ch.C @ V[:, j], W[j] @ ch.B)
    w = np.logspace(-1, 2, 30)
    full = np.array([ch.C @ np.linalg.solve(1j * x * np.eye(ch.A.shape[0]) - ch.A, ch.B) + ch.D
                     for x in w])
    rest = np.array([C2 @ np.linalg.solve(1j * x * np.eye(A2.shape[0]) - A2, B2) + D2
                     for x in w])
    expect = full - np.array([R / (1j * x - lam[j]) for x in w])
    np.testing.assert_allclose(rest, expect, rtol=0, atol=1e-8 * np.max(np.abs(full)))
    rep = prob.report(theta)
    if rep["feasible"]:
        assert np.isfinite(rep["hinf_exact"])


def test_without_exclusion_nothing_changes():
    """No term excludes fixed modes nor names any: no detection, the problem as before (the
    eigenvalue 0 fails Re <= -1e-3 in every design)."""
    gp, prob = integrator_problem(exclude_fixed=False)
    assert prob.held_modes == {}
    U = np.random.default_rng(0).uniform(size=(50, prob.n_params))
    r = prob.evaluate_unit_batch(U)
    assert np.all(r["violation"] > 0) and np.all(r["max_real"] > -1e-9)


def test_the_generated_model_with_its_exact_reference_mode_is_unchanged():
    """There the PBH test finds the reference mode (unobservable) and deflates it: nothing is
    held, and the bench's power problem is as before."""
    d = power_system_problem(1, 3, grid_points=100)
    ch, dm = d["channel"], d["damping"]
    prob = ho.Problem(d["plants"], d["loops"],
                      objective=ho.Hinf(ch["inputs"], ch["outputs"], grid=d["grid"]),
                      constraints=[ho.Damping(dm["zeta_min"], band=dm["band"],
                                              exclude_fixed=True),
                                   ho.Stable(MARGIN, exclude_fixed=True)])
    assert prob.held_modes == {}
    assert all(any(f.kind == "unobservable" for f in m.loop.fixed) for m in prob.models)
