"""The nonsmooth local solver: the BFGS-SQP engine on functions whose minimisers are known, its
QP against scipy, and `ho.BFGS` on generated and thesis problems (results checked with
python-control's norm of an independently built closed loop)."""

import json

import control
import numpy as np
import pytest
from scipy.optimize import minimize

import hinf_opt as ho
from hinf_opt import cases
from hinf_opt.solvers import nonsmooth
from test_exact import _closed_loop, _sof_problem


def _it(x, f, g, c=None, J=None):
    p = x.size
    c = np.zeros(0) if c is None else np.atleast_1d(np.asarray(c, float))
    J = np.zeros((0, p)) if J is None else np.atleast_2d(np.asarray(J, float))
    return nonsmooth.Iterate(x, float(f), np.asarray(g, float), c, J, None)


def test_bfgs_minimises_a_nonsmooth_function():
    # f = |x1 - 0.3| + 2 |x2 - 0.6| + (x1 - 0.3)^2: minimum 0 at (0.3, 0.6), a kink on both axes
    def fun(x):
        a, b = x[0] - 0.3, x[1] - 0.6
        return _it(x, abs(a) + 2 * abs(b) + a * a, [np.sign(a) + 2 * a, 2 * np.sign(b)])

    lo, hi = np.zeros(2), np.ones(2)
    out = nonsmooth.minimise(fun, np.array([0.9, 0.1]), lo, hi, nonsmooth.Options(max_iter=200))
    assert out.point.f < 1e-6
    assert np.allclose(out.x, [0.3, 0.6], atol=1e-6)


def test_trial_limits_with_an_exact_bound_take_the_same_steps():
    """`Options.trial_limits`: a ``fun`` that returns a bounded trial exactly where the trial's
    penalty exceeds the limit (its lower bound then the value itself) gives the same run, bit
    for bit, with fewer full evaluations; a bounded trial is never accepted."""
    def value(x):
        a, b = x[0] - 0.3, x[1] - 0.6
        return abs(a) + 2 * abs(b) + a * a + 0.5 * abs(x[0] + x[1] - 0.8), a, b

    def fun(x):
        f, a, b = value(x)
        s = np.sign(x[0] + x[1] - 0.8)
        return _it(x, f, [np.sign(a) + 2 * a + 0.5 * s, 2 * np.sign(b) + 0.5 * s],
                   [x[0] - 0.7], [[1.0, 0.0]])

    seen = {"bounded": 0}

    def fun_limits(x, limit=None):
        if limit is not None:
            rho, phi_max = limit
            f = value(x)[0]
            it = nonsmooth.Iterate(x, f, None, np.array([x[0] - 0.7]), None, None, bounded=True)
            if not (it.phi(rho) <= phi_max):
                seen["bounded"] += 1
                return it
        return fun(x)

    lo, hi = np.zeros(2), np.ones(2)
    x0 = np.array([0.95, 0.05])
    a = nonsmooth.minimise(fun, x0, lo, hi, nonsmooth.Options(max_iter=200))
    b = nonsmooth.minimise(fun_limits, x0, lo, hi,
                           nonsmooth.Options(max_iter=200, trial_limits=True))
    assert seen["bounded"] > 0
    assert a.history == b.history and np.array_equal(a.x, b.x) and a.status == b.status
    assert a.evaluations == b.evaluations and a.stationarity == b.stationarity


def test_the_line_search_stops_bisecting_at_the_values_noise():
    """`Options.noise`: at a jump of phi just past the iterate (a mode entering a damping band)
    every trial fails; without a noise floor the bisection goes on to the 1e-14 bracket, with one
    it ends once the bracket's predicted change (width x the model decrease) is below noise
    |phi|, at the same ending.  Where no bracket gets that short (a kink the line search brackets
    in a few trials) the run is bit for bit the same."""
    def jump(x):  # f = -x1 + x2^2, plus 1 once x1 > 0.5: the start sits on the jump
        f = -x[0] + x[1] ** 2 + (1.0 if x[0] > 0.5 else 0.0)
        return _it(x, f, [-1.0, 2 * x[1]], [], np.zeros((0, 2)))

    lo, hi = np.zeros(2), np.ones(2)
    x0 = np.array([0.5, 0.0])
    runs = {nz: nonsmooth.minimise(jump, x0, lo, hi, nonsmooth.Options(max_iter=50, noise=nz))
            for nz in (0.0, 1e-9)}
    for o in runs.values():
        assert o.status in ("converged", "line_search_failed") and o.iterations == 0
        assert np.array_equal(o.x, x0)
    # one line search (H is fresh: no reset) bisects [0, 1] max_ls = 40 times without the
    # floor; with it until the width w has w x delta <= 1e-9 x |phi| (delta = 0.1, the first
    # step's length: w <= 5e-9, 28 halvings)
    assert runs[0.0].evaluations == 1 + 40
    assert 1 + 27 <= runs[1e-9].evaluations <= 1 + 30
    # a smooth function's line searches never get near the floor: the same run bit for bit
    def smooth(x):
        a, b = x[0] - 0.3, x[1] - 0.6
        return _it(x, abs(a) + 2 * b * b, [np.sign(a), 4 * b], [], np.zeros((0, 2)))

    a, b = (nonsmooth.minimise(smooth, np.array([0.9, 0.1]), lo, hi,
                               nonsmooth.Options(max_iter=200, noise=nz)) for nz in (0.0, 1e-9))
    assert a.history == b.history and np.array_equal(a.x, b.x) and a.evaluations == b.evaluations


