"""The figures: expected artists, and plotted data equal to independent python-control numbers
(closed loops built here with control.lft / control.feedback from the generalised plant's
matrices, not through ClosedLoop)."""

import control
import numpy as np
import pytest
from matplotlib.figure import Figure

import hinf_opt as ho
from hinf_opt.report import plots as hp
from hinf_opt.report import run_plots as hr
from hinf_opt.errors import ModelError
from hinf_opt.solvers import PBIL, IpoptMultistart


@pytest.fixture(scope="module")
def smib():
    return ho.cases.load("smib")


@pytest.fixture(scope="module")
def designs(smib):
    return hp.thesis_designs(smib)  # conventional, sqp


@pytest.fixture(scope="module")
def results(smib):
    prob = smib.problem()
    r1 = IpoptMultistart(starts=2, seed=1, max_iter=30, processes=1).solve(prob)
    r2 = PBIL(population=10, generations=8, seed=1).solve(prob)
    return [r1, r2]


def _restricted(gp, inputs, outputs, meas="pss_in", ctrl="dVref"):
    iw, iz = gp.exogenous_index(inputs), gp.performance_index(outputs)
    im, ic = gp.measurement_index(meas), gp.control_index(ctrl)
    return control.ss(gp.A, np.hstack([gp.B1[:, iw], gp.B2[:, ic]]),
                      np.vstack([gp.C1[iz], gp.C2[im]]),
                      np.block([[gp.D11[np.ix_(iz, iw)], gp.D12[np.ix_(iz, ic)]],
                                [gp.D21[np.ix_(im, iw)], gp.D22[np.ix_(im, ic)]]]))


def _labels(ax):
    return [ln.get_label() for ln in ax.get_lines()]


def _line(ax, prefix):
    hits = [ln for ln in ax.get_lines() if ln.get_label().startswith(prefix)]
    assert hits, f"no line labelled {prefix!r}; labels: {_labels(ax)}"
    return hits[0]


def _png(fig, tmp_path, name):
    p = tmp_path / f"{name}.png"
    fig.savefig(p, dpi=40)
    assert p.stat().st_size > 1000


def test_sigma_plot_matches_python_control(smib, designs, tmp_path):
    gp, ch = smib.generalized, smib.channels()[0]
    fig = hp.sigma_plot(gp, smib.loops, designs, ch, grid=smib.grid(),
                        weights=hp.weights_by_output(smib))
    assert isinstance(fig, Figure)
    main, unweighted = fig.axes[:2]
    assert len([a for a in fig.axes if a.get_visible()]) == 2
    assert main.get_xscale() == "log" and main.get_yscale() == "log"
    assert "rad/s" in main.get_xlabel()
    P = _restricted(gp, ch.inputs, ch.outputs)
    for lab, (K,) in designs.items():
        ln = _line(main, f"{lab}: sigma_max")
        w, s = np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())
        cl = P.lft(control.ss(K), 1, 1)
        idx = np.linspace(0, w.size - 1, 7).astype(int)
        s_ref = [np.linalg.svd(np.atleast_2d(cl(1j * w[i])), compute_uv=False)[0] for i in idx]
        np.testing.assert_allclose(s[idx], s_ref, rtol=1e-8)
        # the exact peak: its star and the legend text equal control.norm / linfnorm
        gpk, fpk = control.linfnorm(cl, tol=1e-10)
        stars = [m for m in main.get_lines() if m.get_marker() == "*"
                 and m.get_color() == ln.get_color()]
        assert len(stars) == 1
        np.testing.assert_allclose(stars[0].get_ydata()[0], gpk, rtol=1e-6)
        np.testing.assert_allclose(stars[0].get_xdata()[0], fpk, rtol=1e-3)
        assert f"peak {gpk:.4g}" in ln.get_label()
    # the tuning grid is shaded and labelled; the inverse weights are in the second panel
    assert any("tuning grid" in p.get_label() for p in main.patches)
    W1 = control.tf(smib.weights["W1"]["num"], smib.weights["W1"]["den"])
    inv = _line(unweighted, "1/|W1|")
    wv = np.asarray(inv.get_xdata())[::300]
    np.testing.assert_allclose(np.asarray(inv.get_ydata())[::300],
                               [1 / abs(complex(np.squeeze(W1(1j * x)))) for x in wv],
                               rtol=1e-9)
    _png(fig, tmp_path, "sigma")


