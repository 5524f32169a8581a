"""The tuning core: compiled LFT objective vs the symbolic closed-loop state space and vs
python-control; eigenvalue-sensitivity derivatives vs finite differences; determinism; bad input.

Tolerances: LFT vs state space 1e-9 relative (two exact formulas in double precision; the
measured agreement is 1e-11..1e-16); vs python-control 1e-8 (its realisation of the controller
transfer functions differs from ours, which costs a few digits on the high-order ch3 controller);
derivatives vs central differences (h = 1e-6 in unit coordinates) 1e-4 relative to the
largest entry of the row (the differences themselves carry ~1e-5 of truncation error on the
18-state Eskom modes; the objective gradient agrees to 1e-5).
"""

import json

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import hinf_opt as ho
from hinf_opt.model.systems import freqresp

VARIANTS = [("smib", "thesis"), ("ch3_siso", "thesis"), ("wscc_3m9b", "constrained"),
            ("eskom_2pss", "thesis"), ("eskom_pss_gov", "thesis")]


@pytest.fixture(scope="module")
def problems():
    out = {}
    for case, variant in VARIANTS:
        c = ho.cases.load(case)
        # a coarser grid keeps the state-space reference cheap; the LFT code path is the same
        out[case] = c.problem(variant, grid=np.logspace(-2, 2.2, 150))
    return out


def sigma_from_state_space(p, theta):
    A, B, C, D = p.closed_loop_ss(theta)
    rows = []
    for ch in p.channels:
        iw = p.plant.exogenous_index(ch.inputs)
        iz = p.plant.performance_index(ch.outputs)
        H = freqresp(A, B[:, iw], C[iz], D[np.ix_(iz, iw)], p.grid)
        rows.append(np.linalg.svd(H, compute_uv=False)[:, 0])
    return np.array(rows)


def sigma_from_python_control(p, theta):
    """Independent: python-control's LFT of the generalised plant with the structures' TFs."""
    gp = p.plant
    S_y = np.zeros((len(p.loops), gp.n_y))
    S_u = np.zeros((gp.n_u, len(p.loops)))
    for i, lp in enumerate(p.loops):
        S_y[i, gp.measurement_index(lp.measurements)[0]] = 1
        S_u[gp.control_index(lp.controls)[0], i] = 1
    B = np.hstack([gp.B1, gp.B2 @ S_u])
    C = np.vstack([gp.C1, S_y @ gp.C2])
    D = np.block([[gp.D11, gp.D12 @ S_u], [S_y @ gp.D21, S_y @ gp.D22 @ S_u]])
    P = control.ss(gp.A, B, C, D)
    Ks = p.controllers(theta)
    K = Ks[0] if len(Ks) == 1 else control.append(*[control.ss(k) for k in Ks])
    T = P.lft(control.ss(K), len(p.loops), len(p.loops))
    H = np.moveaxis(T.frequency_response(p.grid).frdata, -1, 0)
    rows = []
    for ch in p.channels:
        iw = gp.exogenous_index(ch.inputs)
        iz = gp.performance_index(ch.outputs)
        rows.append(np.linalg.svd(H[:, iz][:, :, iw], compute_uv=False)[:, 0])
    return np.array(rows)


def rel(a, b):
    return np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-12 * np.max(np.abs(b))))


@pytest.mark.parametrize("case", [c for c, _ in VARIANTS])
def test_lft_objective_equals_symbolic_state_space(problems, case):
    p = problems[case]
    rng = np.random.default_rng(7)
    for k in range(4):
        theta = p.x0 if k == 0 else p.from_unit(rng.uniform(size=p.n_params))
        assert rel(p.sigma_rows(theta), sigma_from_state_space(p, theta)) < 1e-9
        assert p.objective(theta) == pytest.approx(np.max(sigma_from_state_space(p, theta)),
                                                   rel=1e-9)


@settings(max_examples=25, deadline=None)
@given(case=st.sampled_from([c for c, _ in VARIANTS]), seed=st.integers(0, 2**32 - 1))
def test_lft_objective_equals_python_control(problems, case, seed):
    p = problems[case]
    theta = p.from_unit(np.random.default_rng(seed).uniform(size=p.n_params))
    assert rel(p.sigma_rows(theta), sigma_from_python_control(p, theta)) < 1e-8