def test_bfgs_sqp_meets_a_nonsmooth_constraint():
    # min (x1 - 0.9)^2 + (x2 - 0.8)^2  s.t.  max(x1, x2) <= 0.5: the solution (0.5, 0.5) sits on
    # the constraint's kink
    def fun(x):
        j = int(np.argmax(x))
        return _it(x, (x[0] - 0.9) ** 2 + (x[1] - 0.8) ** 2, [2 * (x[0] - 0.9), 2 * (x[1] - 0.8)],
                   [x[j] - 0.5], [np.eye(2)[j]])

    lo, hi = np.zeros(2), np.ones(2)
    out = nonsmooth.minimise(fun, np.array([0.1, 0.2]), lo, hi, nonsmooth.Options(max_iter=300))
    assert out.point.violation <= 1e-8
    assert np.allclose(out.x, [0.5, 0.5], atol=1e-5), out.x


def test_penalty_qp_matches_scipy():
    """The steering QP: min_d rho g'd + sum max(0, c + J d) + d' H^-1 d / 2 in the box, with
    H = L L'; against SLSQP on the epigraph form."""
    rng = np.random.default_rng(4)
    for _ in range(5):
        p, m = 3, 2
        L = np.tril(rng.standard_normal((p, p))) + 3 * np.eye(p)
        H = L @ L.T
        g = rng.standard_normal(p)
        c = rng.standard_normal(m)
        J = rng.standard_normal((m, p))
        lo, hi = -np.ones(p), np.ones(p)
        rho = 0.5
        d, _ = nonsmooth.penalty_qp(L, rho * g, c, J, lo, hi)
        Hi = np.linalg.inv(H)

        def q(d):
            return rho * g @ d + np.sum(np.maximum(0, c + J @ d)) + 0.5 * d @ Hi @ d

        # epigraph: variables (d, s), s >= 0, s >= c + J d
        def obj(z):
            return rho * g @ z[:p] + z[p:].sum() + 0.5 * z[:p] @ Hi @ z[:p]

        cons = [{"type": "ineq", "fun": lambda z: z[p:] - c - J @ z[:p]}]
        ref = minimize(obj, np.zeros(p + m), method="SLSQP", constraints=cons,
                       bounds=[(a, b) for a, b in zip(lo, hi)] + [(0, None)] * m,
                       options={"ftol": 1e-12, "maxiter": 500})
        assert np.all(d >= lo - 1e-9) and np.all(d <= hi + 1e-9)
        assert q(d) <= ref.fun + 1e-7 * max(1.0, abs(ref.fun))


@pytest.mark.parametrize("seed,n,m,p", [(0, 4, 1, 1), (4, 5, 1, 2),
                                        pytest.param(3, 10, 2, 3, marks=pytest.mark.slow)])
def test_bfgs_stabilises_and_beats_the_known_gain(seed, n, m, p):
    """From K = 0 (the open loop, unstable by construction) and 2 Sobol starts: every start
    ends stable, and the best design's norm (python-control, on a closed loop built with numpy)
    is below the norm of the gain the plant was built around."""
    sof, prob = _sof_problem(seed, n, m, p)
    r = ho.BFGS(starts=2, seed=0, processes=1, perturbed=0).solve(prob)
    assert r.feasible and len(r.history) == 3
    assert all(h["feasible"] for h in r.history)
    K = np.asarray(r.theta, float).reshape(sof.known_gain.shape)
    ref = control.norm(control.ss(*_closed_loop(sof, K)), "inf")
    assert r.objective == pytest.approx(ref, rel=1e-6)
    k0 = control.norm(control.ss(*_closed_loop(sof, sof.known_gain)), "inf")
    assert ref < k0
    for h in r.history:
        assert h["stationarity"] >= 0 and h["evaluations"] > 0 and h["phases"]


def test_bfgs_is_deterministic_and_resumes():
    sof, prob = _sof_problem(0, 4, 1, 1)
    solver = ho.BFGS(starts=3, seed=5, processes=1, perturbed=0)
    a = solver.solve(prob)
    b = ho.BFGS(starts=3, seed=5, processes=1, perturbed=0).solve(prob)
    assert [h["theta"] for h in a.history] == [h["theta"] for h in b.history]
    # interrupted after the second finished start (an event, not a clock), then resumed
    seen = []

    def ck(build):
        seen.append(1)
        if len(seen) == 2:
            raise KeyboardInterrupt

    part = ho.BFGS(starts=3, seed=5, processes=1, perturbed=0).solve(prob, checkpoint=ck)
    assert part.status == "interrupted" and len(part.history) == 2
    full = ho.BFGS(starts=3, seed=5, processes=1, perturbed=0).solve(prob, resume=part.checkpoint)
    assert [h["theta"] for h in full.history] == [h["theta"] for h in a.history]
    assert full.objective == a.objective
    with pytest.raises(ho.ModelError, match="settings"):
        ho.BFGS(starts=3, seed=5, processes=1, perturbed=0, max_iter=7).solve(prob, resume=part.checkpoint)


