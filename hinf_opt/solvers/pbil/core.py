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

import copy
import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike

from ...model.policies import Policy, feasibility_ranking, resolve_policy
from .encoding import (STATE_FORMAT, BinaryEncoding, BoolArray, FloatArray, bernoulli_entropy,
                       bits_to_str, dec_float, enc_float, str_to_bits)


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
            "bits": bits_to_str(self.bits)[0],
            "x": [float(v) for v in self.x],
            "objective": enc_float(self.objective),
            "violation": enc_float(self.violation),
            "extras": {k: enc_float(v) for k, v in self.extras.items()},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Sample":
        """Inverse of :meth:`to_dict`."""
        return cls(
            bits=str_to_bits([d["bits"]])[0],
            x=np.asarray(d["x"], dtype=float),
            objective=dec_float(d["objective"]),
            violation=dec_float(d["violation"]),
            extras={k: dec_float(v) for k, v in d.get("extras", {}).items()},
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
        hist = {k: ([enc_float(v) for v in vals] if k not in ("generation", "evaluations",
                                                               "n_feasible", "restart")
                    else [int(v) for v in vals])
                for k, vals in self._history.items()}
        return {
            "format": STATE_FORMAT,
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
            "pending": None if self._pending is None else bits_to_str(self._pending),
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
        if state.get("format") != STATE_FORMAT:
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
        core._pending = None if pend is None else str_to_bits(pend)
        core._pending_x = None
        core._history = {k: [(dec_float(v) if isinstance(v, (str, float)) or v is None else v)
                             for v in state["history"].get(k, [])] for k in _HISTORY_KEYS}
        return core


