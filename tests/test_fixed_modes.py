"""The fixed-mode test (hinf_opt.compile.modes: pbh_test, split_hidden, loop_plant) against
independent rank tests of [A - l I, B] and [A - l I; C] (numpy SVDs of the matrices as
built), on seeded random plants with planted uncontrollable and unobservable modes, Jordan
blocks, semisimple repeated eigenvalues and near-fixed modes on either side of the threshold.

The plants are built in modal coordinates and then mixed by an orthogonal matrix and scaled
by a diagonal one (10^U(-3, 3)): the exact answer is known by construction; the rank test
tells it on the well-conditioned unscaled plant (planted zeros give singular values of
1e-15 relative, the others 1e-3 or more); the package must find it on the scaled one too.
Tolerance: the package's default ``tol`` = 1e-6 (relative PBH measure).
"""

import numpy as np
import pytest
import scipy.linalg

import hinf_opt as ho
from hinf_opt.model.closed_loop import reduced_blocks
from hinf_opt.compile.fixed_modes import pbh_measures, loop_plant, pbh_test, split_hidden
from hinf_opt.model.structures import StaticGain

TOL = 1e-6


def rank_deficiency(M, rel=1e-9):
    """Number of singular values of M below ``rel`` times its largest (numpy)."""
    s = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(s <= rel * s[0])) + max(0, min(M.shape) - s.size)


def ref_unctrl(A, B, lam):
    n = A.shape[0]
    return rank_deficiency(np.hstack([A - lam * np.eye(n), B]))


def ref_unobs(A, C, lam):
    n = A.shape[0]
    return rank_deficiency(np.vstack([A - lam * np.eye(n), C]))


def planted(seed, *, blocks, m=2, p=2):
    """A = Q S J S^-1 Q^T (J block diagonal in modal form, Q orthogonal, S diagonal
    10^U(-3, 3)) with B = Q S Bm, C = Cm S^-1 Q^T.  ``blocks``: list of (kind, value, size,
    hide) with kind "simple" (``size`` semisimple copies) or "jordan" (one Jordan block of
    ``size``), ``hide`` a set of "ctrl" / "obs": the modal rows of B (the block's last row,
    a Jordan chain's start) / columns of C (its first column, the eigenvector) zeroed for
    every copy."""
    rng = np.random.default_rng([seed, 2])
    parts, hide_c, hide_o = [], [], []
    k = 0
    for kind, value, size, hide in blocks:
        J = value * np.eye(size)
        if kind == "jordan":
            J += np.diag(np.ones(size - 1), 1)
        parts.append(J)
        rows = list(range(k, k + size)) if kind == "simple" else [k + size - 1]
        cols = list(range(k, k + size)) if kind == "simple" else [k]
        if "ctrl" in hide:
            hide_c += rows
        if "obs" in hide:
            hide_o += cols
        k += size
    Jm = scipy.linalg.block_diag(*parts)
    n = Jm.shape[0]
    Bm = rng.standard_normal((n, m))
    Cm = rng.standard_normal((p, n))
    Bm[hide_c] = 0.0
    Cm[:, hide_o] = 0.0
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A0, B0, C0 = Q @ Jm @ Q.T, Q @ Bm, Cm @ Q.T
    S = np.diag(10.0 ** rng.uniform(-3, 3, n))
    Si = np.diag(1.0 / np.diag(S))
    return (A0, B0, C0), (S @ A0 @ Si, S @ B0, C0 @ Si)


def counts(tests, lam):
    t = min(tests, key=lambda t: abs(t["eigenvalue"] - lam))
    return (sum(x <= TOL for x in t["controllability"]),
            sum(x <= TOL for x in t["observability"]), t["multiplicity"])