def test_bfgs_perturbed_starts_are_drawn_around_the_best_ending_and_resume():
    """``perturbed=k``: k more starts after the given ones, seeded steps from the first round's
    best ending in BFGS's coordinates; a run interrupted in either round resumes to the
    uninterrupted one."""
    sof, prob = _sof_problem(0, 4, 1, 1)
    kw = dict(starts=3, seed=5, processes=1, perturbed=3)
    a = ho.BFGS(**kw).solve(prob)
    assert [h["start"] for h in a.history] == list(range(7))
    first = ho.BFGS(starts=3, seed=5, processes=1, perturbed=0).solve(prob)  # the first round
    assert [h["theta"] for h in a.history[:4]] == [h["theta"] for h in first.history]
    assert a.objective <= first.objective
    # the second round starts where the first one's best ended, up to the radius
    tiny = ho.BFGS(**{**kw, "perturb_radius": 1e-9}).solve(prob)
    best = min((h for h in tiny.history[:4] if h["feasible"]), key=lambda h: h["objective"])
    for h in tiny.history[4:]:
        assert np.allclose(h["theta0"], best["theta"], rtol=1e-6, atol=1e-9)
    wide = ho.BFGS(**{**kw, "perturb_radius": 0.3}).solve(prob)
    assert not np.allclose(wide.history[4]["theta0"], best["theta"], rtol=1e-3)
    assert [h["theta"] for h in ho.BFGS(**kw).solve(prob).history] == \
        [h["theta"] for h in a.history]
    for stop_after in (2, 5):  # in the first round, in the second
        seen = []

        def ck(build, stop_after=stop_after):
            seen.append(1)
            if len(seen) == stop_after:
                raise KeyboardInterrupt

        part = ho.BFGS(**kw).solve(prob, checkpoint=ck)
        assert part.status == "interrupted" and len(part.history) == stop_after
        full = ho.BFGS(**kw).solve(prob, resume=json.loads(json.dumps(part.checkpoint)))
        assert [h["theta"] for h in full.history] == [h["theta"] for h in a.history]
    with pytest.raises(ho.ModelError, match="settings"):
        ho.BFGS(**{**kw, "perturbed": 2}).solve(prob, resume=part.checkpoint)
    for bad in ({"perturbed": -1}, {"perturb_radius": 0.0}, {"perturb_radius": 1.5},
                {"perturb_radius": float("nan")}):
        with pytest.raises(ho.ModelError):
            ho.BFGS(**bad)


def test_bfgs_perturbed_rounds_are_around_the_best_so_far_and_resume():
    """``perturb_rounds=r``: up to r rounds of ``perturbed`` starts, a round after the first
    only when the one before improved the best ending by ``perturb_gain``; the first rounds are
    those of fewer rounds bit for bit (so more rounds never end worse), each round starts
    around the best ending of all the starts before it, and a run interrupted in a later round
    resumes to the uninterrupted one."""
    sof, prob = _sof_problem(2, 8, 3, 2)
    kw = dict(starts=2, seed=3, processes=1, perturbed=2)
    one = ho.BFGS(**kw, perturb_rounds=1).solve(prob)
    three = ho.BFGS(**kw, perturb_rounds=3).solve(prob)
    assert [h["start"] for h in three.history] == list(range(9))  # every round improved
    assert [h["theta"] for h in three.history[:5]] == [h["theta"] for h in one.history]
    assert three.objective <= one.objective
    objs = [h["objective"] if h["feasible"] else np.inf for h in three.history]
    for a in (3, 5, 7):  # each round that ran after the first: the one before improved
        if a > 3:
            assert min(objs[:a]) <= (1 - 1e-3) * min(objs[:a - 2])
    tiny = ho.BFGS(**kw, perturb_rounds=3, perturb_radius=1e-9).solve(prob)
    for a in range(3, len(tiny.history), 2):
        best = min((h for h in tiny.history[:a] if h["feasible"]), key=lambda h: h["objective"])
        for h in tiny.history[a:a + 2]:  # (a 1e-9 step in BFGS's coordinates, in unit ones)
            assert np.allclose(prob.to_unit(np.asarray(h["theta0"])),
                               prob.to_unit(np.asarray(best["theta"])), rtol=0, atol=1e-7), a
    # a round that finds nothing better ends the rounds
    short = ho.BFGS(starts=1, seed=0, processes=1, perturbed=2, perturb_rounds=3).solve(prob)
    objs = [h["objective"] for h in short.history]
    assert len(objs) == 6 and min(objs[4:]) > (1 - 1e-3) * min(objs[:4]) and \
        min(objs[2:4]) < (1 - 1e-3) * min(objs[:2])
    # the rounds draw different perturbations
    steps = [np.asarray(h["theta0"]) for h in three.history[3:7]]
    assert not np.allclose(steps[0], steps[2]) and not np.allclose(steps[1], steps[3])
    seen = []

    def ck(build):
        seen.append(1)
        if len(seen) == 6:  # in the second perturbed round
            raise KeyboardInterrupt

    part = ho.BFGS(**kw, perturb_rounds=3).solve(prob, checkpoint=ck)
    assert part.status == "interrupted" and len(part.history) == 6
    full = ho.BFGS(**kw, perturb_rounds=3).solve(prob,
                                                  resume=json.loads(json.dumps(part.checkpoint)))
    assert [h["theta"] for h in full.history] == [h["theta"] for h in three.history]
    with pytest.raises(ho.ModelError, match="settings"):
        ho.BFGS(**kw, perturb_rounds=2).solve(prob, resume=part.checkpoint)
    for bad in ({"perturb_rounds": 0}, {"perturb_rounds": -1}, {"perturb_rounds": 1.5},
                {"perturb_rounds": True}, {"perturb_gain": -0.1}, {"perturb_gain": 2.0},
                {"perturb_gain": float("nan")}):
        with pytest.raises(ho.ModelError):
            ho.BFGS(**bad)


