"""Tests of hinf_opt.model.structures: realisations, derivatives, bounds, serialisation, thesis checks."""

from __future__ import annotations

import json
import math
from collections.abc import Callable

import casadi as ca
import control
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from hinf_opt.model.structures import (GainZerosPoles, LeadLag, Polynomial, StateSpaceFixedOrder,
                                       StaticGain, Structure, TransferFunctionStructure, from_dict)
from hinf_opt.cases.thesis import FirstOrder, Governor, SecondOrder

EPS = np.finfo(float).eps

# Test points off the imaginary axis, so that no controller pole within the bounds sits on one.
S_POINTS = np.array([0.31 + 0.17j, 0.07 + 1.3j, 1.7 + 6.1j, 0.5 + 23.0j])

SISO_FACTORIES: dict[str, Callable[[], TransferFunctionStructure]] = {
    "Polynomial(0, 0)": lambda: Polynomial(0, 0),
    "Polynomial(0, 1)": lambda: Polynomial(0, 1),
    "Polynomial(1, 2)": lambda: Polynomial(1, 2),
    "Polynomial(2, 2)": lambda: Polynomial(2, 2),
    "Polynomial(2, 3, gain=False)": lambda: Polynomial(2, 3, gain=False),
    "GainZerosPoles(real_poles=1)": lambda: GainZerosPoles(real_poles=1),
    "GainZerosPoles(1, 1, 1, 1)": lambda: GainZerosPoles(1, 1, 1, 1),
    "GainZerosPoles(zero_pairs=1, pole_pairs=1)": lambda: GainZerosPoles(
        zero_pairs=1, pole_pairs=1
    ),
    "GainZerosPoles(2, 0, 1, 1)": lambda: GainZerosPoles(real_zeros=2, real_poles=1, pole_pairs=1),
    "LeadLag(1)": lambda: LeadLag(1),
    "LeadLag(2)": lambda: LeadLag(2),
    "LeadLag(2, washout=True)": lambda: LeadLag(2, washout=True),
    "LeadLag(1, washout=5)": lambda: LeadLag(1, washout=5.0),
    "FirstOrder": FirstOrder,
    "SecondOrder": SecondOrder,
    "Governor": Governor,
    "Polynomial(2, 2) with k fixed": lambda: Polynomial(2, 2).fix(k=2.5),
}
MIMO_FACTORIES: dict[str, Callable[[], Structure]] = {
    "StaticGain(1, 1)": lambda: StaticGain(1, 1),
    "StaticGain(2, 3)": lambda: StaticGain(2, 3),
    "StateSpaceFixedOrder(1, 1, 1)": lambda: StateSpaceFixedOrder(1, 1, 1),
    "StateSpaceFixedOrder(2, 2, 1)": lambda: StateSpaceFixedOrder(2, 2, 1),
    "StateSpaceFixedOrder(2, 1, 3, feedthrough=False)": lambda: StateSpaceFixedOrder(
        2, 1, 3, feedthrough=False
    ),
}
ALL_FACTORIES = {**SISO_FACTORIES, **MIMO_FACTORIES}

HYPOTHESIS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def structure_and_theta(
    draw: st.DrawFn, factories: dict[str, Callable[[], Structure]]
) -> tuple[Structure, np.ndarray]:
    """A structure from ``factories`` and a parameter vector within its bounds.

    Magnitudes below 1e-12 other than 0 are left out: they test only floating-point underflow.
    """
    structure = factories[draw(st.sampled_from(sorted(factories)))]()
    theta = [
        draw(
            st.floats(min_value=lo, max_value=hi, allow_nan=False, allow_subnormal=False).filter(
                lambda x: x == 0 or abs(x) >= 1e-12
            )
        )
        for lo, hi in zip(structure.lower, structure.upper, strict=True)
    ]
    return structure, np.array(theta, dtype=float)


def freq_response_ss(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, s: complex):
    """C (sI - A)^-1 B + D."""
    n = a.shape[0]
    if n == 0:
        return d.astype(complex)
    return c @ np.linalg.solve(s * np.eye(n) - a, b) + d


