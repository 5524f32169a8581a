"""``hinf-opt bench``: the benchmark sweep and its report.

`add_bench_parser` adds the sub-command to ``hinf-opt`` (`hinf_opt.cli.build_parser`); the
parser sets ``func`` to `run`, which takes the parsed namespace and returns the exit code.
``python -m hinf_opt.bench`` runs it alone.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_bench_parser", "run", "main", "QUICK_BUDGETS"]

#: ``--quick``: three thesis cases, the small generated SOF instances, IPOPT and PBIL, 3 seeds
#: (about 5 minutes on 2 shared cores)
QUICK_BUDGETS = {"smib/thesis": 400, "wscc_3m9b/constrained": 400, "eskom_2pss/well_posed": 60,
                 "sof/n4m2p1/s1": 300, "sof/n8m2p2/s2": 300}
QUICK_SOLVERS = "ipopt,pbil"
QUICK_SEEDS = 3

#: the default (full) run: every thesis problem and default generated instance of tiers 0-2;
#: the tier-3 problem (the 16-machine system, minutes per IPOPT run) runs when named


def _full_problems() -> str:
    from . import problems as P

    names = [n for fam in ("thesis", "sof", "power") for n in P.FAMILIES[fam]
             if P.get(n).tier < 3]
    return ",".join(names)
#: run order of the full run: the cheap tier with every seed, then tier 1 with 10 seeds and tier
#: 2 with 3, then the remaining seeds, tier 3 last
FULL_SCHEDULE = "0:0-19,1:0-9,2:0-2,1:10-19,2:3-19"
FULL_RUN_NOTES = (
    "Design of the default run (`hinf-opt bench --out DIR`): 9 thesis problems, 7 `random_sof` "
    "and 3 `power_system_problem` instances, 5 solvers, 20 seeds (1900 runs), 2 local worker "
    "processes on a 2-core machine. Budgets follow the cost of one IPOPT evaluation with its "
    "Jacobian, measured on this machine: about 4 ms on SMIB/3M9B (budget 2000 per run), 5-20 ms "
    "on SOF up to 40 states (800-1000), 0.09 s at 60 states (600), 0.03 s for 4 machines "
    "(1000), 0.7 s for 8 machines (300), 0.4-0.7 s on ch3_siso and the Eskom cases (300-400). "
    "The cheap problems (tiers 0 and 1: SMIB, 3M9B, SOF up to 40 states, 2 and 4 machines) come "
    "first, the expensive ones (tier 2: ch3_siso, the four Eskom variants, SOF 60 states, "
    "8 machines) next, in the order `--schedule " + FULL_SCHEDULE + "` (tier 0 with every seed, "
    "tier 1 with seeds 0-9, tier 2 with seeds 0-2, then the remaining seeds), so that a sweep "
    "stopped early has the same seeds for every problem of a tier. The Eskom thesis variants are "
    "degenerate (every design scores W1(0) = 999.8: only feasibility and damping count). The "
    "tier-3 problem (16 machines) runs only when named (`--problems`). The sweep resumes where "
    "it stopped (`hinf-opt bench --out DIR` again); the tables show how many seeds each problem "
    "has.")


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
                        "default: every thesis problem and generated instance but the tier-3 one "
                        "(power/m16/s3)")
    p.add_argument("--solvers", default=None,
                   help="comma-separated: ipopt, pbil, pbil+ipopt, cmaes, de (default all)")
    p.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default 20)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--budget", type=int, default=None,
                   help="evaluations per run for every problem (default: each problem's own)")
    p.add_argument("--budget-scale", type=float, default=1.0,
                   help="multiply every problem's default budget")
    p.add_argument("--schedule", default=None,
                   help="run order, TIER:FIRST-LAST stages first (e.g. 0:0-19,1:0-9,2:0-2); "
                        f"default for the full run: {FULL_SCHEDULE}")
    p.add_argument("--out", required=True,
                   help="output folder (new, empty, or one an earlier `hinf-opt bench` wrote): "
                        "runs.jsonl, report.md, report.html, summary.json, figures/")
    p.add_argument("--scheduler", default="local",
                   help="'local' (processes on this machine) or a Dask scheduler address "
                        "(tcp://host:8786; needs the extra hinf-opt[dask])")
    p.add_argument("--workers", type=int, default=None,
                   help="local worker processes (default: the machine's cores, at most 2)")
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

    if args.quick:
        problems = args.problems or ",".join(QUICK_BUDGETS)
        return plan(problems, args.solvers or QUICK_SOLVERS,
                    args.seeds or QUICK_SEEDS, first_seed=args.first_seed,
                    budget=args.budget, budgets=None if args.budget else QUICK_BUDGETS,
                    budget_scale=args.budget_scale)
    return plan(args.problems or _full_problems(), args.solvers, args.seeds or 20,
                first_seed=args.first_seed, budget=args.budget, budget_scale=args.budget_scale,
                schedule=args.schedule if args.schedule is not None else FULL_SCHEDULE)


def run(args) -> int:
    import os

    from .runner import RunStore, sweep

    os.environ.setdefault("HINF_OPT_THREADS", "1")
    from .runner import task_key

    out = Path(args.out)
    tasks = _tasks(args)
    if args.reverdict:
        from .reverdict import reverdict_file
        from .runner import claim_out_dir

        claim_out_dir(out)
        _, summary = reverdict_file(out / "runs.jsonl")
        flips = ", ".join(f"{p}: {n} {'infeasible -> feasible' if b else 'feasible -> infeasible'}"
                          for (p, a, b), n in sorted(summary["flips"].items()) if a != b)
        print(f"[bench] re-verdict: {summary['recomputed']} of {summary['runs']} runs "
              f"recomputed, {summary['changed']} changed" + (f" ({flips})" if flips else "")
              + "".join(f"; skipped {p}: {why}" for p, why in summary["skipped"][:3]),
              file=sys.stderr)
    if args.report_only or args.reverdict:
        from .runner import claim_out_dir

        claim_out_dir(out)
        keys = {task_key(t) for t in tasks}
        stored = RunStore(out / "runs.jsonl").load(repair=False)
        records = [r for r in stored if task_key(r) in keys]
        if not records:
            from ..errors import HinfOptError

            raise HinfOptError(
                f"{out / 'runs.jsonl'} holds no run of this plan ({len(stored)} runs of other "
                "plans): give the run's own options again (--quick for a quick run's report; "
                "--problems, --solvers, --seeds for a selection)")
    else:
        workers = args.workers or min(os.cpu_count() or 1, 2)
        records = sweep(tasks, out, scheduler=args.scheduler, workers=workers,
                        progress=not args.quiet)
    if not args.no_report:
        from .report import write_report

        paths = write_report(records, out, quick=args.quick, planned=len(tasks),
                             notes=None if args.quick else [FULL_RUN_NOTES])
        print(f"report: {paths['markdown']} and {paths['html']}", file=sys.stderr)
    return 0


def main(argv=None) -> int:
    """``python -m hinf_opt.bench ARGS`` = ``hinf-opt bench ARGS`` (same errors and exit codes)."""
    from ..cli import main as hinf_opt_main

    return hinf_opt_main(["bench", *(sys.argv[1:] if argv is None else argv)])