def test_bfgs_workers_equal_serial():
    sof, prob = _sof_problem(0, 4, 1, 1)
    a = ho.BFGS(starts=3, seed=2, processes=1).solve(prob)
    b = ho.BFGS(starts=3, seed=2, processes=2).solve(prob)
    assert [h["theta"] for h in a.history] == [h["theta"] for h in b.history]


def test_bfgs_smib_meets_the_thesis_floor():
    """SMIB with the thesis' damping floor 0.274 (ch. 2): from x0 and 4 Sobol starts every start
    converges on the floor, and the best ends within 0.5 % of the best known 0.8892 (IPOPT; the
    thesis' 0.89), in either of BFGS's coordinates."""
    prob = cases.load("smib").problem()
    for coordinates in ("log", "linear"):
        r = ho.BFGS(starts=4, seed=1, processes=1, coordinates=coordinates,
                    perturbed=0).solve(prob)
        assert r.feasible
        assert r.min_damping >= 0.274 - 1e-6
        assert r.objective <= 0.8892 * 1.005
        assert r.objective >= 0.8892 * (1 - 1e-3)  # nothing below the best known design
        assert all(h["status"] == "converged" and h["feasible"] for h in r.history)


def test_bfgs_rejects_bad_settings():
    for kw in ({"starts": -1}, {"max_iter": 0}, {"tol": 0.0}, {"restarts": -2},
               {"exact": "yes"}, {"sampler": "grid"}, {"trial_bounds": 1}):
        with pytest.raises(ho.ModelError):
            ho.BFGS(**kw)
    with pytest.raises(ho.ModelError, match="exact"):
        cases.load("smib").problem(exact=1)
    with pytest.raises(ho.ModelError, match="exact"):
        ho.Hinf(["w"], ["z"], grid="exactly")


def test_cli_tune_bfgs_and_pbil_bfgs(tmp_path, capsys):
    """`hinf-opt tune --solver bfgs` and `--solver pbil+bfgs` write results whose designs
    meet the floor; the resumable runs list names bfgs; options of other solvers are refused;
    the hybrid's polish shows its progress."""
    import json

    from hinf_opt.cli import main

    out = tmp_path / "b.json"
    assert main(["tune", "smib", "--solver", "bfgs", "--starts", "1", "--processes", "1",
                 "--perturbed", "0", "--out", str(out), "--quiet"]) == 0
    line = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    r = ho.Result.load(out)
    assert line["solver"] == "bfgs" == r.solver and r.feasible and len(r.history) == 2
    assert r.min_damping >= 0.274 - 1e-6
    assert all("stationarity" in h for h in r.history)
    assert r.hinf_exact == pytest.approx(r.objective, rel=1e-6)
    out2 = tmp_path / "pb.json"
    assert main(["tune", "smib", "--solver", "pbil+bfgs", "--population", "8",
                 "--generations", "3", "--polish", "1", "--processes", "1", "--out", str(out2),
                 "--quiet"]) == 0
    capsys.readouterr()
    r2 = ho.Result.load(out2)
    assert r2.solver == "pbil+bfgs" and "BFGS polish of 1 candidates" in r2.message
    assert r2.settings["solver"]["polish_solver"] == "bfgs"
    assert main(["tune", "smib", "--solver", "bfgs", "--population", "8", "--out",
                 str(tmp_path / "x.json")]) == 2
    assert "not used by --solver bfgs" in capsys.readouterr().err
    out3 = tmp_path / "pb3.json"
    assert main(["tune", "smib", "--solver", "pbil+bfgs", "--population", "8",
                 "--generations", "3", "--polish", "1", "--polish-starts", "1",
                 "--processes", "1", "--out", str(out3)]) == 0
    err = capsys.readouterr().err  # the polish's groups and starts have progress lines
    r3 = ho.Result.load(out3)
    # each group's perturbed rounds after its starts: 1 to perturb_rounds rounds of k
    k, rounds = ho.BFGS().perturbed, ho.BFGS().perturb_rounds
    extra = len(r3.extra["polish"]) - 3
    assert "and x0 + 1 starts" in r3.message and extra % k == 0 and \
        2 * k <= extra <= 2 * k * rounds
    assert f"(each group + {k} to {k * rounds} perturbed)" in r3.message
    assert "[pbil+bfgs] BFGS polish: x0 + 1 starts on the problem" in err
    assert "BFGS polish: 1 candidates of the search" in err
    assert err.count("[bfgs] start") == 3 + extra
    assert main(["tune", "smib", "--solver", "pbil", "--polish-starts", "2", "--out",
                 str(tmp_path / "y.json")]) == 2
    assert "--polish-starts: not used by --solver pbil" in capsys.readouterr().err