CASES = [
    # (blocks, m, p) with simple modes at -1..-4, a planted mode each
    ([("simple", -1.0, 1, ()), ("simple", -2.0, 1, {"ctrl"}), ("simple", -3.0, 1, {"obs"}),
      ("simple", 0.5, 1, {"ctrl", "obs"}), ("simple", -4.0, 1, ())], 2, 2),
    # a semisimple triple at 0: with 3 inputs and outputs controllable and observable; with 2,
    # one copy of each is lost (geometric multiplicity 3 > rank 2)
    ([("simple", 0.0, 3, ()), ("simple", -1.0, 1, ()), ("simple", -2.0, 1, ())], 3, 3),
    ([("simple", 0.0, 3, ()), ("simple", -1.0, 1, ()), ("simple", -2.0, 1, ())], 2, 2),
    ([("simple", 0.0, 3, {"obs"}), ("simple", -1.0, 1, ())], 3, 3),
    # Jordan blocks: the eigenvector seen / not seen by C, the chain's start reached / not
    ([("jordan", -1.0, 2, ()), ("simple", -3.0, 1, ())], 1, 1),
    ([("jordan", -1.0, 2, {"obs"}), ("simple", -3.0, 1, ())], 1, 1),
    ([("jordan", -1.0, 2, {"ctrl"}), ("simple", -3.0, 1, ())], 1, 1),
    ([("jordan", 0.0, 3, ()), ("simple", -2.0, 1, ())], 1, 1),
]


@pytest.mark.parametrize("case", range(len(CASES)))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pbh_counts_equal_the_rank_test(case, seed):
    blocks, m, p = CASES[case]
    (A0, B0, C0), (A, B, C) = planted(seed, blocks=blocks, m=m, p=p)
    tests = pbh_test(A, B, C)
    assert sum(t["multiplicity"] for t in tests) == A.shape[0]
    for kind, value, size, hide in blocks:
        nc, no, mult = counts(tests, value)
        assert mult == size, (blocks, value)
        # the rank test counts eigenvectors; a Jordan chain has one
        assert nc == ref_unctrl(A0, B0, value), (blocks, value, "ctrl")
        assert no == ref_unobs(A0, C0, value), (blocks, value, "obs")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_an_observable_semisimple_triple_at_zero_is_not_fixed(seed):
    """The public-problem failure: [A; C] of full rank at 0 (smallest singular value 0.1-0.6),
    yet 'fixed mode 0+0j (unobservable, PBH measure 2e-14)', listed three times: one output
    measured in units 1e13 times larger than the others made the old measure
    sigma_min / ||[A; C]|| tiny."""
    (A0, B0, C0), _ = planted(seed, blocks=[("simple", 0.0, 3, ()), ("simple", -1.0, 1, ()),
                                            ("simple", -2.0, 1, ())], m=3, p=4)
    C0 = C0.copy()
    C0[3] *= 1e13
    n = A0.shape[0]
    assert ref_unobs(A0, C0 / np.linalg.norm(C0, axis=1)[:, None], 0.0) == 0
    assert ref_unctrl(A0, B0, 0.0) == 0
    assert all(min(t["controllability"] + t["observability"]) > 1e-3
               for t in pbh_test(A0, B0, C0))
    gp = ho.GeneralizedPlant(A0, np.hstack([np.zeros((n, 1)), B0]),
                             np.vstack([np.zeros((1, n)), C0]), np.zeros((5, 4)), 1, 1)
    loop = ho.Loop(gp.measurements, gp.controls, "K", StaticGain(3, 4, D=(-1, 1)))
    lp = loop_plant(reduced_blocks(gp, [loop]))
    assert lp.fixed == []
    # the problem is built (no "fixed mode" error) ...
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1"], grid=np.logspace(-1, 1, 5)),
                      constraints=[ho.Stable(1e-6)])
    # ... and, independently, random gains move every copy of the eigenvalue off 0
    rng = np.random.default_rng(seed)
    for _ in range(5):
        K = rng.uniform(-1, 1, (3, 4)) * 1e-13 ** (np.arange(4) == 3)
        assert np.min(np.abs(np.linalg.eigvals(A0 + B0 @ K @ C0))) > 1e-4
    assert prob.excluded_fixed == []


def test_a_fixed_multiple_eigenvalue_is_listed_once_with_its_copies():
    (A0, B0, C0), (A, B, C) = planted(3, blocks=[("simple", 0.0, 3, {"obs"}),
                                                 ("simple", -1.0, 1, ())], m=2, p=2)
    n = A.shape[0]
    lp = loop_plant((A, np.zeros((n, 0)), B, np.zeros((0, n)), C, np.zeros((0, 0)),
                     np.zeros((0, 2)), np.zeros((2, 0)), np.zeros((2, 2))))
    assert len(lp.fixed) == 1
    f = lp.fixed[0]
    assert abs(f.eigenvalue) < 1e-9 and f.multiplicity == 3
    assert f.kind == "uncontrollable+unobservable"  # 2 inputs: one copy uncontrollable too
    assert ref_unobs(A0, C0, 0.0) == 3
    # the compatible per-eigenvalue form: one (c, o) pair per entry, the three copies 0
    pairs = pbh_measures(A, B, C, np.linalg.eigvals(A))
    assert sum(o <= TOL for _, o in pairs) == 3 and sum(c <= TOL for c, _ in pairs) == 1


