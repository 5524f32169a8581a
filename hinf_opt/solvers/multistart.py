"""What every multistart local solver shares: seeded start points, worker processes, interrupts,
checkpoints and resume, and the common `Result` of the best ending.

A subclass gives ``name``, ``settings()`` and ``run_start(problem, u0, index) -> dict`` (an
outcome with at least ``start``, ``status``, ``objective``, ``feasible``, ``violation``,
``evaluations``, ``theta``), and optionally ``converged_statuses``.
"""

from __future__ import annotations

import multiprocessing as mp
import numbers
import os
import signal
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

import numpy as np

from .. import interrupts
from ..errors import HinfOptError, ModelError
from .base import Solver
from ..io.safeio import close_inherited_locks
from ..io.validation import check_choice, check_int, check_real
from ..libwarn import merge_counts

__all__ = ["Multistart", "WorkerDiedError", "start_points", "init_worker"]

MAX_STARTS = 100_000


class WorkerDiedError(HinfOptError, RuntimeError):
    """A worker process of the multistart died (killed, out of memory) before any start
    finished."""


def start_points(problem, starts: int, seed, sampler: str = "sobol",
                 include_x0: bool = True) -> np.ndarray:
    """Unit-coordinate start points: x0 first (if included), then ``starts`` seeded samples
    (scrambled Sobol, Latin hypercube or uniform).  ``sampler="log"``: the scrambled Sobol points
    mapped log-uniformly onto [max(lo, 1e-3 hi), hi] for every parameter with lo >= 0 that the
    problem scales linearly (uniformly for the others): starts spread over the decades of
    time constants and gains instead of crowding their upper decade."""
    from scipy.stats import qmc

    p = problem.n_params
    rng = np.random.default_rng(seed)
    pts = []
    if include_x0:
        pts.append(problem.to_unit(problem.x0))
    if starts:
        if sampler in ("sobol", "log"):
            eng = qmc.Sobol(d=p, scramble=True, seed=rng)
            m = int(np.ceil(np.log2(max(starts, 1))))
            sample = eng.random_base2(m)[:starts]
            if sampler == "log":
                sample = _log_map(problem, sample)
        elif sampler == "lhs":
            sample = qmc.LatinHypercube(d=p, seed=rng).random(starts)
        elif sampler == "uniform":
            sample = rng.uniform(size=(starts, p))
        else:
            raise ModelError(f"unknown sampler '{sampler}' (sobol, log, lhs, uniform)")
        pts.extend(sample)
    return np.array(pts, float).reshape(-1, p)


LOG_FLOOR = 1e-3  # the "log" sampler's lowest value, relative to the upper bound


def _log_map(problem, sample: np.ndarray) -> np.ndarray:
    lo, hi = np.asarray(problem.lower, float), np.asarray(problem.upper, float)
    a = np.maximum(lo, LOG_FLOOR * hi)
    idx = np.flatnonzero((lo >= 0) & (hi > 0) & (a < hi) &
                         ~np.asarray(problem.log_scale, bool))
    if idx.size == 0:
        return sample
    theta = problem.from_unit(np.clip(sample, 0, 1)) if sample.ndim == 1 else \
        np.array([problem.from_unit(np.clip(u, 0, 1)) for u in sample])
    la, lh = np.log(a[idx]), np.log(hi[idx])
    theta[:, idx] = np.exp(la + sample[:, idx] * (lh - la))
    return np.array([problem.to_unit(t) for t in theta])


