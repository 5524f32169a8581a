"""Only verified bounds are drawn: the level a full-order hinfsyn controller reaches is a
reference design (an upper estimate of the full-order optimum, so no bound on a
fixed-structure design), and the line drawn is `hinf_opt.cases.bounds.lower_bound` (Parrott's
bound per frequency: what no controller of any structure can cancel).

Checks: on a SISO mixed-sensitivity plant the bound is the classical
|W1 W3| / sqrt(|W1|^2 + |W3|^2) (from python-control's responses of the weights); every
design's sampled objective lies above it (random designs on ch. 3 and the stiff plants, and
every run of the committed benchmark); the bench figure and the design report never draw a
full-order level.
"""

import json
from pathlib import Path

import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.cases.bounds import channel_lower_bound, lower_bound
from hinf_opt.model.structures import StaticGain


def _w(sys, w):
    return np.abs(np.asarray(sys(1j * w)).ravel())


def test_siso_mixed_sensitivity_bound_is_the_classical_one():
    G = control.tf([2.0], [1.0, 0.5, 1.0])
    W1 = control.tf([0.5, 2.0], [1.0, 0.02])
    W3 = control.tf([2.0, 1.0], [0.01, 1.0])
    gp = ho.augment(G, W1=W1, W3=W3)
    loop = ho.Loop("e1", gp.controls[0], "K", StaticGain(1, 1, D=(-3, 3)))
    w = np.logspace(-2, 2, 200)
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1", "z2"], grid=w))
    a, b = _w(W1, w), _w(W3, w)
    ref = np.max(a * b / np.sqrt(a ** 2 + b ** 2))  # S + T = 1 at every frequency
    lb = lower_bound(prob)
    assert lb["value"] == pytest.approx(ref, rel=1e-9)
    assert channel_lower_bound(gp, [loop], (["w1"], ["z1", "z2"]), w) == \
        pytest.approx(ref, rel=1e-9)
    for k in np.linspace(-3, 3, 13):
        assert prob.evaluate([k]).objective >= lb["value"] * (1 - 1e-12)


def test_every_design_lies_above_the_bound():
    prob = ho.cases.load("ch3_siso").problem("thesis")
    lb = lower_bound(prob)["value"]
    assert lb > 0.4
    rng = np.random.default_rng(3)
    for _ in range(20):
        th = prob.from_unit(rng.uniform(size=prob.n_params))
        assert prob.evaluate(th).objective >= lb * (1 - 1e-12)


def test_no_committed_run_beats_its_lower_bound():
    """Every run of the committed full benchmark on a problem with a positive bound: its
    sampled objective (and, where finite, its exact norm) is at least the bound."""
    from hinf_opt.bench import problems as P

    import gzip

    runs = Path(__file__).resolve().parents[1] / "benchmarks/results/full/runs.jsonl.gz"
    recs = [json.loads(ln) for ln in gzip.decompress(runs.read_bytes()).decode().splitlines()]
    checked = 0
    for name in ("ch3_siso/thesis", "sof/n4m2p1/s1", "sof/n8m2p2/s2", "sof/n12m2p3/s3"):
        lb = lower_bound(P.build(name))["value"]
        for r in recs:
            if r["problem"] == name and r.get("objective") is not None:
                assert r["objective"] >= lb * (1 - 1e-9), (name, r["solver"], r["seed"])
                if r.get("hinf_exact") is not None:
                    assert r["hinf_exact"] >= lb * (1 - 1e-9)
                checked += 1
    assert checked >= 300


def test_the_bench_figure_draws_the_lower_bound_and_never_a_full_order_level(tmp_path,
                                                                            monkeypatch):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.axes
    import matplotlib.pyplot as plt

    from hinf_opt.bench import figures as R

    drawn = []
    real = matplotlib.axes.Axes.axhline

    def spy(self, y=0, *a, **k):
        drawn.append(float(y))
        return real(self, y, *a, **k)

    monkeypatch.setattr(matplotlib.axes.Axes, "axhline", spy)
    recs = [{"problem": "p", "family": "sof", "solver": "ipopt", "seed": s, "budget": 10,
             "objective": 10.0 + s, "feasible": True, "certified": True, "hinf_exact": 10.0 + s,
             "trace": [[5, 10.0 + s]], "evaluations": 10} for s in range(3)]
    refs = {"p": [{"kind": "full_order", "name": "full-order", "objective": 50.0},
                  {"kind": "lower_bound", "name": "lower bound", "objective": 9.9}]}
    R.fig_objectives(plt, "sof", recs, refs, tmp_path / "f.png", ["ipopt"])
    assert any(abs(y - 0.99) < 1e-12 for y in drawn)  # 9.9 / f* (10)
    assert not any(abs(y - 5.0) < 1e-12 for y in drawn)  # the full-order level, 50 / 10


def test_the_design_report_does_not_draw_a_full_order_level(tmp_path, monkeypatch):
    from hinf_opt.report import plots as hp
    from hinf_opt.report import write_report

    seen = {}
    real = hp.sigma_plot

    def spy(*a, **k):
        seen["bound"] = k.get("bound")
        return real(*a, **k)

    monkeypatch.setattr(hp, "sigma_plot", spy)
    case = ho.cases.load("ch3_siso")
    info = write_report(case, {"hinf_optimal": list(case.reference("hinf_optimal"))},
                        tmp_path / "r", variant="thesis", figures=["sigma"],
                        bound={"verified": 85.85})
    lb = lower_bound(case.problem("thesis"))["value"]
    assert seen["bound"] == pytest.approx(lb, rel=1e-12)
    md = Path(info["markdown"]).read_text()
    assert "reaches 85.85: a reference design, not a bound" in md
    assert f"{lb:.4g}"[:4] in md
