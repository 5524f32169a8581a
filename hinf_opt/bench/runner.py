"""The benchmark sweep: problems x solvers x seeds at equal budgets, one JSON line per run.

Each finished run is appended to ``runs.jsonl`` as one line written with a single ``write`` on a
file opened for appending, then flushed and fsynced.  Only the parent process writes.  On start
the file is read back: a last line without its newline (a write cut short) or that does not
parse is dropped (the file is truncated to the last complete line), and every (problem, solver,
seed, budget) already there is skipped.  So an interrupted sweep resumes where it stopped and
never repeats or loses a finished run.  Runs are deterministic given the seed (IPOPT, PBIL,
CMA-ES and DE are seeded; one thread per run): the same tasks give the same table, whatever the
scheduler.

Order: cheap problems (tier 0) first, then tier 1 and tier 2; within a tier seed by seed (every
problem and solver at seed 0, then seed 1, ...), so an unfinished sweep has the same seeds for
every problem and solver of a tier.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from pathlib import Path

from ..errors import HinfOptError
from . import problems as P
from .solvers import DEFAULT_SOLVERS, SOLVERS, run_solver

__all__ = ["plan", "run_task", "RunStore", "sweep", "task_key", "TABLE_FIELDS",
           "claim_out_dir", "BenchOutputError", "MARKER"]

#: the file that marks a folder as a benchmark folder of ours (created on first use)
MARKER = ".hinf_opt_bench"


class BenchOutputError(HinfOptError, FileExistsError):
    """The benchmark's output folder is not ours to write into."""


def _ours_runs_file(path: Path) -> bool:
    """True when ``path`` is a runs file of ours (its first line a record with the task keys)
    or empty."""
    try:
        with open(path, "rb") as fh:
            first = fh.readline()
    except OSError:
        return False
    if not first.strip():
        return True
    try:
        rec = json.loads(first)
    except ValueError:
        return False
    return isinstance(rec, dict) and all(k in rec for k in ("problem", "solver", "seed"))


def claim_out_dir(out) -> Path:
    """Make sure ``out`` is a folder the benchmark may write into, and mark it; return it.

    It is ours when it does not exist yet (created), is empty, carries the `MARKER` file, or
    holds a runs.jsonl of ours (a sweep of an earlier version).  Anything else (a file, a
    symbolic link, a folder of someone else's files) raises `BenchOutputError` before anything
    is written: the report would replace report.md, report.html, summary.json and figures/."""
    out = Path(out)
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise BenchOutputError(f"--out {out}: exists and is not a folder (give a new or empty "
                               "folder, or one an earlier `hinf-opt bench` wrote)")
    if out.is_dir() and not (out / MARKER).is_file():
        entries = list(out.iterdir())
        runs = out / "runs.jsonl"
        if entries and not (runs.is_file() and not runs.is_symlink() and _ours_runs_file(runs)):
            raise BenchOutputError(
                f"--out {out}: the folder holds files that hinf-opt bench did not write "
                f"({', '.join(sorted(e.name for e in entries)[:4])}{', ...' if len(entries) > 4 else ''}); "
                "give a new or empty folder, or one an earlier `hinf-opt bench` wrote")
    out.mkdir(parents=True, exist_ok=True)
    marker = out / MARKER
    if not marker.is_file():
        marker.write_text("hinf-opt bench writes runs.jsonl, report.md, report.html, "
                          "summary.json and figures/ in this folder\n")
    return out

#: the fields that make "the same table" (everything but timings)
TABLE_FIELDS = ("problem", "solver", "seed", "budget", "objective", "feasible", "certified",
                "hinf_exact", "min_damping", "evaluations", "trace")


def task_key(t: dict) -> tuple:
    return (t["problem"], t["solver"], int(t["seed"]), int(t["budget"]))


def parse_schedule(text: str | None) -> list[tuple[int, int, int]]:
    """``"0:0-19,1:0-9,2:0-2"`` -> [(tier, first seed, last seed), ...] (see `plan`)."""
    if not text:
        return []
    out = []
    for part in text.split(","):
        try:
            tier, seeds = part.split(":")
            a, _, b = seeds.partition("-")
            out.append((int(tier), int(a), int(b or a)))
        except ValueError:
            raise ValueError(f"schedule: expected TIER:FIRST-LAST[,...] (e.g. 0:0-19,1:0-9), "
                             f"got '{part}'") from None
    return out