def init_worker(parent_pid: int, death_signal: int = signal.SIGTERM,
                own_group: bool = False):
    """A forked worker: Ctrl+C is the parent's business (it ends the workers); SIGTERM ends a
    worker at once; the worker dies with its parent (Linux PR_SET_PDEATHSIG, ``death_signal``),
    so a killed parent leaves no workers behind; it holds none of the parent's locks; with
    ``own_group`` it leads a process group of its own (what it starts, e.g. a compiler, is
    killed with it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    if signal.getsignal(signal.SIGHUP) is not signal.SIG_IGN:
        signal.signal(signal.SIGHUP, signal.SIG_DFL)
    interrupts.reset_in_child()
    close_inherited_locks()
    if own_group:
        try:
            os.setpgid(0, 0)
        except OSError:
            pass
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(death_signal), 0, 0, 0)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(0)


_WORKER = None


def _work(args):
    i, u0 = args
    problem, solver = _WORKER
    return solver.run_start(problem, u0, i)


class Multistart(Solver):
    """The multistart driver (see the module docstring), written once for every multistart
    local solver (`IpoptMultistart`, `BFGS`): start points, serial or forked worker starts,
    interrupts, checkpoints and resume, progress lines and the common `Result`.  Fields expected
    on the subclass (a dataclass): starts, seed, sampler, include_x0, processes, verbose.

    A subclass gives `run_start` (one start: its outcome dict, with ``start``, ``theta``,
    ``objective``, ``feasible``, ``violation``, ``status``, ``evaluations``) and may change the
    hooks: `prepare` (the problem the starts see), `warm_up` (before workers fork),
    `start_runner` / `finished` (the serial path), `after_starts` (a phase after the starts,
    e.g. IPOPT's polish), `status_of` (the Result's status from the best start) and
    `progress_detail` (more on a progress line)."""

    name = "multistart"
    label = "multistart"         # how messages name the solver
    kind = "multistart"          # the checkpoint's kind
    converged_statuses = ("success",)
    feasible_by = "the solver's constraints"  # what the starts' feasibility is

    def _check_common(self):
        self.starts = check_int("starts", self.starts, 0, hi=MAX_STARTS)
        self.processes = check_int("processes", self.processes, 1, allow_none=True)
        check_choice("sampler", self.sampler, ("sobol", "log", "lhs", "uniform"))
        if isinstance(self.seed, (numbers.Real, bool)):
            self.seed = check_int("seed", self.seed, 0)

    def start_points(self, problem) -> np.ndarray:
        """Unit-coordinate start points: x0 first (if included), then the seeded samples."""
        if self.starts < 0:
            raise ModelError("starts must be >= 0")
        return start_points(problem, self.starts, self.seed, self.sampler, self.include_x0)

    def prepare(self, problem):
        """The problem the starts run on (e.g. its exact form); default: as given."""
        return problem

    def solve(self, problem, x0=None, *, resume=None, checkpoint=None):
        """Run every start; return the common `Result` (best feasible ending).
        ``resume`` / ``checkpoint``: see `solve_from`."""
        problem = self.prepare(problem)
        if x0 is not None:
            problem = problem.with_x0(x0)  # (the caller's problem is left as it is)
        return self.solve_from(problem, self.start_points(problem), resume=resume,
                               checkpoint=checkpoint)

    def solve_from(self, problem, U0, *, resume=None, checkpoint=None):
        """Run from the given unit-coordinate start points (rows of U0).

        Ctrl+C (or SIGTERM under ``hinf-opt tune``) ends the run with the starts finished so
        far (status "interrupted", a ``checkpoint`` in the Result); a worker that dies ends it
        the same way (``extra["stop_reason"] == "worker_died"``).  ``resume``: the checkpoint of
        such a Result (same problem and start points): its finished starts are kept and only
        the others run, so the result equals an uninterrupted run's (up to timings).
        ``checkpoint(build)`` is called after every finished start; ``build()`` gives the Result
        so far (status "running").  No start finished: the `KeyboardInterrupt` (or
        `WorkerDiedError`) propagates."""
        problem = self.prepare(problem)
        self._best_so_far = np.inf
        with interrupts.handling():
            return self._solve_from(problem, U0, resume, checkpoint)

    def _solve_from(self, problem, U0, resume, checkpoint):
        t0 = time.perf_counter()
        U0 = np.atleast_2d(np.asarray(U0, float))
        if U0.shape[0] == 0:
            raise ModelError("no start points: set starts > 0 or include_x0")
        if U0.shape[1] != problem.n_params or np.any(U0 < 0) or np.any(U0 > 1):
            raise ModelError("start points must be unit coordinates in [0, 1]^n_params")
        done: dict[int, dict] = {}
        phase, wall0 = "starts", 0.0
        if resume is not None:
            phase, wall0 = self._restore(resume, U0, done)
        n = U0.shape[0]

        def state(ph):
            return {"kind": self.kind, "phase": ph, "U0": U0.tolist(),
                    "settings": self.settings(),
                    "outcomes": [done[i] for i in sorted(done)],
                    "wall_time_s": wall0 + time.perf_counter() - t0}

        def on_outcome(o):
            if checkpoint is not None:
                checkpoint(lambda: self._result(problem, list(done.values()),
                                                wall0 + time.perf_counter() - t0, "running", n,
                                                state("starts")))

        stop = died = None
        if phase == "starts":
            stop, died = self._run_all(problem, U0, done, on_outcome)
            Uall = U0
            for r in range(self.extra_rounds() if self.extra_starts() else 0):
                if stop is not None:
                    break
                # a further round (e.g. BFGS's perturbed starts): drawn from the earlier
                # rounds' outcomes alone, so a resumed run draws the same points
                U1 = self.more_starts(problem, [done[i] for i in sorted(done) if i < n], r)
                if U1 is None or not len(U1):
                    break
                Uall = np.vstack([Uall, np.asarray(U1, float)])
                n = Uall.shape[0]
                stop, died = self._run_all(problem, Uall, done, on_outcome)
        outcomes = [done[i] for i in sorted(done)]
        if stop is None and outcomes:
            after = self.after_starts(problem, outcomes)
            if after is None:  # interrupted in the phase after the starts: resumed there
                stop, phase = "interrupted", "after_starts"
            else:
                outcomes = after
        if not outcomes:
            if stop == "worker_died":
                raise WorkerDiedError(f"a {self.label} worker process died before any start "
                                      f"finished ({died})")
            raise KeyboardInterrupt("interrupted before any start finished")
        wall = wall0 + time.perf_counter() - t0
        if stop is None:
            return self._result(problem, outcomes, wall, None, n, None)
        return self._result(problem, outcomes, wall, "interrupted", n, state(phase), stop, died)

    # ----- hooks --------------------------------------------------------------------------
    def run_start(self, problem, u0, index: int) -> dict:
        """One start from the unit point ``u0``: its outcome."""
        raise NotImplementedError

    def start_runner(self, problem):
        """The serial path's ``run(u0, index) -> outcome`` for every start of a run."""
        return lambda u0, i: self.run_start(problem, u0, i)

    def finished(self, outcome) -> bool:
        """Whether a start of the serial path finished (else it was interrupted: dropped)."""
        return outcome.get("status") != "interrupted"

    def extra_starts(self) -> int:
        """How many starts `more_starts` adds after the given ones, over all its rounds (0:
        none; a checkpoint's outcomes may number the given starts plus these)."""
        return 0

    def extra_rounds(self) -> int:
        """How many times `more_starts` is asked (round 0, 1, ...)."""
        return 1

    def more_starts(self, problem, outcomes, round_: int = 0):
        """Unit-coordinate start points of a further round, from the outcomes of the given
        starts and the earlier rounds (in start order); None for none (no more rounds).  Run
        as starts n, n + 1, ... after the n starts so far."""
        return None

    def after_starts(self, problem, outcomes):
        """A phase after the starts (outcomes in start order); its outcomes, or None if it was
        interrupted (the run is then resumed at this phase).  Default: none."""
        return outcomes

    def status_of(self, best) -> str:
        """The Result's status when the best start is feasible."""
        return "success" if best["status"] in self.converged_statuses else \
            "feasible_" + best["status"]

    def progress_detail(self, outcome) -> str:
        """More numbers for a start's progress line (after its objective)."""
        return ""

    # ----- the driver ---------------------------------------------------------------------
    def _restore(self, ck, U0, done) -> tuple[str, float]:
        if not isinstance(ck, dict) or ck.get("kind") != self.kind:
            raise ModelError(f"not a {self.label} checkpoint (kind '{self.kind}')",
                             field="checkpoint")
        try:
            U = np.asarray(ck.get("U0", []), float)
        except (TypeError, ValueError) as exc:
            raise ModelError(f"damaged checkpoint ({exc})", field="checkpoint.U0") from None
        if U.shape != U0.shape or not np.array_equal(U, U0):
            raise ModelError(f"the checkpoint's {U.shape[0] if U.ndim else 0} start points are "
                             f"not this run's {U0.shape[0]} (different seed, starts or problem)",
                             field="checkpoint.U0")
        if "settings" in ck and _jsonable(ck["settings"]) != _jsonable(self.settings()):
            raise ModelError("the checkpoint was made with other solver settings",
                             field="checkpoint.settings")
        for o in ck.get("outcomes", []):
            ok = isinstance(o, dict) and isinstance(o.get("start"), int) and \
                0 <= o["start"] < U0.shape[0] + self.extra_starts() and \
                len(o.get("theta", ())) == U0.shape[1]
            if not ok:
                raise ModelError(f"damaged checkpoint: outcome {str(o)[:80]} does not fit the "
                                 f"{U0.shape[0] + self.extra_starts()} starts of this problem",
                                 field="checkpoint.outcomes")
            done[o["start"]] = dict(o)
        return ck.get("phase", "starts"), float(ck.get("wall_time_s", 0.0))

    def _nproc(self, n_todo):
        nproc = self.processes or min(os.cpu_count() or 1, 2)
        return max(1, min(nproc, n_todo))

    def _run_all(self, problem, U0, done, on_outcome):
        todo = [i for i in range(U0.shape[0]) if i not in done]
        if not todo:
            return None, None
        nproc = self._nproc(len(todo))
        n = U0.shape[0]
        if nproc == 1 or sys.platform == "win32":
            try:
                run = self.start_runner(problem)
                for i in todo:
                    # a signal stops the start at its next iteration (dropped); a start that
                    # finished is kept; the run ends after it
                    with interrupts.deferred():
                        o = run(U0[i], i)
                        if self.finished(o):
                            done[i] = o
                            self._progress(o, len(done), n)
                            on_outcome(o)
            except KeyboardInterrupt:
                return "interrupted", None
            return None, None
        global _WORKER
        self.warm_up(problem)  # what the workers share (compiled once, before the fork)
        _WORKER = (problem, self)
        children = interrupts.NewChildren()
        ex = ProcessPoolExecutor(nproc, mp_context=mp.get_context("fork"),
                                 initializer=init_worker, initargs=(os.getpid(),))
        stop = died = None
        clean = False
        try:
            with interrupts.deferred():
                futures = {ex.submit(_work, (i, U0[i])): i for i in todo}
                pending = set(futures)
                while pending and stop is None:
                    finished, pending = wait(pending, timeout=0.2,
                                             return_when=FIRST_COMPLETED)
                    for f in sorted(finished, key=futures.get):
                        try:
                            o = f.result()
                        except BrokenProcessPool as exc:
                            stop, died = "worker_died", str(exc)
                            continue
                        if "theta" not in o:
                            continue
                        done[o["start"]] = o
                        self._progress(o, len(done), n)
                        on_outcome(o)
                    if interrupts.requested():
                        stop = "interrupted"
            clean = stop is None
        except KeyboardInterrupt:
            stop = "interrupted"
        finally:
            if not clean:
                children.terminate()
            ex.shutdown(wait=True, cancel_futures=True)
            _WORKER = None
        return stop, died

    def warm_up(self, problem):
        """Build what every start needs, once, before workers fork."""

    def _progress(self, o, k, n):
        if not self.verbose or "theta" not in o:
            return
        if o["feasible"] and o["objective"] < getattr(self, "_best_so_far", np.inf):
            self._best_so_far = o["objective"]
        best = getattr(self, "_best_so_far", np.inf)
        tail = f"best feasible so far {best:.6g}" if np.isfinite(best) else \
            "no feasible start yet"
        print(f"[{self.name}] start {o['start']:3d} ({k}/{n}): {o['status']:16s} objective "
              f"{o['objective']:.6g}{self.progress_detail(o)} "
              f"{'feasible' if o['feasible'] else 'infeasible'} "
              f"{o.get('iterations', 0)} it {o.get('seconds', 0.0):.2f} s; {tail}",
              file=sys.stderr, flush=True)

    def _result(self, problem, outcomes, wall, override, n_starts, checkpoint, stop=None,
                died=None):
        done = sorted([o for o in outcomes if "theta" in o], key=lambda o: o["start"])
        feas = [o for o in done if o["feasible"]]
        best = best_outcome(done)
        evals = sum(o["evaluations"] for o in done)
        if override is not None:
            status = override
        elif not feas:
            status = "infeasible"
        else:
            status = self.status_of(best)
        n_conv = sum(o["status"] in self.converged_statuses for o in done)
        msg = (f"{len(done)}/{n_starts} starts done, {n_conv} converged, {len(feas)} feasible; "
               f"best from start {best['start']} ({best['status']})")
        extra = {}
        if stop == "worker_died":
            msg += f"; stopped: a {self.label} worker process died ({died})"
            extra = {"stop_reason": "worker_died", "error": died}
        elif stop is not None:
            msg += "; stopped: interrupted"
            extra = {"stop_reason": "interrupted"}
        warned = merge_counts(*(o.get("casadi_warnings") for o in done))
        if warned:  # reported once, here, instead of a line per occurrence on the terminal
            extra["casadi_warnings"] = warned
        r = problem.make_result(np.asarray(best["theta"]), solver=self.name, status=status,
                                message=msg, evaluations=evals, wall_time_s=wall,
                                seed=self.seed, settings=self.settings(),
                                history=[dict(o) for o in done], extra=extra)
        if not r.feasible and (status in self.converged_statuses + ("success",) or
                               status.startswith("feasible_")):
            # the starts' feasibility is the solver's own check; the Result's verdict (exact
            # closed loop, every state) has the last word: no status may claim more
            r.status = "infeasible"
            r.message += (f"; the start ended {best['status']} feasible by {self.feasible_by}, "
                          "but the verdict finds the design infeasible"
                          + (f" ({r.unmet[0]})" if r.unmet else ""))
        r.checkpoint = checkpoint
        return r


