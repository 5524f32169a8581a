"""The compiled eigenvalue kernel (hinf_opt.native) against LAPACK (numpy.linalg.eigvals).

Tolerances.  Both are backward stable, so every eigenvalue is checked by its backward error
sigma_min(M - lambda I) / ||M||_F: the kernel must stay within 10x of LAPACK's own worst value
on the same stack (or below 1e-14); measured on the thesis loops: 1e-17 for both.  The
eigenvalues themselves may differ by their condition number times round-off: on the thesis
loops the smallest damping ratio differs by at most 1.4e-9 (a nearly defective pair of slow
modes in some 3M9B candidates), so min damping is compared to 1e-7.  Random hostile stacks
(badly scaled, triangular, Jordan blocks, known roots) are matched eigenvalue by eigenvalue.
"""

import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

import hinf_opt as ho
from hinf_opt import native
from hinf_opt.objectives import damping_of

needs_kernel = pytest.mark.skipif(not native.available(),
                                  reason=f"compiled kernel unavailable: {native.status()}")

CASES = [("smib", "thesis"), ("ch3_siso", "thesis"), ("wscc_3m9b", "constrained"),
         ("eskom_2pss", "thesis"), ("eskom_pss_gov", "thesis")]


def backward_error(M, lam):
    n = M.shape[-1]
    E = M[:, None, :, :] - lam[:, :, None, None] * np.eye(n)
    scale = np.maximum(np.linalg.norm(M, axis=(1, 2)), 1e-300)[:, None]
    return np.linalg.svd(E, compute_uv=False)[..., -1] / scale


def matched_error(a, b):
    i, j = linear_sum_assignment(np.abs(a[:, None] - b[None, :]))
    return np.max(np.abs(a[i] - b[j]) / np.maximum(1.0, np.abs(a[i])))


def loop_stack(case, variant, N=300, seed=0):
    p = ho.cases.load(case).problem(variant)
    U = np.random.default_rng(seed).uniform(size=(N, p.n_params))
    return p.loop_matrices(U)


@needs_kernel
@pytest.mark.parametrize("case,variant", CASES)
def test_thesis_loops_against_lapack(case, variant):
    M = loop_stack(case, variant)
    ours, ref = native.eigvals(M), np.linalg.eigvals(M)
    assert np.all(np.isfinite(ours))
    assert backward_error(M, ours).max() <= max(10 * backward_error(M, ref).max(), 1e-14)
    scale = np.linalg.norm(M, axis=(1, 2))
    assert np.max(np.abs(ours.sum(1) - np.trace(M, axis1=1, axis2=2)) / scale) < 1e-13
    assert np.max(np.abs(np.min(damping_of(ours), 1) - np.min(damping_of(ref), 1))) < 1e-7
    # conjugate pairs come out as exact pairs
    for row in ours[:20]:
        cplx = row[row.imag != 0]
        assert np.allclose(np.sort_complex(cplx), np.sort_complex(cplx.conj()), rtol=0, atol=0)


def hostile_stacks():
    rng = np.random.default_rng(7)
    n = 12
    out = {"gaussian": rng.standard_normal((50, n, n))}
    D = 10.0 ** rng.uniform(-6, 6, size=(50, n))
    out["badly scaled"] = D[:, :, None] * rng.standard_normal((50, n, n)) / D[:, None, :]
    out["upper triangular"] = np.triu(rng.standard_normal((20, n, n)))
    iso = rng.standard_normal((20, n, n))  # eigenvalues isolated by rows (bottom), columns (top)
    iso[:, 1:, 0] = 0.0
    iso[:, 2:, 1] = 0.0
    iso[:, -1, :-1] = 0.0
    P = np.eye(n)[rng.permutation(n)]
    out["isolated by permutation"] = P @ iso @ P.T
    out["diagonal"] = np.array([np.diag(rng.standard_normal(n)) for _ in range(10)])
    out["zero"] = np.zeros((3, n, n))
    J = np.diag(np.full(n, -2.0)) + np.diag(np.ones(n - 1), 1)
    out["jordan block"] = J[None]
    R = np.zeros((n, n))  # exact rotation pairs
    for k in range(0, n, 2):
        R[k:k + 2, k:k + 2] = [[-0.1 * k, k + 1.0], [-(k + 1.0), -0.1 * k]]
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    out["rotations"] = (Q @ R @ Q.T)[None]
    out["sizes 1-3"] = None
    return out


