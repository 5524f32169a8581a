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