def ss_condition(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, s: complex) -> float:
    """Rounding amplification of evaluating C (sI - A)^-1 B + D, relative to its value.

    ``cond(sI - A) |C| |x| + |D|`` over ``|G(s)|`` with ``x = (sI - A)^-1 B`` (largest entry). At
    the corners of the bounds it is large: a lead-lag with T1 = T2 = 100 and T3 = T4 = 1e-4 has
    D = kG T1 T2 / (T3 T4) ~ 1e13 against |G| ~ 20 at low frequency, so ~12 digits cancel in any
    realisation with that D, and no evaluation can agree with num/den to 1e-10 there.
    """
    n = a.shape[0]
    if n == 0:
        return 1.0
    m = s * np.eye(n) - a
    x = np.linalg.solve(m, b)
    g = np.abs(c @ x + d)
    top = np.linalg.cond(m) * np.abs(c) @ np.abs(x) + np.abs(d)
    exact_zero = np.where(top == 0, 1.0, np.inf)  # 0/0 is harmless, x/0 is not
    return float(np.divide(top, g, out=exact_zero, where=g > 0).max())


def polyval_condition(coefficients: np.ndarray, s: complex) -> float:
    """Rounding amplification of evaluating a polynomial at s: sum |c_i| |s|^i / |p(s)|."""
    return float(np.polyval(np.abs(coefficients), abs(s)) / abs(np.polyval(coefficients, s)))


def tf_eval(sys: control.TransferFunction, s: complex) -> np.ndarray:
    """Evaluate every entry of a python-control transfer function at s."""
    return np.array(
        [
            [
                np.polyval(sys.num[i][j], s) / np.polyval(sys.den[i][j], s)
                for j in range(sys.ninputs)
            ]
            for i in range(sys.noutputs)
        ]
    )