@needs_kernel
@pytest.mark.parametrize("name", list(hostile_stacks()))
def test_hostile_stacks(name):
    stacks = hostile_stacks()
    if name == "sizes 1-3":
        rng = np.random.default_rng(3)
        for n in (1, 2, 3):
            M = rng.standard_normal((40, n, n))
            ours, ref = native.eigvals(M), np.linalg.eigvals(M)
            for a, b in zip(ours, ref):
                assert matched_error(a, b) < 1e-12
        return
    M = stacks[name]
    ours, ref = native.eigvals(M), np.linalg.eigvals(M)
    assert np.all(np.isfinite(ours))
    if name == "jordan block":  # eigenvalue -2 of multiplicity 12: error ~ eps^(1/12)
        assert np.max(np.abs(ours + 2.0)) < 0.2
        assert abs(ours.sum() - np.trace(M[0])) < 1e-12
        return
    assert backward_error(M, ours).max() <= max(10 * backward_error(M, ref).max(), 1e-14)
    if name != "badly scaled":  # there, only backward errors are meaningful
        for a, b in zip(ours, ref):
            assert matched_error(a, b) < 1e-9


@needs_kernel
def test_known_roots_of_a_companion_matrix():
    roots = np.array([-1, -2, -3, -0.5 + 4j, -0.5 - 4j, -0.1 + 1j, -0.1 - 1j])
    c = np.real(np.poly(roots))
    C = np.zeros((7, 7))
    C[0] = -c[1:]
    C[1:, :-1] = np.eye(6)
    assert matched_error(native.eigvals(C[None])[0], roots) < 1e-10


@needs_kernel
def test_non_finite_rows_and_large_matrices():
    rng = np.random.default_rng(1)
    M = rng.standard_normal((4, 6, 6))
    M[2, 1, 3] = np.nan
    out = native.eigvals(M)
    assert np.all(np.isnan(out[2])) and np.all(np.isfinite(out[[0, 1, 3]]))
    huge = rng.standard_normal((2, 6, 6)) * 1e200  # overflow inside the kernel -> LAPACK
    assert matched_error(native.eigvals(huge)[0] / 1e200, np.linalg.eigvals(huge)[0] / 1e200) < 1e-9
    big = rng.standard_normal((2, native.MAX_N + 1, native.MAX_N + 1))  # numpy fallback
    assert matched_error(native.eigvals(big)[0], np.linalg.eigvals(big)[0]) < 1e-9
    with pytest.raises(ValueError, match="stack"):
        native.eigvals(np.zeros((3, 4)))


@needs_kernel
def test_problem_results_with_and_without_the_kernel(monkeypatch):
    """The batched evaluation gives the same numbers with the kernel and with numpy."""
    p = ho.cases.load("wscc_3m9b").problem("constrained")
    U = np.random.default_rng(2).uniform(size=(200, p.n_params))
    a = p.evaluate_unit_batch(U)
    monkeypatch.setattr(native, "available", lambda: False)
    b = p.evaluate_unit_batch(U)
    assert np.array_equal(a["objective"], b["objective"])
    assert np.max(np.abs(a["min_damping"] - b["min_damping"])) < 1e-7


def test_without_a_compiler_numpy_is_used(tmp_path):
    """No C compiler (CC points nowhere, empty cache): a clear status and numpy's results."""
    code = (
        "import numpy as np, hinf_opt as ho\n"
        "print(ho.native.available(), ho.native.status())\n"
        "M = np.random.default_rng(0).standard_normal((3, 5, 5))\n"
        "a, b = ho.native.eigvals(M), np.linalg.eigvals(M)\n"
        "print(np.array_equal(a, b))\n"
        "p = ho.cases.load('smib').problem('thesis')\n"
        "print(np.isfinite(p.evaluate_unit_batch(np.full((20, 5), 0.5))['min_damping']).all())\n")
    env = {"PATH": "/usr/bin:/bin", "CC": "/nonexistent/cc", "HINF_OPT_CACHE": str(tmp_path),
           "XDG_CACHE_HOME": str(tmp_path), "HOME": str(tmp_path), "TMPDIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith("False numpy fallback") and "nonexistent" in lines[0]
    assert lines[1:] == ["True", "True"]


def test_disabled_by_environment(tmp_path):
    code = "import hinf_opt as ho; print(ho.native.available(), ho.native.status())"
    env = {"PATH": "/usr/bin:/bin", "HINF_OPT_NATIVE": "0", "HOME": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.stdout.strip() == "False disabled by HINF_OPT_NATIVE", out.stderr


def test_numpy_path_padding_for_the_gil():
    """The numpy fallback pads small stacks with zero matrices (so numpy releases the GIL);
    the eigenvalues of the real matrices are untouched."""
    from hinf_opt.native import _eigvals_releasing_gil

    M = np.random.default_rng(5).standard_normal((3, 5, 5))
    assert np.array_equal(_eigvals_releasing_gil(M), np.linalg.eigvals(M))
    M = np.random.default_rng(5).standard_normal((30, 24, 24))  # no padding needed
    assert np.array_equal(_eigvals_releasing_gil(M), np.linalg.eigvals(M))
