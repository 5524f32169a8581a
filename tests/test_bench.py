"""The benchmark suite (hinf_opt.bench): resumable sweeps, Dask = local, metrics by hand,
problem names and the COMPleib source, the parser, the report."""

import argparse
import json
import math

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.bench import metrics as M
from hinf_opt.bench import problems as P
from hinf_opt.bench.runner import RunStore, plan, sweep, table_view, task_key

SMALL = ["smib/thesis", "sof/n4m2p1/s1"]


def table(records):
    """The comparable part of the records (no timings), keyed and sorted."""
    return sorted((task_key(r), json.dumps(table_view(r), sort_keys=True))
                  for r in records)


@pytest.fixture(scope="module")
def small_tasks():
    return plan(SMALL, "ipopt,pbil", 3, budget=40)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory, small_tasks):
    out = tmp_path_factory.mktemp("full")
    recs = sweep(small_tasks, out, progress=False)
    return out, recs


def test_plan_orders_tiers_then_seeds():
    tasks = plan(["smib/thesis", "ch3_siso/thesis", "sof/n4m2p1/s1"], "ipopt,pbil", 2)
    tiers = [t["tier"] for t in tasks]
    assert tiers == sorted(tiers)
    cheap = [(t["seed"], t["problem"]) for t in tasks if t["tier"] == 0]
    assert [s for s, _ in cheap] == sorted(s for s, _ in cheap)  # seed by seed within a tier
    assert {t["budget"] for t in tasks if t["problem"] == "smib/thesis"} == \
        {P.get("smib/thesis").budget}
    with pytest.raises(ValueError, match="unknown solver"):
        plan(SMALL, "ipopt,sqp", 1)
    # a schedule puts stages first: tier 2 seed 0 before tier 0 seed 1; same tasks
    sched = plan(["smib/thesis", "ch3_siso/thesis"], "pbil", 2, schedule="0:0-0,2:0-0")
    assert [(t["tier"], t["seed"]) for t in sched] == [(0, 0), (2, 0), (0, 1), (2, 1)]
    with pytest.raises(ValueError, match="TIER:FIRST-LAST"):
        plan(SMALL, "pbil", 1, schedule="zero")
    # a budget sweep: every task at each scale, its scale recorded; --budget is unscaled
    sw = plan(["smib/thesis"], "pbil", 1, budget_scale=[0.1, 1, 10])
    assert [(t["budget"], t["budget_scale"]) for t in sw] == \
        [(300, 0.1), (3000, 1.0), (30000, 10.0)]
    assert [t["budget_scale"] for t in plan(["smib/thesis"], "pbil", 1, budget=50)] == [None]
    with pytest.raises(ValueError, match="budget scale"):
        plan(SMALL, "pbil", 1, budget_scale=[1, -2])


