"""Population-based incremental learning (PBIL): a solver- and problem-agnostic core.

This module knows nothing about control theory or CasADi; it needs only numpy. It provides

* :class:`BinaryEncoding` -- bit strings <-> real parameters, with the thesis decoding
  ``P = 2.^((PREC-1):-1:0)/2^PREC`` (values in ``[lo, lo + (hi - lo)(1 - 2^-bits)]``),
  optional per-parameter log scaling and optional Gray coding;
* :class:`PBILCore` -- an ask/tell optimiser over a probability vector, with the thesis update
  ``PV = (1-LR)*PV + LR*best`` and the thesis mutation ``if rand < MP: PV(k) = (1-MS)*PV(k) +
  MS*(rand < 0.5)``, Baluja's negative learning, learning from the mean of the best few,
  elitism, pluggable selection policies and JSON-compatible save/restore;
* :func:`run_pbil` -- a driver that evaluates whole generations at once, supports restarts
  (fixed schedule, on convergence of the probability vector, or on stagnation) that share the
  evaluation budget, per-generation callbacks, and returns what it found on ``KeyboardInterrupt``.

Thesis scripts and their settings (for reproducing them)
--------------------------------------------------------
All of them use ``LR = 0.1``, ``MP = 0.02``, 22 bits per parameter and learn, in every generation,
from the best sample *of that generation* (``bmax`` is reset to zeros at the start of each
generation; if no sample passes the script's acceptance test, the probability vector is pulled
towards the all-zeros string: ``empty_selection="zeros"`` reproduces this).  The mutation shift
differs between the scripts: App. E.2.3, F.3 and H.3 use ``MS = LR = 0.1``, App. G uses
``MS = MP = 0.02``; the worked example of App. C lists ``MS = 0.05`` (the default here) and carries
the best-ever solution forward (``elitism=True``).  Selection rules:

* App. H.3: the largest minimum damping among samples with damping ``>= 0.01``, the H-infinity
  norm being ignored -- :func:`damping_policy` (named ``"thesis_damping"``);
* App. F.3 / E.2.3: the lowest objective among samples whose minimum damping passes a threshold
  (``> 0`` in F.3, ``>= plant minimum damping`` in E.2.3) -- :func:`filtered_objective_policy`
  (named ``"thesis_filtered"`` with the F.3 threshold).

The per-sample damping is passed to those policies through ``extras["damping"]``.
"""

from __future__ import annotations

import contextlib
import copy
import math
import secrets
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..model.policies import (SELECTION_POLICIES, Policy, damping_policy, feasibility_ranking,
                              filtered_objective_policy, register_policy, resolve_policy)

