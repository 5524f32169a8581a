"""The CASES.md values of every thesis controller: objective on the thesis grid, exact
H-infinity norm, peak frequency and minimum damping.  Tolerance 1e-4 relative (the reference
values were computed independently with slycot ab13dd at tol 1e-10 and numpy; the
remaining differences are realisation round-off).  K = 0 gives a channel that is 0 up to
round-off (1e-10..1e-8 in the reference): compared with an absolute 1e-6."""

import pytest

import hinf_opt as ho

GRID_OF_VARIANT = {"smib": {"thesis": "D"}, "wscc_3m9b": {"constrained": "F", "unconstrained": "G"},
                   "eskom_2pss": {"thesis": "H"}, "eskom_pss_gov": {"thesis": "I"},
                   "ch3_siso": {"thesis": "E"}}

ROWS = [(case, variant, ctrl)
        for case, variants in GRID_OF_VARIANT.items()
        for variant in variants
        for ctrl in ho.cases.load(case).targets]


def test_every_case_has_targets_for_every_thesis_controller():
    for case in GRID_OF_VARIANT:
        c = ho.cases.load(case)
        assert set(c.targets) == {"none"} | set(c.controllers), case


@pytest.mark.parametrize("case,variant,ctrl", ROWS, ids=[f"{c}-{v}-{k}" for c, v, k in ROWS])
def test_reference_values(all_cases, case, variant, ctrl):
    c = all_cases[case]
    t = c.targets[ctrl]
    a = c.analyse(ctrl, variant)
    want = t["objective"][GRID_OF_VARIANT[case][variant]]
    if ctrl == "none" and t["hinf_exact"] < 1e-6:
        assert a["objective"] == pytest.approx(want, abs=1e-6)
        assert a["hinf_exact"] == pytest.approx(t["hinf_exact"], abs=1e-6)
    else:
        assert a["objective"] == pytest.approx(want, rel=1e-4)
        assert a["hinf_exact"] == pytest.approx(t["hinf_exact"], rel=1e-4)
        if t["peak_frequency"] is not None and t["peak_frequency"] > 0:
            assert a["peak_frequency"] == pytest.approx(t["peak_frequency"], rel=1e-3)
        elif t["peak_frequency"] == 0:
            assert a["peak_frequency"] == pytest.approx(0, abs=1e-6)
    assert a["min_damping"] == pytest.approx(t["min_damping"], rel=1e-4)
    # a sampled grid never exceeds the exact norm
    assert a["objective"] <= a["hinf_exact"] * (1 + 1e-9)
    assert a["objective"] <= a["hinf_band"] * (1 + 1e-9)


def test_smib_sqp_misses_its_own_floor(all_cases):
    """CASES.md: the thesis' SMIB SQP answer has min damping 0.2717 < its floor 0.274."""
    a = all_cases["smib"].analyse("sqp")
    assert a["min_damping"] < all_cases["smib"].problem_spec("thesis")["min_damping"]