def test_resumed_sweep_equals_uninterrupted(tmp_path, small_tasks, uninterrupted):
    full_dir, full = uninterrupted
    assert len(full) == len(small_tasks) == 12
    for r in full:  # the record fields the report needs
        for k in ("problem", "solver", "seed", "objective", "feasible", "evaluations",
                  "wall_time_s", "certified", "hinf_exact", "trace"):
            assert k in r
        assert r["evaluations"] <= r["budget"] == 40
        ev = [p[0] for p in r["trace"]]
        fs = [p[1] for p in r["trace"]]
        secs = [p[2] for p in r["trace"]]  # CPU seconds since the run started, in order
        assert secs == sorted(secs) and all(0 <= t <= r["cpu_time_s"] for t in secs)
        assert ev == sorted(ev) and fs == sorted(fs, reverse=True)
        if r["feasible"]:  # the run's design is its trace's best
            assert fs and min(fs) <= r["objective"] * (1 + 1e-9)
    # an interrupted sweep: 5 complete lines, then half of the 6th (a write cut short)
    lines = (full_dir / "runs.jsonl").read_bytes().split(b"\n")
    cut = tmp_path / "runs.jsonl"
    cut.write_bytes(b"\n".join(lines[:5]) + b"\n" + lines[5][: len(lines[5]) // 2])
    assert len(RunStore(cut).load(repair=False)) == 5
    resumed = sweep(small_tasks, tmp_path, progress=False)
    stored = RunStore(cut).load()
    assert len(stored) == 12  # the partial line dropped, nothing repeated, nothing lost
    assert len({task_key(r) for r in stored}) == 12
    assert table(resumed) == table(full)
    assert table(stored) == table(full)
    # a finished sweep runs nothing more
    again = sweep(small_tasks, tmp_path, progress=False)
    assert len(RunStore(cut).load()) == 12 and table(again) == table(full)


def test_store_rejects_a_corrupt_middle_line(tmp_path):
    st = RunStore(tmp_path / "runs.jsonl")
    st.append({"problem": "a", "solver": "pbil", "seed": 0, "budget": 1, "x": math.inf})
    st.append({"problem": "a", "solver": "pbil", "seed": 1, "budget": 1})
    got = st.load()
    assert [r["seed"] for r in got] == [0, 1] and got[0]["x"] is None  # strict JSON, no inf
    raw = st.path.read_bytes()
    st.path.write_bytes(b"{not json\n" + raw)
    with pytest.raises(ValueError, match="line 1 is not JSON"):
        st.load()


def _deterministic_rows(records):
    """The family table without its seconds (CPU seconds differ from run to run)."""
    return [{k: v for k, v in r.items() if k != "ert_s"} for r in M.family_rows(records)]


@pytest.mark.slow
def test_dask_runner_equals_local(tmp_path):
    """A small budget sweep (two scales; gradient and population solvers) gives the same
    table run locally with 1 and with 2 worker processes and on a Dask LocalCluster of 2 worker
    processes with one thread each (as `dask worker ADDRESS --nworkers 2 --nthreads 1` runs
    them); about 12 s, most of it the Dask workers' start and imports."""
    distributed = pytest.importorskip("distributed")
    tasks = plan(SMALL, "ipopt,bfgs,pbil,cmaes", 1, budget_scale=[0.01, 0.02])
    assert len(tasks) == 2 * 4 * 2 and {t["budget"] for t in tasks} == {10, 20, 30, 60}
    one = sweep(tasks, tmp_path / "local1", workers=1, progress=False)
    two = sweep(tasks, tmp_path / "local2", workers=2, progress=False)
    assert len(one) == len(tasks) and table(two) == table(one)
    assert len({r["host_pid"] for r in two}) == 2  # two worker processes ran them
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        recs = sweep(tasks, tmp_path / "dask", scheduler=client, progress=False)
    assert len({r["host_pid"] for r in recs}) == 2 and \
        not {r["host_pid"] for r in recs} & {r["host_pid"] for r in one + two}
    assert table(recs) == table(one)
    assert table(RunStore(tmp_path / "dask" / "runs.jsonl").load()) == table(one)
    assert _deterministic_rows(recs) == _deterministic_rows(one) == _deterministic_rows(two)
    assert all(M.timed(r) for r in recs + two)  # seconds recorded (not compared: they vary)


# ----------------------------------------------------------------------------------------------
def _rec(solver, seed, trace, evals, budget=100, feasible=True, certified=True, obj=None,
         exact=None):
    return {"problem": "p", "family": "f", "solver": solver, "seed": seed, "budget": budget,
            "evaluations": evals, "trace": trace, "feasible": feasible, "certified": certified,
            "objective": obj if obj is not None else (trace[-1][1] if trace else None),
            "hinf_exact": exact, "wall_time_s": 1.0, "n_params": 2}


def test_metrics_by_hand():
    recs = [_rec("a", 0, [[10, 2.0], [40, 1.0]], 100),      # f* = 1.0 (certified)
            _rec("a", 1, [[5, 1.5], [90, 1.04]], 100),      # 5 % at 90, not 1 %
            _rec("a", 2, [], 100, feasible=False),          # never feasible
            _rec("b", 0, [[50, 0.9]], 60, certified=False, exact=1.005),  # uncertified,
            _rec("b", 1, [[120, 1.005]], 150, budget=100),   # reached only past its budget
            _rec("c", 0, [[30, 0.9]], 80, certified=False, exact=1.5)]  # exact norm too high
    fstar, src = M.best_known(recs)
    assert (fstar, src) == (1.0, "certified")
    a = [r for r in recs if r["solver"] == "a"]
    b = [r for r in recs if r["solver"] == "b"]
    # 1 %: only a/0 at 40; ERT = (40 + 100 + 100) / 1
    assert M.success_ert(a, 1.01) == (pytest.approx(1 / 3), 240.0, 1)
    # 5 %: a/0 at 40, a/1 at 90; ERT = (40 + 90 + 100) / 2
    assert M.success_ert(a, 1.05) == (pytest.approx(2 / 3), 115.0, 2)
    # b: run 0 is not certified: it reaches 1 % by its exact norm 1.005, known only at its end
    # (60 evaluations), not at 50 by its sampled 0.9; run 1 never within budget (counts
    # min(150, 100) = 100 evaluations); c: sampled 0.9, exact 1.5: never
    assert M.success_ert(b, 1.01) == (0.5, 160.0, 1)
    c = [r for r in recs if r["solver"] == "c"]
    assert M.success_ert(c, 1.01)[0] == 0.0 and M.success_ert(c, 1.6) == (1.0, 80.0, 1)
    assert M.success_ert(a, 0.5)[1] == math.inf
    # ECDF over 2 targets: pairs reached by 50 evaluations: a/0 at 1.01 (40) and 1.05 (40)
    x = np.array([0, 39, 40, 90, 1000])
    np.testing.assert_allclose(M.ecdf(a, [1.01, 1.05], x), [0, 0, 2 / 6, 3 / 6, 3 / 6])
    # uncertified fallback
    assert M.best_known([_rec("a", 0, [[3, 2.0]], 3, certified=False)]) == \
        (2.0, "feasible (uncertified)")
    rows = {r["solver"]: r for r in M.summary_rows(recs)}
    assert rows["a"]["best"] == 1.0 and rows["a"]["worst"] == math.inf
    assert rows["a"]["median"] == pytest.approx(1.04)
    assert rows["a"]["feasible_rate"] == pytest.approx(2 / 3)
    fam = {r["solver"]: r for r in M.family_rows(recs, 0.01)}
    assert fam["a"]["success"] == pytest.approx(1 / 3) and fam["a"]["ert"] == 240.0
    assert fam["a"]["ert_budget_fraction"] == pytest.approx(2.4)


def test_seconds_metrics_by_hand():
    """ERT and ECDF in CPU seconds; a record of an older version (pairs, no cpu_time_s) loads,
    counts in evaluations and is left out of the seconds."""
    from hinf_opt.bench.runner import _parse_line

    a0 = dict(_rec("a", 0, [[10, 2.0, 0.5], [40, 1.0, 2.0]], 100), cpu_time_s=5.0)
    a1 = dict(_rec("a", 1, [[5, 1.5, 0.1], [90, 1.04, 3.0]], 100), cpu_time_s=4.0)
    old = _rec("a", 2, [[20, 1.0]], 100)  # no seconds
    assert [M.timed(r) for r in (a0, a1, old)] == [True, True, False]
    for r in (a0, a1, old, dict(a0, trace=[[10, 2.0, None]])):  # null seconds: unknown
        assert _parse_line(json.dumps(r).encode())[0] == r
    assert not M.timed(dict(a0, trace=[[10, 2.0, None]]))
    runs = [a0, a1, old]
    assert M.success_ert(runs, 1.01) == (pytest.approx(2 / 3), (40 + 100 + 20) / 2, 2)
    # seconds at 1 %: a0 at 2.0 s, a1 fails after 4.0 s; the old run is left out
    assert M.ert_seconds(runs, 1.01) == (6.0, 2)
    assert M.ert_seconds(runs, 1.05) == (2.5, 2)  # (2.0 + 3.0) / 2
    assert M.ert_seconds(runs, 0.5) == (math.inf, 2)
    assert math.isnan(M.ert_seconds([old], 1.01)[0])
    np.testing.assert_allclose(M.ecdf(runs, [1.01, 1.05], [1.9, 2.0, 3.0], currency="seconds"),
                               [0, 2 / 4, 3 / 4])
    fam = M.family_rows(runs, 0.01)[0]
    assert fam["ert_s"] == 6.0 and fam["untimed"] == 1 and fam["ert"] == 80.0
    row = M.summary_rows(runs)[0]
    assert row["ert_s_0.01"] == 6.0 and row["untimed"] == 1 and row["median_cpu_s"] == 4.5
    # an f* given from outside (e.g. over every budget of a sweep) sets the targets
    assert M.summary_rows(runs, fstars={"p": (1.5, "certified")})[0]["success_0.01"] == 1.0


# ----------------------------------------------------------------------------------------------
def test_problem_names_and_families():
    assert [p.name for p in P.resolve("thesis")] == P.THESIS
    assert [p.name for p in P.resolve("smib")] == ["smib/thesis", "smib/well_posed"]
    assert [p.name for p in P.resolve("sof,sof/n4m2p1/s1")] == P.SOF  # each once
    bp = P.get("sof/n9m2p3/s11")
    assert bp.family == "sof" and bp.n_params == 6
    prob = P.build("sof/n9m2p3/s11")
    assert prob.n_params == 6 and prob.name == "sof/n9m2p3/s11"
    assert bp.budget == P.BUDGET_PER_PARAMETER * prob.n_params == 3000  # the stated rule
    # the thesis' own PBIL budgets (population x generations of the thesis scripts)
    assert {n: P.get(n).budget for n in ("smib/thesis", "wscc_3m9b/constrained",
                                         "eskom_2pss/well_posed", "eskom_pss_gov/thesis",
                                         "ch3_siso/thesis")} == \
        {"smib/thesis": 3000, "wscc_3m9b/constrained": 3000, "eskom_2pss/well_posed": 6400,
         "eskom_pss_gov/thesis": 6400, "ch3_siso/thesis": 9000}
    assert P.get("power/m3/s2").n_params == 15 and P.get("power/m3/s2").budget == 7500
    assert P.get("power/m3/s2").family == "power"
    with pytest.raises(ho.ModelError, match="sof/n<states>"):
        P.get("sof/12")
    with pytest.raises(ho.ModelError, match="has no variant 'nope'"):
        P.get("smib/nope")


@pytest.mark.slow  # (quick tier under 2 minutes)
def test_thesis_references():
    """The thesis designs' reference values against python-control's closed loop of the
    case's matrices (tests/independent.py), not against the analysis they are made by."""
    from independent import channel_norms, loop_min_damping

    refs = P.references("wscc_3m9b/constrained")
    case = ho.cases.load("wscc_3m9b")
    names = [r["name"] for r in refs if r["kind"] == "thesis"]
    assert names == list(case.controllers)
    chs, w = case.channels("constrained"), case.grid("constrained")
    floor = case.problem_spec("constrained")["min_damping"]
    for r in refs:
        if r["kind"] == "thesis":
            ctrls = case.reference(r["name"])
            ref = channel_norms(case.generalized, case.loops, ctrls, chs, w)
            assert r["objective"] == pytest.approx(ref["sampled"], rel=1e-9)
            assert r["hinf_exact"] == pytest.approx(ref["exact"], rel=1e-6)
            z = loop_min_damping(case.generalized, case.loops, ctrls)
            assert r["min_damping"] == pytest.approx(z, abs=1e-9)
            assert r["meets_floor"] == bool(z >= floor - 5e-4)
    sqp = next(r for r in refs if r["name"] == "sqp")
    assert sqp["objective"] == pytest.approx(1.38945, rel=1e-4)  # CASES.md
    assert not any(r["kind"] == "full_order_bound" for r in refs)  # never called a bound


def test_compleib_source(tmp_path):
    scipy_io = pytest.importorskip("scipy.io")
    from hinf_opt.cases.families import random_sof

    sof = random_sof(5, 6, 2, 2)
    g = sof.plant
    nx, nw, nu = g.n_states, len(g.exogenous), len(g.controls)
    nz, ny = len(g.performance), len(g.measurements)
    A, B, C, D = g.A, g.B, g.C, g.D
    d = {"A": A, "B1": B[:, :nw], "B": B[:, nw:], "C1": C[:nz], "C": C[nz:],
         "D11": D[:nz, :nw], "D12": D[:nz, nw:], "D21": D[nz:, :nw]}
    (tmp_path / "lib").mkdir()
    scipy_io.savemat(tmp_path / "lib" / "SOF5.mat", d)
    name = f"compleib:{tmp_path / 'lib' / 'SOF5.mat'}"
    assert [p.name for p in P.resolve(f"compleib:{tmp_path / 'lib'}")] == [name]
    prob = P.build(name)
    assert prob.n_params == nu * ny
    # the sampled objective at the known stabilising gain K0 against numpy: the closed loop
    # u = K0 y, T_zw(jw) = C1c (jw - Acl)^-1 B1c + D11c
    K = sof.known_gain
    theta = K.ravel()  # StaticGain: row-major
    B1, B2, C1, C2 = d["B1"], d["B"], d["C1"], d["C"]
    D12, D21 = d["D12"], d["D21"]
    Acl, B1c = A + B2 @ K @ C2, B1 + B2 @ K @ D21
    C1c, D11c = C1 + D12 @ K @ C2, d["D11"] + D12 @ K @ D21
    lam = np.abs(np.linalg.eigvals(A))
    grid = np.logspace(math.log10(max(1e-3, 0.1 * lam.min())),
                       math.log10(max(10.0, 10 * lam.max())), 300)
    want = max(np.linalg.svd(C1c @ np.linalg.solve(1j * w * np.eye(nx) - Acl, B1c) + D11c,
                             compute_uv=False)[0] for w in grid)
    ev = prob.evaluate(theta)
    assert ev.feasible
    np.testing.assert_allclose(ev.objective, want, rtol=1e-8)
    # the gains' bounds: +-10 unless a gain bound is given, and said
    assert P.bounds_summary(prob) == {"n_params": nu * ny, "lower": [-10.0, -10.0],
                                      "upper": [10.0, 10.0]}
    wide = P.build(name, gain_bound=25.0)
    assert list(wide.lower) == [-25.0] * (nu * ny) and list(wide.upper) == [25.0] * (nu * ny)
    np.testing.assert_allclose(wide.evaluate(theta).objective, want, rtol=1e-8)
    assert P.get(name).n_params == nu * ny and P.get(name).budget == 500 * nu * ny


def test_gain_bound_reaches_the_static_gain_problems_only():
    from hinf_opt.bench.tasks import run_task

    tasks = plan(["smib/thesis", "sof/n4m2p1/s1"], "pbil", 1, budget=20, gain_bound=3)
    assert [t.get("gain_bound") for t in tasks] == [None, 3.0]
    assert task_key(tasks[1]) == ("sof/n4m2p1/s1", "pbil", 0, 20, 3.0)  # other runs
    assert task_key(plan(["sof/n4m2p1/s1"], "pbil", 1, budget=20)[0]) == \
        ("sof/n4m2p1/s1", "pbil", 0, 20)
    rec = run_task(tasks[1])
    assert rec["gain_bound"] == 3.0 and rec["status"] != "error"
    assert rec["bounds"] == {"n_params": 2, "lower": [-3.0, -3.0], "upper": [3.0, 3.0]}
    assert all(abs(x) <= 3.0 for x in rec["theta"])
    own = P.bounds_summary(P.build("sof/n4m2p1/s1"))  # random_sof's own: max(10, 5 max|K0|)
    assert own["upper"][0] >= 10.0 and own["lower"][0] == -own["upper"][0]
    with pytest.raises(ValueError, match="no gain bound|static-gain problems"):
        plan(["smib/thesis"], "pbil", 1, gain_bound=3)
    for bad in (0, -1.0, math.inf, math.nan, True):
        with pytest.raises(ValueError, match="gain bound"):
            plan(["sof/n4m2p1/s1"], "pbil", 1, gain_bound=bad)
    with pytest.raises(ho.ModelError, match="no static gains"):
        P.build("smib/thesis", gain_bound=3)
    for bad in ("0", "nan", "-2", "big"):
        with pytest.raises(SystemExit):
            _parser().parse_args(["bench", "--gain-bound", bad, "--out", "y"])
    assert _parser().parse_args(["bench", "--gain-bound", "50", "--out", "y"]).gain_bound == 50


# ----------------------------------------------------------------------------------------------
def _parser():
    from hinf_opt.bench.cli import add_bench_parser

    ap = argparse.ArgumentParser(prog="hinf-opt")
    sub = ap.add_subparsers(dest="command", required=True)
    add_bench_parser(sub)
    return ap


def test_bench_parser_and_quick_plan():
    from hinf_opt.bench.cli import _tasks, run

    a = _parser().parse_args(["bench", "--quick", "--out", "x", "--scheduler", "tcp://h:1"])
    assert a.func is run and a.quick and a.out == "x" and a.scheduler == "tcp://h:1"
    tasks = _tasks(a)
    thesis_cases = {t["problem"].split("/")[0] for t in tasks if t["family"] == "thesis"}
    assert len(thesis_cases) >= 3
    assert {t["family"] for t in tasks} >= {"thesis", "sof"}
    assert {t["solver"] for t in tasks} == {"ipopt", "pbil"}
    a = _parser().parse_args(["bench", "--problems", "smib,sof/n9m2p3/s1", "--solvers",
                              "pbil,de", "--seeds", "4", "--budget", "77", "--out", "y"])
    tasks = _tasks(a)
    assert len(tasks) == 3 * 2 * 4 and {t["budget"] for t in tasks} == {77}
    assert a.scheduler == "local"
    a = _parser().parse_args(["bench", "--quick", "--budget-scale", "0.5,1,0.5", "--out", "y"])
    tasks = _tasks(a)  # the quick plan's own budgets, scaled
    assert a.budget_scale == [0.5, 1.0]
    assert sorted({t["budget"] for t in tasks if t["problem"] == "smib/thesis"}) == [200, 400]
    for bad in ("0", "1,,2", "inf", "-1", "x"):
        with pytest.raises(SystemExit):
            _parser().parse_args(["bench", "--budget-scale", bad, "--out", "y"])
    with pytest.raises(SystemExit):
        _parser().parse_args(["bench", "--seeds", "many", "--out", "y"])
    with pytest.raises(SystemExit):  # --out is required: nothing is written unasked
        _parser().parse_args(["bench", "--quick"])


@pytest.mark.slow
def test_report_files(tmp_path, uninterrupted):
    from hinf_opt.bench.report import _fmt, write_report

    _, recs = uninterrupted
    paths = write_report(recs, tmp_path, planned=20)
    md = paths["markdown"].read_text()
    assert "## Headline: success rate and ERT at the 1 % target" in md
    assert "| thesis | ipopt |" in md and "| sof | pbil |" in md
    assert "8 are not done yet" in md
    assert "no CPU seconds" not in md  # every run has its seconds
    # the headline's ERT in seconds is the metrics' pooled ERT in seconds
    fam = {(r["family"], r["solver"]): r for r in M.family_rows(recs)}
    line = next(ln for ln in md.splitlines() if ln.startswith("| sof | pbil |"))
    assert line.split(" | ")[6] == _fmt(fam[("sof", "pbil")]["ert_s"], 3)
    # the budget table: budgets, runs and the parameter bounds of every problem
    bt = md.split("## Budgets and parameter bounds", 1)[1]
    assert "| smib/thesis | thesis | 5 | 40 | 6 | ipopt 3, pbil 3 | 0 | 20 .. 100 |" in bt
    assert "| sof/n4m2p1/s1 | sof | 2 | 40 | 6 | ipopt 3, pbil 3 | -10 | 10 |" in bt
    html = paths["html"].read_text()
    assert html.count("data:image/png;base64,") == md.count("![")  # self-contained
    for f in ("ecdf_families", "ecdf_families_seconds", "objectives_thesis", "ecdf_sof",
              "ecdf_seconds_sof", "ecdf_seconds_thesis", "wall_time"):
        assert (tmp_path / "figures" / f"{f}.png").stat().st_size > 5000
    assert not (tmp_path / "figures" / "budget_sweep.png").exists()  # one budget: no sweep
    rows = json.loads((tmp_path / "summary.json").read_text())["problems"]
    assert {(r["problem"], r["solver"]) for r in rows} == \
        {(p, s) for p in SMALL for s in ("ipopt", "pbil")}
    # a budget sweep, half of it records of an older version (no seconds): the sweep section,
    # the untimed runs said and left out of the seconds, the targets over every scale
    old = [{**{k: v for k, v in r.items() if k != "cpu_time_s"}, "budget_scale": 0.5,
            "trace": [p[:2] for p in r["trace"]]} for r in recs]
    new = [{**r, "budget_scale": 1.0} for r in recs]
    out2 = tmp_path / "sweep"
    paths = write_report(old + new, out2)
    md = paths["markdown"].read_text()
    assert f"{len(old)} of {len(old) + len(new)} runs have no CPU seconds" in md
    assert "## Budget sweep" in md and "scale 0.5: success 1 %" in md and "scale 1: " in md
    assert "tables and figures below are at budget scale 1," in md
    assert (out2 / "figures" / "budget_sweep.png").stat().st_size > 5000
    summ = json.loads((out2 / "summary.json").read_text())
    sw = {(r["family"], r["solver"], r["budget_scale"]): r for r in summ["budget_sweep"]}
    assert sw[("sof", "pbil", 0.5)]["ert_s"] is None and sw[("sof", "pbil", 0.5)]["untimed"] == 3
    assert sw[("sof", "pbil", 1.0)]["untimed"] == 0
    assert summ["budget_scale"] == 1.0


# ----------------------------------------------------------------------------------------------
def test_nondominated_by_hand():
    from hinf_opt.bench.pareto import nondominated

    pts = [{"objective": 1.0, "min_damping": 0.2, "feasible": True},
           {"objective": 1.2, "min_damping": 0.3, "feasible": True},
           {"objective": 1.3, "min_damping": 0.25, "feasible": True},   # dominated by 1.2/0.3
           {"objective": 0.5, "min_damping": 0.4, "feasible": False},   # infeasible
           {"objective": 2.0, "min_damping": 0.35, "feasible": True}]
    front = nondominated(pts)
    assert [(p["objective"], p["min_damping"]) for p in front] == \
        [(1.0, 0.2), (1.2, 0.3), (2.0, 0.35)]


@pytest.mark.slow
def test_damping_front_smib():
    from hinf_opt.bench.pareto import damping_front

    res = damping_front("smib", "thesis", [0.25, 0.3, 0.35], starts=2, seed=0, max_iter=200)
    pts = res["points"]
    assert [p["floor"] for p in pts] == [0.25, 0.3, 0.35]
    for p in pts:  # every floor met, within IPOPT's constraint tolerance
        assert p["feasible"] and p["min_damping"] >= p["floor"] - 1e-6
    # more damping costs norm on SMIB (both passes kept the better design per floor)
    objs = [p["objective"] for p in pts]
    assert objs[0] <= objs[2]
    assert [t["name"] for t in res["thesis"]] == list(ho.cases.load("smib").controllers)


def test_the_output_folder_must_be_ours(tmp_path):
    """The sweep writes only into a new or empty folder, one it marked, or one holding a runs
    file of ours; never into someone else's folder, onto a file, or through a symlink."""
    from hinf_opt.bench.runner import MARKER, BenchOutputError, claim_out_dir

    new = tmp_path / "new" / "deeper"
    assert claim_out_dir(new) == new and (new / MARKER).is_file()
    claim_out_dir(new)  # ours: again is fine
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "report.md").write_text("my notes")
    with pytest.raises(BenchOutputError, match="did not write"):
        sweep(plan(["smib/thesis"], "pbil", 1, budget=40), foreign, progress=False)
    assert (foreign / "report.md").read_text() == "my notes"
    assert sorted(p.name for p in foreign.iterdir()) == ["report.md"]
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(BenchOutputError, match="not a folder"):
        claim_out_dir(afile)
    link = tmp_path / "link"
    link.symlink_to(new)
    with pytest.raises(BenchOutputError, match="not a folder"):
        claim_out_dir(link)
    other = tmp_path / "other.jsonl"
    other.write_text('{"not": "ours"}\n')
    with pytest.raises(BenchOutputError, match="not a runs file"):
        sweep(plan(["smib/thesis"], "pbil", 1, budget=40), other, progress=False)
    old = tmp_path / "older"  # a folder an earlier version wrote: runs.jsonl of ours, no marker
    old.mkdir()
    (old / "runs.jsonl").write_text('{"problem": "smib/thesis", "solver": "pbil", "seed": 5, '
                                    '"budget": 40}\n')
    (old / "sweep.log").write_text("")
    assert claim_out_dir(old) == old and (old / MARKER).is_file()


def test_progress_lines_show_and_rank_by_the_exact_norm():
    """A run whose sampled objective is far below its exact norm (a peak between grid points)
    is shown, and counted for the problem's best, by its exact norm."""
    import io

    from hinf_opt.bench.runner import _Progress

    buf = io.StringIO()
    base = {"problem": "p", "seed": 0, "feasible": True, "evaluations": 10, "wall_time_s": 1.0,
            "status": "ok"}
    prog = _Progress(2, 0, [], stream=buf)
    prog({**base, "solver": "ipopt", "objective": 0.0529, "hinf_exact": 0.1164})
    prog({**base, "solver": "bfgs", "objective": 0.1100, "hinf_exact": 0.1100})
    lines = buf.getvalue().splitlines()
    assert "0.1164 exact" in lines[0] and "best p: 0.1164" in lines[0]
    assert "0.11 exact" in lines[1] and "best p: 0.11" in lines[1]
    # without an exact norm the objective is shown (and not called exact)
    prog2 = _Progress(1, 0, [], stream=buf)
    prog2({**base, "solver": "pbil", "objective": 0.2, "hinf_exact": None})
    assert buf.getvalue().splitlines()[-1].count("exact") == 0


def test_plan_takes_seeds_per_tier_and_the_default_run_fits_its_design():
    """``seeds={tier: n}``: each tier its own seeds (a tier not named: none); the default run
    is FULL_SEEDS per tier over tiers 0-2 (the 8- and 16-machine systems only when named), its
    schedule a first pass over every tier."""
    import argparse
    from collections import Counter

    from hinf_opt.bench import problems as P
    from hinf_opt.bench.cli import FULL_SEEDS, _tasks, add_bench_parser

    tasks = plan("smib/thesis,sof/n12m2p3/s3,ch3_siso/thesis", "ipopt,pbil",
                 {0: 3, 1: 2, 2: 1})
    got = Counter((t["problem"], t["seed"]) for t in tasks)
    assert {k for k in got} == {("smib/thesis", s) for s in range(3)} | \
        {("sof/n12m2p3/s3", s) for s in range(2)} | {("ch3_siso/thesis", 0)}
    assert set(got.values()) == {2}
    assert {t["problem"] for t in plan("smib/thesis,ch3_siso/thesis", "ipopt", {0: 2})} == \
        {"smib/thesis"}
    with pytest.raises(ValueError, match="seeds must be an integer"):
        plan("smib/thesis", "ipopt", {0: 0})
    ap = argparse.ArgumentParser()
    add_bench_parser(ap.add_subparsers())
    full = _tasks(ap.parse_args(["bench", "--out", "x"]))
    assert {t["problem"] for t in full}.isdisjoint({"power/m8/s2", "power/m16/s3"})
    assert P.get("power/m8/s2").tier == 3
    per = Counter(t["tier"] for t in full)
    probs = Counter(P.get(n).tier for n in {t["problem"] for t in full})
    assert per == {k: probs[k] * 7 * FULL_SEEDS[k] for k in probs}
    first = [t["tier"] for t in full[:probs[0] * 7 * 10 + probs[1] * 7 * 2 + probs[2] * 7]]
    assert set(first) == {0, 1, 2}  # the first pass has every tier
    n8 = _tasks(ap.parse_args(["bench", "--out", "x", "--seeds", "2", "--problems",
                               "power/m8/s2", "--solvers", "bfgs"]))
    assert [(t["problem"], t["seed"]) for t in n8] == [("power/m8/s2", 0), ("power/m8/s2", 1)]


def test_tables_rank_by_the_exact_norm_where_a_run_has_one():
    """An uncertified design whose sampled objective (0.5) is below its exact norm (2.0) ranks
    by 2.0 in best / median and never sets f*; a certified one by its exact norm too."""
    recs = [_rec("a", 0, [[10, 1.0]], 50, exact=1.0000001),
            _rec("b", 0, [[10, 0.5]], 50, certified=False, exact=2.0)]
    assert M.best_known(recs) == (pytest.approx(1.0000001), "certified")
    rows = {r["solver"]: r for r in M.summary_rows(recs)}
    assert rows["b"]["best"] == 2.0 and rows["b"]["median"] == 2.0
    assert rows["a"]["best"] == pytest.approx(1.0000001)
    assert rows["b"]["success_0.01"] == 0.0 and rows["a"]["success_0.01"] == 1.0