def test_a_jordan_chain_hides_more_copies_than_it_has_eigenvectors():
    """x1' = x2, x2' = x3, y = x3: the unobservable subspace is span(x1, x2) (rank of the
    observability matrix 1), though [A; C] loses rank 1 only: split_hidden repeats the test
    on what is left."""
    A = np.diag([1.0, 1.0], 1)
    B = np.ones((3, 1))
    C = np.array([[0.0, 0.0, 1.0]])
    O = np.vstack([C, C @ A, C @ A @ A])
    assert 3 - np.linalg.matrix_rank(O) == 2 and ref_unobs(A, C, 0.0) == 1
    Ad, Bd, Cd, split = split_hidden(A, B, C)
    assert Ad.shape == (1, 1)
    assert [(kind, copies) for _, kind, copies, _ in split] == [("unobservable", 2)]
    # the transfer function is kept: C (sI - A)^-1 B = 1/s
    for s in (0.3j, 2.0 + 1j):
        g = (C @ np.linalg.solve(s * np.eye(3) - A, B))[0, 0]
        gd = (Cd @ np.linalg.solve(s * np.eye(1) - Ad, Bd))[0, 0]
        assert gd == pytest.approx(g, rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("factor, fixed", [(3.0, False), (1 / 3, True)])
def test_near_fixed_modes_either_side_of_the_threshold(seed, factor, fixed):
    """A simple mode (at -2, among -1, -3, -4, -5) whose input coupling is eps = factor * tol
    in orthonormal modal coordinates: its measure is eps (|q^T b| / ||b||, the cosine between
    its left eigenvector and B), fixed below tol, not above; also with the states scaled by
    10^U(-3, 3), which balancing undoes to within a factor 2."""
    rng = np.random.default_rng([seed, 5])
    lam = np.array([-1.0, -2.0, -3.0, -4.0, -5.0])
    b = rng.standard_normal(5)
    eps = factor * TOL
    b[1] = 0.0
    b *= np.sqrt(1 - eps ** 2) / np.linalg.norm(b)
    b[1] = eps
    Q, _ = np.linalg.qr(rng.standard_normal((5, 5)))
    A, B, C = Q @ np.diag(lam) @ Q.T, (Q @ b)[:, None], rng.standard_normal((2, 5)) @ Q.T
    assert abs(Q[:, 1] @ B[:, 0]) / np.linalg.norm(B) == pytest.approx(eps, rel=1e-6)
    S = np.diag(10.0 ** rng.uniform(-3, 3, 5))
    for scaled, (AA, BB, CC) in enumerate([(A, B, C), (S @ A @ np.linalg.inv(S), S @ B,
                                                       C @ np.linalg.inv(S))]):
        t = min(pbh_test(AA, BB, CC), key=lambda t: abs(t["eigenvalue"] + 2))
        if not scaled:
            assert t["controllability"][0] == pytest.approx(eps, rel=1e-6)
        else:  # balancing undoes the scaling up to a factor (powers of 2, a heuristic)
            assert eps / 2 <= t["controllability"][0] <= 2 * eps
        _, _, _, split = split_hidden(AA, BB, CC)
        assert bool(split) == fixed
        if fixed:
            assert split[0][1] == "uncontrollable" and abs(split[0][0] + 2) < 1e-6


def test_an_uncontrollable_unstable_mode_is_split_off_on_the_left_and_excluded():
    """A rotated plant with an uncontrollable mode at +0.3 (seen by the measurement):
    Stable(exclude_fixed=True) leaves it out (left deflation), and the problem's loop modes
    are, for random gains, exactly the eigenvalues of A + B K C without it (numpy)."""
    rng = np.random.default_rng(7)
    lam = np.array([0.3, -1.0, -2.0, -0.5])
    Bm = rng.standard_normal((4, 1))
    Bm[0] = 0.0
    Cm = rng.standard_normal((1, 4))
    Q, _ = np.linalg.qr(rng.standard_normal((4, 4)))
    A, B2, C2 = Q @ np.diag(lam) @ Q.T, Q @ Bm, Cm @ Q.T
    assert ref_unctrl(A, B2, 0.3) == 1 and ref_unobs(A, C2, 0.3) == 0
    gp = ho.GeneralizedPlant(A, np.hstack([rng.standard_normal((4, 1)), B2]),
                             np.vstack([rng.standard_normal((1, 4)), C2]), np.zeros((2, 2)), 1, 1)
    loop = ho.Loop("y1", "u1", "K", StaticGain(1, 1, D=(-2, 2)))
    with pytest.raises(ho.ModelError, match="fixed mode 0.3.*uncontrollable"):
        ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1"], grid=np.logspace(-1, 1, 5)),
                   constraints=[ho.Stable(1e-6)])
    prob = ho.Problem(gp, [loop], objective=ho.Hinf(["w1"], ["z1"], grid=np.logspace(-1, 1, 5)),
                      constraints=[ho.Stable(1e-6, exclude_fixed=True)])
    (f,) = prob.excluded_fixed
    assert f["kind"] == "uncontrollable" and f["eigenvalue"][0] == pytest.approx(0.3)
    for k in rng.uniform(-2, 2, 4):
        ref = np.sort_complex(np.linalg.eigvals(A + B2 * k @ C2))
        i = int(np.argmin(np.abs(ref - 0.3)))
        assert abs(ref[i] - 0.3) < 1e-12  # fixed: no gain moves it
        ours = np.sort_complex(prob.loop_eigenvalues([k]))
        np.testing.assert_allclose(ours, np.sort_complex(np.delete(ref, i)), atol=1e-10)


