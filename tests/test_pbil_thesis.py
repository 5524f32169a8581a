"""PBIL on the thesis problems (chapters 3-5) through the common TuningProblem and Result."""

import json

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt import config
from hinf_opt.solvers import CMAES, PBIL, DifferentialEvolution


@pytest.fixture(scope="module")
def wscc():
    return ho.cases.load("wscc_3m9b").problem("constrained", min_damping=0.202)


@pytest.mark.slow  # quick tier under 2 minutes: moved to the slow tier
def test_thesis_pbil_beats_thesis_design_in_18_of_20_seeds(wscc):
    """Thesis settings (22 bits, LR 0.1, MP 0.02, MS 0.05, 30 x 100): <= 1.5253 (the thesis
    PBIL design's value on this setting)."""
    objs = []
    for seed in range(20):
        r = PBIL(population=30, generations=100, seed=seed, progress=False).solve(wscc)
        assert r.evaluations == 3000
        objs.append(r.objective if r.feasible else np.inf)
    assert sum(o <= 1.5253 for o in objs) >= 18, objs


def test_pbil_same_seed_same_result_bit_for_bit(wscc):
    a = PBIL(population=20, generations=15, seed=5, progress=False).solve(wscc)
    b = PBIL(population=20, generations=15, seed=5, progress=False).solve(wscc)
    c = PBIL(population=20, generations=15, seed=6, progress=False).solve(wscc)
    assert a.theta == b.theta and a.history == b.history
    assert a.theta != c.theta


def test_pbil_history_and_result_json(wscc, tmp_path):
    r = PBIL(population=10, generations=5, seed=1, progress=False).solve(wscc)
    assert len(r.history) == 5
    assert {"best_objective", "entropy", "n_feasible"} <= set(r.history[0])
    assert r.history[0]["entropy"] > r.history[-1]["entropy"]
    back = ho.result.Result.load(r.save(tmp_path / "p.json"))
    assert back.to_dict() == r.to_dict()


def test_pbil_interrupt_keeps_the_best_so_far(wscc):
    calls = {"n": 0}

    def cb(info):
        calls["n"] += 1
        if info.generation == 3:
            raise KeyboardInterrupt

    r = PBIL(population=10, generations=50, seed=2, progress=False, callback=cb).solve(wscc)
    assert r.status == "interrupted" and r.evaluations == 30 and np.isfinite(r.objective)


@pytest.mark.parametrize("solver", [CMAES(evaluations=600, seed=0),
                                    DifferentialEvolution(evaluations=600, seed=0)],
                         ids=["cmaes", "de"])
def test_competitors_share_the_result_type(wscc, solver):
    r = solver.solve(wscc)
    assert r.solver == solver.name and r.evaluations <= 600 + 100
    assert r.feasible and r.objective < 10


def _thesis_and_open_loop(case):
    """The thesis design's and the open loop's (K = 0) objective and damping on the case's
    thesis variant, computed here from the controllers in the model file."""
    c = ho.cases.load(case)
    return c.analyse("thesis", "thesis"), c.analyse("none", "thesis")


@pytest.mark.slow
def test_eskom_2pss_meets_the_thesis_design():
    """Two PSS tuned together at the thesis bounds and budget (80 x 80): damping at least the
    thesis design's (0.2342) and an objective that removes at least 15 % of the thesis design's
    excess over the open loop (1017.45 vs 999.79: the objective's floor is the open loop's DC
    value, which no PSS moves, so a bound at the thesis value alone says little; measured:
    1013.27, 24 % removed)."""
    thesis, open_loop = _thesis_and_open_loop("eskom_2pss")
    p = ho.cases.load("eskom_2pss").problem("thesis")
    r = PBIL(population=80, generations=80, seed=0, progress=False).solve(p)
    assert r.feasible and r.min_damping >= thesis["min_damping"] - 1e-6
    excess = thesis["objective"] - open_loop["objective"]
    assert excess > 10  # (the premise: 17.66)
    assert r.objective <= thesis["objective"] - 0.15 * excess
    assert len(r.controllers) == 2 and [c["loop"] for c in r.controllers] == ["pss1", "pss2"]


@pytest.mark.slow
def test_eskom_pss_governor_meets_the_thesis_design():
    """PSS and governor together: damping at least the thesis design's (0.2141) with an
    objective no larger than the open loop's own (999.7932927, the floor no controller moves
    at DC; the thesis design is 1.2e-8 above it, measured: 2e-10 below it)."""
    thesis, open_loop = _thesis_and_open_loop("eskom_pss_gov")
    assert thesis["objective"] > open_loop["objective"]  # (the premise)
    p = ho.cases.load("eskom_pss_gov").problem("thesis")
    r = PBIL(population=80, generations=80, seed=0, polish=2, progress=False,
             polish_options={"processes": 1}).solve(p)
    assert r.feasible and r.min_damping >= thesis["min_damping"] - 1e-6
    assert r.objective <= open_loop["objective"]