@pytest.mark.parametrize("case", ["smib", "wscc_3m9b", "eskom_pss_gov"])
def test_mode_constraint_jacobian_matches_finite_differences(problems, case):
    import casadi as ca

    p = problems[case]
    rng = np.random.default_rng(3)
    for which in ("loop",):
        cb = p.mode_constraint(which, zeta=0.2, fd_hessian=False)
        u = ca.MX.sym("u", p.n_params)
        g = cb(u)
        F = ca.Function("F", [u], [g, ca.jacobian(g, u)])
        for _ in range(3):
            u0 = rng.uniform(0.2, 0.8, p.n_params)
            g0, J = (np.asarray(x) for x in F(u0))
            h = 1e-6
            Jfd = np.column_stack([
                (np.asarray(F(u0 + h * e)[0]) - np.asarray(F(u0 - h * e)[0])).ravel() / (2 * h)
                for e in np.eye(p.n_params)])
            # generic points: modes distinct, ordering locally constant
            scale = np.maximum(np.abs(J).max(axis=1, keepdims=True), 1e-8)
            assert np.max(np.abs(J - Jfd) / scale) < 1e-4


def test_mode_constraint_values_are_damping(problems):
    p = problems["smib"]
    theta = p.x0
    cb = p.mode_constraint("loop", zeta=0.274, ratio=True, fd_hessian=False)
    g = np.asarray(cb(p.to_unit(theta))).ravel()
    lam = p.loop_eigenvalues(theta)
    zeta = -lam.real / np.abs(lam)
    assert g[0] == pytest.approx(0.274 - zeta.min(), abs=1e-12)


def test_objective_gradient_matches_finite_differences(problems):
    p = problems["wscc_3m9b"]
    u0 = np.random.default_rng(1).uniform(0.2, 0.8, p.n_params)
    f, g = (np.asarray(x).ravel() for x in p.value_and_grad(u0))
    h = 1e-7
    fd = np.array([(float(p.objective_fn(u0 + h * e)) - float(p.objective_fn(u0 - h * e)))
                   / (2 * h) for e in np.eye(p.n_params)])
    assert np.allclose(g, fd, rtol=1e-5, atol=1e-8 * abs(f[0]))


def test_batch_equals_single_evaluations(problems):
    p = problems["eskom_2pss"]
    U = np.random.default_rng(2).uniform(size=(7, p.n_params))
    r = p.evaluate_unit_batch(U)
    for i in range(7):
        e = p.evaluate(p.from_unit(U[i]))
        assert r["objective"][i] == pytest.approx(e.objective, rel=1e-12)
        assert r["min_damping"][i] == pytest.approx(e.min_damping, rel=1e-9, abs=1e-12)
        cl = p.numeric_closed_loop(p.from_unit(U[i]))
        assert e.min_damping == pytest.approx(cl.min_damping(), rel=1e-9, abs=1e-12)


def test_batched_loop_matrices_equal_the_symbolic_closed_loop(problems):
    """The numpy assembly of the batched path against CasADi's closed-loop A (same formula
    written twice: agreement to round-off, 1e-12 of the largest entry)."""
    for p in problems.values():
        U = np.random.default_rng(5).uniform(size=(4, p.n_params))
        M = p.loop_matrices(U)
        n = M.shape[1]
        for i in range(4):
            ref = np.asarray(p.a_loop[p.model_names[0]](U[i])).reshape(n, n, order="F")
            assert np.max(np.abs(M[i] - ref)) <= 1e-12 * np.max(np.abs(ref))


def test_thesis_controller_through_the_problem_reproduces_cases_md():
    c = ho.cases.load("smib")
    p = c.problem("thesis")
    theta = np.array([1.931, 9.243, 2.878, 7.821, 19.066])
    assert p.objective(theta) == pytest.approx(3.213911, rel=1e-5)
    assert p.evaluate(theta).min_damping == pytest.approx(0.271694, rel=1e-5)
    rep = p.report(theta)
    assert rep["hinf_exact"] == pytest.approx(3.2140721, rel=1e-6)
    assert not rep["feasible"] and "damping >= 0.274 not met" in rep["unmet"][0]


# ----- bad input -------------------------------------------------------------------------------

def test_inverted_bounds():
    c = ho.cases.load("smib")
    with pytest.raises(ValueError, match="k"):
        c.problem("thesis", bounds={"pss": {"k": (5, 1)}})


def test_x0_outside_bounds():
    p = ho.cases.load("smib").problem("thesis")
    with pytest.raises(ho.ModelError, match=r"pss.k = 50 is outside its bounds \[0, 20\]"):
        p.check_theta([50, 1, 1, 1, 1], "x0")
    from hinf_opt.solvers import IpoptMultistart

    with pytest.raises(ho.ModelError, match="outside its bounds"):
        IpoptMultistart(starts=0).solve(p, x0=[50, 1, 1, 1, 1])