def test_bench_runs_bfgs_within_its_budget():
    from hinf_opt.bench import problems as P
    from hinf_opt.bench.solvers import run_solver

    name = "sof/n4m1p1/s0"
    out = run_solver(P.build(name), P.get(name), "bfgs", 0, 300)
    assert out["evaluations"] <= 300 and out["feasible"] and out["dropped_starts"] == 0
    assert sum(s["evaluations"] for s in out["start_outcomes"]) == out["evaluations"]
    # a start cut by the budget stops inside it, the ending's one or two checks (its point,
    # and the best iterate where that differs) counted, not after it
    name = "sof/n8m2p2/s2"
    out = run_solver(P.build(name), P.get(name), "bfgs", 0, 300)
    assert 298 <= out["evaluations"] <= 300 and out["dropped_starts"] == 0 and out["feasible"]
    assert out["start_outcomes"][-1]["status"] == "evaluation_limit"
    assert out["hinf_exact"] == pytest.approx(out["objective"], rel=1e-6)
    assert out["trace"] and out["trace"][-1][1] == pytest.approx(out["objective"])


def test_log_sampler_spreads_starts_over_the_decades():
    from hinf_opt.solvers.multistart import start_points

    p = cases.load("smib").problem()
    U = start_points(p, 64, 0, "log", include_x0=False)
    th = np.array([p.from_unit(u) for u in U])
    k = th[:, 0]  # pss.k in [0, 20]: log-uniform over [0.02, 20]
    assert np.all((k >= 0.02 * (1 - 1e-9)) & (k <= 20))
    assert np.mean(k < 0.63) == pytest.approx(0.5, abs=0.1)  # the geometric mid-point
    U2 = start_points(p, 64, 0, "sobol", include_x0=False)
    assert np.mean(np.array([p.from_unit(u) for u in U2])[:, 0] < 0.63) < 0.1
    r = ho.BFGS(starts=2, seed=0, sampler="log", processes=1, perturbed=0).solve(p)
    assert r.feasible and r.settings["solver"]["sampler"] == "log"


def test_cli_bfgs_interrupted_and_resumed(tmp_path, capsys, monkeypatch):
    """A bfgs run stopped after its first start (a SIGINT sent from inside the run, after the
    start finished: an event, not a clock) resumes to the uninterrupted run's result."""
    import os
    import signal

    from hinf_opt.cli import main
    from hinf_opt.solvers import bfgs as B

    full = tmp_path / "full.json"
    assert main(["tune", "smib", "--solver", "bfgs", "--starts", "2", "--processes", "1",
                 "--out", str(full), "--quiet"]) == 0
    capsys.readouterr()
    orig = B.BFGS.run_start
    calls = []

    def run_start(self, problem, u0, index):
        o = orig(self, problem, u0, index)
        calls.append(index)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGINT)
        return o

    monkeypatch.setattr(B.BFGS, "run_start", run_start)
    part = tmp_path / "part.json"
    code = main(["tune", "smib", "--solver", "bfgs", "--starts", "2", "--processes", "1",
                 "--out", str(part), "--quiet", "--checkpoint-every", "1000"])
    capsys.readouterr()
    assert code == 130
    r = ho.Result.load(part)
    assert r.status == "interrupted" and len(r.history) <= 1
    monkeypatch.setattr(B.BFGS, "run_start", orig)
    assert main(["tune", "--resume", str(part), "--quiet"]) == 0
    capsys.readouterr()
    a, b = ho.Result.load(part), ho.Result.load(full)
    assert [h["theta"] for h in a.history] == [h["theta"] for h in b.history]
    assert a.objective == b.objective


def test_cli_perturbed_starts(tmp_path, capsys):
    """``--perturbed N`` reaches BFGS and IPOPT (and is recorded in the result); a solver that
    has no perturbed starts refuses it."""
    from hinf_opt.cli import main

    out = tmp_path / "r.json"
    assert main(["tune", "smib", "--solver", "bfgs", "--starts", "1", "--perturbed", "2",
                 "--processes", "1", "--out", str(out), "--quiet"]) == 0
    r = ho.Result.load(out)
    # x0 + 1 start, then 1-3 rounds of 2 (a round after the first only where one improved)
    assert r.settings["solver"]["perturbed"] == 2 and len(r.history) in (4, 6, 8)
    assert main(["tune", "smib", "--solver", "bfgs", "--starts", "1", "--perturbed", "2",
                 "--perturb-rounds", "1", "--processes", "1", "--out",
                 str(tmp_path / "r1.json"), "--quiet"]) == 0
    r1 = ho.Result.load(tmp_path / "r1.json")
    assert r1.settings["solver"]["perturb_rounds"] == 1 and len(r1.history) == 4
    assert [h["theta"] for h in r1.history] == [h["theta"] for h in r.history[:4]]
    assert main(["tune", "smib", "--solver", "ipopt", "--starts", "1", "--perturbed", "1",
                 "--perturb-rounds", "1", "--processes", "1", "--out",
                 str(tmp_path / "ri.json"), "--quiet"]) == 0
    ri = ho.Result.load(tmp_path / "ri.json")
    assert ri.settings["solver"]["perturbed"] == 1 and len(ri.history) == 3
    for flag in ("--perturbed", "--perturb-rounds"):
        assert main(["tune", "smib", "--solver", "cmaes", flag, "2",
                     "--out", str(tmp_path / "x.json"), "--quiet"]) != 0
        assert flag in capsys.readouterr().err
    with pytest.raises(SystemExit):  # argparse: R >= 1
        main(["tune", "smib", "--solver", "bfgs", "--perturb-rounds", "0",
              "--out", str(tmp_path / "x.json"), "--quiet"])
    assert "--perturb-rounds" in capsys.readouterr().err


