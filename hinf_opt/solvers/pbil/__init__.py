"""PBIL (the thesis' global search) on a Problem, with an optional local polish (IPOPT or BFGS).

The search runs in the problem's unit coordinates (so log-scaled parameters are searched
log-uniformly); a whole generation is evaluated at once through the problem's compiled batched
map plus batched eigenvalues.
"""

from __future__ import annotations

import secrets
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ... import interrupts
from ...errors import ModelError
from ...libwarn import merge_counts
from ..base import Solver
from ..refine import refinable
from .. import ipopt_class
from ...io.validation import SettingError, check_choice, check_int, check_real
from ...model.policies import (SELECTION_POLICIES, Policy, damping_policy, feasibility_ranking,
                               filtered_objective_policy, register_policy, resolve_policy)
from .core import GenerationInfo, PBILCore, Sample
from .driver import PBILResult, drive, run_pbil
from .encoding import BinaryEncoding, bernoulli_entropy

__all__ = [
    "PBIL", "CandidatePool",
    # the solver-agnostic core (core.py, encoding.py, driver.py), the policies (model layer)
    "drive", "run_pbil", "BinaryEncoding", "PBILCore", "PBILResult", "GenerationInfo", "Sample",
    "bernoulli_entropy", "Policy", "SELECTION_POLICIES", "feasibility_ranking", "damping_policy",
    "filtered_objective_policy", "resolve_policy", "register_policy",
]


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

    tty = sys.stderr.isatty()
    step = max(1, total_gens // 10)

    def show(info):
        g = info.generation
        frac = g / total_gens
        best = info.best.objective if info.best is not None else np.nan
        feas = "" if info.best is None or info.best.violation <= 0 else " (infeasible)"
        if tty:  # one line redrawn in place
            bar = "#" * int(30 * frac) + "-" * (30 - int(30 * frac))
            print(f"\r[pbil] [{bar}] {g}/{total_gens} best {best:.6g}{feas} "
                  f"{time.perf_counter() - t0:6.1f} s", end="", file=sys.stderr, flush=True)
            if g >= total_gens:
                print(file=sys.stderr)
        elif g % step == 0 or g == 1 or g >= total_gens:  # a log: a line every 10 %
            print(f"[pbil] generation {g}/{total_gens}: best {best:.6g}{feas}, "
                  f"{time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
    return show


def _polish_summary(r) -> dict:
    """What the hybrid keeps of one polish group's Result (the checkpoint holds it)."""
    return {"theta": [float(x) for x in r.theta], "objective": float(r.objective),
            "feasible": bool(r.feasible), "evaluations": int(r.evaluations),
            "history": [{k: h[k] for k in ("status", "objective", "min_damping", "feasible",
                                           "iterations", "theta") if k in h}
                        for h in r.history],
            "casadi_warnings": dict(r.extra.get("casadi_warnings") or {})}


def _restore_polish(ck, n_groups):
    """(finished group summaries, the group to go on with, its own checkpoint) from the
    polish part of a hybrid's checkpoint made with ``polish_starts``."""
    ok = (isinstance(ck, dict) and ck.get("kind") == "pbil_polish"
          and isinstance(ck.get("done"), list) and ck.get("group") == len(ck["done"])
          and 0 <= ck["group"] < n_groups
          and all(isinstance(q, dict) and {"theta", "objective", "feasible", "evaluations",
                                            "history", "casadi_warnings"} <= set(q)
                  for q in ck["done"]))
    if not ok:
        raise ModelError("damaged checkpoint: its polish part is not that of a PBIL hybrid "
                         "with polish_starts (or was made with other settings)",
                         field="checkpoint.polish")
    return [dict(q) for q in ck["done"]], ck["group"], ck.get("running")


@refinable(resolver=ipopt_class)
@dataclass
class PBIL(Solver):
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

    ``polish_starts`` > 0 also polishes from the problem's x0 and that many seeded
    space-filling start points, on the problem itself: exactly the run the polish solver alone
    would make with the same seed and number of starts (its endings bit for bit), so the
    polish's best is no worse than that solver's result; PBIL's candidates are polished after
    it, in the search space (the design: the better of the polish's best and PBIL's, by the
    problem's objective).  ``None`` (the default of `PBIL.hybrid`): as many as the polish solver's own
    default number of starts (`BFGS.starts`, `IpoptMultistart.starts`).  The value used is in
    ``settings()``.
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
    polish_solver: str = "ipopt"
    polish_starts: int | None = 0
    log_search: float | dict | None = None
    polish_in_search_space: bool = True
    progress: bool | None = None
    callback: object = None
    refine: int | bool = 0

    @classmethod
    def hybrid(cls, **overrides) -> "PBIL":
        """The shipped global search: thesis PBIL settings, linearly bounded parameters searched
        log-uniformly from 1e-3, then a local polish (IPOPT, or BFGS with
        ``polish_solver="bfgs"``): the polish solver's own multistart on the problem
        (``polish_starts=None``: x0 and its default number of starts), then the best 3 distinct
        candidates in those log coordinates (``polish_starts=0``: the candidates only, the
        thesis' method).  The candidates alone: on 3M9B (zeta >= 0.202) within 1 % of the best
        known 1.0525 in 19/20 seeds at about 3500 evaluations
        (benchmarks/pbil_3m9b_variants.py); the power-system figures with the starts are in the
        README."""
        return cls(**{"log_search": 1e-3, "polish": 3, "polish_starts": None, **overrides})

    @property
    def name(self) -> str:
        return f"pbil+{self.polish_solver}" if self.polish else "pbil"

    def settings(self) -> dict:
        d = {k: getattr(self, k) for k in (
            "bits", "population", "generations", "learning_rate", "negative_learning_rate",
            "n_best", "mutation_prob", "mutation_shift", "elitism", "gray", "policy", "restarts",
            "restart_entropy", "restart_patience", "restart_keep_elite", "seed", "polish")}
        d["polish_options"] = dict(self.polish_options)
        if self.polish_solver != "ipopt":
            d["polish_solver"] = self.polish_solver
        if self.polish_starts:
            d["polish_starts"] = self.polish_starts
        d["log_search"] = (dict(self.log_search) if isinstance(self.log_search, dict)
                           else self.log_search)
        if self.log_search is not None:
            d["polish_in_search_space"] = self.polish_in_search_space
        return d

    def check(self):  # (run when the solver is made: `Solver.__post_init__`)
        self._validate()

    def _validate(self):
        self.bits = check_int("bits", self.bits, 1)
        self.population = check_int("population", self.population, 2)
        self.generations = check_int("generations", self.generations, 1)
        self.learning_rate = check_real("learning_rate", self.learning_rate, lo=0, hi=1,
                                        lo_open=True)
        self.negative_learning_rate = check_real("negative_learning_rate",
                                                 self.negative_learning_rate, lo=0, hi=1)
        self.n_best = check_int("n_best", self.n_best, 1)
        if self.n_best > self.population:
            raise SettingError("n_best", f"an integer <= population ({self.population})",
                               self.n_best)
        self.mutation_prob = check_real("mutation_prob", self.mutation_prob, lo=0, hi=1)
        self.mutation_shift = check_real("mutation_shift", self.mutation_shift, lo=0, hi=1)
        self.restarts = check_int("restarts", self.restarts, 0)
        self.restart_entropy = check_real("restart_entropy", self.restart_entropy, lo=0, hi=1,
                                          allow_none=True)
        self.restart_patience = check_int("restart_patience", self.restart_patience, 1,
                                          allow_none=True)
        self.polish = check_int("polish", self.polish, 0)
        check_choice("polish_solver", self.polish_solver, ("ipopt", "bfgs"))
        if self.polish_starts is None:  # the polish solver's own default number of starts
            self.polish_starts = self._polish_class().starts if self.polish else 0
        self.polish_starts = check_int("polish_starts", self.polish_starts, 0)
        self._check_polish_options()
        if isinstance(self.policy, str):
            check_choice("policy", self.policy, tuple(SELECTION_POLICIES))
        self.check_seed()

    # the polish solver's settings the hybrid sets itself, and the setting that does it
    _POLISH_OWN = {"starts": "polish_starts", "include_x0": "polish_starts", "seed": "seed"}

    def _polish_class(self):
        """The polish solver's class (`BFGS` or `IpoptMultistart`)."""
        from ..bfgs import BFGS
        from ..ipopt import IpoptMultistart

        return BFGS if self.polish_solver == "bfgs" else IpoptMultistart

    def _check_polish_options(self):
        """``polish_options`` are options of the polish solver, checked when the hybrid is made
        (not when its polish begins, after the search)."""
        if not isinstance(self.polish_options, dict):
            raise SettingError("polish_options", "a dict of the polish solver's options",
                               self.polish_options)
        local = self._polish_class()
        for k, v in self.polish_options.items():
            if k in self._POLISH_OWN:
                raise SettingError(f"polish_options[{k!r}]", "no value here (the hybrid sets "
                                   f"it: use {self._POLISH_OWN[k]}=)", v)
            if k not in local.__dataclass_fields__:
                raise SettingError(f"polish_options[{k!r}]", f"an option of {local.__name__} ("
                                   + ", ".join(f for f in local.__dataclass_fields__
                                               if f not in self._POLISH_OWN) + ")", v)
        if self.polish:  # the values, as the polish solver checks them
            try:
                local(starts=0, include_x0=False, seed=self.seed, **self.polish_options)
            except SettingError as exc:
                raise SettingError(f"polish_options[{exc.setting!r}]", exc.expected,
                                   exc.got) from None

    def solve(self, problem, *, resume=None, checkpoint=None):
        """Run PBIL (and the polish) on ``problem``; return the common `Result`.

        Ctrl+C (or SIGTERM under ``hinf-opt tune``) ends the run after the generation in
        progress, with the best so far and the generation history (status "interrupted"); an
        interrupted polish keeps the finished search (and the polish starts done).  The Result's
        ``checkpoint`` holds the complete search state (PBILCore.state(), the polish candidates,
        the polish's own checkpoint); pass it as ``resume`` to continue: the final result is the
        one an uninterrupted run with the same settings gives, bit for bit (up to timings).
        ``checkpoint``: called as ``checkpoint(build)`` after every generation (and polish
        start); ``build()`` gives the Result so far, status "running".
        """
        self._validate()
        with interrupts.handling():
            return self._solve(problem, resume, checkpoint)

    def _solve(self, problem, resume, checkpoint):
        t0 = time.perf_counter()
        p = problem.n_params
        log_idx, log_floor = _log_search_spec(problem, self.log_search)
        to_problem = _search_map(problem, log_idx, log_floor)
        pool = CandidatePool(self.polish)
        best_damping: list[float] = []
        phase, wall0, stop_reason, polish_ck = "search", 0.0, "budget", None
        if resume is not None:
            core, phase, wall0, stop_reason, polish_ck = self._restore(resume, problem, pool,
                                                                      best_damping)
        else:
            enc = BinaryEncoding(np.zeros(p), np.ones(p), self.bits, gray=self.gray)
            seed = self.seed if self.seed is not None else secrets.randbits(63)
            core = PBILCore(enc, self.population, rng=int(seed), **self._core_options())

        def state(ph, pol=None):
            return {"kind": "pbil", "phase": ph, "core": core.state(),
                    "pool": [[list(k), u.tolist()] for k, u in pool.items],
                    "best_damping": list(best_damping), "stop_reason": stop_reason,
                    "polish": pol, "wall_time_s": wall0 + time.perf_counter() - t0}

        def build(status, ck, u_best=None, extra_more=None, message_more=""):
            return self._result(problem, core, to_problem, best_damping, status, ck,
                                wall0 + time.perf_counter() - t0, stop_reason, u_best,
                                extra_more, message_more)

        progress = sys.stderr.isatty() if self.progress is None else bool(self.progress)
        show = _progress_printer(self.generations, progress)
        interrupted = False
        if phase == "search":
            stop_reason, interrupted = self._search(problem, core, to_problem, pool,
                                                    best_damping, show, checkpoint,
                                                    lambda: build("running", state("search")))
        if interrupted:
            return build("interrupted", state("search"))
        if not (self.polish and (pool.items or self.polish_starts)):
            return build("budget", None)

        # ---- the local polish (IPOPT or BFGS) of the best distinct candidates
        from ..ipopt import WorkerDiedError
        from ..multistart import start_points

        # the polish's starts print progress lines as the search's generations do
        opts = {"processes": None, "verbose": progress, **self.polish_options}
        ms = self._polish_class()(starts=0, include_x0=False, seed=self.seed, **opts)
        cand = to_problem(np.array([u for _, u in pool.items]).reshape(-1, problem.n_params))
        if log_idx.size and self.polish_in_search_space:
            pprob = _log_scaled_copy(problem, log_idx, log_floor)
            cand = pprob.to_unit(problem.from_unit(cand))
        else:
            pprob = problem
        # the polish groups: x0 and the points the local solver alone would start from, on the
        # problem as it would (the same endings), then PBIL's candidates (in the search space)
        groups = []
        if self.polish_starts:
            groups.append((problem, start_points(problem, self.polish_starts, self.seed,
                                                 ms.sampler, True)))
        if cand.shape[0]:
            groups.append((pprob, cand))
        done, first, ck0 = [], 0, polish_ck
        if self.polish_starts and polish_ck is not None:
            done, first, ck0 = _restore_polish(polish_ck, len(groups))

        def pstate(gi, ck):
            """The polish part of the checkpoint: the running group's own checkpoint, and with
            the starts group the finished groups' summaries."""
            if not self.polish_starts:
                return ck
            return {"kind": "pbil_polish", "group": gi, "done": list(done), "running": ck}

        def group_checkpoint(gi):
            if checkpoint is None:
                return None
            return lambda build_polish: checkpoint(lambda: build("running", state(
                "polish", pstate(gi, build_polish().checkpoint))))

        pol, gi = None, first
        for gi in range(first, len(groups)):
            gprob, U = groups[gi]
            if ms.verbose:  # (a group's lines count its best so far from its own starts)
                feas = [q["objective"] for q in done if q["feasible"]]
                print(f"[{self.name}] {self.polish_solver.upper()} polish: " + (
                    f"x0 + {self.polish_starts} starts on the problem" if gi == 0
                    and self.polish_starts else f"{U.shape[0]} candidates of the search"
                    + (f" (the starts' best: {min(feas):.6g})" if feas else "")),
                    file=sys.stderr, flush=True)
            try:
                pol = ms.solve_from(gprob, U, resume=ck0 if gi == first else None,
                                    checkpoint=group_checkpoint(gi))
            except KeyboardInterrupt:
                if not done:
                    return build("interrupted", state("polish"),
                                 message_more="; interrupted before a polish start finished")
                pol = None
                break
            except WorkerDiedError as exc:
                return build("interrupted", state("polish", pstate(gi, None)),
                             extra_more={"stop_reason": "worker_died", "error": str(exc)},
                             message_more=f"; polish stopped: {exc}")
            if pol.status == "interrupted":
                break
            done.append(_polish_summary(pol))
            pol = None
        parts = done + ([_polish_summary(pol)] if pol is not None else [])
        interrupted = len(done) < len(groups)
        best = max(parts, key=lambda q: (q["feasible"], -q["objective"]))
        u_best = to_problem(np.asarray(core.best.x, float)[None])[0]
        extra_more = {"polish": [h for q in parts for h in q["history"]],
                      "polish_evaluations": sum(q["evaluations"] for q in parts),
                      **({"casadi_warnings": merge_counts(*[q["casadi_warnings"]
                                                            for q in parts])}
                         if any(q["casadi_warnings"] for q in parts) else {})}
        pe = problem.evaluate(best["theta"])
        be = problem.evaluate(problem.from_unit(u_best))
        n_c = len(pool.items)
        # the polish solver's perturbed rounds per group (BFGS's by default; IPOPT's with
        # perturbed=): a round after the first where one improved
        k, rounds = getattr(ms, "perturbed", 0), getattr(ms, "perturb_rounds", 1)
        what = f"{n_c} candidates" + (f" and x0 + {self.polish_starts} starts"
                                      if self.polish_starts else "") + \
            ((f" (each group + {k} perturbed)" if rounds == 1 else
              f" (each group + {k} to {k * rounds} perturbed)") if k else "")
        if (pe.feasible, -pe.objective) > (be.feasible, -be.objective):
            u_best = problem.to_unit(np.asarray(best["theta"]))
            more = f"; {self.polish_solver.upper()} polish of {what} -> {pe.objective:.6g}"
        else:
            more = f"; {self.polish_solver.upper()} polish of {what} did not improve"
        if interrupted:
            if pol is not None:
                extra_more.update({k: v for k, v in pol.extra.items()
                                   if k in ("stop_reason", "error")})
                more += f" ({pol.message})"
            else:
                more += " (interrupted before a start of the next polish group finished)"
            return build("interrupted", state("polish", pstate(
                gi, pol.checkpoint if pol is not None else None)), u_best, extra_more, more)
        return build("budget", None, u_best, extra_more, more)

    def _core_options(self) -> dict:
        return {"learning_rate": self.learning_rate,
                "negative_learning_rate": self.negative_learning_rate, "n_best": self.n_best,
                "mutation_prob": self.mutation_prob, "mutation_shift": self.mutation_shift,
                "elitism": self.elitism, "policy": self.policy}

    def _search(self, problem, core, to_problem, pool, best_damping, show, checkpoint,
                build_running):
        """The generation loop (`drive`, the one `run_pbil` runs: same restarts, same
        random stream) on the problem's batch evaluation, one generation at a time under
        `interrupts.deferred`: a signal ends the run between generations, with the state
        consistent.  Returns (stop_reason, interrupted)."""
        user_cb = self.callback

        def evaluate(V):
            r = problem.evaluate_unit_batch(to_problem(V))
            pool.offer(V, r["objective"], r["violation"])
            return r["objective"], r["violation"], {"damping": r["min_damping"]}

        def after(info, V):
            b = info.best
            best_damping.append(float(b.extras.get("damping", np.nan))
                                if b is not None else float("nan"))
            if show:
                show(info)
            stop = user_cb is not None and user_cb(info)
            if checkpoint is not None and not stop and core.generation < self.generations:
                checkpoint(build_running)
            return "callback" if stop else None

        return drive(core, self.generations, evaluate, restarts=self.restarts,
                     restart_entropy=self.restart_entropy,
                     restart_patience=self.restart_patience,
                     restart_keep_elite=self.restart_keep_elite, after=after,
                     guard=interrupts.deferred)

    def _restore(self, ck, problem, pool, best_damping):
        if not isinstance(ck, dict) or ck.get("kind") != "pbil":
            raise ModelError("not a PBIL checkpoint (kind 'pbil')", field="checkpoint")
        try:
            core = PBILCore.from_state(ck["core"], policy=None if isinstance(self.policy, str)
                                       else self.policy)
            items = [(tuple(float(v) for v in k), np.asarray(u, float))
                     for k, u in ck.get("pool", [])]
            damping = [float(v) for v in ck.get("best_damping", [])]
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise ModelError(f"damaged checkpoint ({type(exc).__name__}: {exc})",
                             field="checkpoint") from None
        if any(u.shape != (problem.n_params,) for _, u in items) or \
                len(damping) != core.generation:
            raise ModelError("damaged checkpoint (polish candidates or damping history do not "
                             "fit the problem and the generations done)", field="checkpoint")
        mine = PBILCore(core.encoding, self.population, rng=0, **self._core_options()).options()
        if core.options() != mine or core.encoding.n_params != problem.n_params or \
                core.encoding.bits.tolist() != [self.bits] * problem.n_params:
            raise ModelError("the checkpoint was made with other PBIL settings or another "
                             f"problem: {core.options()} vs {mine}", field="checkpoint.core")
        if self.seed is not None and core.seed != self.seed:
            raise ModelError(f"the checkpoint was made with seed {core.seed}, not {self.seed}",
                             field="checkpoint.core.seed")
        pool.items = items
        best_damping.extend(damping)
        return (core, ck.get("phase", "search"), float(ck.get("wall_time_s", 0.0)),
                ck.get("stop_reason", "budget"), ck.get("polish"))

    def _result(self, problem, core, to_problem, best_damping, status, ck, wall, stop_reason,
                u_best=None, extra_more=None, message_more=""):
        best = core.best
        if best is None:
            raise KeyboardInterrupt("interrupted before the first generation was evaluated")
        if u_best is None:
            u_best = to_problem(np.asarray(best.x, float)[None])[0]
        history = _history_rows(core.history)
        for row, d in zip(history, best_damping):  # the best-ever sample's minimum damping
            row["best_ever_damping"] = d
        ent = core.history.get("entropy") or [None]
        extra = {"final_entropy": ent[-1],
                 "pbil_objective": float(best.objective), "pbil_violation": float(best.violation),
                 "restarts": core.restarts, "stop_reason": stop_reason}
        evals = core.n_evaluations
        extra.update(extra_more or {})
        evals += int(extra.pop("polish_evaluations", 0))
        message = (f"PBIL {core.generation} generations x {self.population}, "
                   f"{core.restarts} restart(s); best objective {best.objective:.6g}, violation "
                   f"{best.violation:.3g}") + message_more
        theta = problem.from_unit(u_best)
        r = problem.make_result(theta, solver=self.name, status=status, message=message,
                                evaluations=evals, wall_time_s=wall, seed=core.seed,
                                settings=self.settings(), history=history, extra=extra)
        r.checkpoint = ck
        return r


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


def _log_scaled_copy(problem, idx, floor, log_scale: bool = True):
    """The problem with parameters ``idx`` bounded below by ``floor`` and log-scaled (with
    ``log_scale=False``: the bounds only, their scaling kept)."""
    want = {problem.param_names[i]: float(f) for i, f in zip(idx, floor)}
    structures = {}
    for lp in problem.loops:
        s = lp.structure
        mine = {n: want[f"{lp.name}.{n}"] for n in s.names if f"{lp.name}.{n}" in want}
        if mine:
            i0 = {n: problem.param_names.index(f"{lp.name}.{n}") for n in mine}
            s = s.bounds(**{n: (f, float(problem.upper[i0[n]])) for n, f in mine.items()})
            structures[lp.name] = s.with_log_scale(*mine) if log_scale else s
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
