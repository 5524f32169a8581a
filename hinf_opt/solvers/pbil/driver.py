"""Driving a `PBILCore`: the generation loop written once (`drive`), and `run_pbil`, PBIL
on any batch objective for a budget of generations (`PBILResult`)."""


from __future__ import annotations

import contextlib
import math
import secrets
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple, Union

import numpy as np
from numpy.typing import ArrayLike

from .core import GenerationInfo, PBILCore
from .encoding import BinaryEncoding, BoolArray, FloatArray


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