def test_pieces_qp_matches_scipy():
    """The penalty QP with the objective a max of pieces: min rho max_i(F_i + G_i d) - rho f +
    sum max(0, c + J d) + d' H^-1 d / 2 in the box, against SLSQP on the epigraph form."""
    rng = np.random.default_rng(8)
    for m in (0, 2):
        for _ in range(4):
            p, k = 4, 3
            L = np.tril(rng.standard_normal((p, p))) + 3 * np.eye(p)
            Hi = np.linalg.inv(L @ L.T)
            F = rng.uniform(0.5, 1.0, k)
            F[0] = 1.0
            f = F.max()
            G = rng.standard_normal((k, p))
            c = rng.standard_normal(m)
            J = rng.standard_normal((m, p))
            lo, hi = -np.ones(p), np.ones(p)
            rho = 0.7
            d, _ = nonsmooth.penalty_qp(L, None, c, J, lo, hi, pieces=(rho, f - F, G))

            def q(d):
                return (rho * (np.max(F + G @ d) - f) + np.sum(np.maximum(0, c + J @ d)) +
                        0.5 * d @ Hi @ d)

            def obj(z):  # z = (d, t, s)
                return rho * z[p] + z[p + 1:].sum() + 0.5 * z[:p] @ Hi @ z[:p]

            cons = [{"type": "ineq", "fun": lambda z: z[p] - (F - f) - G @ z[:p]}]
            if m:
                cons.append({"type": "ineq", "fun": lambda z: z[p + 1:] - c - J @ z[:p]})
            ref = minimize(obj, np.zeros(p + 1 + m), method="SLSQP", constraints=cons,
                           bounds=[(a, b) for a, b in zip(lo, hi)] + [(None, None)] +
                           [(0, None)] * m, options={"ftol": 1e-12, "maxiter": 500})
            assert ref.success
            assert np.all(d >= lo - 1e-9) and np.all(d <= hi + 1e-9)
            assert q(d) <= ref.fun + 1e-7 * max(1.0, abs(ref.fun))


def test_bfgs_sqp_on_a_max_of_pieces():
    """f = max of three quadratics, given as pieces, with a linear constraint: the minimiser
    (found by SLSQP on the epigraph) is where two pieces and the constraint meet; the engine
    with the pieces in its QP reaches it to 1e-6, and so does the engine that sees only the
    max (f, its active gradient), in more iterations or as many."""
    a = np.array([[0.2, 0.3], [0.8, 0.4], [0.5, 0.9]])
    w = np.array([1.0, 1.5, 0.7])

    def pieces(x):
        F = np.array([wi * np.sum((x - ai) ** 2) for ai, wi in zip(a, w)])
        G = np.array([2 * wi * (x - ai) for ai, wi in zip(a, w)])
        return F, G

    def fun(x, with_pieces):
        F, G = pieces(x)
        j = int(np.argmax(F))
        it = _it(x, F[j], G[j], [x[0] + x[1] - 0.9], [[1.0, 1.0]])
        if with_pieces:
            it.F, it.G = F, G
        return it

    ref = minimize(lambda z: z[2], np.array([0.4, 0.4, 1.0]), method="SLSQP",
                   constraints=[{"type": "ineq", "fun": lambda z: z[2] - pieces(z[:2])[0]},
                                {"type": "ineq", "fun": lambda z: 0.9 - z[0] - z[1]}],
                   options={"ftol": 1e-14, "maxiter": 500})
    lo, hi = np.zeros(2), np.ones(2)
    outs = {}
    for wp in (True, False):
        outs[wp] = nonsmooth.minimise(lambda x: fun(x, wp), np.array([0.95, 0.05]), lo, hi,
                                      nonsmooth.Options(max_iter=500, tol=1e-9))
        assert outs[wp].point.violation <= 1e-8
        assert np.allclose(outs[wp].x, ref.x[:2], atol=1e-5), (wp, outs[wp].x, ref.x)
    assert outs[True].iterations <= outs[False].iterations