def test_unknown_signal_in_channel():
    with pytest.raises(ho.SignalError, match="unknown performance output 'z9'"):
        ho.cases.load("smib").problem("thesis", channels=[(["w1"], ["z9"])])


def test_structure_that_does_not_fit():
    from hinf_opt.model.structures import StaticGain

    with pytest.raises(ho.ModelError, match="does not fit the loop"):
        ho.cases.load("smib").problem("thesis", structures={"pss": StaticGain(2, 1)})


@pytest.mark.parametrize("grid,msg", [([0.0, 1.0, 2.0], "positive"),
                                      ([1.0, 3.0, 2.0], "strictly increasing"),
                                      ([1.0, np.nan], "NaN")])
def test_bad_grid(grid, msg):
    with pytest.raises(ho.ModelError, match=msg):
        ho.cases.load("smib").problem("thesis", grid=grid)


def test_unreachable_damping_target_says_which_mode():
    from hinf_opt.solvers import IpoptMultistart

    p = ho.cases.load("smib").problem("thesis", min_damping=0.95)
    r = IpoptMultistart(starts=2, seed=0, processes=1, max_iter=60).solve(p)
    assert not r.feasible and r.status == "infeasible"
    assert r.unmet and "damping >= 0.95 not met on nominal: mode" in r.unmet[0]


def test_min_damping_out_of_range():
    with pytest.raises(ho.ModelError, match="min_damping"):
        ho.cases.load("smib").problem("thesis", min_damping=1.5)


# ----- results and determinism -----------------------------------------------------------------

def test_result_round_trip(tmp_path):
    from hinf_opt.verify.result import Result
    from hinf_opt.solvers import IpoptMultistart

    p = ho.cases.load("smib").problem("thesis")
    r = IpoptMultistart(starts=1, seed=4, processes=1, max_iter=40).solve(p)
    path = r.save(tmp_path / "r.json")
    back = Result.load(path)
    assert back.to_dict() == r.to_dict()
    d = json.loads(path.read_text())
    for k in ("controllers", "objective", "hinf_exact", "min_damping", "evaluations",
              "wall_time_s", "solver", "seed", "status"):
        assert k in d
    assert d["controllers"][0]["loop"] == "pss" and len(d["controllers"][0]["num"]) == 3
    tf = back.transfer_functions()[0]
    assert isinstance(tf, control.TransferFunction)
    # the saved controller reproduces the saved objective through the analysis path
    assert ho.cases.load("smib").analyse([tf])["objective"] == pytest.approx(r.objective,
                                                                               rel=1e-9)


@pytest.mark.slow  # (quick tier under 2 minutes)
def test_ipopt_same_seed_same_result_bit_for_bit():
    from hinf_opt.solvers import IpoptMultistart

    p = ho.cases.load("wscc_3m9b").problem("constrained")
    a = IpoptMultistart(starts=3, seed=11, processes=2, max_iter=80).solve(p)
    b = IpoptMultistart(starts=3, seed=11, processes=1, max_iter=80).solve(p)
    assert a.theta == b.theta and a.objective == b.objective
    assert [h["theta"] for h in a.history] == [h["theta"] for h in b.history]
    c = IpoptMultistart(starts=3, seed=12, processes=1, max_iter=80).solve(p)
    assert [h["theta0"] for h in c.history][1:] != [h["theta0"] for h in a.history][1:]


# ----- general generalised plants: MIMO controllers, matrix channels ---------------------------

def random_gp(seed, n=5, nw=2, nz=3, nu=2, ny=2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + 1.0) * np.eye(n)
    B = rng.standard_normal((n, nw + nu))
    C = rng.standard_normal((nz + ny, n))
    D = 0.3 * rng.standard_normal((nz + ny, nw + nu))
    return ho.GeneralizedPlant(A, B, C, D, nw, nz)