__all__ = [
    "drive",
    "BinaryEncoding",
    "PBILCore",
    "PBILResult",
    "GenerationInfo",
    "Sample",
    "Policy",
    "SELECTION_POLICIES",
    "feasibility_ranking",
    "damping_policy",
    "filtered_objective_policy",
    "resolve_policy",
    "register_policy",
    "bernoulli_entropy",
    "run_pbil",
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IndexArray = NDArray[np.intp]

_STATE_FORMAT = "hinf_opt.pbil_core/1"
_MAX_BITS = 52


# --------------------------------------------------------------------------------------------
# JSON helpers
# --------------------------------------------------------------------------------------------
def _enc_float(v: float) -> Union[float, str]:
    """Encode a float for strict JSON (non-finite values become strings)."""
    v = float(v)
    if math.isfinite(v):
        return v
    return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")


def _dec_float(v: Union[float, int, str, None]) -> float:
    """Inverse of :func:`_enc_float`."""
    if v is None:
        return math.nan
    return float(v)


def _bits_to_str(bits: BoolArray) -> List[str]:
    """Rows of a bit matrix as '0'/'1' strings."""
    b = np.atleast_2d(np.asarray(bits, dtype=bool))
    chars = np.where(b, "1", "0")
    return ["".join(row) for row in chars]


def _str_to_bits(rows: Sequence[str]) -> BoolArray:
    """Inverse of :func:`_bits_to_str`."""
    return np.array([[c == "1" for c in row] for row in rows], dtype=bool)


def bernoulli_entropy(p: ArrayLike) -> FloatArray:
    """Entropy in bits of independent Bernoulli variables, element-wise (``0 log 0 = 0``).

    Parameters
    ----------
    p : array_like
        Probabilities of a one.

    Returns
    -------
    numpy.ndarray
        ``-p log2 p - (1-p) log2 (1-p)``.
    """
    p = np.clip(np.asarray(p, dtype=float), 0.0, 1.0)
    q = 1.0 - p
    if p.size and p.min() > 0.0 and q.min() > 0.0:  # no 0 log 0 terms (the same values)
        return -(p * np.log2(p) + q * np.log2(q))
    with np.errstate(divide="ignore", invalid="ignore"):
        h = -(np.where(p > 0, p * np.log2(p), 0.0) + np.where(q > 0, q * np.log2(q), 0.0))
    return h


# --------------------------------------------------------------------------------------------
# Encoding
# --------------------------------------------------------------------------------------------
class BinaryEncoding:
    """Fixed-point binary encoding of a box of real parameters.

    Parameter ``i`` occupies ``bits[i]`` consecutive bits, most significant first.  With the
    thesis decoding (``endpoint=False``) the integer code ``k`` maps to the fraction
    ``f = k / 2**bits`` (``P = 2.^((PREC-1):-1:0)/2^PREC``), so a parameter takes the values
    ``lo + (hi - lo) f`` in ``[lo, lo + (hi - lo)(1 - 2**-bits)]``; the upper bound itself is not
    reachable.  With ``endpoint=True``, ``f = k / (2**bits - 1)`` and both bounds are reachable.
    A log-scaled parameter is decoded linearly in ``log10`` between its bounds:
    ``10**(log10 lo + (log10 hi - log10 lo) f)``.

    Parameters
    ----------
    lower, upper : array_like
        Bounds per parameter (broadcast against each other); ``lower < upper``; positive where
        log-scaled.
    bits : int or sequence of int, default 22
        Bits per parameter (1..52), one value or one per parameter.
    log_scale : bool or sequence of bool, optional
        Log scaling, for all parameters or per parameter.  Default: none.
    gray : bool, default False
        Interpret each parameter's bits as a reflected Gray code.
    endpoint : bool, default False
        Whether the all-ones code maps to the upper bound (see above).
    """

    def __init__(
        self,
        lower: ArrayLike,
        upper: ArrayLike,
        bits: Union[int, Sequence[int]] = 22,
        log_scale: Union[None, bool, Sequence[bool]] = None,
        gray: bool = False,
        endpoint: bool = False,
    ) -> None:
        lo, hi = np.broadcast_arrays(
            np.atleast_1d(np.asarray(lower, dtype=float)),
            np.atleast_1d(np.asarray(upper, dtype=float)),
        )
        if lo.ndim != 1:
            raise ValueError(f"bounds must be scalars or 1-D, got shape {lo.shape}")
        n = lo.size
        if n == 0:
            raise ValueError("at least one parameter is needed")
        nb = np.broadcast_to(np.asarray(bits), (n,))
        if not np.all(np.equal(np.mod(nb, 1), 0)):
            raise ValueError(f"bits must be integers, got {bits!r}")
        nb = nb.astype(np.int64)
        if np.any(nb < 1) or np.any(nb > _MAX_BITS):
            raise ValueError(f"bits per parameter must lie in 1..{_MAX_BITS}, got {bits!r}")
        if log_scale is None:
            ls = np.zeros(n, dtype=bool)
        else:
            ls = np.broadcast_to(np.asarray(log_scale, dtype=bool), (n,)).copy()
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("bounds must be finite")
        if np.any(lo >= hi):
            bad = np.flatnonzero(lo >= hi).tolist()
            raise ValueError(f"lower must be < upper; violated for parameters {bad}")
        if np.any(ls & (lo <= 0.0)):
            bad = np.flatnonzero(ls & (lo <= 0.0)).tolist()
            raise ValueError(f"log-scaled parameters need positive bounds; violated for {bad}")

        self._lower = lo.copy()
        self._upper = hi.copy()
        self._bits = nb.copy()
        self._log = ls
        self._gray = bool(gray)
        self._endpoint = bool(endpoint)

        total = int(nb.sum())
        self._offsets = np.concatenate([[0], np.cumsum(nb)]).astype(np.intp)
        self._segment = np.repeat(np.arange(n), nb)  # parameter index of every bit
        pos = np.arange(total) - self._offsets[self._segment]  # position inside the parameter
        self._shift = (nb[self._segment] - 1 - pos).astype(np.int64)  # significance of a bit
        self._starts = np.zeros(total, dtype=bool)
        self._starts[self._offsets[:-1]] = True
        weights = np.ldexp(1.0, self._shift)
        self._weight_matrix = np.zeros((total, n))
        self._weight_matrix[np.arange(total), self._segment] = weights
        self._levels = np.ldexp(1.0, nb)  # 2**bits
        self._denom = self._levels - 1.0 if self._endpoint else self._levels
        self._t_lo = np.where(ls, np.log10(np.where(ls, lo, 1.0)), lo)
        self._t_hi = np.where(ls, np.log10(np.where(ls, hi, 1.0)), hi)
        self._t_span = self._t_hi - self._t_lo

    # ---- properties -------------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        """Number of real parameters."""
        return int(self._lower.size)

    @property
    def n_bits(self) -> int:
        """Total number of bits."""
        return int(self._offsets[-1])

    @property
    def lower(self) -> FloatArray:
        """Lower bounds (copy)."""
        return self._lower.copy()

    @property
    def upper(self) -> FloatArray:
        """Upper bounds (copy)."""
        return self._upper.copy()

    @property
    def bits(self) -> NDArray[np.int64]:
        """Bits per parameter (copy)."""
        return self._bits.copy()

    @property
    def log_scale(self) -> BoolArray:
        """Log-scaling flags (copy)."""
        return self._log.copy()

    @property
    def gray(self) -> bool:
        """Whether bits are Gray coded."""
        return self._gray

    @property
    def endpoint(self) -> bool:
        """Whether the all-ones code maps to the upper bound."""
        return self._endpoint

    @property
    def segment(self) -> NDArray[np.intp]:
        """Parameter index of every bit (copy)."""
        return self._segment.copy()

    @property
    def step(self) -> FloatArray:
        """Grid step per parameter, in the decoded space (log10 space for log parameters)."""
        return self._t_span / self._denom

    @property
    def grid_max(self) -> FloatArray:
        """Largest representable value per parameter (the all-ones code)."""
        return self._from_fraction(((self._levels - 1.0) / self._denom)[None, :])[0]

    # ---- conversions ------------------------------------------------------------------------
    def _as_bit_matrix(self, bits: ArrayLike) -> Tuple[NDArray[np.uint8], bool]:
        b = np.asarray(bits)
        single = b.ndim == 1
        b2 = np.atleast_2d(b)
        if b2.ndim != 2 or b2.shape[1] != self.n_bits:
            raise ValueError(f"expected bits of shape (pop, {self.n_bits}), got {b.shape}")
        if b2.dtype != np.bool_:
            if not np.all((b2 == 0) | (b2 == 1)):
                raise ValueError("bit matrices may contain only 0 and 1")
        return b2.astype(np.uint8), single

    def gray_to_binary(self, bits: ArrayLike) -> BoolArray:
        """Convert Gray-coded bits to plain binary, parameter by parameter.

        Parameters
        ----------
        bits : array_like of bool or {0, 1}, shape (pop, n_bits) or (n_bits,)

        Returns
        -------
        numpy.ndarray of bool, same shape
        """
        g, single = self._as_bit_matrix(bits)
        c = np.zeros((g.shape[0], g.shape[1] + 1), dtype=np.int64)
        np.cumsum(g, axis=1, out=c[:, 1:])
        out = ((c[:, 1:] - c[:, self._offsets[self._segment]]) & 1).astype(bool)
        return out[0] if single else out

    def binary_to_gray(self, bits: ArrayLike) -> BoolArray:
        """Convert plain binary bits to Gray code, parameter by parameter.

        Parameters
        ----------
        bits : array_like of bool or {0, 1}, shape (pop, n_bits) or (n_bits,)

        Returns
        -------
        numpy.ndarray of bool, same shape
        """
        b, single = self._as_bit_matrix(bits)
        prev = np.zeros_like(b)
        prev[:, 1:] = b[:, :-1]
        prev[:, self._starts] = 0
        out = (b ^ prev).astype(bool)
        return out[0] if single else out

    def integers(self, bits: ArrayLike) -> FloatArray:
        """Integer code of every parameter (as exact floats), after Gray decoding if enabled.

        Parameters
        ----------
        bits : array_like of bool or {0, 1}, shape (pop, n_bits) or (n_bits,)

        Returns
        -------
        numpy.ndarray, shape (pop, n_params) or (n_params,)
        """
        b, single = self._as_bit_matrix(bits)
        if self._gray:
            b = self.gray_to_binary(b).astype(np.uint8)
        k = b.astype(np.float64) @ self._weight_matrix
        return k[0] if single else k

    def _from_fraction(self, f: FloatArray) -> FloatArray:
        t = self._t_lo + self._t_span * f
        if self._log.any():
            t[:, self._log] = np.power(10.0, t[:, self._log])
        return t

    def decode(self, bits: ArrayLike) -> FloatArray:
        """Map bit strings to real parameters.

        Parameters
        ----------
        bits : array_like of bool or {0, 1}, shape (pop, n_bits) or (n_bits,)

        Returns
        -------
        numpy.ndarray, shape (pop, n_params) or (n_params,)
        """
        single = np.ndim(bits) == 1
        k = np.atleast_2d(self.integers(bits))
        x = self._from_fraction(k / self._denom)
        # Guard against rounding in 10**t: stay inside the box.
        x = np.clip(x, self._lower, self._upper)
        return x[0] if single else x

    def encode(self, x: ArrayLike) -> BoolArray:
        """Nearest code of real parameters (values outside the box are clipped).

        "Nearest" is measured linearly, or in ``log10`` for log-scaled parameters.

        Parameters
        ----------
        x : array_like, shape (pop, n_params) or (n_params,)

        Returns
        -------
        numpy.ndarray of bool, shape (pop, n_bits) or (n_bits,)
        """
        xa = np.asarray(x, dtype=float)
        single = xa.ndim == 1
        x2 = np.atleast_2d(xa)
        if x2.ndim != 2 or x2.shape[1] != self.n_params:
            raise ValueError(f"expected x of shape (pop, {self.n_params}), got {xa.shape}")
        if np.any(np.isnan(x2)):
            raise ValueError("cannot encode NaN parameters")
        x2 = np.clip(x2, self._lower, self._upper)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(self._log, np.log10(np.where(self._log, x2, 1.0)), x2)
        f = (t - self._t_lo) / self._t_span
        k = np.clip(np.rint(f * self._denom), 0.0, self._levels - 1.0).astype(np.int64)
        b = ((k[:, self._segment] >> self._shift) & 1).astype(bool)
        if self._gray:
            b = self.binary_to_gray(b)
        return b[0] if single else b

    def quantize(self, x: ArrayLike) -> FloatArray:
        """Nearest representable parameters, ``decode(encode(x))``."""
        return self.decode(self.encode(x))

    # ---- misc -------------------------------------------------------------------------------
    def replace(self, **changes: Any) -> "BinaryEncoding":
        """A copy with some constructor arguments changed (e.g. ``gray=True``)."""
        kw: Dict[str, Any] = dict(
            lower=self._lower, upper=self._upper, bits=self._bits, log_scale=self._log,
            gray=self._gray, endpoint=self._endpoint,
        )
        kw.update(changes)
        return BinaryEncoding(**kw)

    def to_dict(self) -> Dict[str, Any]:
        """JSON-compatible description (inverse: :meth:`from_dict`)."""
        return {
            "lower": self._lower.tolist(),
            "upper": self._upper.tolist(),
            "bits": self._bits.tolist(),
            "log_scale": self._log.tolist(),
            "gray": self._gray,
            "endpoint": self._endpoint,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "BinaryEncoding":
        """Rebuild an encoding from :meth:`to_dict` output."""
        return cls(d["lower"], d["upper"], d["bits"], d.get("log_scale"), d.get("gray", False),
                   d.get("endpoint", False))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BinaryEncoding):
            return NotImplemented
        return self.to_dict() == other.to_dict()

    def __repr__(self) -> str:
        return (f"BinaryEncoding(n_params={self.n_params}, bits={self._bits.tolist()}, "
                f"log_scale={self._log.tolist()}, gray={self._gray}, endpoint={self._endpoint})")


# --------------------------------------------------------------------------------------------
# Core
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Sample:
    """One evaluated sample."""

    bits: BoolArray
    x: FloatArray
    objective: float
    violation: float
    extras: Dict[str, float] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """Violation 0 and a finite objective."""
        return bool(self.violation <= 0.0 and math.isfinite(self.objective))

    def to_dict(self) -> Dict[str, Any]:
        """JSON-compatible form."""
        return {
            "bits": _bits_to_str(self.bits)[0],
            "x": [float(v) for v in self.x],
            "objective": _enc_float(self.objective),
            "violation": _enc_float(self.violation),
            "extras": {k: _enc_float(v) for k, v in self.extras.items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Sample":
        """Inverse of :meth:`to_dict`."""
        return cls(
            bits=_str_to_bits([d["bits"]])[0],
            x=np.asarray(d["x"], dtype=float),
            objective=_dec_float(d["objective"]),
            violation=_dec_float(d["violation"]),
            extras={k: _dec_float(v) for k, v in d.get("extras", {}).items()},
        )


@dataclass(frozen=True)
class GenerationInfo:
    """What :meth:`PBILCore.tell` reports about one generation.

    Attributes
    ----------
    generation : int
        Generations completed so far (1 after the first ``tell``).
    evaluations : int
        Samples told so far.
    best_objective, best_violation : float
        Of the best sample of this generation.
    mean_objective : float
        Mean of the finite objectives of this generation (NaN if none).
    entropy : float
        Entropy of the probability vector after the update, in bits (maximum ``n_bits``).
    n_feasible : int
        Samples of this generation with zero violation and a finite objective.
    best : Sample or None
        Best-ever sample.
    improved : bool
        Whether this generation improved the best-ever sample.
    restarts : int
        Restarts done so far.
    stall : int
        Generations since the current segment (since the last restart) last improved.
    n_bits : int
        Length of the probability vector.
    restarted : bool
        Set by :func:`run_pbil` when it restarted the probability vector after this generation.
    """

    generation: int
    evaluations: int
    best_objective: float
    best_violation: float
    mean_objective: float
    entropy: float
    n_feasible: int
    best: Optional[Sample]
    improved: bool
    restarts: int
    stall: int
    n_bits: int
    restarted: bool = False

    @property
    def mean_entropy(self) -> float:
        """Entropy per bit (in [0, 1])."""
        return self.entropy / self.n_bits


_HISTORY_KEYS = (
    "generation", "evaluations", "best_objective", "best_violation", "mean_objective",
    "entropy", "n_feasible", "best_ever_objective", "best_ever_violation", "restart",
)


class PBILCore:
    """Ask/tell PBIL over a :class:`BinaryEncoding` (minimisation).

    One generation: :meth:`ask` draws ``population`` bit strings from the probability vector
    ``PV`` (``bits = rng.random(...) < PV``) and decodes them; the caller evaluates them and calls
    :meth:`tell` with objectives, constraint violations (``>= 0``, 0 = feasible) and optional
    per-sample extras.  :meth:`tell` ranks the samples with the selection policy and updates

    1. ``PV = (1 - LR) PV + LR * mean(bits of the n_best best samples)``;
    2. if ``negative_learning_rate > 0`` (Baluja): on the bits where the best and the worst
       sample differ, ``PV = (1 - NLR) PV + NLR * best``, i.e. away from the worst;
    3. mutation, the thesis rule per bit: ``if rand < MP: PV = (1 - MS) PV + MS * (rand < 0.5)``.

    Parameters
    ----------
    encoding : BinaryEncoding
    population : int, default 30
        Samples per generation drawn by :meth:`ask`.
    rng : int, numpy.random.Generator or None
        Seed or generator (``numpy.random.default_rng(rng)``).
    learning_rate : float, default 0.1
    negative_learning_rate : float, default 0 (off)
    n_best : int, default 1
        Learn from the mean of this many best samples.
    mutation_prob : float, default 0.02
    mutation_shift : float, default 0.05
    elitism : bool, default False
        Keep the best sample found since the last restart in every generation (it competes with,
        and replaces the worst of, the new samples without being re-evaluated); with ``n_best=1``
        the vector is then pulled towards the best-so-far, as in the thesis' worked example.
    gray : bool, optional
        Override ``encoding.gray``.
    policy : str or Policy, default "feasibility"
        A name from :data:`SELECTION_POLICIES` or ``policy(objective, violation, extras)``
        returning sample indices best first (possibly only the acceptable ones).
    empty_selection : {"skip", "zeros"}, default "skip"
        What to learn from when the policy accepts no sample: nothing (mutation only), or the
        all-zeros string (the thesis scripts' ``bmax = zeros(...)``).
    """

    def __init__(
        self,
        encoding: BinaryEncoding,
        population: int = 30,
        *,
        rng: Union[int, np.random.Generator, None] = None,
        learning_rate: float = 0.1,
        negative_learning_rate: float = 0.0,
        n_best: int = 1,
        mutation_prob: float = 0.02,
        mutation_shift: float = 0.05,
        elitism: bool = False,
        gray: Optional[bool] = None,
        policy: Union[str, Policy, None] = "feasibility",
        empty_selection: str = "skip",
    ) -> None:
        if not isinstance(encoding, BinaryEncoding):
            raise TypeError("encoding must be a BinaryEncoding")
        if gray is not None and bool(gray) != encoding.gray:
            encoding = encoding.replace(gray=bool(gray))
        if int(population) < 1:
            raise ValueError("population must be >= 1")
        for name, v in (("learning_rate", learning_rate),
                        ("negative_learning_rate", negative_learning_rate),
                        ("mutation_prob", mutation_prob), ("mutation_shift", mutation_shift)):
            if not 0.0 <= float(v) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {v!r}")
        if int(n_best) < 1:
            raise ValueError("n_best must be >= 1")
        if empty_selection not in ("skip", "zeros"):
            raise ValueError("empty_selection must be 'skip' or 'zeros'")
        self.encoding = encoding
        self.population = int(population)
        self.learning_rate = float(learning_rate)
        self.negative_learning_rate = float(negative_learning_rate)
        self.n_best = int(n_best)
        self.mutation_prob = float(mutation_prob)
        self.mutation_shift = float(mutation_shift)
        self.elitism = bool(elitism)
        self.empty_selection = empty_selection
        self._policy, self._policy_name = resolve_policy(policy)
        self.seed: Optional[int] = int(rng) if isinstance(rng, (int, np.integer)) else None
        self._rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)

        self._pv = np.full(encoding.n_bits, 0.5)
        self.generation = 0
        self.n_evaluations = 0
        self.restarts = 0
        self.stall = 0
        self.best: Optional[Sample] = None
        self._segment_best: Optional[Sample] = None
        self._pending: Optional[BoolArray] = None
        self._pending_x: Optional[FloatArray] = None
        self._history: Dict[str, List[Any]] = {k: [] for k in _HISTORY_KEYS}

    # ---- read-only views --------------------------------------------------------------------
    @property
    def probability(self) -> FloatArray:
        """The probability vector (copy)."""
        return self._pv.copy()

    @property
    def rng(self) -> np.random.Generator:
        """The random generator (shared, not a copy)."""
        return self._rng

    @property
    def pending(self) -> Optional[BoolArray]:
        """Bits returned by the last :meth:`ask` and not yet told (copy), or None."""
        return None if self._pending is None else self._pending.copy()

    @property
    def segment_best(self) -> Optional[Sample]:
        """Best sample since the last restart (the elite), or None."""
        return self._segment_best

    @property
    def policy_name(self) -> Optional[str]:
        """Name of the selection policy, or None for a caller-supplied callable."""
        return self._policy_name

    @property
    def history(self) -> Dict[str, List[Any]]:
        """Per-generation records, column-wise (copies of the lists)."""
        return {k: list(v) for k, v in self._history.items()}

    def entropy(self) -> float:
        """Entropy of the probability vector in bits (maximum ``n_bits``)."""
        return float(bernoulli_entropy(self._pv).sum())

    def mean_entropy(self) -> float:
        """Entropy per bit, in [0, 1]."""
        return self.entropy() / self._pv.size

    # ---- ask / tell -------------------------------------------------------------------------
    def ask(self, n: Optional[int] = None) -> Tuple[BoolArray, FloatArray]:
        """Draw a generation from the probability vector.

        Parameters
        ----------
        n : int, optional
            Number of samples (default ``population``).

        Returns
        -------
        bits : numpy.ndarray of bool, shape (n, n_bits)
        x : numpy.ndarray, shape (n, n_params)
        """
        n = self.population if n is None else int(n)
        bits = self._rng.random((n, self._pv.size)) < self._pv
        x = self.encoding.decode(bits)
        self._pending, self._pending_x = bits, x
        return bits.copy(), x.copy()

    def pending_x(self) -> Optional[FloatArray]:
        """The decoded parameters of the :attr:`pending` bits (copy), or None."""
        if self._pending is None:
            return None
        if self._pending_x is None:
            self._pending_x = self.encoding.decode(self._pending)
        return self._pending_x.copy()

    def _as_bits(self, x_or_bits: ArrayLike) -> Tuple[BoolArray, FloatArray]:
        a = np.asarray(x_or_bits)
        p = self._pending
        if (p is not None and a.dtype == np.bool_ and a.shape == p.shape
                and self._pending_x is not None and np.array_equal(a, p)):
            return a, self._pending_x  # the asked generation: decoded once, in ask
        if a.ndim != 2:
            raise ValueError(f"tell expects a 2-D array (samples x ...), got shape {a.shape}")
        if a.dtype == np.bool_ or np.issubdtype(a.dtype, np.integer):
            if a.shape[1] != self.encoding.n_bits:
                raise ValueError(f"bits must have {self.encoding.n_bits} columns, got {a.shape}")
            bits = np.asarray(self.encoding._as_bit_matrix(a)[0], dtype=bool)
        else:
            if a.shape[1] != self.encoding.n_params:
                raise ValueError(f"x must have {self.encoding.n_params} columns, got {a.shape}")
            bits = self.encoding.encode(a.astype(float))
        return bits, self.encoding.decode(bits)

    def tell(
        self,
        x_or_bits: ArrayLike,
        objective: ArrayLike,
        violation: Optional[ArrayLike] = None,
        extras: Optional[Mapping[str, ArrayLike]] = None,
    ) -> GenerationInfo:
        """Feed back the evaluation of a generation and update the probability vector.

        Parameters
        ----------
        x_or_bits : array_like
            Bits (bool or integer dtype, shape (m, n_bits)) or parameters (float dtype, shape
            (m, n_params); encoded to the nearest code).
        objective : array_like, shape (m,)
            To be minimised; NaN or inf marks a failed candidate (ranked worst when feasible).
        violation : array_like, shape (m,), optional
            Constraint violation, >= 0 (0 = feasible); default all zeros.
        extras : mapping of str to array_like of shape (m,), optional
            Further per-sample quantities for the selection policy.

        Returns
        -------
        GenerationInfo
        """
        bits, x = self._as_bits(x_or_bits)
        m = bits.shape[0]
        obj = np.asarray(objective, dtype=float).reshape(-1)
        if violation is None:
            vio = np.zeros(m)
        else:
            vio = np.asarray(violation, dtype=float)
            if vio.shape != (m,):  # (a scalar or a (1,) array for every sample)
                vio = np.broadcast_to(vio, (m,)).astype(float)
        if obj.shape != (m,):
            raise ValueError(f"objective must have shape ({m},), got {obj.shape}")
        ext: Dict[str, FloatArray] = {}
        for k, v in (extras or {}).items():
            arr = np.asarray(v, dtype=float).reshape(-1)
            if arr.shape != (m,):
                raise ValueError(f"extras[{k!r}] must have shape ({m},), got {arr.shape}")
            ext[k] = arr

        # Candidate set: incumbents first (so they win ties), then this generation.
        glob, seg = self.best, self._segment_best
        incumbents: List[Sample] = []
        seg_idx = -1
        if seg is not None:
            seg_idx = len(incumbents)
            incumbents.append(seg)
        if glob is not None and glob is not seg:
            incumbents.append(glob)
        e = len(incumbents)
        keys = set(ext) | {k for s in incumbents for k in s.extras}
        all_bits = np.concatenate([np.array([s.bits for s in incumbents], dtype=bool)
                                   .reshape(e, bits.shape[1]), bits])
        all_obj = np.concatenate([[s.objective for s in incumbents], obj])
        all_vio = np.concatenate([[s.violation for s in incumbents], vio])
        all_ext = {k: np.concatenate([[s.extras.get(k, math.nan) for s in incumbents],
                                      ext.get(k, np.full(m, math.nan))]) for k in keys}

        ranking = np.asarray(self._policy(all_obj, all_vio, all_ext), dtype=np.intp).reshape(-1)
        if ranking.size and (ranking.min() < 0 or ranking.max() >= e + m
                             or np.bincount(ranking, minlength=e + m).max() > 1):
            raise ValueError("the selection policy must return distinct indices into the samples")
        # Completion: the rest in feasibility order (for the worst sample and statistics).
        if ranking.size == e + m:  # the policy ranked every sample
            complete = ranking
        else:
            rest = np.setdiff1d(np.arange(e + m), ranking, assume_unique=True)
            rest = rest[feasibility_ranking(all_obj[rest], all_vio[rest])]
            complete = np.concatenate([ranking, rest])

        is_current = ranking >= e
        learn = ranking[is_current | ((ranking == seg_idx) & self.elitism)]
        in_segment = ranking[is_current | (ranking == seg_idx)]

        def make(i: int) -> Sample:
            j = i - e
            return Sample(bits=bits[j].copy(), x=x[j].copy(), objective=float(obj[j]),
                          violation=float(vio[j]), extras={k: float(v[j]) for k, v in ext.items()})

        new_glob, new_seg, improved = glob, seg, False
        if ranking.size and ranking[0] >= e:
            new_glob = make(int(ranking[0]))
            improved = True
        if in_segment.size and in_segment[0] >= e:
            new_seg = new_glob if in_segment[0] == ranking[0] else make(int(in_segment[0]))
        stall = 0 if new_seg is not seg else self.stall + 1

        # Probability vector update.
        pv = self._pv.copy()
        lr, nlr = self.learning_rate, self.negative_learning_rate
        if learn.size:
            target = all_bits[learn[: self.n_best]].mean(axis=0)
            pv = (1.0 - lr) * pv + lr * target
            if nlr > 0.0:
                worst = complete[complete >= e][-1]
                best_bits = all_bits[learn[0]]
                differ = best_bits != all_bits[worst]
                pv = np.where(differ, (1.0 - nlr) * pv + nlr * best_bits, pv)
        elif self.empty_selection == "zeros":
            pv = (1.0 - lr) * pv
        mutate = self._rng.random(pv.size) < self.mutation_prob
        direction = self._rng.random(pv.size) < 0.5
        ms = self.mutation_shift
        pv = np.where(mutate, (1.0 - ms) * pv + ms * direction, pv)

        # Statistics of this generation.
        cur = complete[complete >= e]
        gbest = int(cur[0])
        finite = np.isfinite(obj)
        mean_obj = float(obj[finite].mean()) if finite.any() else math.nan
        n_feas = int(np.count_nonzero(finite & (vio <= 0.0)))
        entropy = float(bernoulli_entropy(pv).sum())

        # Commit.
        self._pv = pv
        self.best, self._segment_best, self.stall = new_glob, new_seg, stall
        self.generation += 1
        self.n_evaluations += m
        self._pending = self._pending_x = None
        h = self._history
        h["generation"].append(self.generation)
        h["evaluations"].append(self.n_evaluations)
        h["best_objective"].append(float(all_obj[gbest]))
        h["best_violation"].append(float(all_vio[gbest]))
        h["mean_objective"].append(mean_obj)
        h["entropy"].append(entropy)
        h["n_feasible"].append(n_feas)
        h["best_ever_objective"].append(math.nan if new_glob is None else new_glob.objective)
        h["best_ever_violation"].append(math.nan if new_glob is None else new_glob.violation)
        h["restart"].append(self.restarts)
        return GenerationInfo(
            generation=self.generation, evaluations=self.n_evaluations,
            best_objective=float(all_obj[gbest]), best_violation=float(all_vio[gbest]),
            mean_objective=mean_obj, entropy=entropy, n_feasible=n_feas, best=new_glob,
            improved=improved, restarts=self.restarts, stall=stall, n_bits=int(pv.size),
        )

    def restart(self, keep_elite: bool = False) -> None:
        """Re-initialise the probability vector to 0.5.

        The best-ever sample is always kept (for the result).  With ``keep_elite`` it also stays
        the elite of the new segment (used for learning when ``elitism`` is on, and for the
        stagnation counter); otherwise the new segment starts without an elite.
        """
        self._pv = np.full(self._pv.size, 0.5)
        self._segment_best = self.best if keep_elite else None
        self.stall = 0
        self._pending = self._pending_x = None
        self.restarts += 1

    # ---- state ------------------------------------------------------------------------------
    def options(self) -> Dict[str, Any]:
        """Constructor options (JSON-compatible; a callable policy is recorded as None)."""
        return {
            "population": self.population,
            "learning_rate": self.learning_rate,
            "negative_learning_rate": self.negative_learning_rate,
            "n_best": self.n_best,
            "mutation_prob": self.mutation_prob,
            "mutation_shift": self.mutation_shift,
            "elitism": self.elitism,
            "policy": self._policy_name,
            "empty_selection": self.empty_selection,
        }

    def state(self) -> Dict[str, Any]:
        """Full optimiser state as a JSON-compatible dict (strict JSON: no NaN/inf literals).

        Contains the encoding, options, probability vector, bit-generator state, counters,
        best-ever and segment-best samples, pending (asked, untold) bits and history.
        """
        bg = self._rng.bit_generator
        seg = self._segment_best
        hist = {k: ([_enc_float(v) for v in vals] if k not in ("generation", "evaluations",
                                                               "n_feasible", "restart")
                    else [int(v) for v in vals])
                for k, vals in self._history.items()}
        return {
            "format": _STATE_FORMAT,
            "encoding": self.encoding.to_dict(),
            "options": self.options(),
            "seed": self.seed,
            "probability": self._pv.tolist(),
            "rng": {"bit_generator": type(bg).__name__, "state": copy.deepcopy(bg.state)},
            "generation": self.generation,
            "n_evaluations": self.n_evaluations,
            "restarts": self.restarts,
            "stall": self.stall,
            "best": None if self.best is None else self.best.to_dict(),
            "segment_best": None if seg is None else seg.to_dict(),
            "segment_best_is_best": seg is not None and seg is self.best,
            "pending": None if self._pending is None else _bits_to_str(self._pending),
            "history": hist,
        }

    @classmethod
    def from_state(cls, state: Mapping[str, Any],
                   policy: Union[str, Policy, None] = None) -> "PBILCore":
        """Rebuild an optimiser from :meth:`state` output; continues bit-for-bit.

        Parameters
        ----------
        state : mapping
        policy : str or Policy, optional
            Needed when the state was made with a caller-supplied policy (recorded as None).
        """
        if state.get("format") != _STATE_FORMAT:
            raise ValueError(f"not a PBIL core state (format {state.get('format')!r})")
        opts = dict(state["options"])
        name = opts.pop("policy")
        if policy is None and name is None:
            raise ValueError("the state used a caller-supplied policy: pass policy=...")
        population = opts.pop("population")
        core = cls(BinaryEncoding.from_dict(state["encoding"]), population,
                   policy=policy if policy is not None else name, **opts)
        rs = state["rng"]
        bg = getattr(np.random, rs["bit_generator"])()
        bg.state = copy.deepcopy(rs["state"])
        core._rng = np.random.Generator(bg)
        core.seed = state.get("seed")
        core._pv = np.asarray(state["probability"], dtype=float)
        if core._pv.shape != (core.encoding.n_bits,):
            raise ValueError("probability vector does not match the encoding")
        core.generation = int(state["generation"])
        core.n_evaluations = int(state["n_evaluations"])
        core.restarts = int(state["restarts"])
        core.stall = int(state["stall"])
        core.best = None if state["best"] is None else Sample.from_dict(state["best"])
        if state.get("segment_best_is_best"):
            core._segment_best = core.best
        elif state.get("segment_best") is not None:
            core._segment_best = Sample.from_dict(state["segment_best"])
        pend = state.get("pending")
        core._pending = None if pend is None else _str_to_bits(pend)
        core._pending_x = None
        core._history = {k: [(_dec_float(v) if isinstance(v, (str, float)) or v is None else v)
                             for v in state["history"].get(k, [])] for k in _HISTORY_KEYS}
        return core


# --------------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------------
@dataclass
class PBILResult:
    """Outcome of :func:`run_pbil`.

    Attributes
    ----------
    x : numpy.ndarray or None
        Best-ever parameters (None if nothing was evaluated or accepted).
    objective, violation : float
        Of the best-ever sample (NaN if none).
    evaluations : int
        Samples evaluated and told.
    generations : int
        Generations completed (over all restarts).
    history : dict of lists
        Per-generation records (see :attr:`PBILCore.history`).
    interrupted : bool
        True when a ``KeyboardInterrupt`` ended the run.
    seed : int or None
        Seed of the random generator (drawn and recorded when not given).
    bits : numpy.ndarray or None
        Best-ever bit string.
    extras : dict
        Best-ever sample's extras.
    restarts : int
        Restarts performed.
    stop_reason : str
        "budget", "callback", "stop" or "interrupted".
    state : dict
        Final :meth:`PBILCore.state` (pass as ``resume=`` to continue the run).
    """

    x: Optional[FloatArray]
    objective: float
    violation: float
    evaluations: int
    generations: int
    history: Dict[str, List[Any]]
    interrupted: bool
    seed: Optional[int]
    bits: Optional[BoolArray] = None
    extras: Dict[str, float] = field(default_factory=dict)
    restarts: int = 0
    stop_reason: str = "budget"
    state: Dict[str, Any] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """Whether the best-ever sample has zero violation and a finite objective."""
        return bool(self.x is not None and self.violation <= 0.0
                    and math.isfinite(self.objective))


Evaluator = Callable[[FloatArray], Union[Tuple[ArrayLike, ArrayLike],
                                         Tuple[ArrayLike, ArrayLike, Mapping[str, ArrayLike]]]]


def _split_evaluation(out: Any, m: int) -> Tuple[FloatArray, FloatArray, Dict[str, ArrayLike]]:
    if not isinstance(out, tuple) or len(out) not in (2, 3):
        raise TypeError("evaluate(X) must return (objective, violation) or "
                        "(objective, violation, extras)")
    obj = np.asarray(out[0], dtype=float).reshape(-1)
    vio = (np.zeros(m) if out[1] is None
           else np.broadcast_to(np.asarray(out[1], dtype=float), (m,)).astype(float))
    ext = dict(out[2]) if len(out) == 3 and out[2] is not None else {}
    if obj.shape != (m,):
        raise ValueError(f"evaluate returned {obj.shape[0]} objectives for {m} candidates")
    return obj, vio, ext


def drive(
    core: "PBILCore",
    generations: int,
    evaluate: Callable[[FloatArray], Tuple[FloatArray, FloatArray, Dict[str, ArrayLike]]],
    *,
    restarts: int = 0,
    restart_entropy: Optional[float] = None,
    restart_patience: Optional[int] = None,
    restart_keep_elite: bool = False,
    after: Optional[Callable[[GenerationInfo, FloatArray], Optional[str]]] = None,
    guard: Optional[Callable[[], Any]] = None,
) -> Tuple[str, bool]:
    """The generation loop, written once (`run_pbil` and the `PBIL` solver both drive their
    core with it): ask (or take the generation asked before an interruption), ``evaluate(X)``
    -> (objective, violation, extras), tell, restart (on the fixed schedule of ``restarts + 1``
    equal segments, or when the entropy or the patience trigger fires), then ``after(info, X)``,
    which may end the run by returning a reason.  ``guard()``: a context manager entered around
    every generation (e.g. `interrupts.deferred`, so that a signal ends the run between
    generations with the state consistent).  Returns (stop reason, interrupted): "budget" when
    every generation ran, ``after``'s reason, or "interrupted" on `KeyboardInterrupt`."""
    fixed = restarts > 0 and restart_entropy is None and restart_patience is None
    boundaries = ({round(k * generations / (restarts + 1)) for k in range(1, restarts + 1)}
                  if fixed else set())
    try:
        while core.generation < generations:
            with (guard() if guard is not None else contextlib.nullcontext()):
                bits = core.pending
                if bits is None or bits.shape[0] != core.population:
                    bits, X = core.ask()
                else:  # asked before an interruption: the same generation
                    X = core.pending_x()
                obj, vio, ext = evaluate(X)
                info = core.tell(bits, obj, vio, ext)
                if core.restarts < restarts and core.generation < generations:
                    if (core.generation in boundaries
                            or (restart_entropy is not None
                                and core.mean_entropy() < restart_entropy)
                            or (restart_patience is not None
                                and core.stall >= restart_patience)):
                        core.restart(keep_elite=restart_keep_elite)
                        info = replace(info, restarted=True)
                reason = after(info, X) if after is not None else None
                if reason is not None:
                    return reason, False
    except KeyboardInterrupt:
        return "interrupted", True
    return "budget", False


def run_pbil(
    evaluate: Evaluator,
    encoding: BinaryEncoding,
    generations: int,
    population: int,
    seed: Optional[int] = None,
    restarts: int = 0,
    callback: Optional[Callable[[GenerationInfo], Optional[bool]]] = None,
    stop: Union[None, float, Callable[[GenerationInfo], bool]] = None,
    *,
    restart_entropy: Optional[float] = None,
    restart_patience: Optional[int] = None,
    restart_keep_elite: bool = False,
    resume: Optional[Mapping[str, Any]] = None,
    **options: Any,
) -> PBILResult:
    """Run PBIL for a budget of ``generations * population`` evaluations.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(X)`` with ``X`` of shape (population, n_params) returns ``(objective,
        violation)`` or ``(objective, violation, extras)`` for the whole generation.
    encoding : BinaryEncoding
    generations : int
        Total generations, shared by all restarts (and counted from the start of a resumed run).
    population : int
    seed : int, optional
        Seed of ``numpy.random.default_rng``; drawn (and reported) when None.
    restarts : int, default 0
        Maximum number of restarts.  Without a trigger below they happen on a fixed schedule
        (the generations split into ``restarts + 1`` equal segments).
    callback : callable, optional
        ``callback(info)`` after every generation; returning True stops the run.
    stop : float or callable, optional
        Stop once a feasible best-ever objective ``<= stop`` is found, or when ``stop(info)`` is
        true.
    restart_entropy : float, optional
        Restart when the entropy per bit of the probability vector (in [0, 1]) falls below this
        value (the vector has converged).
    restart_patience : int, optional
        Restart after this many generations without improving the segment's best.
    restart_keep_elite : bool, default False
        Keep the best-ever sample as the elite of the new segment.
    resume : mapping, optional
        A :meth:`PBILCore.state` (e.g. ``result.state``) to continue from; the run then continues
        bit-for-bit as if it had not been stopped.  ``encoding``, ``population`` and
        ``options`` are taken from the state (pass ``policy=`` for a callable policy).
    **options
        Passed to :class:`PBILCore` (``learning_rate``, ``negative_learning_rate``, ``n_best``,
        ``mutation_prob``, ``mutation_shift``, ``elitism``, ``gray``, ``policy``,
        ``empty_selection``).

    Returns
    -------
    PBILResult
        On ``KeyboardInterrupt`` (in ``evaluate`` or ``callback``) the best found so far, with
        ``interrupted=True``.
    """
    generations = int(generations)
    restarts = int(restarts)
    if resume is not None:
        core = PBILCore.from_state(resume, policy=options.get("policy"))
        seed = core.seed
    else:
        if seed is None:
            seed = secrets.randbits(63)
        core = PBILCore(encoding, population, rng=int(seed), **options)
    def is_done(info: GenerationInfo) -> bool:
        if stop is None:
            return False
        if callable(stop):
            return bool(stop(info))
        b = info.best
        return b is not None and b.feasible and b.objective <= float(stop)

    def after(info: GenerationInfo, X: FloatArray) -> Optional[str]:
        if callback is not None and callback(info):
            return "callback"
        if is_done(info):
            return "stop"
        return None

    stop_reason, interrupted = drive(
        core, generations, lambda X: _split_evaluation(evaluate(X), X.shape[0]),
        restarts=restarts, restart_entropy=restart_entropy, restart_patience=restart_patience,
        restart_keep_elite=restart_keep_elite, after=after)

    best = core.best
    return PBILResult(
        x=None if best is None else best.x.copy(),
        objective=math.nan if best is None else best.objective,
        violation=math.nan if best is None else best.violation,
        evaluations=core.n_evaluations,
        generations=core.generation,
        history=core.history,
        interrupted=interrupted,
        seed=None if seed is None else int(seed),
        bits=None if best is None else best.bits.copy(),
        extras={} if best is None else dict(best.extras),
        restarts=core.restarts,
        stop_reason=stop_reason,
        state=core.state(),
    )