def test_log_coordinates_map_and_chain_the_gradient():
    """BFGS's "log" coordinates: the box maps onto itself, the map inverts, only nonnegative
    linearly scaled parameters are mapped, and the chained gradient equals central
    differences of the objective in those coordinates."""
    from hinf_opt.compile.exact import oracle
    from hinf_opt.solvers.bfgs import _coordinates

    p = cases.load("smib").problem("thesis").exact()
    m = _coordinates(p, oracle(p), "log")
    assert m.idx.size == p.n_params  # all five lead-lag parameters are nonnegative
    u = np.array([0.0, 1.0, 0.3, 0.01, 0.7])
    assert np.allclose(m.to_u(m.to_x(u)), u, atol=1e-15)
    assert m.to_x(np.zeros(5)).tolist() == [0.0] * 5 and np.allclose(m.to_x(np.ones(5)), 1)
    x = m.to_x(p.to_unit(p.x0))
    q = m.evaluate(x)
    h = 1e-6
    fd = np.array([(m.evaluate(x + h * e).f - m.evaluate(x - h * e).f) / (2 * h)
                   for e in np.eye(5)])
    assert np.linalg.norm(q.g - fd) <= 1e-5 * np.linalg.norm(fd)
    fdc = np.array([(m.evaluate(x + h * e).c - m.evaluate(x - h * e).c) / (2 * h)
                    for e in np.eye(5)]).T
    i = int(np.argmax(q.c))  # the damping abscissa
    assert np.linalg.norm(q.J[i] - fdc[i]) <= 1e-5 * max(np.linalg.norm(fdc[i]), 1e-8)
    # a problem whose parameters may be negative (static gains in [-b, b]) is left as it is
    sof, prob = _sof_problem(0, 4, 1, 1)
    assert type(_coordinates(prob, oracle(prob), "log")).__name__ == "_Identity"


def test_log_coordinates_chain_the_pieces_once_however_often_a_point_is_asked():
    """The local pieces' gradients in "log" coordinates are the oracle's chained by du/dx, also
    when a point is asked again (a restart starts from the previous phase's last point)."""
    from types import SimpleNamespace

    from hinf_opt.solvers.bfgs import _LogCoordinates

    G_u = np.array([[1.0, 2.0, 3.0], [-1.0, 0.5, 4.0]])

    class Inner:  # an oracle whose pieces_at sets fresh u-gradients each time, as Oracle's
        row_scale = np.ones(0)
        evaluations = 0

        def evaluate(self, u, objective=True):
            return SimpleNamespace(u=u, f=1.0, g=np.ones(3), J=np.zeros((0, 3)),
                                   g_max_real=np.ones(3), F=None, G=None)

        def pieces_at(self, q):
            q.F, q.G = np.array([1.0, 0.9]), G_u.copy()
            return q

    m = _LogCoordinates(Inner(), np.array([0, 2]), np.array([3.0, 2.0]))
    q = m.evaluate(np.array([0.4, 0.5, 0.9]))
    want = G_u * q._dudx[None, :]
    assert q._dudx[1] == 1.0 and q._dudx[0] != 1.0
    for _ in range(3):
        q = m.pieces_at(q)
        assert np.array_equal(q.G, want)


def test_the_hybrid_also_polishes_from_the_multistart_s_starts():
    """``polish_starts=k``: x0 and the k points `BFGS(starts=k, seed)` starts from join PBIL's
    candidates in the polish (one history entry each), named in the message and settings."""
    p = ho.cases.load("smib").problem("thesis")
    kw = dict(population=8, generations=3, seed=2, polish=2, polish_solver="bfgs",
              progress=False, polish_options={"processes": 1, "max_iter": 15, "perturbed": 0})
    plain = ho.PBIL.hybrid(polish_starts=0, **kw).solve(p)
    more = ho.PBIL.hybrid(polish_starts=2, **kw).solve(p)
    assert len(more.extra["polish"]) == len(plain.extra["polish"]) + 3
    assert "and x0 + 2 starts" in more.message
    assert more.settings["solver"]["polish_starts"] == 2
    assert "polish_starts" not in plain.settings["solver"]
    with pytest.raises(ValueError, match="polish_starts"):
        ho.PBIL.hybrid(polish_starts=-1)
    # by default the polish also starts where the polish solver alone would (x0 and its default
    # number of starts); without a polish there is nothing to start
    assert ho.PBIL.hybrid(polish_solver="bfgs").polish_starts == ho.BFGS().starts
    assert ho.PBIL.hybrid().polish_starts == ho.IpoptMultistart().starts
    assert ho.PBIL.hybrid(polish=0).polish_starts == 0 and ho.PBIL().polish_starts == 0
    default = ho.PBIL.hybrid(**{**kw, "polish": 1}).solve(p)
    assert len(default.extra["polish"]) == 1 + 1 + ho.BFGS().starts
    assert default.settings["solver"]["polish_starts"] == ho.BFGS().starts
    # the polish is BFGS with its options: each group's perturbed round after its starts
    pert = ho.PBIL.hybrid(polish_starts=2, **{**kw, "polish_options": {
        **kw["polish_options"], "perturbed": 2, "perturb_rounds": 1}}).solve(p)
    assert len(pert.extra["polish"]) == len(more.extra["polish"]) + 2 + 2


@pytest.mark.parametrize("local", ["bfgs", "ipopt"])
def test_the_hybrid_checks_its_polish_options_when_made(local):
    """What the hybrid sets itself, a name the polish solver does not know and a value it
    refuses are errors naming the option when the hybrid is made, not after the search."""
    def made(**po):
        return ho.PBIL.hybrid(polish_solver=local, polish_options=po)

    for k, use in (("starts", "polish_starts="), ("include_x0", "polish_starts="),
                   ("seed", "seed=")):
        with pytest.raises(ho.ModelError, match=rf"polish_options\['{k}'\].*use {use}"):
            made(**{k: 1})
    with pytest.raises(ho.ModelError, match=r"polish_options\['bogus'\]: expected an option of "
                       + ("BFGS" if local == "bfgs" else "IpoptMultistart") + r" \(.*max_iter"):
        made(bogus=1)
    with pytest.raises(ho.ModelError, match=r"polish_options\['max_iter'\]: .*>= 1, got -1"):
        made(max_iter=-1)
    with pytest.raises(ho.ModelError, match="polish_options: expected a dict"):
        ho.PBIL.hybrid(polish_options=[1])
    assert made(max_iter=20, processes=1).polish_options == {"max_iter": 20, "processes": 1}