def test_eskom_thesis_damping_policy_maximises_damping():
    """The scripts' own rule (keep the largest minimum damping) as a named policy."""
    p = ho.cases.load("eskom_2pss").problem("thesis", min_damping=None,
                                            grid=np.logspace(-2.5, 2.2, 400))
    r = PBIL(population=40, generations=40, seed=0, policy="thesis_damping",
             progress=False).solve(p)
    f = PBIL(population=40, generations=40, seed=0, progress=False).solve(p)
    # the script's rule chases damping (0.20 here) and lets the norm go; minimising the norm
    # with only stability required stays near the open loop's damping (0.101)
    assert r.min_damping > 0.18 > 0.12 > f.min_damping
    assert r.objective > f.objective


@pytest.mark.slow
def test_ch3_against_the_full_order_optimum():
    """17-variable (16 here: gamma is inert) 8th-order controller; a full-order hinfsyn
    controller of [W1 S; W3 T] reaches 0.7466: PBIL + an IPOPT polish run to convergence come
    within 10 % of it.

    The polish runs without IPOPT's stall stop (``stall_iterations=None``).  With the default
    (stop after 60 iterations without a 1e-6 relative gain) most polish starts stop on IPOPT's
    plateaus at 0.89-1.06 and which one gets past them depends on rounding: seed 0 gave 0.8154
    in an earlier environment, 0.8902 with casadi 3.8.2, 0.8826 with casadi 3.7.2 (the PBIL
    search identical, 0.9637, in both), and 4 of seeds 0-7 met the bound (0.815-0.925).  Run to
    convergence (measured with casadi 3.8.2) the three starts of seed 0 end at 0.8325, 0.8254
    and 0.8183 (status success); seeds 3 and 4: best 0.8152 and 0.8203."""
    p = ho.cases.load("ch3_siso").problem("thesis")
    r = PBIL(population=60, generations=150, seed=0, polish=3, progress=False,
             polish_options={"processes": 1, "stall_iterations": None}).solve(p)
    assert r.extra["pbil_objective"] < 1.6288  # the search alone: below the thesis' PBIL design
    assert any(h["status"] == "success" and h["objective"] == pytest.approx(r.objective)
               for h in r.extra["polish"])  # the design is a converged polish ending
    assert r.feasible and r.min_damping >= 0.149 - 1e-6
    assert r.objective <= 0.7466 * 1.10
    assert r.hinf_exact == pytest.approx(r.objective, rel=1e-3)  # a real design, not grid-gamed


def test_cli_tune_pbil_json(tmp_path, capsys):
    from hinf_opt.cli import main

    out = tmp_path / "r.json"
    code = main(["tune", "wscc_3m9b", "--solver", "pbil", "--seed", "3", "--generations", "20",
                 "--out", str(out), "--quiet"])
    assert code == 0
    d = json.loads(out.read_text())
    assert d["solver"] == "pbil" and d["seed"] == 3 and d["evaluations"] == 600
    assert d["controllers"][0]["loop"] == "pss" and "num" in d["controllers"][0]


@pytest.mark.slow  # (quick tier under 2 minutes)
def test_wscc_unconstrained_norm_at_least_one_rule():
    """App. G: no damping floor, the script keeps samples with objective >= 1 (K = 0 gives 0 on
    this channel). As a problem that is degenerate: its optimum is the bound itself."""
    p = ho.cases.load("wscc_3m9b").problem("unconstrained")
    assert p.objective_lower_bound == 1.0 and p.min_damping is None
    r = PBIL(population=30, generations=40, seed=0, progress=False).solve(p)
    assert r.feasible and 1.0 - 1e-9 <= r.objective <= 1.02
    assert r.min_damping > 0  # stability is always required
    assert "best_ever_damping" in r.history[-1]


@pytest.mark.slow
def test_global_search_reaches_the_best_known_3m9b_design(wscc):
    """PBIL as shipped for global search, candidates only (PBIL.hybrid: thesis settings,
    log-uniform search from 1e-3, IPOPT polish of the best 3; no extra starts): within 1 % of the best known 1.0525 in at least 10 of 20
    seeds at no more than 10x the thesis budget (30000 evaluations, polish included)."""
    wins, evals = 0, []
    for seed in range(20):
        r = PBIL.hybrid(population=30, generations=100, seed=seed, progress=False,
                        polish_starts=0, polish_options={"processes": 1}).solve(wscc)
        evals.append(r.evaluations)
        wins += r.feasible and r.objective <= 1.0525 * 1.01
    assert max(evals) <= 30000
    assert wins >= 10, wins


@pytest.mark.parametrize("N", [100, 300])  # threaded eigenvalues; and CasADi thread map
def test_batched_results_do_not_depend_on_the_thread_count(monkeypatch, N):
    U = np.random.default_rng(4).uniform(size=(N, 5))
    out = []
    for n in ("1", "2"):
        monkeypatch.setitem(config.defaults, "threads", int(n))
        p = ho.cases.load("wscc_3m9b").problem("constrained")
        r = p.evaluate_unit_batch(U)
        out.append((r["objective"], r["min_damping"], r["violation"]))
    for a, b in zip(*out):
        assert np.array_equal(a, b)
