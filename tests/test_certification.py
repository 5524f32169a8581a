"""Certified designs: exact norms beside the sampled objective, the reasons when they differ,
and grid refinement.

Independent references (tests/independent.py): the closed loop interconnected by
python-control from the generalised plant's matrices and the controllers' transfer
functions (none of hinf_opt's closed loop), its poles by `control.poles`, and its norm by two
methods of our own, a dense log sweep refined around its peaks and a Hamiltonian bisection
(no slycot ab13dd, which the reports use).  One small plant per certification status, and
one on each side of the 1e-3 certification tolerance.

Tolerances: exact norms 1e-6 relative (ab13dd's own tolerance is 1e-10, the reference's two
methods agree to 1e-7); the tolerance edge 2 % of the tolerance on either side.
"""

import control
import numpy as np
import pytest
import scipy.optimize

import hinf_opt as ho
from hinf_opt.model.structures import GainZerosPoles, LeadLag, StaticGain
from independent import closed_loop, hinf_reference, poles, sigma

# the DC-gaming basin PBIL.hybrid finds on the thesis SMIB setting: a controller pole at
# -0.001 rad/s, far below the grid's 1.023 rad/s (sampled 1.1225, exact 772.5 at DC)
SMIB_DC = [1.1928074336655916, 0.9491138284087, 2.066901436619084, 3.4982340502533753,
           0.0010000195682911843]


def smib_closed_loop_norm(theta):
    """The SMIB thesis channel's norm of k (s^2 + a1 s + a2) / (s^2 + b1 s + b2), from the
    case's matrices and python-control's interconnection."""
    case = ho.cases.load("smib")
    k, a1, a2, b1, b2 = theta
    K = control.tf([k, k * a1, k * a2], [1, b1, b2])
    ch = case.channels("thesis")[0]
    T = closed_loop(case.generalized, case.loops, [K], ch.inputs, ch.outputs)
    return hinf_reference(T)


def test_smib_dc_gaming_design_is_not_certified():
    p = ho.cases.load("smib").problem("thesis")
    r = p.make_result(SMIB_DC, solver="given", status="given", message="", evaluations=0,
                      wall_time_s=0.0)
    ref, peak = smib_closed_loop_norm(SMIB_DC)
    assert r.feasible  # every constraint holds and the loop is stable ...
    assert not r.certified and not r.success  # ... but the number is not what it says
    assert r.objective == pytest.approx(1.1225, abs=2e-3)
    assert r.hinf_exact == pytest.approx(ref, rel=1e-6)
    assert ref > 700 and peak < 1e-3  # at DC, independently
    row = r.certification["terms"][0]
    assert row["status"] == "peak_at_dc" and "DC" in row["reason"]
    assert "NOT CERTIFIED" in r.summary()


@pytest.mark.slow  # quick tier under 2 minutes: moved to the slow tier
def test_refinement_leaves_the_dc_gaming_basin():
    p = ho.cases.load("smib").problem("thesis")
    r = ho.PBIL.hybrid(seed=0, progress=False, refine=3, polish_starts=0).solve(p)
    log = r.extra["refinement"]
    assert log[0]["objective"] == pytest.approx(1.1225, abs=2e-3) and not log[0]["certified"]
    ref, _ = smib_closed_loop_norm(r.theta)
    assert r.certified and r.objective < 1.0
    assert r.hinf_exact == pytest.approx(ref, rel=1e-6)
    assert ref <= r.objective * (1 + 1e-3)


def resonant_problem(grid):
    """A lightly damped resonance (zeta 0.02 at 3.3 rad/s) that a 12-point grid misses."""
    G = control.tf([3.3 ** 2], [1, 2 * 0.02 * 3.3, 3.3 ** 2])
    gp = ho.augment(G, W1=control.tf([0.5, 1.0], [1.0, 0.05]), W3=0.5)
    loop = ho.Loop("e1", gp.controls[0], "K",
                   GainZerosPoles(real_zeros=1, real_poles=1, k=(0.01, 2), z=(0.1, 10),
                                  p=(1, 50)))
    return ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1", "z2"], grid=grid))


@pytest.mark.slow  # quick tier under 2 minutes: moved to the slow tier
def test_refinement_on_a_grid_that_misses_the_peak():
    coarse = np.logspace(-1, 1, 12)
    p = resonant_problem(coarse)
    r0 = ho.IpoptMultistart(starts=3, seed=0).solve(p)
    assert not r0.certified
    assert r0.certification["terms"][0]["status"] == "between_grid_points"
    r = ho.IpoptMultistart(starts=3, seed=0, refine=4).solve(p)
    assert r.certified
    K = control.tf(r.controllers[0]["num"], r.controllers[0]["den"])
    T = closed_loop(p.plants["nominal"], p.loops, [K], ["w1"], ["z1", "z2"])
    exact, peak = hinf_reference(T)
    assert r.objective == pytest.approx(exact, rel=1e-3)
    assert r.hinf_exact == pytest.approx(exact, rel=1e-6)
    assert coarse[0] < peak < coarse[-1]  # in the band, between the coarse grid's points
    assert len(r.extra["refinement"]) >= 2
    assert r.extra["refinement"][-1]["grid_sizes"][0] > 12