@pytest.mark.parametrize("local", ["bfgs", "ipopt"])
def test_the_hybrid_ends_no_worse_than_its_local_solver_alone_and_resumes_between_groups(
        local, tmp_path):
    """The polish's starts group runs on the problem as the local solver alone would: its
    endings are that solver's (same seed and count) bit for bit, so the hybrid ends no worse;
    a Ctrl+C in the candidates group keeps the finished starts group, the result file holding
    that checkpoint loads (schema), and the resumed run is the uninterrupted one."""
    p = ho.cases.load("smib").problem("thesis")
    opts = {"processes": 1, "max_iter": 15}
    alone = (ho.BFGS if local == "bfgs" else ho.IpoptMultistart)(starts=2, seed=3, **opts)
    ref = alone.solve(p)
    kw = dict(population=8, generations=3, seed=3, polish=2, polish_solver=local,
              progress=False, polish_options=opts, polish_starts=2)
    full = ho.PBIL.hybrid(**kw).solve(p)
    k = len(ref.history)  # x0 + 2 starts (and with BFGS its perturbed rounds)
    if local == "bfgs":
        b = ho.BFGS()
        assert k - 3 in range(b.perturbed, b.perturbed * b.perturb_rounds + 1, b.perturbed)
    else:
        assert k == 3
    assert [h["theta"] for h in full.extra["polish"][:k]] == [h["theta"] for h in ref.history]
    assert (full.feasible, -full.objective) >= (ref.feasible, -ref.objective)
    def ck(build):  # Ctrl+C once the first start of the candidates group has finished
        pol = (build().checkpoint or {}).get("polish")
        if isinstance(pol, dict) and pol.get("group") == 1:
            raise KeyboardInterrupt

    part = ho.PBIL.hybrid(**kw).solve(p, checkpoint=ck)
    assert part.status == "interrupted"
    pol = part.checkpoint["polish"]
    assert pol["kind"] == "pbil_polish" and pol["group"] == 1 and len(pol["done"]) == 1
    assert len(pol["running"]["outcomes"]) == 1
    assert len(part.extra["polish"]) == k + 1
    part = ho.Result.load(part.save(tmp_path / "part.json"))
    resumed = ho.PBIL.hybrid(**kw).solve(p, resume=part.checkpoint)
    assert resumed.theta == full.theta and resumed.objective == full.objective
    assert resumed.extra["polish"] == full.extra["polish"]
    damaged = json.loads(json.dumps(part.checkpoint))
    damaged["polish"]["group"] = 0
    with pytest.raises(ho.ModelError, match="polish"):
        ho.PBIL.hybrid(**kw).solve(p, resume=damaged)


@pytest.mark.parametrize("which", ["smib", "sof"])
def test_bfgs_rejects_by_a_bound_only_trials_the_exact_values_reject(which):
    """With ``trial_bounds`` (the default) every trial the oracle's lower bound rejects is also
    rejected by its exact objective and rows (the cutoff asked again with them), so the line
    search takes the steps it would take on exact values; the rejections are not rare (they
    are the point).  With ``trial_bounds=False`` no cutoff is asked."""
    from hinf_opt.compile.exact import oracle
    from hinf_opt.solvers.multistart import start_points

    if which == "smib":
        prob = cases.load("smib").problem("thesis")
    else:
        prob = _sof_problem(5, 9, 3, 3, damping=0.1)[1]
    solver = ho.BFGS(starts=0, include_x0=False, processes=1, perturbed=0)
    pe = solver.prepare(prob)
    orc = oracle(pe)
    plain = orc.evaluate
    seen = {"bounded": 0, "full": 0}

    def checked(u, objective=True, cutoff=None):
        q = plain(u, objective=objective, cutoff=cutoff)
        if cutoff is None:
            return q
        if not q.bounded:
            seen["full"] += 1
            return q
        seen["bounded"] += 1
        st = (dict(orc._hints), {k: list(v) for k, v in orc._tracked.items()}, orc._key)
        full = plain(u, objective=objective)
        orc._hints, orc._tracked, orc._key = st
        assert q.f <= full.f and np.array_equal(q.c, full.c)
        assert cutoff(full.f, full.c), "a trial the exact values do not reject"
        return q

    orc.evaluate = checked
    try:
        for i, u0 in enumerate(start_points(prob, 3, 1, "sobol", True)):
            solver.run_start(pe, u0, i)
        assert seen["bounded"] >= 10 and seen["full"] > 0, seen
        seen.update(bounded=0, full=0)
        off = ho.BFGS(starts=0, include_x0=False, processes=1, perturbed=0, trial_bounds=False)
        off.run_start(pe, start_points(prob, 0, 1, "sobol", True)[0], 0)
        assert seen == {"bounded": 0, "full": 0}
    finally:
        del orc.evaluate
