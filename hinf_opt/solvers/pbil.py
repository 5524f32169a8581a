"""PBIL (the thesis' global search) on a TuningProblem, with an optional IPOPT polish.

The search runs in the problem's unit coordinates (so log-scaled parameters are searched
log-uniformly); a whole generation is evaluated at once through the problem's compiled batched
map plus batched eigenvalues.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError
from ..refine import refinable
from .pbil_core import BinaryEncoding, run_pbil

__all__ = ["PBIL", "CandidatePool"]


class CandidatePool:
    """The best few distinct candidates seen, by feasibility rules (for the polish): feasible
    ones by objective, then infeasible ones by violation."""

    def __init__(self, size: int, min_distance: float = 0.02):
        self.size, self.min_distance = size, min_distance
        self.items: list[tuple[tuple, np.ndarray]] = []

    @staticmethod
    def _key(f, v):
        return (0, f, 0.0) if v <= 0 else (1, v, f)

    def offer(self, U, objective, violation):
        if self.size <= 0:
            return
        ok = np.flatnonzero(np.isfinite(objective) & np.isfinite(violation))
        if ok.size == 0:
            return
        keys = [self._key(float(objective[i]), float(violation[i])) for i in ok]
        order = [ok[j] for j in sorted(range(len(ok)), key=keys.__getitem__)][: 4 * self.size]
        for i in order:
            key, u = self._key(float(objective[i]), float(violation[i])), U[i]
            if len(self.items) >= self.size and key >= self.items[-1][0]:
                break
            close = [j for j, (_, v) in enumerate(self.items)
                     if np.max(np.abs(v - u)) < self.min_distance]
            if close:
                j = close[0]
                if key < self.items[j][0]:
                    self.items[j] = (key, u.copy())
            else:
                self.items.append((key, u.copy()))
            self.items.sort(key=lambda t: t[0])
            del self.items[self.size:]


def _progress_printer(total_gens: int, enabled: bool):
    if not enabled:
        return None
    t0 = time.perf_counter()

    def show(info):
        g = info.generation
        frac = g / total_gens
        bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
        best = info.best.objective if info.best is not None else np.nan
        print(f"\r[pbil] [{bar}] {g}/{total_gens} best {best:.6g} "
              f"{time.perf_counter() - t0:6.1f} s", end="", file=sys.stderr, flush=True)
        if g >= total_gens:
            print(file=sys.stderr)
    return show


@refinable
@dataclass
class PBIL:
    """PBIL with the thesis' defaults and the options that make it competitive.

    ``polish`` > 0 re-solves the best ``polish`` distinct feasible candidates with IPOPT on the
    same compiled functions (the PBIL -> IPOPT hybrid).  ``policy`` is "feasibility" (Deb's
    rules, default), "thesis_damping" (keep the largest minimum damping, App. H/I) or
    "thesis_filtered" (lowest norm among stable samples, App. F).

    ``log_search`` makes PBIL itself search linearly scaled parameters log-uniformly, without
    changing the problem (whose bounds may include 0): a float ``floor`` applies to every
    linearly scaled parameter, a dict ``{name: floor}`` to the named ones (a problem parameter
    name such as ``"pss.T1"`` or the bare structure name ``"T1"``).  Such a parameter is
    sampled as ``10**uniform(log10 max(lower, floor), log10 upper)``; values below the floor
    are not sampled (the polish, which runs in the problem's own coordinates, may still reach
    them).  Parameters the problem already log-scales, and those with ``upper <= floor``, are
    left as they are.  ``None`` (default): search the problem's unit coordinates.  The
    ``callback`` sees samples in PBIL's search coordinates.  With ``log_search`` and
    ``polish_in_search_space`` (default True) the polish runs on a copy of the problem whose
    log-searched parameters are bounded below by their floor and log-scaled (IPOPT is far better
    conditioned there than on a linear [0, 100] s time constant); the design is reported on the
    original problem.
    """

    bits: int = 22
    population: int = 30
    generations: int = 100
    learning_rate: float = 0.1
    negative_learning_rate: float = 0.0
    n_best: int = 1
    mutation_prob: float = 0.02
    mutation_shift: float = 0.05
    elitism: bool = False
    gray: bool = False
    policy: str = "feasibility"
    restarts: int = 0
    restart_entropy: float | None = None
    restart_patience: int | None = None
    restart_keep_elite: bool = False
    seed: int | None = 0
    polish: int = 0
    polish_options: dict = field(default_factory=dict)
    log_search: float | dict | None = None
    polish_in_search_space: bool = True
    progress: bool | None = None
    callback: object = None
    refine: int | bool = 0

    @classmethod
    def hybrid(cls, **overrides) -> "PBIL":
        """The shipped global search: thesis PBIL settings, linearly bounded parameters searched
        log-uniformly from 1e-3, then an IPOPT polish of the best 3 distinct candidates in those
        log coordinates.  On 3M9B (zeta >= 0.202) it reaches within 1 % of the best known 1.0525
        in 19/20 seeds at about 3500 evaluations (benchmarks/pbil_3m9b_variants.py)."""
        return cls(**{"log_search": 1e-3, "polish": 3, **overrides})

    @property
    def name(self) -> str:
        return "pbil+ipopt" if self.polish else "pbil"

    def settings(self) -> dict:
        d = {k: getattr(self, k) for k in (
            "bits", "population", "generations", "learning_rate", "negative_learning_rate",
            "n_best", "mutation_prob", "mutation_shift", "elitism", "gray", "policy", "restarts",
            "restart_entropy", "restart_patience", "restart_keep_elite", "seed", "polish")}
        d["polish_options"] = dict(self.polish_options)
        d["log_search"] = (dict(self.log_search) if isinstance(self.log_search, dict)
                           else self.log_search)
        if self.log_search is not None:
            d["polish_in_search_space"] = self.polish_in_search_space
        return d

    def _validate(self):
        if self.population < 2:
            raise ModelError("population must be >= 2")
        if self.generations < 1:
            raise ModelError("generations must be >= 1")
        if not (0 < self.learning_rate <= 1):
            raise ModelError("learning_rate must be in (0, 1]")
        if not (0 <= self.mutation_prob <= 1 and 0 <= self.mutation_shift <= 1):
            raise ModelError("mutation_prob and mutation_shift must be in [0, 1]")

    def solve(self, problem):
        self._validate()
        t0 = time.perf_counter()
        p = problem.n_params
        enc = BinaryEncoding(np.zeros(p), np.ones(p), self.bits, gray=self.gray)
        pool = CandidatePool(self.polish)
        counter = {"n": 0}
        log_idx, log_floor = _log_search_spec(problem, self.log_search)
        to_problem = _search_map(problem, log_idx, log_floor)

        def evaluate(V):  # V: PBIL's search coordinates (the problem's unit ones by default)
            U = to_problem(V)
            r = problem.evaluate_unit_batch(U)
            counter["n"] += U.shape[0]
            pool.offer(V, r["objective"], r["violation"])
            return r["objective"], r["violation"], {"damping": r["min_damping"]}

        show = _progress_printer(self.generations,
                                 sys.stderr.isatty() if self.progress is None else self.progress)
        user_cb = self.callback
        best_damping: list[float] = []

        def callback(info):
            b = info.best
            best_damping.append(float(b.extras.get("damping", np.nan)) if b is not None
                                else float("nan"))
            if show:
                show(info)
            if user_cb is not None:
                return user_cb(info)
            return None

        res = run_pbil(evaluate, enc, self.generations, self.population, seed=self.seed,
                       restarts=self.restarts, callback=callback,
                       restart_entropy=self.restart_entropy,
                       restart_patience=self.restart_patience,
                       restart_keep_elite=self.restart_keep_elite,
                       learning_rate=self.learning_rate,
                       negative_learning_rate=self.negative_learning_rate, n_best=self.n_best,
                       mutation_prob=self.mutation_prob, mutation_shift=self.mutation_shift,
                       elitism=self.elitism, policy=self.policy)
        u_best = to_problem(np.asarray(res.x, float)[None])[0]
        history = _history_rows(res.history)
        for row, d in zip(history, best_damping):  # the best-ever sample's minimum damping
            row["best_ever_damping"] = d
        ent = res.history.get("entropy") if isinstance(res.history, dict) else None
        extra = {"final_entropy": float(ent[-1]) if ent else None,
                 "pbil_objective": float(res.objective), "pbil_violation": float(res.violation),
                 "restarts": res.restarts, "stop_reason": res.stop_reason}
        evals = res.evaluations
        status = "interrupted" if res.interrupted else "budget"
        message = (f"PBIL {res.generations} generations x {self.population}, "
                   f"{res.restarts} restart(s); best objective {res.objective:.6g}, violation "
                   f"{res.violation:.3g}")
        if self.polish and pool.items and not res.interrupted:
            from .ipopt import IpoptMultistart

            opts = {"processes": None, **self.polish_options}
            ms = IpoptMultistart(starts=0, include_x0=False, seed=self.seed, **opts)
            starts = to_problem(np.array([u for _, u in pool.items]))
            if log_idx.size and self.polish_in_search_space:
                pprob = _log_scaled_copy(problem, log_idx, log_floor)
                starts = pprob.to_unit(problem.from_unit(starts))
            else:
                pprob = problem
            pol = ms.solve_from(pprob, starts)
            evals += pol.evaluations
            extra["polish"] = [{k: h[k] for k in ("status", "objective", "min_damping",
                                                  "feasible", "iterations")}
                               for h in pol.history]
            pe = problem.evaluate(pol.theta)
            be = problem.evaluate(problem.from_unit(u_best))
            if (pe.feasible, -pe.objective) > (be.feasible, -be.objective):
                u_best = problem.to_unit(np.asarray(pol.theta))
                message += f"; IPOPT polish of {len(pool.items)} candidates -> {pe.objective:.6g}"
            else:
                message += f"; IPOPT polish of {len(pool.items)} candidates did not improve"
        theta = problem.from_unit(u_best)
        return problem.make_result(theta, solver=self.name, status=status, message=message,
                                   evaluations=evals, wall_time_s=time.perf_counter() - t0,
                                   seed=res.seed, settings=self.settings(), history=history,
                                   extra=extra)


def _log_search_spec(problem, log_search):
    """Indices of the parameters PBIL searches on a log scale, and their lower ends."""
    p = problem.n_params
    if log_search is None:
        return np.zeros(0, int), np.zeros(0)
    names = list(problem.param_names)
    bare = [n.split(".", 1)[-1] for n in names]
    floors = np.full(p, np.nan)
    if isinstance(log_search, dict):
        for key, fl in log_search.items():
            hit = [i for i in range(p) if key in (names[i], bare[i])]
            if not hit:
                raise ModelError(f"log_search: no parameter named {key!r}; parameters: "
                                 f"{', '.join(names)}")
            floors[hit] = float(fl)
    else:
        floors[:] = float(log_search)
    if np.any(~np.isnan(floors) & ~(floors > 0)):
        raise ModelError("log_search floors must be positive")
    lo, hi = np.asarray(problem.lower, float), np.asarray(problem.upper, float)
    a = np.where(np.isnan(floors), lo, np.maximum(lo, floors))
    # only parameters that cannot change sign (lower >= 0): a sign-indefinite gain keeps its
    # linear search over [lower, upper], negative values included
    idx = np.flatnonzero(~np.isnan(floors) & ~np.asarray(problem.log_scale, bool) & (hi > a)
                         & (a > 0) & (lo >= 0))
    return idx, a[idx]


def _search_map(problem, idx, floor):
    """PBIL's search coordinates -> the problem's unit coordinates (see ``PBIL.log_search``)."""
    if idx.size == 0:
        return lambda V: np.asarray(V, float)
    lo, hi = np.asarray(problem.lower, float)[idx], np.asarray(problem.upper, float)[idx]
    la, lb = np.log10(floor), np.log10(hi)

    def to_problem(V):
        U = np.array(V, float, copy=True)
        theta = 10.0 ** (la + (lb - la) * U[..., idx])
        U[..., idx] = np.clip((theta - lo) / (hi - lo), 0.0, 1.0)
        return U

    return to_problem


def _log_scaled_copy(problem, idx, floor):
    """The problem with parameters ``idx`` bounded below by ``floor`` and log-scaled."""
    want = {problem.param_names[i]: float(f) for i, f in zip(idx, floor)}
    structures = {}
    for lp in problem.loops:
        s = lp.structure
        mine = {n: want[f"{lp.name}.{n}"] for n in s.names if f"{lp.name}.{n}" in want}
        if mine:
            i0 = {n: problem.param_names.index(f"{lp.name}.{n}") for n in mine}
            s = s.bounds(**{n: (f, float(problem.upper[i0[n]])) for n, f in mine.items()})
            structures[lp.name] = s.with_log_scale(*mine)
    lower = np.concatenate([(structures.get(lp.name) or lp.structure).lower
                            for lp in problem.loops])
    upper = np.concatenate([(structures.get(lp.name) or lp.structure).upper
                            for lp in problem.loops])
    return problem.with_structures(structures, x0=np.clip(problem.x0, lower, upper))


def _history_rows(h) -> list[dict]:
    if isinstance(h, dict):
        keys = list(h)
        n = len(h[keys[0]]) if keys else 0
        return [{k: _py(h[k][i]) for k in keys} for i in range(n)]
    return [dict(r) for r in h]


def _py(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v