@pytest.mark.parametrize("kind", ["static", "state_space", "two_loops"])
def test_mimo_controllers_and_matrix_channels(kind):
    """MIMO static gains and fixed-order state-space controllers (the LeVerrier path), D22 != 0,
    a 2-input matrix channel (closed-form sigma-max) and a column channel: LFT objective vs the
    symbolic state space vs python-control."""
    from hinf_opt.model.structures import StateSpaceFixedOrder, StaticGain

    gp = random_gp(5)
    if kind == "two_loops":
        from hinf_opt.cases.thesis import FirstOrder

        loops = [ho.Loop(("y1",), ("u2",), "K1", FirstOrder()),
                 ho.Loop(("y2",), ("u1",), "K2", StaticGain(1, 1, D=(-0.5, 0.5)))]
    else:
        s = StaticGain(2, 2, D=(-0.3, 0.3)) if kind == "static" else \
            StateSpaceFixedOrder(2, 2, 2, A=(-3, 1), B=(-1, 1), C=(-1, 1), D=(-0.3, 0.3))
        loops = [ho.Loop(("y1", "y2"), ("u1", "u2"), "K", s)]
    chans = [(["w1", "w2"], ["z1", "z2", "z3"]), (["w2"], ["z1", "z3"])]
    p = ho.TuningProblem(gp, loops, chans, np.logspace(-1, 2, 60))
    rng = np.random.default_rng(9)
    for _ in range(3):
        theta = p.from_unit(rng.uniform(size=p.n_params))
        ref = sigma_from_state_space(p, theta)
        assert rel(p.sigma_rows(theta), ref) < 1e-9
        cl = p.numeric_closed_loop(theta)
        for k, ch in enumerate(p.channels):
            assert rel(cl.sigma_max(p.grid, ch), ref[k]) < 1e-9
    # the batched damping path (numpy loop matrices, threaded chunks from 128 candidates on)
    U = rng.uniform(size=(300, p.n_params))
    r = p.evaluate_unit_batch(U)
    for i in (0, 149, 150, 299):
        cl = p.numeric_closed_loop(p.from_unit(U[i]))
        assert r["min_damping"][i] == pytest.approx(cl.min_damping(), rel=1e-9, abs=1e-12)


def test_buffered_casadi_calls_equal_numpy_conversions():
    """`BufferedFunction` (CasADi function buffers, used by the batch map and IPOPT's rows)
    against CasADi's own call and DM -> numpy conversion: dense and sparse outputs, several
    outputs, a row vector; `dm_vector` against numpy's column-major flattening."""
    import casadi as ca

    from hinf_opt.compile.callbacks import BufferedFunction, dm_vector

    x = ca.MX.sym("x", 3, 2)
    low = ca.MX(ca.Sparsity.lower(3), ca.vertcat(x[0, 0], x[1, 0], x[2, 0], x[1, 1],
                                                    x[2, 1], x[0, 1]))
    F = ca.Function("F", [x], [ca.vertcat(ca.vec(x) * 2, ca.sin(x[0, 0])), low,
                               ca.horzcat(x[0, 0], x[1, 1], x[2, 1])])
    rng = np.random.default_rng(0)
    for _ in range(5):
        v = rng.standard_normal(6)
        got = BufferedFunction(F)(v)
        ref = [np.asarray(t) for t in F(v.reshape(3, 2, order="F"))]
        assert len(got) == 3
        for g, r in zip(got, ref):
            assert g.shape == r.shape and np.array_equal(g, r)
    with pytest.raises(ValueError, match="input entries"):
        BufferedFunction(F)(np.zeros(5))
    M = ca.DM(rng.standard_normal((4, 3)))
    assert np.array_equal(dm_vector(M), np.asarray(M).ravel(order="F"))
    S = ca.DM(ca.Sparsity.lower(3), [1.0, 2, 3, 4, 5, 6])
    assert np.array_equal(dm_vector(S), np.asarray(S).ravel(order="F"))


def test_the_automatic_grid_goes_to_a_copy_and_variants_keep_every_setting():
    """A term without a grid gets the automatic one in the problem's own copy (the user's term
    may serve other problems); with_structures / with_objective keep refine, and the
    single-model shorthand's with_structures keeps its stability margin."""
    from hinf_opt.model.terms import default_grid

    tp = ho.cases.load("smib").problem("thesis")
    ch = tp.channels[0]
    t = ho.Hinf(ch.inputs, ch.outputs)
    nb = t <= 100.0
    p = ho.Problem(tp.plant, tp.loops, objective=t, constraints=[ho.Damping(0.1), nb],
                   refine=2)
    assert t.grid is None and nb.terms[0] is t  # the user's terms as they were
    term = p.objective_terms[0]
    assert term is not t and p.constraints.norms[0].terms[0] is term and p.terms == (term,)
    np.testing.assert_array_equal(term.grid, default_grid(p.plants.values()))
    assert p.with_structures({}).refine == 2 and p.with_objective(p.objective_terms).refine == 2
    q = ho.TuningProblem(tp.plant, tp.loops, tp.channels, tp.grid, stability_margin=1e-3,
                         refine=1).with_structures({})
    assert q.refine == 1 and q.stability_margin == 1e-3
    assert [c.margin for c in q.constraints.stable] == [1e-3]