PERTURB_STREAM = 19  # the perturbed starts' random stream: numpy Generator([seed, 19])


class PerturbedRounds:
    """The multistart hooks of the perturbed rounds (`perturbed_starts`) for a solver with the
    fields ``perturbed``, ``perturb_radius``, ``perturb_rounds``, ``perturb_gain`` and
    ``seed``; it says in which coordinates to perturb (`perturb_coordinates`).  Listed before
    `Multistart` among the bases (its hooks replace the driver's defaults)."""

    def check_perturbed(self):
        """Check the four fields (from the solver's ``check``)."""
        self.perturbed = check_int("perturbed", self.perturbed, 0, hi=MAX_STARTS)
        self.perturb_radius = check_real("perturb_radius", self.perturb_radius, lo=0,
                                         lo_open=True, hi=1)
        self.perturb_rounds = check_int("perturb_rounds", self.perturb_rounds, 1, hi=100)
        self.perturb_gain = check_real("perturb_gain", self.perturb_gain, lo=0, hi=1)

    def perturb_coordinates(self, problem):
        """The coordinates (``to_x``/``to_u`` from/to unit coordinates) to perturb in."""
        raise NotImplementedError

    def extra_starts(self) -> int:
        return self.perturbed * self.perturb_rounds

    def extra_rounds(self) -> int:
        return self.perturb_rounds

    def more_starts(self, problem, outcomes, round_: int = 0):
        """The perturbed starts of round ``round_`` (`perturbed_starts`)."""
        if not self.perturbed or round_ >= self.perturb_rounds:
            return None
        return perturbed_starts(problem, outcomes, round_, k=self.perturbed,
                                radius=self.perturb_radius, rounds=self.perturb_rounds,
                                gain=self.perturb_gain, seed=self.seed,
                                coords=self.perturb_coordinates(problem))


