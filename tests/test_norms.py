"""Exact H-infinity norms: ab13dd (slycot) against the Hamiltonian band iteration and dense
sampling; band-limited norms."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hinf_opt.verify.analysis import hinf_norm, sigma_max
from hinf_opt.model.systems import freqresp


def lightly_damped(rng, n):
    A = rng.standard_normal((n, n))
    A = A - (np.max(np.linalg.eigvals(A).real) + 0.05) * np.eye(n)
    return A, rng.standard_normal((n, 2)), rng.standard_normal((2, n)), \
        0.1 * rng.standard_normal((2, 2))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 8))
def test_band_iteration_over_whole_axis_equals_ab13dd(seed, n):
    rng = np.random.default_rng(seed)
    A, B, C, D = lightly_damped(rng, n)
    exact = hinf_norm(A, B, C, D)
    band = hinf_norm(A, B, C, D, band=(0.0, 1e8))
    assert band.value == pytest.approx(exact.value, rel=1e-8)
    # the reported peak frequency attains the norm
    s = sigma_max(freqresp(A, B, C, D, [max(exact.peak_frequency, 0.0)]))[0] \
        if np.isfinite(exact.peak_frequency) else np.linalg.svd(D, compute_uv=False)[0]
    assert s == pytest.approx(exact.value, rel=1e-6)
    # a dense grid never exceeds it
    w = np.logspace(-3, 3, 3000)
    assert sigma_max(freqresp(A, B, C, D, w)).max() <= exact.value * (1 + 1e-9)


def test_band_norm_of_a_resonance_outside_the_band():
    # a resonance at 10 rad/s, band [0.1, 1]: the band norm is the value at the band edge 1
    wn, z = 10.0, 0.01
    A = np.array([[0, 1], [-wn ** 2, -2 * z * wn]])
    B = np.array([[0], [wn ** 2]])
    C = np.array([[1.0, 0]])
    D = np.zeros((1, 1))
    full = hinf_norm(A, B, C, D)
    assert full.peak_frequency == pytest.approx(wn * np.sqrt(1 - 2 * z ** 2), rel=1e-6)
    assert full.value == pytest.approx(1 / (2 * z * np.sqrt(1 - z ** 2)), rel=1e-8)
    r = hinf_norm(A, B, C, D, band=(0.1, 1.0))
    edge = sigma_max(freqresp(A, B, C, D, [1.0]))[0]
    assert r.value == pytest.approx(edge, rel=1e-12) and r.peak_frequency == pytest.approx(1.0)
    r2 = hinf_norm(A, B, C, D, band=(5.0, 20.0))
    assert r2.value == pytest.approx(full.value, rel=1e-8)
