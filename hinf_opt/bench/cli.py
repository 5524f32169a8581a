"""``hinf-opt bench``: the benchmark sweep and its report.

`add_bench_parser` adds the sub-command to ``hinf-opt`` (`hinf_opt.cli.build_parser`); the
parser sets ``func`` to `run`, which takes the parsed namespace and returns the exit code.
``python -m hinf_opt.bench`` runs it alone.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .runner import MAX_BUDGET

__all__ = ["add_bench_parser", "run", "QUICK_BUDGETS"]

#: ``--quick``: three thesis cases, the small generated SOF instances, IPOPT and PBIL, 3 seeds
#: (about 5 minutes on 2 shared cores)
QUICK_BUDGETS = {"smib/thesis": 400, "wscc_3m9b/constrained": 400, "eskom_2pss/well_posed": 60,
                 "sof/n4m2p1/s1": 300, "sof/n8m2p2/s2": 300}
QUICK_SOLVERS = "ipopt,pbil"
QUICK_SEEDS = 3

#: the default (full) run: every thesis problem and default generated instance of tiers 0-2;
#: the tier-3 problems (the 8- and 16-machine systems) run when named


def _full_problems() -> str:
    from . import problems as P

    names = [n for fam in ("thesis", "sof", "power") for n in P.FAMILIES[fam]
             if P.get(n).tier < 3]
    return ",".join(names)
#: the default (full) run's seeds per tier: every problem of a tier has the same seeds (0..N-1)
FULL_SEEDS = {0: 20, 1: 8, 2: 6}
#: its run order: a first pass over every tier (tier 0 seeds 0-9, tier 1 and tier 2 seeds
#: 0-1), then the remaining seeds, so that a sweep stopped early has every problem
FULL_SCHEDULE = "0:0-9,1:0-1,2:0-1,0:10-19,1:2-7,2:2-5"
FULL_RUN_NOTES = (
    "Design of the default run (`hinf-opt bench --out DIR`): 9 thesis problems, 7 `random_sof` "
    "and 2 `power_system_problem` instances, 7 solvers; seeds per tier chosen so that the run "
    "takes well under 3 hours on 2 cores with `--workers 2` (about 1.5 hours measured): 20 seeds "
    "for the cheap problems (tier 0: SMIB, 3M9B, SOF with 4 and 8 states), 8 for tier 1 (SOF "
    "with 12-40 states, 2 and 4 machines), 6 for the expensive ones (tier 2: ch3_siso, the four "
    "Eskom variants, SOF with 60 states); 1428 runs. `--seeds N` gives every problem N seeds. Budgets at the thesis' scale: "
    "each thesis case gets the thesis' own PBIL budget, population x generations (3M9B 3000, "
    "Eskom 6400, ch. 3 9000; SMIB 3000), each generated instance 500 evaluations per parameter "
    "(SOF 1000-8000, 2 machines 5000, 4 machines 10000); `--budget-scale 0.1,1,10` sweeps them. "
    "Run order `--schedule " + FULL_SCHEDULE + "`: a first pass over every tier, then the "
    "remaining seeds, so that a sweep stopped early has every problem, with the same seeds for "
    "every problem of a tier. The Eskom thesis variants are degenerate (every design scores "
    "W1(0) = 999.8: only feasibility and damping count). The tier-3 problems (8 and 16 "
    "machines: about an hour per IPOPT run at the 8-machine budget) run only when named "
    "(`--problems power/m8/s2`). The sweep resumes where it stopped (`hinf-opt bench --out DIR` "
    "again); the tables show how many seeds each problem has.")


MAX_WORKERS = 1024


def _int_arg(minimum: int, maximum: int | None = None):
    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            v = None
        if v is None or v < minimum or (maximum is not None and v > maximum):
            raise argparse.ArgumentTypeError(
                f"expected an integer >= {minimum}" + (f" and <= {maximum}" if maximum else "")
                + f", got {text!r}")
        return v
    parse.__name__ = f"integer >= {minimum}"
    return parse


def _positive_float(text: str) -> float:
    import math

    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return v


def _scales(text: str) -> list[float]:
    """``"0.1,1,10"`` -> [0.1, 1.0, 10.0] (each a finite number > 0; duplicates once)."""
    parts = [t.strip() for t in text.split(",")]
    if not parts or any(not t for t in parts):
        raise argparse.ArgumentTypeError(f"expected numbers > 0 separated by commas, got "
                                         f"{text!r}")
    return list(dict.fromkeys(_positive_float(t) for t in parts))


def add_bench_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``bench`` sub-command to an argparse ``subparsers`` object; return its parser."""
    p = subparsers.add_parser(
        "bench", help="benchmark the solvers over problems x seeds at equal budgets",
        description="Run problems x solvers x seeds at equal evaluation budgets, appending each "
                    "finished run to OUT/runs.jsonl (an interrupted sweep resumes), then write "
                    "the report (OUT/report.md, OUT/report.html, OUT/figures/*.png).")
    p.add_argument("--quick", action="store_true",
                   help=f"a smoke run: {', '.join(QUICK_BUDGETS)}; solvers {QUICK_SOLVERS}; "
                        f"{QUICK_SEEDS} seeds (a few minutes)")
    p.add_argument("--problems", default=None,
                   help="comma-separated problem or family names (thesis, sof, power, "
                        "compleib:<path or dir>, smib/thesis, sof/n12m2p3/s3, power/m4/s1, ...); "
                        "default: every thesis problem and generated instance but the tier-3 ones "
                        "(power/m8/s2, power/m16/s3)")
    p.add_argument("--solvers", default=None,
                   help="comma-separated: ipopt, bfgs, pbil, pbil+ipopt, pbil+bfgs, cmaes, de "
                        "(default all)")
    p.add_argument("--seeds", type=_int_arg(1), default=None, help="seeds 0..N-1 for every problem (default: the full "
                   "run's per tier, " + ", ".join(f"{n} for tier {t}" for t, n in FULL_SEEDS.items())
                   + f"; {QUICK_SEEDS} with --quick)")
    p.add_argument("--first-seed", type=_int_arg(0), default=0)
    p.add_argument("--budget", type=_int_arg(1, MAX_BUDGET), default=None,
                   help="evaluations per run for every problem (default: each problem's own)")
    p.add_argument("--budget-scale", type=_scales, default=None, metavar="SCALE[,SCALE...]",
                   help="multiply every problem's default budget (numbers > 0; several, e.g. "
                        "0.1,1,10, make a budget sweep: every run at each scale, and the report "
                        "shows success and ERT per scale; not with --budget)")
    p.add_argument("--gain-bound", type=_positive_float, default=None, metavar="G",
                   help="bound every static gain of the SOF and COMPleib problems to [-G, G] "
                        "(a number > 0; default: a random_sof instance's own bound, max(10, "
                        "ceil(5 max|K0|)), and 10 for COMPleib files); the thesis cases and "
                        "power systems keep their own bounds; the report's budget table shows "
                        "every problem's")
    p.add_argument("--schedule", default=None,
                   help="run order, TIER:FIRST-LAST stages first (e.g. 0:0-19,1:0-9,2:0-2); "
                        f"default for the full run: {FULL_SCHEDULE}")
    p.add_argument("--out", required=True,
                   help="output folder (new, empty, or one an earlier `hinf-opt bench` wrote): "
                        "runs.jsonl, report.md, report.html, summary.json, figures/")
    p.add_argument("--scheduler", default="local",
                   help="'local' (processes on this machine) or a Dask scheduler address "
                        "(tcp://host:8786; needs the extra hinf-opt[dask])")
    p.add_argument("--scheduler-timeout", type=_positive_float, default=10.0,
                   metavar="SECONDS",
                   help="seconds to connect to a Dask scheduler and get its handshake "
                        "(default 10); a cluster with no worker for 12 times as long ends the "
                        "sweep")
    p.add_argument("--workers", type=_int_arg(1, MAX_WORKERS), default=None,
                   help="local worker processes (default: the machine's cores, at most 2; "
                        "never more than the cores or the runs to do)")
    p.add_argument("--no-report", action="store_true", help="run only, write no report")
    p.add_argument("--report-only", action="store_true",
                   help="write the report from OUT/runs.jsonl without running anything")
    p.add_argument("--reverdict", action="store_true",
                   help="recompute the verdicts (feasible, certified, exact norm) of every run "
                        "in OUT/runs.jsonl from its stored design with this version's checks, "
                        "rewrite the file, then write the report; nothing is rerun")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=run)
    return p