def perturbed_starts(problem, outcomes, round_: int, *, k: int, radius: float, rounds: int,
                     gain: float, seed, coords):
    """The perturbed starts of round ``round_`` (a solver's ``more_starts``; monotone basin
    hopping): the best ending so far (as the Result picks it, over the starts and the earlier
    rounds) in the coordinates ``coords`` (``to_x``/``to_u`` from/to unit coordinates) plus
    ``k`` seeded normal steps of standard deviation ``radius``, clipped to the box; None when
    there are no more rounds (``rounds`` reached, or the last round improved the best ending
    by less than ``gain``, relative).  Round 0 draws from Generator([seed, 19]), round r > 0
    from Generator([seed, 19, r])."""
    done = [o for o in outcomes if "theta" in o]
    if not k or not done or round_ >= rounds:
        return None
    best = best_outcome(done)
    if round_ and not improved_by_last(done, best, k, gain):
        return None  # the last round found nothing better: no more rounds
    x = coords.to_x(np.clip(problem.to_unit(np.asarray(best["theta"], float)), 0.0, 1.0))
    seed = ([int(seed), PERTURB_STREAM] + ([round_] if round_ else [])
            if isinstance(seed, int) else seed)
    rng = np.random.default_rng(seed)
    X = np.clip(x + radius * rng.normal(size=(k, x.size)), 0, 1)
    return np.clip(coords.to_u(X), 0.0, 1.0)


def improved_by_last(done, best, k, gain) -> bool:
    """Whether the last ``k`` starts of ``done`` (in start order: the last perturbed round)
    improved the best ending of those before them by at least ``gain`` (relative), or gave the
    first feasible one."""
    cut = max(o["start"] for o in done) + 1 - k
    before = [o for o in done if o["start"] < cut]
    if not before:
        return True
    old = best_outcome(before)
    if best is old:
        return False
    if best["feasible"] and not old["feasible"]:
        return True
    if not best["feasible"]:
        return False
    return old["objective"] - best["objective"] >= gain * max(abs(old["objective"]), 1e-300)


def best_outcome(done):
    """The ending a Result reports: the feasible one of least objective, else the one of least
    violation (then objective); first in start order on ties."""
    feas = [o for o in done if o["feasible"]]
    if feas:
        return min(feas, key=lambda o: o["objective"])
    return min(done, key=lambda o: (o["violation"], o["objective"]))


def _jsonable(o):
    import json

    from ..verify.result import json_safe

    return json.loads(json.dumps(json_safe(o)))
