"""``hinf-opt tune``: run a solver on a case and save the Result as JSON."""

from __future__ import annotations

import json
import sys

SOLVERS = ("ipopt", "pbil", "pbil+ipopt", "cmaes", "de")


def add_tune_parser(sub):
    s = sub.add_parser("tune", help="tune the controllers of a case; save the result as JSON")
    s.add_argument("case", help="case name or path to a model file")
    s.add_argument("--variant", default=None, help="problem variant (default: the case's first)")
    s.add_argument("--min-damping", type=float, default=None,
                   help="override the damping floor (plant + controller modes)")
    s.add_argument("--solver", choices=SOLVERS, default="ipopt")
    s.add_argument("--starts", type=int, default=20, help="IPOPT random starts (besides x0)")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--population", type=int, default=None,
                   help="PBIL samples per generation (default: the thesis script's)")
    s.add_argument("--generations", type=int, default=None,
                   help="PBIL generations (default: the thesis script's)")
    s.add_argument("--evaluations", type=int, default=None,
                   help="budget for cmaes/de (default: population x generations)")
    s.add_argument("--polish", type=int, default=None,
                   help="IPOPT polish of the best N candidates (pbil+ipopt: default 3)")
    s.add_argument("--processes", type=int, default=None, help="IPOPT worker processes")
    s.add_argument("--out", required=True, help="where to write the result JSON")
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=cmd_tune)


def build_solver(args, case):
    from .solvers import CMAES, PBIL, DifferentialEvolution, IpoptMultistart
    from .thesis import thesis_pbil_settings

    progress = None if not args.quiet else False
    if args.solver == "ipopt":
        return IpoptMultistart(starts=args.starts, seed=args.seed, processes=args.processes,
                               polish=args.polish or 0,
                               verbose=(sys.stderr.isatty() and not args.quiet))
    pb = thesis_pbil_settings(case, args.variant)
    pop = args.population or pb.get("population", 30)
    gens = args.generations or pb.get("generations", 100)
    if args.solver in ("pbil", "pbil+ipopt"):
        polish = args.polish if args.polish is not None else (3 if args.solver == "pbil+ipopt"
                                                              else 0)
        kw = {k: pb[k] for k in ("bits", "learning_rate", "mutation_prob", "mutation_shift")
              if k in pb}
        if args.solver == "pbil+ipopt":  # the shipped global search (PBIL.hybrid)
            kw["log_search"] = 1e-3
        return PBIL(population=pop, generations=gens, seed=args.seed, polish=polish,
                    progress=progress, polish_options={"processes": args.processes}, **kw)
    budget = args.evaluations or pop * gens
    if args.solver == "cmaes":
        return CMAES(evaluations=budget, seed=args.seed)
    return DifferentialEvolution(evaluations=budget, seed=args.seed)


def cmd_tune(args) -> int:
    from . import cases

    case = cases.load(args.case)
    kw = {}
    if args.min_damping is not None:
        kw["min_damping"] = args.min_damping
    problem = case.problem(args.variant, **kw)
    solver = build_solver(args, case)
    if not args.quiet:
        print(f"tuning {problem} with {args.solver}", file=sys.stderr)
    try:
        result = solver.solve(problem)
    except KeyboardInterrupt:
        print("hinf-opt: interrupted before any result was available", file=sys.stderr)
        return 130
    result.save(args.out)
    if not args.quiet:
        print(result.summary(), file=sys.stderr)
    print(json.dumps({k: result.to_dict()[k] for k in (
        "solver", "status", "objective", "hinf_exact", "min_damping", "feasible",
        "evaluations", "wall_time_s", "seed")}))
    return 0 if result.status != "interrupted" else 130