def test_no_authority_at_dc_is_diagnosed():
    """With a washout the controller has no DC gain, so W1 S at DC is the open loop's: the
    report says the peak sits where no controller of this structure has authority."""
    G = control.tf([1.0], [1.0, 1.0])
    gp = ho.augment(G, W1=control.tf([10.0], [1.0, 0.1]), W3=0.1)
    loop = ho.Loop("e1", gp.controls[0], "K", LeadLag(stages=1, washout=5.0))
    p = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1", "z2"],
                                                 grid=np.logspace(0, 2, 50)))
    rep = p.report(p.x0)
    row = rep["certification"]["terms"][0]
    assert row["status"] == "dc_no_authority", row
    assert rep["hinf_exact"] == pytest.approx(100.0, rel=1e-6)  # |W1(0)| |S(0)| = 100 x 1
    assert not rep["certified"]


# ---- one small plant per status ----------------------------------------------------------

def _res(w0, zeta):
    return control.tf([w0 ** 2], [1.0, 2 * zeta * w0, w0 ** 2])


#: name -> (G, W1, W3, grid, static gain, expected status, where the reference peak lies)
STATUS_PLANTS = {
    "ok": (_res(1.0, 0.3), 0.5, 0.1, np.logspace(-2, 2, 400), 0.5, "ok", "in"),
    "peak_below_grid": (_res(0.3, 0.05), 0.5, 0.1, np.logspace(0, 2, 100), 0.5,
                        "peak_below_grid", "below"),
    "peak_above_grid": (_res(30.0, 0.05), 0.5, 0.1, np.logspace(-1, 1, 100), 0.5,
                        "peak_above_grid", "above"),
    "between_grid_points": (_res(3.3, 0.02), 0.5, 0.1, np.logspace(-1, 1, 12), 0.5,
                            "between_grid_points", "in"),
    "peak_at_dc": (control.tf([1.0], [1.0, 1.0]), control.tf([10.0], [1.0, 0.1]), 0.1,
                   np.logspace(0, 2, 50), 0.5, "peak_at_dc", "dc"),
    "unstable": (control.tf([1.0], [1.0, 1.0]), 0.5, 0.1, np.logspace(-1, 1, 50), -2.0,
                 "unstable", None),
}


def _status_problem(G, W1, W3, grid):
    gp = ho.augment(G, W1=W1, W3=W3)
    loop = ho.Loop("e1", gp.controls[0], "K", StaticGain(1, 1, D=(-5, 5)))
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1", "z2"], grid=grid),
                      constraints=[ho.Stable(1e-6)])
    return gp, loop, prob


def _reference(gp, loop, k):
    T = closed_loop(gp, [loop], [np.array([[k]])], ["w1"], ["z1", "z2"])
    return T, hinf_reference(T)


@pytest.mark.parametrize("name", list(STATUS_PLANTS))
def test_each_certification_status_on_its_own_plant(name):
    G, W1, W3, grid, k, status, where = STATUS_PLANTS[name]
    gp, loop, prob = _status_problem(G, W1, W3, grid)
    T, (ref, peak) = _reference(gp, loop, k)
    rep = prob.report([k])
    row = rep["certification"]["terms"][0]
    assert row["status"] == status, row
    if status == "unstable":
        assert np.max(poles(T).real) > 0 and ref == np.inf
        assert rep["hinf_exact"] == np.inf and not rep["feasible"] and not rep["certified"]
        return
    A, B, C, D = (np.asarray(x, float) for x in (T.A, T.B, T.C, T.D))
    sampled = float(sigma(A, B, C, D, grid).max())
    assert rep["hinf_exact"] == pytest.approx(ref, rel=1e-6)
    assert row["sampled"] == pytest.approx(sampled, rel=1e-9)
    assert rep["certified"] == (status == "ok") and rep["feasible"]
    # the reference puts the peak where the status says it is
    assert {"in": grid[0] <= peak <= grid[-1], "below": 1e-6 < peak < grid[0],
            "above": peak > grid[-1], "dc": peak <= 1e-6}[where], peak
    assert (ref <= sampled * (1 + 1e-3)) == (status == "ok")