def test_step_plot_matches_python_control(smib, designs, tmp_path):
    gp = smib.generalized
    fig = hp.step_plot(gp, smib.loops, designs, [(["w1"], ["z6", "pss_in"])], T=10.0)
    vis = [a for a in fig.axes if a.axison]
    assert len(vis) == 2
    for ax in vis:
        assert _labels(ax)[:3] == [hp.OPEN_LOOP, "conventional", "sqp"]
        assert ax.get_xlabel() == "time (s)"
    P = _restricted(gp, ["w1"], ["z6"])
    K = designs["sqp"][0]
    cl = P.lft(control.ss(K), 1, 1)
    ln = _line(vis[0], "sqp")
    t = np.asarray(ln.get_xdata())
    ref = control.step_response(cl, t)
    np.testing.assert_allclose(ln.get_ydata(), np.squeeze(ref.outputs), rtol=1e-6,
                               atol=1e-9)
    # the open loop from w1 to the PSS input is the unit feed-through w1 - y2 with y2 = 0
    np.testing.assert_allclose(_line(vis[1], hp.OPEN_LOOP).get_ydata(), 1.0, atol=1e-12)
    _png(fig, tmp_path, "step")


def test_loop_plots_sign_convention_and_margins(smib, designs, tmp_path):
    gp = smib.generalized
    w = np.geomspace(0.01, 100, 500)
    fig = hp.loop_plots(gp, smib.loops, designs, omega=w)
    assert len(fig.axes) == 3
    axm, axp, axn = fig.axes
    im, ic = gp.measurement_index("pss_in"), gp.control_index("dVref")
    G = control.ss(gp.A, gp.B2[:, ic], gp.C2[im], gp.D22[np.ix_(im, ic)])
    for lab, (K,) in designs.items():
        L = -1 * control.series(control.ss(K), G)  # u = +K y: L = -G K, 1 + L = 0
        # the closed loop u = +K y is stable and 1 + L has no RHP zero: consistent convention
        assert np.all(np.linalg.eigvals(control.feedback(G, K, sign=1).A).real < 0)
        ln = _line(axn, f"{lab} (s.m.")
        Lw = np.array([complex(np.squeeze(L(1j * x))) for x in w])
        np.testing.assert_allclose(ln.get_xdata() + 1j * ln.get_ydata(), Lw, rtol=1e-8,
                                   atol=1e-12)
        gm, pm, _, wpc, wgc, _ = control.stability_margins(L)
        txt = _line(axm, f"{lab}:").get_label()
        assert f"PM {pm:.3g} deg at {wgc:.3g} rad/s" in txt
        assert f"GM {20 * np.log10(gm):.3g} dB at {wpc:.3g} rad/s" in txt
        mag = _line(axm, f"{lab}:")
        np.testing.assert_allclose(mag.get_ydata(), 20 * np.log10(np.abs(Lw)), rtol=1e-9)
    assert any(lb.startswith("critical point -1") for lb in _labels(axn))
    _png(fig, tmp_path, "loop")


def test_eig_map_points_and_cone(smib, designs, tmp_path):
    gp = smib.generalized
    fig = hp.eig_map(gp, smib.loops, designs, zeta_min=0.274, band=(1.0, 15.0))
    assert len(fig.axes) == 2
    zoom, full = fig.axes
    for ax in (zoom, full):
        labels = _labels(ax)
        assert "zeta = 0.274" in labels
        assert any(lb.startswith("band 1-15") for lb in labels)
        for lab in [hp.OPEN_LOOP, "conventional", "sqp"]:
            assert any(lb.startswith(lab + " (min zeta") for lb in labels)
    im, ic = gp.measurement_index("pss_in"), gp.control_index("dVref")
    G = control.ss(gp.A, gp.B2[:, ic], gp.C2[im], gp.D22[np.ix_(im, ic)])
    n_weights = gp.n_states - len(gp.damping_states)
    for lab, (K,) in designs.items():
        ev = np.linalg.eigvals(control.feedback(G, K, sign=1).A)
        ln = _line(full, lab + " (min zeta")
        pts = np.asarray(ln.get_xdata()) + 1j * np.asarray(ln.get_ydata())
        assert pts.size == ev.size - n_weights  # the weights' states are not loop modes
        for p in pts:
            assert np.min(np.abs(ev - p)) < 1e-8 * max(1, abs(p))
        zmin = np.min(ho.analysis.damping(pts))
        assert f"min zeta {zmin:.3f}" in ln.get_label()
    _png(fig, tmp_path, "eig")


