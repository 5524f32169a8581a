"""Tests of the solver-agnostic PBIL core (hinf_opt.solvers.pbil)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hinf_opt.solvers.pbil import (
    SELECTION_POLICIES,
    BinaryEncoding,
    PBILCore,
    bernoulli_entropy,
    damping_policy,
    feasibility_ranking,
    filtered_objective_policy,
    run_pbil,
)

HYP = settings(deadline=None, max_examples=60)


def _bits(s: str) -> np.ndarray:
    return np.array([c == "1" for c in s], dtype=bool)


def _parabola(X: np.ndarray):
    """Thesis App. C: maximise 1 - x^2, i.e. minimise x^2 - 1."""
    return X[:, 0] ** 2 - 1.0, np.zeros(X.shape[0])


def _sphere(X: np.ndarray):
    return np.sum(X**2, axis=1), None


def _rastrigin(X: np.ndarray):
    return 10.0 * X.shape[1] + np.sum(X**2 - 10.0 * np.cos(2.0 * np.pi * X), axis=1), None


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------
class TestEncoding:
    def test_thesis_decoding_matches_appendix_c_table(self):
        # App. C, generation 1: 011101 -> 4.5313e-1, 010101 -> 3.2813e-1, 101111 -> 7.3438e-1,
        # 100000 -> 5.0000e-1; P = 2.^((PREC-1):-1:0)/2^PREC.
        enc = BinaryEncoding(0.0, 1.0, 6)
        rows = np.array([_bits(s) for s in ("011101", "010101", "101001", "101111", "100000")])
        x = enc.decode(rows)[:, 0]
        np.testing.assert_allclose(x, [29 / 64, 21 / 64, 41 / 64, 47 / 64, 0.5], rtol=0, atol=0)
        np.testing.assert_allclose(1 - x**2, [7.9468e-1, 8.9233e-1, 5.8960e-1, 4.6069e-1, 0.75],
                                   atol=5e-5)

    def test_range_excludes_upper_bound_by_default(self):
        enc = BinaryEncoding([0.0, -2.0], [20.0, 2.0], 4)
        x = enc.decode(np.ones((1, 8), dtype=bool))[0]
        np.testing.assert_allclose(x, [20 * (1 - 2**-4), -2 + 4 * (1 - 2**-4)])
        np.testing.assert_allclose(enc.grid_max, x)
        np.testing.assert_array_equal(enc.decode(np.zeros(8, dtype=bool)), [0.0, -2.0])
        inclusive = BinaryEncoding([0.0, -2.0], [20.0, 2.0], 4, endpoint=True)
        np.testing.assert_allclose(inclusive.decode(np.ones(8, dtype=bool)), [20.0, 2.0])

    def test_log_scale_is_linear_in_log10(self):
        enc = BinaryEncoding([1e-3, 1.0], [1e3, 10.0], 3, log_scale=[True, False])
        rows = np.array([_bits("000000"), _bits("100100"), _bits("010010")])
        x = enc.decode(rows)
        np.testing.assert_allclose(x[:, 0], [1e-3, 1.0, 10 ** (-3 + 6 * 0.25)])
        np.testing.assert_allclose(x[:, 1], [1.0, 5.5, 1 + 9 * 0.25])

    def test_bad_arguments(self):
        with pytest.raises(ValueError):
            BinaryEncoding(1.0, 1.0, 8)
        with pytest.raises(ValueError):
            BinaryEncoding(0.0, 1.0, 8, log_scale=True)
        with pytest.raises(ValueError):
            BinaryEncoding(0.0, 1.0, 60)
        with pytest.raises(ValueError):
            BinaryEncoding(0.0, 1.0, 8).decode(np.zeros((2, 7), dtype=bool))
        with pytest.raises(ValueError):
            BinaryEncoding(0.0, 1.0, 8).encode([[math.nan]])

    def test_gray_neighbours_differ_in_one_bit(self):
        enc = BinaryEncoding(0.0, 1.0, 5, gray=True)
        plain = BinaryEncoding(0.0, 1.0, 5)
        codes = plain.encode((np.arange(32) / 32.0)[:, None])  # binary codes of 0..31
        gray = enc.binary_to_gray(codes)
        assert np.all(np.sum(gray[1:] != gray[:-1], axis=1) == 1)
        np.testing.assert_array_equal(enc.decode(gray), plain.decode(codes))

    def test_to_dict_round_trip(self):
        enc = BinaryEncoding([1e-2, 0.0], [1e2, 5.0], [10, 7], log_scale=[True, False], gray=True)
        assert BinaryEncoding.from_dict(json.loads(json.dumps(enc.to_dict()))) == enc
        assert enc.replace(gray=False).gray is False


@st.composite
def encodings(draw):
    n = draw(st.integers(1, 4))
    nb = draw(st.lists(st.integers(1, 30), min_size=n, max_size=n))
    log = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    lo = []
    hi = []
    for is_log in log:
        if is_log:
            a = draw(st.floats(-6, 3))
            b = a + draw(st.floats(0.1, 6))
            lo.append(10**a)
            hi.append(10**b)
        else:
            a = draw(st.floats(-1e3, 1e3))
            lo.append(a)
            hi.append(a + draw(st.floats(1e-3, 1e3)))
    return BinaryEncoding(lo, hi, nb, log_scale=log, gray=draw(st.booleans()),
                          endpoint=draw(st.booleans()))


class TestEncodingProperties:
    @HYP
    @given(enc=encodings(), data=st.data())
    def test_bits_round_trip_exactly(self, enc, data):
        seed = data.draw(st.integers(0, 2**32 - 1))
        bits = np.random.default_rng(seed).random((7, enc.n_bits)) < 0.5
        x = enc.decode(bits)
        assert np.all(x >= enc.lower) and np.all(x <= enc.upper)
        np.testing.assert_array_equal(enc.encode(x), bits)

    @HYP
    @given(enc=encodings(), data=st.data())
    def test_encode_is_nearest_code(self, enc, data):
        seed = data.draw(st.integers(0, 2**32 - 1))
        u = np.random.default_rng(seed).random((9, enc.n_params))
        log = enc.log_scale

        def to_t(v):  # the space in which the grid is uniform
            v = np.array(v, dtype=float)
            v[..., log] = np.log10(v[..., log])
            return v

        def from_t(v):
            v = np.array(v, dtype=float)
            v[..., log] = 10 ** v[..., log]
            return v

        t_lo, t_hi = to_t(enc.lower), to_t(enc.upper)
        t = t_lo + (t_hi - t_lo) * u
        tq = to_t(enc.quantize(from_t(t)))
        # Within half a step of the grid (the last step is one-sided for endpoint=False).
        gmax = to_t(enc.grid_max)
        err = np.abs(tq - t)
        bound = np.where(t > gmax, t - gmax, 0.5 * enc.step)
        assert np.all(err <= bound * (1 + 1e-6) + 1e-9 * np.maximum(1.0, np.abs(t)))

    @HYP
    @given(enc=encodings(), data=st.data())
    def test_gray_conversion_is_a_bijection(self, enc, data):
        seed = data.draw(st.integers(0, 2**32 - 1))
        bits = np.random.default_rng(seed).random((5, enc.n_bits)) < 0.5
        np.testing.assert_array_equal(enc.gray_to_binary(enc.binary_to_gray(bits)), bits)
        np.testing.assert_array_equal(enc.binary_to_gray(enc.gray_to_binary(bits)), bits)


# --------------------------------------------------------------------------------------------
# Ranking and selection policies
# --------------------------------------------------------------------------------------------
def _deb_better(a, b) -> bool:
    """Reference pairwise rule: does sample a beat sample b?"""

    def cls(o, v):
        if math.isnan(v) or (v <= 0 and not math.isfinite(o)):
            return 2
        return 0 if v <= 0 else 1

    ca, cb = cls(*a), cls(*b)
    if ca != cb:
        return ca < cb
    if ca == 0:
        return a[0] < b[0]
    if ca == 1:
        return a[1] < b[1]
    return False


class TestRanking:
    def test_deb_rules(self):
        obj = np.array([5.0, 1.0, 0.5, 3.0, math.nan, -1.0, math.inf])
        vio = np.array([0.0, 0.0, 2.0, 0.5, 0.0, 0.1, 0.0])
        r = feasibility_ranking(obj, vio)
        # feasible: 1 (1.0), 0 (5.0); infeasible by violation: 5 (0.1), 3 (0.5), 2 (2.0);
        # failed (feasible but non-finite objective): 4, 6.
        np.testing.assert_array_equal(r, [1, 0, 5, 3, 2, 4, 6])

    def test_infeasible_with_failed_objective_still_ranked_by_violation(self):
        r = feasibility_ranking([math.nan, math.inf, 10.0], [0.3, 0.1, 0.2])
        np.testing.assert_array_equal(r, [1, 2, 0])

    def test_ties_keep_input_order(self):
        np.testing.assert_array_equal(feasibility_ranking([1.0, 1.0, 1.0], [0, 0, 0]), [0, 1, 2])

    @HYP
    @given(st.lists(st.tuples(st.one_of(st.floats(-10, 10), st.just(math.nan),
                                        st.just(math.inf)),
                              st.one_of(st.just(0.0), st.floats(0, 5), st.just(math.nan))),
                    min_size=1, max_size=12))
    def test_ranking_agrees_with_pairwise_rule(self, samples):
        obj = np.array([s[0] for s in samples])
        vio = np.array([s[1] for s in samples])
        r = feasibility_ranking(obj, vio)
        assert sorted(r.tolist()) == list(range(len(samples)))
        for i in range(len(r)):
            for j in range(i + 1, len(r)):
                assert not _deb_better(samples[r[j]], samples[r[i]])

    def test_damping_policy(self):
        p = damping_policy(0.01)
        d = np.array([0.005, 0.2, 0.05, math.nan, 0.3])
        r = p(np.zeros(5), np.zeros(5), {"damping": d})
        np.testing.assert_array_equal(r, [4, 1, 2])
        assert SELECTION_POLICIES["thesis_damping"](np.zeros(1), np.zeros(1),
                                                    {"damping": np.array([0.0])}).size == 0

    def test_filtered_objective_policy(self):
        obj = np.array([3.0, 1.0, 2.0, math.nan, 0.5])
        d = np.array([0.1, -0.01, 0.0, 0.5, 0.2])
        np.testing.assert_array_equal(filtered_objective_policy(0.0)(obj, 0 * obj,
                                                                     {"damping": d}), [4, 0])
        np.testing.assert_array_equal(
            filtered_objective_policy(0.0, strict=False)(obj, 0 * obj, {"damping": d}), [4, 2, 0])

    def test_unknown_policy(self):
        enc = BinaryEncoding(0.0, 1.0, 4)
        with pytest.raises(ValueError):
            PBILCore(enc, 4, policy="no-such-rule")


# --------------------------------------------------------------------------------------------
# Update rules
# --------------------------------------------------------------------------------------------
class TestUpdate:
    def test_learning_rule_without_mutation(self):
        enc = BinaryEncoding(0.0, 1.0, 6)
        core = PBILCore(enc, 5, rng=0, mutation_prob=0.0)
        bits = np.array([_bits(s) for s in ("011101", "010101", "101001", "101111", "100000")])
        core.tell(bits, enc.decode(bits)[:, 0] ** 2 - 1.0)
        # best is 010101 (x = 0.328): PV = 0.9 * 0.5 + 0.1 * best
        np.testing.assert_allclose(core.probability, 0.45 + 0.1 * _bits("010101"))
        assert core.best is not None and core.best.x[0] == 21 / 64

    def test_thesis_mutation_rule(self):
        enc = BinaryEncoding(0.0, 1.0, 50)
        core = PBILCore(enc, 3, rng=1, learning_rate=0.0, mutation_prob=1.0, mutation_shift=0.05)
        bits, x = core.ask()
        core.tell(bits, x[:, 0])
        pv = core.probability
        # PV(k) = (1 - MS) PV(k) + MS (rand < 0.5): every entry moves to 0.475 or 0.525
        assert set(np.round(pv, 12).tolist()) <= {0.475, 0.525}
        assert 0 < np.count_nonzero(pv > 0.5) < 50

    def test_negative_learning(self):
        enc = BinaryEncoding(0.0, 1.0, 4)
        core = PBILCore(enc, 2, rng=0, mutation_prob=0.0, learning_rate=0.1,
                        negative_learning_rate=0.075)
        bits = np.array([_bits("1100"), _bits("1010")])
        core.tell(bits, [0.0, 1.0])
        best = _bits("1100").astype(float)
        pv = 0.9 * 0.5 + 0.1 * best
        differ = np.array([False, True, True, False])
        pv[differ] = 0.925 * pv[differ] + 0.075 * best[differ]
        np.testing.assert_allclose(core.probability, pv)

    def test_n_best_learns_from_mean(self):
        enc = BinaryEncoding(0.0, 1.0, 3)
        core = PBILCore(enc, 3, rng=0, mutation_prob=0.0, n_best=2)
        bits = np.array([_bits("111"), _bits("100"), _bits("000")])
        core.tell(bits, [0.0, 1.0, 2.0])
        np.testing.assert_allclose(core.probability, 0.45 + 0.1 * np.array([1.0, 0.5, 0.5]))

    def test_elitism_learns_from_best_ever(self):
        enc = BinaryEncoding(0.0, 1.0, 3)
        core = PBILCore(enc, 2, rng=0, mutation_prob=0.0, elitism=True)
        core.tell(np.array([_bits("000"), _bits("111")]), [0.0, 5.0])
        pv1 = core.probability
        core.tell(np.array([_bits("111"), _bits("110")]), [3.0, 4.0])  # both worse than 000
        np.testing.assert_allclose(core.probability, 0.9 * pv1)
        assert core.best.objective == 0.0
        plain = PBILCore(enc, 2, rng=0, mutation_prob=0.0)
        plain.tell(np.array([_bits("000"), _bits("111")]), [0.0, 5.0])
        plain.tell(np.array([_bits("111"), _bits("110")]), [3.0, 4.0])
        np.testing.assert_allclose(plain.probability, 0.9 * pv1 + 0.1)
        assert plain.best.objective == 0.0  # best-ever is kept regardless

    def test_custom_policy_with_extras_and_empty_selection(self):
        enc = BinaryEncoding(0.0, 1.0, 3)
        seen = {}

        def largest_damping(objective, violation, extras):
            seen["keys"] = sorted(extras)
            d = extras["damping"]
            ok = np.flatnonzero(d >= 0.1)
            return ok[np.argsort(-d[ok], kind="stable")]

        core = PBILCore(enc, 3, rng=0, mutation_prob=0.0, policy=largest_damping,
                        empty_selection="zeros")
        bits = np.array([_bits("111"), _bits("101"), _bits("001")])
        core.tell(bits, [0.0, 1.0, 2.0], extras={"damping": [0.05, 0.3, 0.2]})
        np.testing.assert_allclose(core.probability, 0.45 + 0.1 * _bits("101"))
        assert seen["keys"] == ["damping"] and core.best.extras["damping"] == 0.3
        pv = core.probability
        core.tell(bits, [0.0, 1.0, 2.0], extras={"damping": [0.0, 0.01, 0.02]})  # none accepted
        np.testing.assert_allclose(core.probability, 0.9 * pv)  # thesis: bmax = zeros
        assert core.best.extras["damping"] == 0.3
        with pytest.raises(ValueError):
            PBILCore.from_state(core.state())  # a callable policy must be passed again
        assert PBILCore.from_state(core.state(), policy=largest_damping).best.objective == 1.0

    def test_failed_candidates_are_worst(self):
        enc = BinaryEncoding(0.0, 1.0, 3)
        core = PBILCore(enc, 3, rng=0, mutation_prob=0.0)
        core.tell(np.array([_bits("111"), _bits("101"), _bits("001")]),
                  [math.nan, 7.0, math.inf], [0.0, 0.0, 0.0])
        assert core.best.objective == 7.0
        info = core.tell(np.array([_bits("111")]), [math.nan])
        assert info.best_objective != info.best_objective and core.best.objective == 7.0
        assert info.mean_objective != info.mean_objective and info.n_feasible == 0

    def test_tell_accepts_parameters(self):
        enc = BinaryEncoding(0.0, 1.0, 6)
        core = PBILCore(enc, 2, rng=0)
        core.tell(np.array([[0.3], [0.9]]), [1.0, 2.0])
        assert core.best.x[0] == pytest.approx(19 / 64)

    def test_tell_of_the_asked_bits_equals_tell_of_a_copy_decoded_again(self):
        """The asked generation is decoded once (in ask); telling an equal integer copy goes
        through the full decode: both cores must stay identical, generation after generation."""
        enc = BinaryEncoding(np.zeros(3), np.ones(3), [5, 7, 4], gray=True)
        a, b = PBILCore(enc, 6, rng=3), PBILCore(enc, 6, rng=3)
        rng = np.random.default_rng(0)
        for _ in range(25):
            ba, xa = a.ask()
            bb, xb = b.ask()
            np.testing.assert_array_equal(xa, enc.decode(ba))
            obj, vio = rng.random(6), np.where(rng.random(6) < 0.4, rng.random(6), 0.0)
            ia = a.tell(ba, obj, vio)
            ib = b.tell(bb.astype(np.int64), obj, vio)
            assert (ia.best_objective, ia.best_violation, ia.entropy, ia.n_feasible) == \
                (ib.best_objective, ib.best_violation, ib.entropy, ib.n_feasible)
            np.testing.assert_array_equal(ia.best.bits, ib.best.bits)
            np.testing.assert_array_equal(a.probability, b.probability)
        assert a.best.x.tolist() == b.best.x.tolist()
        # pending bits restored from a state are decoded on demand
        a.ask()
        c = PBILCore.from_state(a.state())
        np.testing.assert_array_equal(c.pending_x(), enc.decode(a.pending))

    def test_a_policy_returning_a_repeated_index_is_refused(self):
        core = PBILCore(BinaryEncoding(0.0, 1.0, 3), 3, rng=0,
                        policy=lambda o, v, e: np.array([1, 1, 0]))
        with pytest.raises(ValueError, match="distinct"):
            core.tell(np.array([_bits("111"), _bits("101"), _bits("001")]), [0.0, 1.0, 2.0])

    def test_entropy(self):
        assert bernoulli_entropy([0.5, 0.0, 1.0]).tolist() == [1.0, 0.0, 0.0]
        p = np.array([1e-300, 0.25, 0.5, 0.9, 1 - 1e-16])
        ref = [-(x * math.log2(x) + (1 - x) * math.log2(1 - x)) for x in p]
        np.testing.assert_allclose(bernoulli_entropy(p), ref, rtol=1e-15, atol=1e-300)
        core = PBILCore(BinaryEncoding(0.0, 1.0, 8), 4, rng=0)
        assert core.entropy() == 8.0 and core.mean_entropy() == 1.0


# --------------------------------------------------------------------------------------------
# The thesis' worked example (App. C)
# --------------------------------------------------------------------------------------------
class TestAppendixC:
    """Maximise 1 - x^2 on [0, 1]: 6 bits, 5 samples, 11 generations, LR 0.1, MP 0.02, MS 0.05.

    The worked example carries the best-ever solution forward ("If in a generation no solution
    is generated that is better than the best solution from all previous generations, then the
    best solution from the previous generations is carried forward"), i.e. ``elitism=True``.
    One seed is not guaranteed to get there in 55 evaluations: measured, seeds 0..19 reach
    x = 0 in 20/20 runs with elitism and 16/20 without (0.88 and 0.84 over 200 seeds).
    """

    OPTS = dict(learning_rate=0.1, mutation_prob=0.02, mutation_shift=0.05)

    def test_seed_reaches_optimum(self):
        enc = BinaryEncoding(0.0, 1.0, 6)
        res = run_pbil(_parabola, enc, 11, 5, seed=0, elitism=True, **self.OPTS)
        assert res.x[0] == 0.0 and res.objective == -1.0
        assert res.evaluations == 55 and res.generations == 11
        assert res.bits.tolist() == [False] * 6

    @pytest.mark.parametrize("elitism, at_least", [(True, 18), (False, 14)])
    def test_most_seeds_reach_optimum(self, elitism, at_least):
        enc = BinaryEncoding(0.0, 1.0, 6)
        hits = sum(run_pbil(_parabola, enc, 11, 5, seed=s, elitism=elitism, **self.OPTS).x[0] == 0
                   for s in range(20))
        assert hits >= at_least


# --------------------------------------------------------------------------------------------
# Determinism, state, interrupts, restarts
# --------------------------------------------------------------------------------------------
def _same_result(a, b):
    np.testing.assert_array_equal(a.x, b.x)
    assert a.objective == b.objective and a.evaluations == b.evaluations
    assert json.dumps(a.history) == json.dumps(b.history)
    assert a.state["probability"] == b.state["probability"]
    assert a.state["rng"] == b.state["rng"]


class TestDeterminismAndState:
    ENC = BinaryEncoding(-5.12, 5.12 * np.ones(5), 22)
    OPTS = dict(negative_learning_rate=0.05, n_best=2, elitism=True)

    def test_same_seed_same_result(self):
        a = run_pbil(_rastrigin, self.ENC, 40, 20, seed=123, **self.OPTS)
        b = run_pbil(_rastrigin, self.ENC, 40, 20, seed=123, **self.OPTS)
        _same_result(a, b)
        c = run_pbil(_rastrigin, self.ENC, 40, 20, seed=124, **self.OPTS)
        assert c.state["probability"] != a.state["probability"]

    def test_seed_is_drawn_and_reported(self):
        a = run_pbil(_sphere, self.ENC, 5, 10)
        assert isinstance(a.seed, int)
        _same_result(a, run_pbil(_sphere, self.ENC, 5, 10, seed=a.seed))

    @pytest.mark.parametrize("after_ask", [False, True])
    def test_state_restore_continues_identically(self, after_ask):
        ref = PBILCore(self.ENC, 15, rng=7, **self.OPTS)
        core = PBILCore(self.ENC, 15, rng=7, **self.OPTS)
        for _ in range(6):
            for c in (ref, core):
                bits, x = c.ask()
                c.tell(bits, *_rastrigin(x))
        if after_ask:
            core.ask()
        state = json.loads(json.dumps(core.state(), allow_nan=False))
        restored = PBILCore.from_state(state)
        if after_ask:  # the pending generation is part of the state
            np.testing.assert_array_equal(restored.pending, core.pending)
            bits = restored.pending
            ref_bits, _ = ref.ask()
            np.testing.assert_array_equal(bits, ref_bits)
            restored.tell(bits, *_rastrigin(self.ENC.decode(bits)))
            ref.tell(ref_bits, *_rastrigin(self.ENC.decode(ref_bits)))
        for _ in range(8):
            for c in (ref, restored):
                bits, x = c.ask()
                c.tell(bits, *_rastrigin(x))
        np.testing.assert_array_equal(ref.probability, restored.probability)
        assert ref.history == restored.history
        assert ref.best.objective == restored.best.objective
        assert ref.state() == restored.state()

    def test_state_is_strict_json_with_non_finite_values(self):
        enc = BinaryEncoding(0.0, 1.0, 4)
        core = PBILCore(enc, 2, rng=0)
        core.tell(np.array([_bits("0000"), _bits("1111")]), [math.nan, math.inf], [0.0, 1.0])
        text = json.dumps(core.state(), allow_nan=False)
        back = PBILCore.from_state(json.loads(text))
        assert math.isinf(back.best.objective) and back.best.violation == 1.0
        assert math.isnan(back.history["mean_objective"][0])

    def test_resume_run_is_identical(self):
        full = run_pbil(_rastrigin, self.ENC, 30, 20, seed=5, restarts=2, **self.OPTS)
        part = run_pbil(_rastrigin, self.ENC, 30, 20, seed=5, restarts=2,
                        callback=lambda info: info.generation == 13, **self.OPTS)
        assert part.stop_reason == "callback" and part.generations == 13
        state = json.loads(json.dumps(part.state))
        rest = run_pbil(_rastrigin, self.ENC, 30, 20, restarts=2, resume=state)
        _same_result(full, rest)
        assert rest.seed == 5 and rest.restarts == full.restarts == 2


class TestInterrupts:
    ENC = BinaryEncoding(-5.12, 5.12 * np.ones(3), 16)

    def test_callback_keyboard_interrupt_returns_best_so_far(self):
        def cb(info):
            if info.generation == 5:
                raise KeyboardInterrupt

        res = run_pbil(_sphere, self.ENC, 50, 10, seed=3, callback=cb)
        assert res.interrupted and res.stop_reason == "interrupted"
        assert res.generations == 5 and res.evaluations == 50
        assert res.x is not None and res.objective == min(res.history["best_objective"])
        assert res.objective == pytest.approx(float(np.sum(res.x**2)))

    def test_interrupt_in_evaluate_then_resume(self):
        calls = {"n": 0}

        def flaky(X):
            calls["n"] += 1
            if calls["n"] == 8:
                raise KeyboardInterrupt
            return _sphere(X)

        res = run_pbil(flaky, self.ENC, 20, 10, seed=11)
        assert res.interrupted and res.generations == 7 and res.evaluations == 70
        assert res.state["pending"] is not None  # the unevaluated generation is kept
        rest = run_pbil(_sphere, self.ENC, 20, 10, resume=res.state)
        _same_result(run_pbil(_sphere, self.ENC, 20, 10, seed=11), rest)

    def test_stop_target(self):
        res = run_pbil(_sphere, self.ENC, 500, 20, seed=0, stop=1.0)
        assert res.stop_reason == "stop" and res.objective <= 1.0 and res.generations < 500


class TestRestarts:
    ENC = BinaryEncoding(-5.12, 5.12 * np.ones(3), 12)

    def test_fixed_schedule_shares_budget(self):
        res = run_pbil(_rastrigin, self.ENC, 30, 10, seed=0, restarts=2)
        assert res.restarts == 2 and res.evaluations == 300 and res.generations == 30
        r = np.array(res.history["restart"])
        assert np.count_nonzero(r == 0) == np.count_nonzero(r == 1) == np.count_nonzero(r == 2)
        # the best-ever is kept across restarts
        be = np.array(res.history["best_ever_objective"])
        assert np.all(np.diff(be) <= 0)

    def test_entropy_trigger(self):
        res = run_pbil(_rastrigin, self.ENC, 400, 10, seed=0, restarts=100,
                       restart_entropy=0.2, learning_rate=0.3)
        assert res.restarts >= 1 and res.evaluations == 4000
        h = res.history
        ent = np.array(h["entropy"]) / self.ENC.n_bits
        switch = np.flatnonzero(np.diff(h["restart"]) > 0)
        assert np.all(ent[switch] < 0.2)
        # a fresh vector has near-maximal entropy again
        assert np.all(ent[switch + 1] > 0.9)

    def test_patience_trigger_and_keep_elite(self):
        res = run_pbil(_rastrigin, self.ENC, 200, 10, seed=1, restarts=3, restart_patience=15,
                       restart_keep_elite=True, elitism=True)
        assert res.restarts == 3


# --------------------------------------------------------------------------------------------
# Benchmarks (loose, non-timing assertions)
# --------------------------------------------------------------------------------------------
class TestBenchmarks:
    ENC5 = BinaryEncoding(-5.12, 5.12 * np.ones(5), 22)

    def test_sphere_5d_in_3000_evaluations(self):
        # measured over seeds 0..19 (pop 50, 60 generations): 20/20 below 1e-2, median 3e-4
        res = run_pbil(_sphere, self.ENC5, 60, 50, seed=0)
        assert res.evaluations == 3000 and res.objective < 1e-2
        vals = [run_pbil(_sphere, self.ENC5, 60, 50, seed=s).objective for s in range(1, 6)]
        assert np.median(vals) < 1e-2

    def test_rastrigin_5d_improves(self):
        res = run_pbil(_rastrigin, self.ENC5, 600, 50, seed=0, gray=True)
        first = res.history["best_objective"][0]
        assert res.evaluations == 30000
        assert res.objective < 5.0 < first


def test_run_pbil_with_thesis_policy_and_extras():
    """evaluate may return (objective, violation, extras); the thesis F.3 rule uses extras."""
    enc = BinaryEncoding(-1.0, 1.0 * np.ones(2), 10)

    def evaluate(X):
        damping = X[:, 0] - 0.25  # "minimum damping": acceptable only where x0 > 0.25
        return np.sum(X**2, axis=1), np.zeros(X.shape[0]), {"damping": damping}

    res = run_pbil(evaluate, enc, 60, 20, seed=2, policy="thesis_filtered")
    assert res.extras["damping"] > 0.0 and res.x[0] > 0.25
    assert res.objective < 0.25**2 + 0.05
    res2 = run_pbil(evaluate, enc, 60, 20, seed=2, policy=damping_policy(0.01))
    assert res2.x[0] > 0.9  # maximises the damping, ignores the objective