@pytest.mark.parametrize("gap, status", [(0.98e-3, "ok"), (1.02e-3, "between_grid_points")])
def test_the_certification_tolerance_edge(gap, status):
    """A two-point grid on either side of a smooth peak, where the reference's sigma_max is
    exact / (1 + gap): certified just inside the 1e-3 tolerance, not just outside it."""
    G, W1, W3, grid, k, _, _ = STATUS_PLANTS["ok"]
    gp, loop, _ = _status_problem(G, W1, W3, grid)
    T, (ref, peak) = _reference(gp, loop, k)
    A, B, C, D = (np.asarray(x, float) for x in (T.A, T.B, T.C, T.D))
    target = ref / (1 + gap)

    def f(w):
        return sigma(A, B, C, D, [w])[0] - target

    lo = scipy.optimize.brentq(f, peak / 10, peak, xtol=1e-14)
    hi = scipy.optimize.brentq(f, peak, peak * 10, xtol=1e-14)
    _, _, prob = _status_problem(G, W1, W3, np.array([lo, hi]))
    rep = prob.report([k])
    row = rep["certification"]["terms"][0]
    assert (row["exact"] - row["sampled"]) / row["sampled"] == pytest.approx(gap, rel=1e-6)
    assert row["status"] == status and rep["certified"] == (status == "ok")


class _Channel:
    def __init__(self, A, B, C, D):
        self.A, self.B, self.C, self.D = A, B, C, D


class _OneChannel:  # what `_channel_norm` reads of a closed loop
    def __init__(self, A, B, C, D):
        self._ch = _Channel(A, B, C, D)

    def channel(self, io):
        return self._ch


class _Term:
    inputs, outputs = ["w1", "w2"], ["z1", "z2"]


def _axis_mode_next_to_a_slow_one(c, eps, *, hidden=True, seed=0):
    """A mode at s = 0 (an angle reference) coupled by ``c`` to a stable one at -eps: a
    nearly defective pair, the zero mode unobservable and uncontrollable (unless not
    ``hidden``), with stable modes besides, in random orthogonal coordinates."""
    rng = np.random.default_rng(seed)
    n = 8
    A = np.diag(np.r_[0.0, -eps, -np.linspace(1, 50, n - 2)])
    A[0, 1] = c
    A[2:, 2:] += np.triu(rng.normal(size=(n - 2, n - 2)), 1)
    B = rng.normal(size=(n, 2))
    C = rng.normal(size=(2, n))
    if hidden:
        B[0], C[:, 0] = 0.0, 0.0
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (Q @ A @ Q.T, Q @ B, C @ Q.T, np.zeros((2, 2))), (A, B, C)


@pytest.mark.parametrize("c, eps", [(200.0, 0.0076), (100.0, 0.002)])
def test_a_hidden_axis_mode_next_to_a_slow_mode_is_split_off(c, eps):
    """A fixed mode on the axis that the channel does not see, but whose close stable
    neighbour makes the whole-channel PBH test cluster the two (as a four-machine system's
    angle reference and a slow mode did, reporting a feasible design's norm infinite): the
    exact norm is the norm without it, as python-control finds on the system without that
    state (to 1e-5 relative: the pair's eigenvector condition number, c / eps = 3e4 to 5e4,
    times rounding).  A visible axis mode stays infinite."""
    from hinf_opt.compile.fixed_modes import split_hidden
    from hinf_opt.verify.reporting import _axis_tol, _channel_norm

    (A, B, C, D), (A0, B0, C0) = _axis_mode_next_to_a_slow_one(c, eps)
    lam = np.linalg.eigvals(A)
    on = lam.real >= -_axis_tol(A, lam)
    assert on.sum() == 1
    Ah = split_hidden(A, B, C, 1e-6)[0]  # the whole-channel test alone does not hide it
    lh = np.linalg.eigvals(Ah)
    assert np.any(lh.real >= -_axis_tol(Ah, lh))
    from hinf_opt.compile.structural_modes import hidden_apart

    kinds, rest = hidden_apart(A, B, C, D, lam, on)  # what the exact oracle uses, too
    assert kinds == ["unobs"] and rest[0].shape == (7, 7)
    value, w = _channel_norm(_OneChannel(A, B, C, D), _Term, excluded=[lam[on][0]])
    ref = control.norm(control.ss(A0[1:, 1:], B0[1:], C0[:, 1:], D), "inf")
    assert value == pytest.approx(ref, rel=1e-5)
    (A, B, C, D), _ = _axis_mode_next_to_a_slow_one(c, eps, hidden=False)
    lam = np.linalg.eigvals(A)
    on = lam.real >= -_axis_tol(A, lam)
    assert _channel_norm(_OneChannel(A, B, C, D), _Term,
                         excluded=list(lam[on]))[0] == float("inf")
    assert hidden_apart(A, B, C, D, lam, on) is None