def plan(problems, solvers=None, seeds=20, *, first_seed: int = 0, budget_scale: float = 1.0,
         budget: int | None = None, budgets: dict | None = None,
         schedule: str | None = None) -> list[dict]:
    """The sweep's tasks ``{"problem", "family", "solver", "seed", "budget", "tier"}`` in run
    order.  ``problems``: names or family names (see `problems.resolve`); ``solvers``: names in
    `SOLVERS` (default `DEFAULT_SOLVERS`); ``budgets`` (``{problem: evaluations}``) or ``budget`` override
    the problems' budgets, ``budget_scale`` multiplies the default ones.

    Order: tier by tier, within a tier seed by seed.  ``schedule`` ("TIER:FIRST-LAST,...")
    puts the named (tier, seed range) stages first, in the order given (the rest follows in
    the default order): e.g. "0:0-19,1:0-9,2:0-2" runs the cheap tier with every seed, then
    tier 1 with 10 seeds and tier 2 with 3 before the remaining seeds."""
    probs = P.resolve(problems)
    solvers = list(DEFAULT_SOLVERS) if solvers is None else \
        ([s.strip() for s in solvers.split(",") if s.strip()] if isinstance(solvers, str)
         else list(solvers))
    bad = [s for s in solvers if s not in SOLVERS]
    if bad:
        raise ValueError(f"unknown solver(s) {', '.join(bad)}: expected {', '.join(SOLVERS)}")
    if int(seeds) < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    tasks = []
    for tier in sorted({p.tier for p in probs}):
        for seed in range(first_seed, first_seed + int(seeds)):
            for p in (q for q in probs if q.tier == tier):
                if budgets and p.name in budgets:
                    b = int(budgets[p.name])
                elif budget is not None:
                    b = int(budget)
                else:
                    b = max(1, int(round(p.budget * budget_scale)))
                for s in solvers:
                    tasks.append({"problem": p.name, "family": p.family, "solver": s,
                                  "seed": seed, "budget": b, "tier": tier})
    stages = parse_schedule(schedule)
    if stages:
        def stage(t):
            for i, (tier, a, b) in enumerate(stages):
                if t["tier"] == tier and a <= t["seed"] <= b:
                    return i
            return len(stages)
        tasks = sorted(tasks, key=stage)  # stable: the default order within a stage
    return tasks