def test_the_compiled_form_is_built_at_first_use_once_and_shared_by_threads():
    """Declaring a problem compiles nothing (its checks still run: a pole on a grid frequency
    is an error at once, see test_modelling); the first evaluation builds the compiled form,
    later ones and a second solve reuse the same objects; two threads asking at once build it
    once; the numbers equal those of a problem compiled before any evaluation."""
    import threading

    from hinf_opt.cases.families import random_sof

    def build():
        sof = random_sof(3, 4, 2, 2)
        gp = sof.plant
        return ho.Problem(gp, [sof.loop], objective=ho.Hinf(gp.exogenous, gp.performance),
                          constraints=[ho.Stable(1e-3)])

    p = build()
    assert not p.compiled and "symbolic" not in p.__dict__
    assert p.n_params == 4 and p.lower.shape == (4,)  # the declaration is all there
    th = p.from_unit(np.full(p.n_params, 0.3))
    e1 = p.evaluate(th)
    assert p.compiled
    fn, batch = p.objective_fn, p.compiled_form._batch
    e2 = p.evaluate(th)
    assert p.objective_fn is fn and p.compiled_form._batch is batch
    assert (e1.objective, e1.violation) == (e2.objective, e2.violation)
    # two threads at once: one compilation, the same functions for both
    q = build()
    seen, barrier = [], threading.Barrier(2)

    def first_use():
        barrier.wait()
        seen.append(q.objective_fn)

    ts = [threading.Thread(target=first_use) for _ in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert len(seen) == 2 and seen[0] is seen[1]
    assert q.evaluate(th).objective == e1.objective
    # an attribute that is not part of the compiled form is still an AttributeError
    with pytest.raises(AttributeError, match="no attribute 'not_there'"):
        _ = q.not_there


def test_a_problem_is_immutable_and_variants_are_new_problems():
    """Assigning to a built problem is an error naming `replace`; `replace(...)` declares a new
    problem from the same arguments with the changes (checked anew, the original untouched);
    `with_x0` shares the analyses and compiled form; a solve from another x0 leaves the
    caller's problem as it was."""
    from hinf_opt.cases.families import random_sof

    sof = random_sof(3, 4, 2, 2)
    gp = sof.plant
    p = ho.Problem(gp, [sof.loop], objective=ho.Hinf(gp.exogenous, gp.performance),
                   constraints=[ho.Stable(1e-3)], name="a")
    x0 = np.array(p.x0)
    for name, value in (("name", "b"), ("x0", x0), ("refine", 2), ("anything", 1)):
        with pytest.raises(AttributeError, match=r"immutable.*replace"):
            setattr(p, name, value)
    with pytest.raises(AttributeError, match="immutable"):
        del p.name
    assert all(isinstance(getattr(p, k), tuple) for k in ("loops", "notes", "objective_terms",
                                                         "terms"))
    q = p.replace(name="b", constraints=[ho.Stable(1e-2)])
    assert (p.name, q.name) == ("a", "b")
    assert [c.margin for c in p.constraints.stable] == [1e-3]
    assert [c.margin for c in q.constraints.stable] == [1e-2]
    with pytest.raises(TypeError, match="unknown argument"):
        p.replace(min_damping=0.1)
    with pytest.raises(ho.ModelError, match="outside its bounds"):
        p.replace(x0=p.upper + 1)
    th = p.from_unit(np.full(p.n_params, 0.4))
    e = p.evaluate(th)
    r = p.with_x0(th)
    assert np.array_equal(r.x0, th) and np.array_equal(p.x0, x0)
    assert r.compiled_form is p.compiled_form  # nothing compiled again
    assert r.evaluate(th).objective == e.objective
    from hinf_opt.solvers import BFGS

    BFGS(starts=0, max_iter=3, processes=1, perturbed=0).solve(p, x0=th)
    assert np.array_equal(p.x0, x0)
    # the shorthand's own arguments
    t = ho.cases.load("smib").problem("thesis")
    t2 = t.replace(min_damping=0.1)
    assert type(t2) is type(t) and t2.min_damping == 0.1 and t.min_damping != 0.1