def test_convergence_plot_reads_histories(results, tmp_path):
    ipopt, pbil = results
    fig = hr.convergence_plot(results)
    assert [a.get_title() for a in fig.axes] == ["objective per generation",
                                                 "PBIL probability-vector entropy",
                                                 "objective per IPOPT start"]
    gen, ent, st = fig.axes
    best = _line(gen, "pbil (final")
    np.testing.assert_allclose(best.get_ydata(),
                               [h["best_ever_objective"] for h in pbil.history])
    e = _line(ent, "pbil")
    nbits = len(pbil.names) * pbil.settings["solver"]["bits"]
    np.testing.assert_allclose(e.get_ydata(), [h["entropy"] / nbits for h in pbil.history])
    assert 0 < min(e.get_ydata()) <= max(e.get_ydata()) <= 1
    pts = [ln for ln in st.get_lines() if ln.get_label().startswith("ipopt: feasible")]
    ys = np.concatenate([ln.get_ydata() for ln in st.get_lines()
                         if ln.get_label().startswith("ipopt: ") and ln.get_marker() == "o"])
    np.testing.assert_allclose(np.sort(ys), np.sort([h["objective"] for h in ipopt.history]))
    assert pts
    _png(fig, tmp_path, "convergence")


def test_tradeoff_scatter_with_thesis_points(smib, results, tmp_path):
    ref = hr.thesis_points(smib)
    fig = hr.tradeoff_scatter(results, reference=ref)
    ax = fig.axes[0]
    for r, lab in zip(results, ["ipopt", "pbil"]):
        star = _line(ax, f"{lab}: final")
        assert star.get_marker() == "*"
        np.testing.assert_allclose([star.get_xdata()[0], star.get_ydata()[0]],
                                   [r.objective, r.min_damping])
    # thesis points equal the case's own analysis (CASES.md: sqp 3.2139 at zeta 0.2717)
    np.testing.assert_allclose(ref["sqp"], (3.2139, 0.2717), atol=1e-4)
    diamonds = [ln for ln in ax.get_lines() if ln.get_marker() == "D"]
    assert len(diamonds) == len(ref)
    assert sorted(t.get_text() for t in ax.texts) == sorted(ref)
    floor = _line(ax, "damping floor")
    assert floor.get_ydata()[0] == pytest.approx(0.274)
    _png(fig, tmp_path, "tradeoff")


def test_figures_use_no_pyplot_state(smib, designs, monkeypatch):
    """Figures are built as matplotlib.figure.Figure: pyplot's figure manager, show and
    savefig are never touched (python-control imports pyplot, so its presence proves
    nothing; make every entry point fail instead)."""
    import matplotlib.pyplot as plt

    def boom(*a, **k):
        raise AssertionError("pyplot used")

    before = plt.get_fignums()
    for name in ("figure", "subplots", "show", "savefig", "gcf", "gca", "close"):
        monkeypatch.setattr(plt, name, boom)
    for fig in (hp.eig_map(smib.generalized, smib.loops, designs),
                hp.loop_plots(smib.generalized, smib.loops, designs)):
        assert isinstance(fig, Figure)
    assert plt.get_fignums() == before  # nothing registered with pyplot


def test_designs_from_results_and_bad_designs(smib, results):
    d = hp.designs_from_results(results + results[:1])
    assert list(d) == ["ipopt", "pbil", "ipopt (2)"]
    assert d["ipopt"] == results[0].controllers
    d2 = hp.designs_from_results(results, labels=["a", "b"])
    fig = hp.eig_map(smib, None, d2)  # a Case stands for gp + loops; Result dicts as controllers
    assert any(lb.startswith("a (min zeta") for lb in _labels(fig.axes[0]))
    with pytest.raises(ModelError, match=r"designs\['x'\]: 2 controller"):
        hp.sigma_plot(smib.generalized, smib.loops, {"x": [1.0, 2.0]}, smib.channels())
    with pytest.raises(ModelError, match="labels"):
        hp.designs_from_results(results, labels=["only one"])
