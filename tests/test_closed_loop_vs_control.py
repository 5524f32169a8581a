"""Independent check: our closed-loop channel responses against python-control's own LFT
interconnection, for random stable plants and controllers (hypothesis).

Tolerance 1e-9 relative (to max(|value|, 1e-3 * max|response|)): both sides are exact formulas in
double precision on well-conditioned random systems; anything larger would be a wiring error.
"""

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import hinf_opt as ho
from hinf_opt.model.closed_loop import Loop

OMEGA = np.array([0.013, 0.31, 1.0, 2.7, 19.0, 240.0])


def random_stable(rng, n, m, p, dscale=1.0):
    A = rng.standard_normal((n, n))
    A = A - (np.max(np.linalg.eigvals(A).real) + rng.uniform(0.3, 2.0)) * np.eye(n)
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), \
        dscale * rng.standard_normal((p, m))


def lft_reference(P, K, nu, ny):
    with np.errstate(all="ignore"):
        return P.lft(K, nu, ny)


def close(a, b, rtol=1e-9):
    scale = np.maximum(np.abs(b), 1e-3 * np.max(np.abs(b)))
    return np.all(np.abs(a - b) <= rtol * scale)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), nw=st.integers(1, 2),
       nz=st.integers(1, 3), nu=st.integers(1, 2), ny=st.integers(1, 2), nk=st.integers(0, 3),
       d22=st.booleans())
def test_single_mimo_loop_matches_control_lft(seed, n, nw, nz, nu, ny, nk, d22):
    rng = np.random.default_rng(seed)
    A, B, C, D = random_stable(rng, n, nw + nu, nz + ny)
    if not d22:
        D[nz:, nw:] = 0.0
    else:
        D[nz:, nw:] *= 0.2
    gp = ho.GeneralizedPlant(A, B, C, D, nw, nz)
    if nk:
        Ak, Bk, Ck, Dk = random_stable(rng, nk, ny, nu, 0.3)
    else:
        Ak, Bk, Ck, Dk = np.zeros((0, 0)), np.zeros((0, ny)), np.zeros((nu, 0)), \
            0.3 * rng.standard_normal((nu, ny))
    loop = Loop(gp.measurements, gp.controls, "K")
    cl = ho.ClosedLoop(gp, [loop], [(Ak, Bk, Ck, Dk)])
    Kc = control.ss(Ak, Bk, Ck, Dk) if nk else control.ss([], [], [], Dk)
    ref = lft_reference(control.ss(A, B, C, D), Kc, nu, ny)
    Href = np.moveaxis(ref.frequency_response(OMEGA).frdata, -1, 0)
    ch = (gp.exogenous, gp.performance)
    H = cl.frequency_response(OMEGA, ch)
    assert close(H, Href)
    # the same from P(jw) and K(jw) (the LFT the objective uses)
    assert close(cl.frequency_response_lft(OMEGA, ch), Href)
    # and the closed-loop modes
    ev = np.sort_complex(cl.eigenvalues(loop_only=False))
    evr = np.sort_complex(np.linalg.eigvals(ref.A))
    assert np.allclose(ev, evr, rtol=1e-7, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 6), nk1=st.integers(0, 2),
       nk2=st.integers(0, 2))
def test_two_siso_loops_match_control_with_block_diagonal_controller(seed, n, nk1, nk2):
    rng = np.random.default_rng(seed)
    nw, nz, nu, ny = 2, 3, 2, 2
    A, B, C, D = random_stable(rng, n, nw + nu, nz + ny)
    D[nz:, nw:] = 0.0
    gp = ho.GeneralizedPlant(A, B, C, D, nw, nz, controls=("u1", "u2"),
                             measurements=("y1", "y2"))
    Ks = []
    for nk in (nk1, nk2):
        if nk:
            Ks.append(random_stable(rng, nk, 1, 1, 0.3))
        else:
            Ks.append((np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)),
                       0.3 * rng.standard_normal((1, 1))))
    # loop 1: y2 -> u1, loop 2: y1 -> u2 (crossed, to exercise the selectors)
    loops = [Loop(("y2",), ("u1",), "K1"), Loop(("y1",), ("u2",), "K2")]
    cl = ho.ClosedLoop(gp, loops, Ks)
    K = control.append(*(control.ss(*k) if k[0].size else control.ss([], [], [], k[3])
                         for k in Ks))  # [u1; u2] = diag(K1, K2)[y2; y1]
    swap = np.array([[0.0, 1.0], [1.0, 0.0]])
    Kfull = K * control.ss([], [], [], swap)  # from [y1; y2]
    ref = lft_reference(control.ss(A, B, C, D), Kfull, nu, ny)
    Href = np.moveaxis(ref.frequency_response(OMEGA).frdata, -1, 0)
    H = cl.frequency_response(OMEGA, (gp.exogenous, gp.performance))
    assert close(H, Href)
    assert close(cl.frequency_response_lft(OMEGA, (gp.exogenous, gp.performance)), Href)


# python-control's augw builds its reference with its own deprecated connect()
@pytest.mark.filterwarnings("ignore:connect\\(\\) is deprecated:FutureWarning")
def test_augment_matches_control_augw():
    rng = np.random.default_rng(0)
    A, B, C, D = random_stable(rng, 4, 2, 2)
    D[:] = 0
    G = ho.Plant(A, B, C, D)
    W1 = {"num": [1, 2], "den": [1, 0.1]}
    gp = ho.augment(G, W1, 0.01, {"num": [1, 0], "den": [0.01, 1]})
    ref = control.augw(G.to_control(), control.tf([1, 2], [1, 0.1]) * np.eye(2),
                       control.tf([0.01], [1]) * np.eye(2),
                       control.tf([1, 0], [0.01, 1]) * np.eye(2))
    H = gp.frequency_response(OMEGA)
    Href = np.moveaxis(ref.frequency_response(OMEGA).frdata, -1, 0)
    assert np.allclose(H, Href, rtol=1e-10, atol=1e-12)
    assert gp.exogenous == ("w1", "w2") and gp.measurements == ("e1", "e2")
    assert gp.performance == tuple(f"z{i}" for i in range(1, 7))