def _finite(o):
    """JSON without NaN/Infinity: non-finite floats become None."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    return o


def run_task(task: dict) -> dict:
    """Run one task (in whatever process); return its record."""
    os.environ.setdefault("HINF_OPT_THREADS", "1")
    bp = P.get(task["problem"])
    t0 = time.perf_counter()
    prob = P.build(task["problem"])
    build_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    try:
        out = run_solver(prob, bp, task["solver"], int(task["seed"]), int(task["budget"]))
    except Exception as exc:  # a solver that fails on a problem is a result, not a crash
        out = {"objective": None, "feasible": False, "certified": False, "hinf_exact": None,
               "min_damping": None, "violation": None, "evaluations": 0,
               "budget": int(task["budget"]), "status": "error",
               "error": f"{type(exc).__name__}: {exc}", "trace": [],
               "wall_time_s": time.perf_counter() - t1}
    rec = {"problem": task["problem"], "family": bp.family, "solver": task["solver"],
           "seed": int(task["seed"]), "n_params": int(prob.n_params), **out,
           "build_time_s": build_s, "host_pid": os.getpid()}
    return _finite(rec)


class RunStore:
    """The JSON-lines file of finished runs (see the module docstring)."""

    def __init__(self, path):
        self.path = Path(path)

    def load(self, *, repair: bool = True) -> list[dict]:
        """Every complete record; with ``repair`` a partial or unparsable last line is cut
        off the file."""
        if not self.path.exists():
            return []
        data = self.path.read_bytes()
        records, good_end, pos = [], 0, 0
        while pos < len(data):
            nl = data.find(b"\n", pos)
            if nl < 0:
                break  # a last line without its newline: a write cut short
            line = data[pos:nl].strip()
            if line:
                try:
                    records.append(json.loads(line))
                except json.JSONDecodeError:
                    if data.find(b"\n", nl + 1) >= 0 or data[nl + 1:].strip():
                        lineno = data[:pos].count(b"\n") + 1
                        raise ValueError(f"{self.path}: line {lineno} is not JSON (and not "
                                         "the last line)") from None
                    break
            pos = nl + 1
            good_end = pos
        if repair and good_end < len(data):
            with open(self.path, "r+b") as fh:
                fh.truncate(good_end)
                fh.flush()
                os.fsync(fh.fileno())
        return records

    def append(self, record: dict) -> None:
        line = (json.dumps(_finite(record), separators=(",", ":")) + "\n").encode()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT
                     | getattr(os, "O_NOFOLLOW", 0), 0o644)
        try:
            os.write(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)


class _Progress:
    def __init__(self, total: int, done: int, records, stream=None, enabled=True):
        self.total, self.done, self.t0 = total, done, time.perf_counter()
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.best: dict[str, float] = {}
        for r in records:
            self._note(r)

    def _note(self, r):
        if r.get("feasible") and r.get("objective") is not None:
            b = self.best.get(r["problem"], math.inf)
            self.best[r["problem"]] = min(b, r["objective"])

    def __call__(self, r):
        self.done += 1
        self._note(r)
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        obj = r.get("objective")
        best = self.best.get(r["problem"])
        print(f"[bench] {self.done}/{self.total} {el:7.0f}s  {r['problem']} {r['solver']} "
              f"seed {r['seed']}: {obj if obj is None else f'{obj:.6g}'} "
              f"{'feasible' if r['feasible'] else 'INFEASIBLE'}, {r['evaluations']} ev, "
              f"{r['wall_time_s']:.1f} s | best {r['problem']}: "
              f"{'-' if best is None else f'{best:.6g}'}", file=self.stream, flush=True)


def sweep(tasks, out, *, scheduler="local", workers: int | None = None, progress: bool = True,
          stream=None) -> list[dict]:
    """Run every task not yet in ``out`` (a directory: ``out/runs.jsonl``, or a .jsonl path);
    return all the records of the tasks (old and new), in task order.

    ``scheduler``: "local" (``workers`` processes, default 1 = in this process) or a Dask
    scheduler address ("tcp://host:8786"), or a ``distributed.Client``."""
    out = Path(out)
    if out.suffix == ".jsonl":
        if out.is_symlink() or (out.exists() and not _ours_runs_file(out)):
            raise BenchOutputError(f"{out}: not a runs file of hinf-opt bench")
        store = RunStore(out)
    else:
        store = RunStore(claim_out_dir(out) / "runs.jsonl")
    old = store.load()
    have = {task_key(r): r for r in old if "budget" in r}
    todo = [t for t in tasks if task_key(t) not in have]
    prog = _Progress(len(tasks), len(tasks) - len(todo), [have[task_key(t)] for t in tasks
                                                          if task_key(t) in have],
                     stream=stream, enabled=progress)
    if progress:
        print(f"[bench] {len(tasks)} runs, {len(tasks) - len(todo)} already in {store.path}, "
              f"{len(todo)} to do ({scheduler if isinstance(scheduler, str) else 'dask client'})",
              file=prog.stream, flush=True)

    def done(rec):
        store.append(rec)
        have[task_key(rec)] = rec
        prog(rec)

    if todo:
        if isinstance(scheduler, str) and scheduler == "local":
            _run_local(todo, done, workers or 1)
        else:
            _run_dask(todo, done, scheduler)
    return [have[task_key(t)] for t in tasks if task_key(t) in have]


def _run_local(todo, done, workers):
    if workers <= 1:
        for t in todo:
            done(run_task(t))
        return
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ctx = mp.get_context("fork" if sys.platform != "win32" else "spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as ex:
        futs = [ex.submit(run_task, t) for t in todo]
        try:
            for f in as_completed(futs):
                done(f.result())
        except KeyboardInterrupt:
            for f in futs:
                f.cancel()
            raise


def _run_dask(todo, done, scheduler):
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover - the optional extra
        raise ImportError("the Dask scheduler needs the optional extra: "
                          "pip install 'hinf-opt[dask]'") from exc
    own = not isinstance(scheduler, Client)
    client = Client(scheduler) if own else scheduler
    try:
        futs = [client.submit(run_task, t, key=f"bench-{i}-{t['problem']}-{t['solver']}-"
                                              f"{t['seed']}-{t['budget']}", pure=False)
                for i, t in enumerate(todo)]
        for f in as_completed(futs):
            done(f.result())
    finally:
        if own:
            client.close()