def _tasks(args):
    from .runner import plan

    from ..errors import HinfOptError

    seeds = args.seeds
    if args.budget is not None and args.budget_scale is not None:
        raise HinfOptError("--budget-scale scales the problems' own budgets; it has no effect "
                           "with --budget: give one of them")
    scale = [1.0] if args.budget_scale is None else args.budget_scale
    if args.quick:
        problems = args.problems if args.problems is not None else ",".join(QUICK_BUDGETS)
        return plan(problems, args.solvers if args.solvers is not None else QUICK_SOLVERS,
                    seeds if seeds is not None else QUICK_SEEDS, first_seed=args.first_seed,
                    budget=args.budget, budgets=None if args.budget else QUICK_BUDGETS,
                    budget_scale=scale, gain_bound=args.gain_bound)
    return plan(args.problems if args.problems is not None else _full_problems(),
                args.solvers, seeds if seeds is not None else FULL_SEEDS,
                first_seed=args.first_seed, budget=args.budget, budget_scale=scale,
                schedule=args.schedule if args.schedule is not None else FULL_SCHEDULE,
                gain_bound=args.gain_bound)


def _say(text: str) -> None:
    """A line on stderr; a reader that left (``2>&1 | head``) never stops the sweep."""
    try:
        print(text, file=sys.stderr, flush=True)
    except (OSError, ValueError):
        from .runner import quiet_stderr

        quiet_stderr(sys.stderr)