def test_the_cluster_fallback_gives_the_same_counts(monkeypatch):
    """Where LAPACK cannot reorder a cluster to the top of the Schur form, the rank test on the
    whole matrix replaces the restricted one: the same counts on the multiple-eigenvalue
    cases."""
    import scipy.linalg.lapack as lapack

    want = {}
    for case in (1, 2, 3, 5, 7):
        blocks, m, p = CASES[case]
        _, (A, B, C) = planted(0, blocks=blocks, m=m, p=p)
        want[case] = [counts(pbh_test(A, B, C), b[1]) for b in blocks]
    real = lapack.ztrsen
    calls = []

    def failing(select, t, q, **kw):
        calls.append(1)
        ts, qs, w, m, s, sep, info = real(select, t, q, **kw)
        return ts, qs, w, m, s, sep, 1  # "the reordering failed"

    monkeypatch.setattr(lapack, "ztrsen", failing)
    for case, ref in want.items():
        blocks, m, p = CASES[case]
        _, (A, B, C) = planted(0, blocks=blocks, m=m, p=p)
        assert [counts(pbh_test(A, B, C), b[1]) for b in blocks] == ref, case
    assert calls


def test_each_mode_term_says_what_a_fixed_mode_does_to_it():
    """`Damping` and `Stable` each judge a mode no controller moves (the problem's fixed-mode
    check asks every term the same question): None when met, else why it cannot be."""
    d = ho.Damping(0.2, band=(1.0, 10.0))
    assert d.fixed_mode_conflict(complex(-0.1, 5.0)).startswith("has damping 0.02 < 0.2: ")
    assert d.fixed_mode_conflict(complex(-0.1, 20.0)) is None  # outside the band
    assert d.fixed_mode_conflict(complex(-2.0, 5.0)) is None  # damping 0.37
    assert ho.Damping(0.2).fixed_mode_conflict(complex(-0.1, 20.0)) is not None  # no band
    s = ho.Stable(1e-3)
    assert s.fixed_mode_conflict(complex(-1.0, 0.0)) is None
    msg = s.fixed_mode_conflict(complex(0.5, 0.0))
    assert msg.startswith("has real part 0.5 > -0.001") and "Stable(exclude_fixed=True)" in msg
    assert "make the weights stable" in s.fixed_mode_conflict(complex(0.5, 0.0), in_weights=True)
    assert s.fixed_mode_conflict(complex(-5e-4, 1.0)) is not None  # within the margin