def central_jacobian(
    fun: Callable[[np.ndarray], np.ndarray], theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Central finite differences with a relative step per parameter, and their rounding noise.

    The noise bound of column i is ``100 eps max|f| / h_i``: the entries of the realisation reach
    1e9 and more at the corners of the bounds, where a relative 1e-6 is below that noise.
    """
    f0 = fun(theta)
    columns, noise = [], []
    for i, t in enumerate(theta):
        h = 1e-5 * max(abs(t), 1e-3)
        up, down = theta.copy(), theta.copy()
        up[i] += h
        down[i] -= h
        f_up, f_down = fun(up), fun(down)
        columns.append((f_up - f_down) / (2 * h))
        noise.append(100 * EPS * np.max(np.abs([f_up, f_down]), initial=0.0) / h)
    if not columns:
        return np.zeros((f0.size, 0)), np.zeros(0)
    return np.stack(columns, axis=1), np.array(noise)


def stacked(structure: Structure, theta: np.ndarray) -> np.ndarray:
    """vec(Ak), vec(Bk), vec(Ck), vec(Dk) (column-major, as casadi.vec) in one vector."""
    return np.concatenate([m.ravel(order="F") for m in structure.ss(theta)])


# ---- realisations against independent computations ------------------------------------------


@HYPOTHESIS
@given(structure_and_theta(SISO_FACTORIES))
def test_realisation_matches_num_den(case: tuple[TransferFunctionStructure, np.ndarray]) -> None:
    """C (sI - A)^-1 B + D equals num(s)/den(s) to 1e-10 relative.

    Plus what the rounding of the two evaluations themselves explains: it dominates only at badly
    scaled corners of the bounds (measured errors stay below 1 eps times the condition numbers).
    """
    structure, theta = case
    num, den = structure.num_den(theta)
    a, b, c, d = structure.ss(theta)
    for s in S_POINTS:
        g_ss = freq_response_ss(a, b, c, d, s)[0, 0]
        g_tf = np.polyval(num, s) / np.polyval(den, s)
        if g_tf == 0:  # a zero gain
            assert g_ss == 0
            continue
        rounding = ss_condition(a, b, c, d, s) + polyval_condition(num, s)
        rounding += polyval_condition(den, s)
        assert abs(g_ss - g_tf) <= (1e-10 + 16 * EPS * rounding) * abs(g_tf)


def test_realisation_matches_num_den_to_1e10_when_well_scaled() -> None:
    """Without the rounding allowance, at well-scaled points inside the default bounds."""
    for structure, theta in [
        (LeadLag(), [0.5, 0.13, 0.23, 0.05, 4.0]),
        (GainZerosPoles(5, 1, 6, 1), [2.0, 1, 2, 3, 4, 5, 1.5, 3, 10, 20, 30, 40, 50, 60, 5, 5]),
        (Polynomial(3, 4, gain=False), [1, 2, 3, 4, 5, 6, 7, 8]),
    ]:
        num, den = structure.num_den(theta)
        for s in S_POINTS:
            g_tf = np.polyval(num, s) / np.polyval(den, s)
            assert_allclose(freq_response_ss(*structure.ss(theta), s)[0, 0], g_tf, rtol=1e-10)


@HYPOTHESIS
@given(structure_and_theta(ALL_FACTORIES))
def test_realisation_matches_control_ss2tf(case: tuple[Structure, np.ndarray]) -> None:
    """python-control's ss2tf (slycot tb04ad) of the realisation gives the same response.

    Only where the evaluation is reasonably conditioned: at badly scaled corners tb04ad itself
    fails (at T1 = T2 = 100, T3 = T4 = 1e-4 it cancels a pole-zero pair that is not there).
    """
    structure, theta = case
    a, b, c, d = structure.ss(theta)
    assume(all(ss_condition(a, b, c, d, s) < 1e5 for s in S_POINTS))
    sys_tf = control.ss2tf(control.ss(a, b, c, d))
    for s in S_POINTS:
        g_ss = freq_response_ss(a, b, c, d, s)
        atol = 1e-12 * max(1.0, np.abs(g_ss).max())  # slycot drops negligible coefficients
        assert_allclose(tf_eval(sys_tf, s), g_ss, rtol=1e-9, atol=atol)


@HYPOTHESIS
@given(structure_and_theta(ALL_FACTORIES))
def test_symbolic_mx_and_sx_equal_numeric(case: tuple[Structure, np.ndarray]) -> None:
    structure, theta = case
    expected = structure.ss(theta)
    for kind in (ca.MX, ca.SX):
        sym = kind.sym("theta", structure.n_params)
        fun = ca.Function("f", [sym], list(structure.ss_symbolic(sym)))
        for got, want in zip(fun(theta), expected, strict=True):
            assert got.shape == want.shape
            assert_allclose(got.full(), want, rtol=1e-14, atol=0)


@HYPOTHESIS
@given(structure_and_theta(ALL_FACTORIES))
def test_the_stacked_realisations_are_the_pointwise_ones(case) -> None:
    structure, theta = case
    rng = np.random.default_rng(0)
    thetas = np.array([theta, *(theta * rng.uniform(0.5, 1.5, size=(2, theta.size)))])
    stacks = structure.ss_stack(thetas.reshape(3, structure.n_params))
    for i, th in enumerate(thetas):
        for got, want in zip(stacks, structure.ss(th), strict=True):
            assert got[i].shape == want.shape
            np.testing.assert_array_equal(got[i], want)  # the same arithmetic, mapped
    with pytest.raises(ValueError, match="shape"):
        structure.ss_stack(np.zeros((2, structure.n_params + 1)))


@HYPOTHESIS
@given(structure_and_theta(ALL_FACTORIES))
def test_jacobian_matches_central_differences(case: tuple[Structure, np.ndarray]) -> None:
    """d(Ak, Bk, Ck, Dk)/d(theta) by CasADi (MX and SX) equals central differences.

    To 1e-6 relative, beyond the differences' own rounding noise.
    """
    structure, theta = case
    fd, noise = central_jacobian(lambda t: stacked(structure, t), theta)
    for kind in (ca.MX, ca.SX):
        sym = kind.sym("theta", structure.n_params)
        out = ca.vertcat(*[ca.vec(m) for m in structure.ss_symbolic(sym)])
        jac = ca.Function("j", [sym], [ca.jacobian(out, sym)])(theta).full()
        bad = np.abs(jac - fd) > 1e-6 * np.abs(fd) + noise
        assert not bad.any(), f"{kind.__name__} Jacobian {jac[bad]} vs differences {fd[bad]}"


@pytest.mark.parametrize("name", sorted(ALL_FACTORIES))
def test_sizes_and_default_start(name: str) -> None:
    structure = ALL_FACTORIES[name]()
    n, m, p = structure.n_states, structure.n_inputs, structure.n_outputs
    x0 = structure.x0
    assert x0.shape == (structure.n_params,) == structure.lower.shape == structure.upper.shape
    assert structure.log_scale.dtype == bool and structure.log_scale.shape == x0.shape
    assert len(structure.names) == structure.n_params
    assert np.all(structure.lower <= x0) and np.all(x0 <= structure.upper)
    a, b, c, d = structure.ss(x0)
    assert (a.shape, b.shape, c.shape, d.shape) == ((n, n), (n, m), (p, n), (p, m))
    sym = structure.ss_symbolic(ca.MX.sym("theta", structure.n_params))
    assert [x.shape for x in sym] == [(n, n), (n, m), (p, n), (p, m)]
    assert isinstance(structure.to_control(x0), control.StateSpace)
    assert isinstance(structure.tf(x0), control.TransferFunction)
    assert isinstance(structure.describe(x0), str)


def test_static_structures_have_empty_state_matrices() -> None:
    for structure in (Polynomial(0, 0), StaticGain(2, 3), GainZerosPoles()):
        a, b, c, _ = structure.ss(structure.x0 + 0.5)
        assert a.shape == (0, 0)
        assert b.shape[0] == 0
        assert c.shape[1] == 0
    assert_allclose(StaticGain(2, 3).ss(np.arange(6.0))[3], np.arange(6.0).reshape(2, 3))


def test_tf2ss_convention_matches_matlab() -> None:
    """MATLAB tf2ss([1 2 3], [1 4 5 6]): A = [-4 -5 -6; 1 0 0; 0 1 0], B = e1, C = [1 2 3]."""
    a, b, c, d = Polynomial(2, 3, gain=False).ss([1, 2, 3, 4, 5, 6])
    assert_allclose(a, [[-4, -5, -6], [1, 0, 0], [0, 1, 0]])
    assert_allclose(b, [[1], [0], [0]])
    assert_allclose(c, [[1, 2, 3]])
    assert_allclose(d, [[0]])


# ---- the structures' transfer functions ------------------------------------------------------


def test_polynomial_parameter_order() -> None:
    structure = Polynomial(2, 3)
    assert structure.names == ["k", "a1", "a2", "b1", "b2", "b3"]
    num, den = structure.num_den([2, 3, 4, 5, 6, 7])
    assert_allclose(num, [2, 6, 8])
    assert_allclose(den, [1, 5, 6, 7])
    assert Polynomial(1, 2, gain=False).names == ["a0", "a1", "b1", "b2"]
    assert Polynomial(1, 2).groups == {"a": ["a1"], "b": ["b1", "b2"]}


def test_gain_zeros_poles_sign_convention_and_order() -> None:
    structure = GainZerosPoles(real_zeros=1, zero_pairs=1, real_poles=2, pole_pairs=1)
    assert structure.names == [
        "k",
        "z1",
        "zp1_re",
        "zp1_im",
        "p1",
        "p2",
        "pp1_re",
        "pp1_im",
    ]
    k, z1, sig, om, p1, p2, psig, pom = 3.0, 2.0, 1.5, 4.0, 0.5, 7.0, 2.5, 3.0
    num, den = structure.num_den([k, z1, sig, om, p1, p2, psig, pom])
    zeros = np.sort_complex(np.roots(num))
    assert_allclose(zeros, np.sort_complex([-z1, -sig + 1j * om, -sig - 1j * om]), rtol=1e-12)
    poles = np.sort_complex(np.roots(den))
    expected = np.sort_complex([-p1, -p2, -psig + 1j * pom, -psig - 1j * pom])
    assert_allclose(poles, expected, rtol=1e-12)
    assert num[0] == k and den[0] == 1.0


def test_first_second_order_and_governor() -> None:
    first = FirstOrder()
    assert first.names == ["k", "a", "b"]
    assert_allclose(first.lower, [1e-5, 1e-5, 1e-5])
    assert_allclose(first.upper, [100, 20, 20])
    num, den = first.num_den([6.251, 9.975, 16.08])
    assert_allclose(num, [6.251, 6.251 * 9.975])
    assert_allclose(den, [1, 16.08])
    second = SecondOrder()
    assert second.names == ["k", "a", "b", "c", "d"]
    num, den = second.num_den([2, 1, 3, 4, 5])
    assert_allclose(num, 2 * np.polymul([1, 1], [1, 3]))
    assert_allclose(den, np.polymul([1, 4], [1, 5]))
    governor = Governor()
    assert governor.names == ["k", "a", "b", "c"] and governor.n_states == 2
    theta = [91.67, 0.8432, 12.0, 20.45]
    generic = GainZerosPoles(real_zeros=1, real_poles=2)
    for got, want in zip(governor.num_den(theta), generic.num_den(theta), strict=True):
        assert_allclose(got, want)


def test_lead_lag_parameter_order_matches_thesis_script() -> None:
    """App. F.3: connum = xZ(5)*conv([xZ(1) 1],[xZ(2) 1]); conden = conv([xZ(3) 1],[xZ(4) 1])."""
    structure = LeadLag()
    assert structure.names == ["T1", "T2", "T3", "T4", "kG"]
    x = np.array([0.3, 0.7, 0.05, 2.0, 4.0])
    num, den = structure.num_den(x)
    assert_allclose(num, x[4] * np.polymul([x[0], 1], [x[1], 1]))
    assert_allclose(den, np.polymul([x[2], 1], [x[3], 1]))
    assert_allclose(structure.lower, [0, 0, 1e-4, 1e-4, 0])
    assert_allclose(structure.upper, [100, 100, 100, 100, 20])


def test_lead_lag_washout() -> None:
    free = LeadLag(1, washout=True)
    assert free.names == ["T1", "T2", "kG", "Tw"] and free.n_states == 2
    t1, t2, kg, tw = 0.4, 0.05, 3.0, 8.0
    num, den = free.num_den([t1, t2, kg, tw])
    assert_allclose(num, kg * np.polymul([t1, 1], [tw, 0]))
    assert_allclose(den, np.polymul([t2, 1], [tw, 1]))
    fixed = LeadLag(1, washout=tw)
    assert fixed.names == ["T1", "T2", "kG"] and fixed.fixed == {"Tw": tw}
    for got, want in zip(fixed.num_den([t1, t2, kg]), (num, den), strict=True):
        assert_allclose(got, want)
    assert LeadLag(1, washout=False).names == LeadLag(1).names == ["T1", "T2", "kG"]


def test_mimo_parameter_order() -> None:
    structure = StateSpaceFixedOrder(2, 1, 3, feedthrough=False)
    assert structure.names[:4] == ["A1_1", "A1_2", "A2_1", "A2_2"]
    assert structure.names[4:10] == [f"B{i}_{j}" for i in (1, 2) for j in (1, 2, 3)]
    assert structure.names[10:] == ["C1_1", "C1_2"] and "D" not in structure.groups
    theta = np.arange(1.0, structure.n_params + 1)
    a, b, c, d = structure.ss(theta)
    assert_allclose(a, [[1, 2], [3, 4]])
    assert_allclose(b, [[5, 6, 7], [8, 9, 10]])
    assert_allclose(c, [[11, 12]])
    assert_allclose(d, np.zeros((1, 3)))
    full = StateSpaceFixedOrder(1, 2, 2)
    assert full.names == ["A1_1", "B1_1", "B1_2", "C1_1", "C2_1", "D1_1", "D1_2", "D2_1", "D2_2"]
    assert_allclose(
        StateSpaceFixedOrder(3, 1, 1).ss(StateSpaceFixedOrder(3, 1, 1).x0)[0],
        -np.diag([1.0, 2.0, 3.0]),
    )


# ---- the thesis' controllers -----------------------------------------------------------------


def test_thesis_smib_sqp_pss() -> None:
    """1.931 (s^2 + 9.243 s + 2.878)/(s^2 + 7.821 s + 19.066), the thesis' SMIB SQP PSS."""
    structure = Polynomial(2, 2)
    theta = [1.931, 9.243, 2.878, 7.821, 19.066]
    num, den = structure.num_den(theta)
    assert_allclose(num, 1.931 * np.array([1, 9.243, 2.878]), rtol=1e-15)
    assert_allclose(den, [1, 7.821, 19.066], rtol=1e-15)
    a, b, c, d = structure.ss(theta)
    for s in S_POINTS:
        want = 1.931 * (s**2 + 9.243 * s + 2.878) / (s**2 + 7.821 * s + 19.066)
        assert_allclose(freq_response_ss(a, b, c, d, s)[0, 0], want, rtol=1e-13)
    assert structure.describe(theta) == "1.931 (s^2 + 9.243 s + 2.878)/(s^2 + 7.821 s + 19.07)"


def test_thesis_3m9b_conventional_pss_as_lead_lag() -> None:
    """The 3M9B conventional PSS 0.5 (s + 7.69)^2/(s + 4.35)^2 in time constants.

    s + a = a (s/a + 1), so it is kG (T1 s + 1)^2/(T3 s + 1)^2 with T1 = 1/7.69, T3 = 1/4.35 and
    kG = 0.5 (7.69/4.35)^2.
    """
    structure = LeadLag()
    t_zero, t_pole = 1 / 7.69, 1 / 4.35
    theta = [t_zero, t_zero, t_pole, t_pole, 0.5 * (7.69 / 4.35) ** 2]
    a, b, c, d = structure.ss(theta)
    for s in S_POINTS:
        want = 0.5 * (s + 7.69) ** 2 / (s + 4.35) ** 2
        assert_allclose(freq_response_ss(a, b, c, d, s)[0, 0], want, rtol=1e-13)
    sys_tf = control.ss2tf(control.ss(a, b, c, d))
    den = sys_tf.den[0][0]
    assert_allclose(sys_tf.num[0][0] / den[0], 0.5 * np.polymul([1, 7.69], [1, 7.69]), rtol=1e-12)
    assert_allclose(den / den[0], np.polymul([1, 4.35], [1, 4.35]), rtol=1e-12)
    assert structure.describe(theta, form="zpk") == "0.5 (s + 7.69)^2/(s + 4.35)^2"


def test_thesis_chapter3_pbil_controller_structure() -> None:
    """The chapter-3 PBIL controller: 7 zeros over 8 poles, 16 parameters.

    App. E.2.2: one zero pair and 5 real zeros (xZ(3..6), xZ(16)) over one pole pair and 6 real
    poles, gain xZ(15); section 3.4.1 prints the resulting zeros, poles and K = 496.83.
    """
    structure = GainZerosPoles(
        real_zeros=5, zero_pairs=1, real_poles=6, pole_pairs=1, z=(0, 300), p=(0, 300), k=(0, 500)
    )
    assert structure.n_params == 16 and structure.n_states == 8
    real_zeros = [40.1112, 200.4022, 40.2453, 200.6888, 39.3]
    real_poles = [5.0384, 0.37059, 150.03, 142.43, 169.47, 236.96]
    theta = [496.83, *real_zeros, 1.8853, 8.1397, *real_poles, 10.9758, 0.74763]
    num, den = structure.num_den(theta)
    assert len(num) == 8 and len(den) == 9 and num[0] == 496.83
    zeros = [-z for z in real_zeros] + [-1.8853 + 8.1397j, -1.8853 - 8.1397j]
    poles = [-p for p in real_poles] + [-10.9758 + 0.74763j, -10.9758 - 0.74763j]
    for s in S_POINTS:
        want = 496.83 * np.prod([s - z for z in zeros]) / np.prod([s - p for p in poles])
        assert_allclose(np.polyval(num, s) / np.polyval(den, s), want, rtol=1e-12)
        a, b, c, d = structure.ss(theta)
        assert_allclose(freq_response_ss(a, b, c, d, s)[0, 0], want, rtol=1e-8)


# ---- describe ------------------------------------------------------------------------------


def test_describe_forms() -> None:
    assert Polynomial(0, 0).describe([2.5]) == "2.5"
    assert Polynomial(0, 1).describe([2, 3]) == "2/(s + 3)"
    assert Polynomial(1, 1, gain=False).describe([1, -2, 3]) == "1 (s - 2)/(s + 3)"
    assert Polynomial(1, 1, gain=False).describe([0, 0, 3]) == "0"
    assert Polynomial(1, 2, gain=False).describe([0, 4, 0, 0]) == "4/s^2"
    assert LeadLag(1, washout=True).describe([0.0, 0.5, 2.0, 4.0]) == "4 s/(s^2 + 2.25 s + 0.5)"
    # a numerator time constant of 0 lowers the numerator degree
    assert LeadLag(1).describe([0.0, 0.5, 2.0]) == "4/(s + 2)"
    governor = Governor().describe([2, 1, 3, 5], form="zpk")
    assert governor == "2 (s + 1)/((s + 3)(s + 5))"
    pair = GainZerosPoles(pole_pairs=1).describe([1, 1, 2], form="zpk")
    assert pair == "1/(s^2 + 2 s + 5)"
    assert "Dk" in StaticGain(1, 2).describe([1, 2])
    with pytest.raises(ValueError, match="form"):
        Polynomial(1, 1).describe([1, 1, 1], form="bode")


# ---- fix, bounds, log scale, start point ---------------------------------------------------


def test_fix_removes_parameters() -> None:
    full = Polynomial(2, 2)
    theta = np.array([1.931, 9.243, 2.878, 7.821, 19.066])
    fixed = full.fix(k=1.931, b2=19.066)
    assert fixed.names == ["a1", "a2", "b1"] and fixed.n_params == 3
    assert fixed.fixed == {"k": 1.931, "b2": 19.066}
    assert full.names == ["k", "a1", "a2", "b1", "b2"]  # the original is unchanged
    for got, want in zip(fixed.ss(theta[[1, 2, 3]]), full.ss(theta), strict=True):
        assert_allclose(got, want)
    assert_allclose(fixed.lower, [0, 0, 0])
    group = LeadLag().fix(T_den=0.2)
    assert group.names == ["T1", "T2", "kG"] and group.fixed == {"T3": 0.2, "T4": 0.2}
    refixed = fixed.fix(k=2.0)
    assert refixed.fixed["k"] == 2.0 and fixed.fixed["k"] == 1.931


def test_everything_fixed_leaves_an_empty_theta() -> None:
    structure = FirstOrder().fix(k=2, a=1, b=3)
    assert structure.n_params == 0 and structure.x0.shape == (0,)
    assert_allclose(structure.num_den([])[0], [2, 2])
    assert structure.ss_symbolic(ca.MX.sym("t", 0, 1))[0].shape == (1, 1)


def test_bounds_copy_groups_and_precedence() -> None:
    base = LeadLag()
    new = base.bounds(T=(1e-3, 10), T1=(0, 1), kG=(0, 5))
    assert_allclose(new.lower, [0, 1e-3, 1e-3, 1e-3, 0])
    assert_allclose(new.upper, [1, 10, 10, 10, 5])
    assert_allclose(base.upper, [100, 100, 100, 100, 20])  # the original is unchanged
    ctor = LeadLag(kG=(0, 20), T=(1e-4, 100))
    assert_allclose(ctor.lower, [1e-4, 1e-4, 1e-4, 1e-4, 0])
    infinite = StaticGain(1, 2, D=(-math.inf, math.inf))
    assert np.all(np.isinf(infinite.lower)) and np.all(infinite.x0 == 0)


def test_x0_follows_the_bounds() -> None:
    assert_allclose(FirstOrder(b=(30, 40)).x0, [1, 1, 35])
    log = FirstOrder(b=(30, 120), log_scale="b")
    assert_allclose(log.x0, [1, 1, 60])
    assert_allclose(StaticGain(1, 1, D1_1=(2, math.inf)).x0, [2])
    assert_allclose(FirstOrder().with_x0(a=3).x0, [1, 3, 10])
    with pytest.raises(ValueError, match=r"'a'.*outside the bounds"):
        FirstOrder().with_x0(a=30)


def test_log_scale() -> None:
    structure = FirstOrder(log_scale=["k", "z"])
    assert structure.log_scale.tolist() == [True, True, False]
    assert structure.with_log_scale("k", enabled=False).log_scale.tolist() == [False, True, False]
    assert LeadLag().with_log_scale("T_den").log_scale.tolist() == [False, False, True, True, False]
    with pytest.raises(ValueError, match=r"'k'.*log scale.*lower bound"):
        Polynomial(1, 1, log_scale="k")
    with pytest.raises(ValueError, match=r"'b'.*log scale"):
        FirstOrder(log_scale="b").bounds(b=(0, 1))
    with pytest.raises(ValueError, match=r"'T1'.*log scale"):
        LeadLag().with_log_scale("T_num")


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: FirstOrder(a=(5, 1)), r"'a'.*lower bound 5 is above upper bound 1"),
        (lambda: FirstOrder(a=(math.nan, 1)), r"'a'.*NaN"),
        (lambda: FirstOrder().bounds(b=(1, math.nan)), r"'b'.*NaN"),
        (lambda: FirstOrder(q=(0, 1)), r"no parameter or group 'q'"),
        (lambda: FirstOrder().bounds(a=5), r"'a'.*\(lower, upper\) pair"),
        (lambda: FirstOrder().fix(q=1), r"no parameter or group 'q'"),
        (lambda: FirstOrder().fix(a=math.inf), r"'a'.*not finite"),
        (lambda: FirstOrder().fix(a=1).bounds(a=(0, 2)), r"'a'.*fixed"),
        (lambda: FirstOrder().fix(a=1).with_log_scale("a"), r"'a'.*fixed"),
        (lambda: LeadLag(T=(0, 100)), r"'T3'.*must be > 0.*divides"),
        (lambda: LeadLag().bounds(T4=(-1, 1)), r"'T4'.*must be > 0"),
        (lambda: LeadLag().fix(T3=0), r"'T3'.*must be > 0"),
        (lambda: LeadLag(washout=True, Tw=(0, 10)), r"'Tw'.*must be > 0"),
        (lambda: LeadLag(washout=0.0), r"'Tw'.*must be > 0"),
        (lambda: Polynomial(3, 2), r"num_order \(3\) must not exceed den_order \(2\)"),
        (lambda: Polynomial(-1, 2), r"num_order must be >= 0"),
        (lambda: GainZerosPoles(real_zeros=1, zero_pairs=1, real_poles=2), r"not proper"),
        (lambda: LeadLag(stages=0), r"stages must be >= 1"),
        (lambda: StateSpaceFixedOrder(0, 1, 1), r"order must be >= 1"),
        (lambda: StaticGain(0, 1), r"n_outputs must be >= 1"),
    ],
)
def test_validation_errors(make: Callable[[], object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make()


def test_integer_arguments() -> None:
    with pytest.raises(TypeError, match="num_order must be an integer"):
        Polynomial(1.5, 2)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="stages must be an integer"):
        LeadLag(stages=True)
    assert Polynomial(np.int64(1), 2).n_states == 2


def test_theta_validation() -> None:
    structure = Polynomial(1, 1)
    with pytest.raises(ValueError, match="3 entries"):
        structure.ss([1, 2])
    with pytest.raises(ValueError, match="3x1 column"):
        structure.ss_symbolic(ca.SX.sym("t", 1, 3))
    with pytest.raises(TypeError, match="use ss"):
        structure.ss_symbolic(np.ones(3))  # type: ignore[arg-type]
    a, _, _, _ = structure.ss(np.array([[1.0], [2.0], [3.0]]))
    assert_allclose(a, [[-3.0]])


# ---- serialisation -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: Polynomial(2, 2, k=(0, 10)).with_x0(k=2),
        lambda: Polynomial(1, 3, gain=False).fix(a0=1.5),
        lambda: GainZerosPoles(real_zeros=5, zero_pairs=1, real_poles=6, pole_pairs=1, z=(0, 300)),
        lambda: LeadLag(washout=3.0, T=(1e-3, 50)).with_log_scale("T_den"),
        lambda: LeadLag(1, washout=True).fix(T1=0.0),
        lambda: FirstOrder(log_scale=["k", "a", "b"]),
        SecondOrder,
        Governor,
        lambda: StaticGain(2, 2, D=(-math.inf, math.inf)).fix(D1_2=0.0),
        lambda: StateSpaceFixedOrder(2, 1, 2, feedthrough=False, A=(-10, 10)),
        lambda: FirstOrder(b=(30, 40)),  # a nominal start outside the bounds survives
    ],
)
def test_json_round_trip(make: Callable[[], Structure]) -> None:
    structure = make()
    d = structure.to_dict()
    rebuilt = from_dict(json.loads(json.dumps(d, allow_nan=False)))
    assert type(rebuilt) is type(structure)
    assert rebuilt.to_dict() == d
    assert rebuilt.names == structure.names
    assert_allclose(rebuilt.x0, structure.x0)
    assert_allclose(rebuilt.lower, structure.lower)
    assert_allclose(rebuilt.upper, structure.upper)
    assert rebuilt.log_scale.tolist() == structure.log_scale.tolist()
    for got, want in zip(rebuilt.ss(structure.x0), structure.ss(structure.x0), strict=True):
        assert_allclose(got, want)


def test_from_dict_minimal_and_unknown() -> None:
    structure = from_dict({"type": "LeadLag", "args": {"stages": 2}, "bounds": {"kG": [0, 5]}})
    assert structure.names == ["T1", "T2", "T3", "T4", "kG"] and structure.upper[4] == 5
    assert from_dict({"type": "FirstOrder"}).to_dict() == FirstOrder().to_dict()
    with pytest.raises(ValueError, match=r"unknown structure type 'Nope'.*LeadLag"):
        from_dict({"type": "Nope"})
    with pytest.raises(ValueError, match="unknown structure type 'TransferFunctionStructure'"):
        from_dict({"type": "TransferFunctionStructure"})


def test_repr_names_type_and_free_parameters() -> None:
    text = repr(LeadLag(washout=10.0))
    assert text.startswith("LeadLag(stages=2, washout=True)")
    assert "T1, T2, T3, T4, kG" in text and "'Tw': 10.0" in text