def run(args) -> int:
    import os

    from .. import config, interrupts
    from ..errors import HinfOptError
    from . import problems as P
    from .runner import (RUNS, RunStore, check_targets, lock_out_dir, open_out_dir, sweep,
                         task_key)

    if config.defaults["threads"] is None:  # one thread per task unless the user chose
        config.set_defaults(threads=1)
    out = Path(args.out)
    tasks = _tasks(args)
    keys = {task_key(t) for t in tasks}
    with open_out_dir(out) as folder:
        lock = lock_out_dir(folder)
        try:
            if not args.no_report:
                check_targets(folder)
            if args.report_only or args.reverdict:
                stored = RunStore(folder.path / RUNS, folder).load(repair=False)
                records = [r for r in stored if task_key(r) in keys]
                if not records:
                    raise HinfOptError(
                        f"{out / RUNS} holds no run of this plan ({len(stored)} runs of other "
                        "plans): give the run's own options again (--quick for a quick run's "
                        "report; --problems, --solvers, --seeds for a selection)")
                stale = {}
                for name in dict.fromkeys(r["problem"] for r in records):
                    try:
                        d = P.data_digest(name)
                    except Exception:  # noqa: BLE001 - its runs stand as they are
                        continue
                    n = sum(1 for r in records if r["problem"] == name
                            and r.get("data_sha256") not in (None, d))
                    if n:
                        stale[name] = n
                if stale:
                    name, n = next(iter(stale.items()))
                    raise HinfOptError(
                        f"{out / RUNS}: {n} run(s) of {name} were made on other data (its "
                        "file changed since; SHA-256 differs"
                        + (f"; and {len(stale) - 1} more problem(s)" if len(stale) > 1 else "")
                        + "): run the sweep again with the same options to redo them")
                if args.reverdict:
                    from .reverdict import reverdict_file

                    _, summary = reverdict_file(folder)
                    flips = ", ".join(
                        f"{p}: {n} {'infeasible -> feasible' if b else 'feasible -> infeasible'}"
                        for (p, a, b), n in sorted(summary["flips"].items()) if a != b)
                    _say(f"[bench] re-verdict: {summary['recomputed']} of {summary['runs']} "
                         f"runs recomputed, {summary['changed']} changed"
                         + (f" ({flips})" if flips else "")
                         + "".join(f"; skipped {p}: {why}" for p, why in summary["skipped"][:3]))
                    records = [r for r in RunStore(folder.path / RUNS, folder).load(repair=False)
                               if task_key(r) in keys]
            else:
                workers = args.workers or min(os.cpu_count() or 1, 2)
                with interrupts.handling(sigterm=True):
                    try:
                        records = sweep(tasks, folder, scheduler=args.scheduler,
                                        workers=workers, progress=not args.quiet, lock=False,
                                        connect_timeout=args.scheduler_timeout,
                                        dask_idle_timeout=12 * args.scheduler_timeout)
                    except KeyboardInterrupt:
                        sig = interrupts.last_signal() or 2
                        n = len([r for r in RunStore(folder.path / RUNS, folder).load(
                            repair=False) if task_key(r) in keys and r.get("status") != "error"])
                        _say(f"hinf-opt: interrupted ({interrupts.signal_name(sig)}); {n} of "
                             f"{len(tasks)} runs are saved in {out / RUNS}: run the same "
                             "command again to continue")
                        return 128 + sig
            if not args.no_report:
                from .report import write_report

                default_run = not args.quick and all(
                    getattr(args, k) is None for k in ("problems", "solvers", "budget",
                                                       "budget_scale", "gain_bound"))
                paths = write_report(records, folder, quick=args.quick, planned=len(tasks),
                                     notes=[FULL_RUN_NOTES] if default_run else None)
                _say(f"report: {paths['markdown']} and {paths['html']}")
        finally:
            lock.release()
    errs = [r for r in records if r.get("status") == "error"]
    if errs:
        e = errs[0]
        head = (f"{len(errs)} of {len(records)} runs failed (first: {e['problem']} "
                f"{e['solver']} seed {e['seed']}: {str(e.get('error', ''))[:200]})")
        if args.report_only or args.reverdict:
            _say(f"hinf-opt: warning: {head}; `hinf-opt bench` with the same options runs "
                 "them again")
            return 0
        _say(f"hinf-opt: error: {head}; they are listed in the report"
             f"{'' if not args.no_report else ' (when written)'} and run again by the same "
             "command")
        return 2
    return 0

