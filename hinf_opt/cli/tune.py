"""``hinf-opt tune``: run a solver on a case and save the Result as JSON.

Nothing the user owns is overwritten: before the run starts, ``--out`` is checked (its folder
exists and is writable; it is absent or a regular file holding a result of ours, marked
``"format": "hinf_opt.result/1"``; anything else only with ``--force``; never the input model
file, not even with ``--force``).  One run at a time writes a given ``--out`` (an ``flock`` on
``<out>.lock``): a second one is refused at once.  The result is written atomically.

No run is lost: every ``--checkpoint-every`` seconds the ``--out`` file is rewritten with the
result so far (status "running") and a ``checkpoint``; SIGINT or SIGTERM end the run with the
result so far (status "interrupted", exit status 128 + the signal number).  ``--resume FILE``
continues such a run (PBIL, PBIL+IPOPT and PBIL+BFGS from the saved search state, the IPOPT and
BFGS multistarts by skipping the finished starts) to the result an uninterrupted run gives.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import sys
import time

from .args import CASE_HELP, name_arg
from ..solvers.registry import LOCAL, NAMES as SOLVERS, POLISHED, RESUMABLE

# what a run is made of (recorded in its checkpoint so that --resume rebuilds the same run)
SETTINGS = ("case", "variant", "min_damping", "solver", "starts", "seed", "population",
            "generations", "evaluations", "polish", "polish_starts", "processes", "refine",
            "perturbed", "perturb_rounds")
DEFAULTS = {"solver": "ipopt", "starts": 20, "seed": 0, "refine": 0}
# settings that only some solvers use: giving them to another solver is an error
ONLY_FOR = {"starts": LOCAL,
            "population": POLISHED + ("cmaes", "de"),
            "generations": POLISHED + ("cmaes", "de"),
            "evaluations": ("cmaes", "de"),
            "polish": ("ipopt",) + POLISHED,
            "polish_starts": ("pbil+ipopt", "pbil+bfgs"),
            "perturbed": ("bfgs", "pbil+bfgs", "ipopt", "pbil+ipopt"),
            "perturb_rounds": ("bfgs", "pbil+bfgs", "ipopt", "pbil+ipopt"),
            "refine": tuple(n for n in SOLVERS if n != "bfgs")}  # the exact norm: no grid


def _bfgs_default(name: str):
    from ..solvers.bfgs import BFGS

    return BFGS.__dataclass_fields__[name].default


def _int_arg(minimum: int):
    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got "
                                             f"{text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
        return v
    parse.__name__ = f"integer >= {minimum}"
    return parse


def _damping_arg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (0.0 <= v < 1.0):
        raise argparse.ArgumentTypeError(f"expected a damping ratio in [0, 1), got {text!r}")
    return v


def _seconds_arg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a number of seconds > 0, got {text!r}")
    return v


def add_tune_parser(sub):
    s = sub.add_parser("tune", help="tune the controllers of a case; save the result as JSON",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("case", nargs="?", default=None, help=CASE_HELP + "; not needed with --resume")
    s.add_argument("--variant", type=name_arg, default=None,
                   help="problem variant (default: the case's first)")
    s.add_argument("--min-damping", type=_damping_arg, default=None,
                   help="override the damping floor (plant + controller modes), in [0, 1)")
    s.add_argument("--solver", choices=SOLVERS, default=None, help="default: ipopt")
    s.add_argument("--starts", type=_int_arg(0), default=None,
                   help="ipopt/bfgs random starts besides x0 (default 20; 0: x0 only)")
    s.add_argument("--seed", type=_int_arg(0), default=None, help="default 0")
    s.add_argument("--population", type=_int_arg(2), default=None,
                   help="PBIL samples per generation (default: the thesis script's)")
    s.add_argument("--generations", type=_int_arg(1), default=None,
                   help="PBIL generations (default: the thesis script's)")
    s.add_argument("--evaluations", type=_int_arg(1), default=None,
                   help="budget for cmaes/de (default: population x generations)")
    s.add_argument("--polish", type=_int_arg(0), default=None,
                   help="local polish of the best N candidates (pbil+ipopt and pbil+bfgs: "
                        "default 3)")
    s.add_argument("--polish-starts", type=_int_arg(0), default=None, metavar="N",
                   help="pbil+ipopt and pbil+bfgs: also polish from x0 and the N start points "
                        "--solver ipopt/bfgs --starts N would use (default: their default "
                        "number of starts, 20; 0: PBIL's candidates only)")
    s.add_argument("--perturbed", type=_int_arg(0), default=None, metavar="N",
                   help="bfgs, ipopt and the polish of pbil+bfgs / pbil+ipopt: after the "
                        "starts, N more starts at random perturbations of the best ending "
                        "(default: BFGS's %d, IPOPT's 0; 0: none)" % _bfgs_default("perturbed"))
    s.add_argument("--perturb-rounds", type=_int_arg(1), default=None, metavar="R",
                   help="with --perturbed: at most R rounds of perturbed starts, "
                        "each around the best ending so far, a round after the first only "
                        "where the one before improved the best by %g (default: BFGS's, %d)"
                        % (_bfgs_default("perturb_gain"), _bfgs_default("perturb_rounds")))
    s.add_argument("--processes", type=_int_arg(1), default=None, help="multistart worker processes (ipopt, bfgs and the polish)")
    s.add_argument("--refine", type=_int_arg(0), nargs="?", const=3, default=None,
                   metavar="ROUNDS",
                   help="grid refinement: add the exact peak frequencies of the best designs to "
                        "the grid and re-solve from them until certified (default 3 rounds "
                        "when given without a number)")
    s.add_argument("--out", default=None,
                   help="where to write the result JSON (required; with --resume the default "
                        "is the resumed file)")
    s.add_argument("--force", action="store_true",
                   help="replace --out even if it is not a result file of ours (never the "
                        "input model file)")
    s.add_argument("--resume", metavar="FILE", default=None,
                   help="continue the interrupted (or crashed) run saved in FILE; its case and "
                        "settings are used (options given again must agree)")
    s.add_argument("--checkpoint-every", type=_seconds_arg, default=30.0, metavar="SECONDS",
                   help="rewrite --out with the state so far this often (default 30)")
    s.add_argument("--quiet", action="store_true", help="no progress output")
    s.set_defaults(func=cmd_tune)


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-") if name != "case" else "CASE"


def _run_settings(args) -> tuple[dict, dict | None, dict | None]:
    """The settings of this run, the checkpoint to resume from (or None) and the problem
    settings recorded by the run to resume."""
    from ..errors import HinfOptError
    from ..verify.result import Result

    given = {k: getattr(args, k) for k in SETTINGS if getattr(args, k) is not None}
    if args.resume is None:
        if "case" not in given:
            raise HinfOptError("tune: give a CASE (or --resume FILE)")
        run = {k: given.get(k, DEFAULTS.get(k)) for k in SETTINGS}
        for k, solvers in ONLY_FOR.items():
            if given.get(k) is not None and run["solver"] not in solvers:
                raise HinfOptError(f"argument {_flag(k)}: not used by --solver {run['solver']} "
                                   f"(only by {', '.join(solvers)})")
        return run, None, None
    prev = Result.load(args.resume)
    ck = prev.checkpoint
    if prev.status not in ("running", "interrupted") or not ck or "cli" not in ck:
        raise HinfOptError(f"--resume {args.resume}: holds no resumable run (status "
                           f"'{prev.status}'{', no checkpoint' if not ck else ''}); "
                           f"only interrupted {', '.join(RESUMABLE)} runs can be resumed")
    run = dict(ck["cli"])
    _check_checkpoint(prev, ck, run, args.resume)
    for k, v in given.items():
        was = run.get(k)
        if k == "case":
            same = v == was or (os.path.exists(v) and was and os.path.exists(was)
                                and os.path.samefile(v, was))
        else:
            same = v == was
        if not same:
            raise HinfOptError(f"argument {_flag(k)}: {v} differs from the run in "
                               f"{args.resume} ({_flag(k)} {was}); leave it out to resume")
    return run, {k: v for k, v in ck.items() if k not in ("cli", "sha256")}, \
        prev.settings.get("problem")


def _model_digest(path) -> str:
    from .. import cases

    return cases.model_digest(path)  # a regular file only, bounded (never a FIFO or a device)


def checkpoint_digest(checkpoint: dict, settings: dict) -> str:
    """The SHA-256 of what ``--resume`` relies on: the checkpoint (its ``sha256`` left out),
    the problem settings and the model it was tuned on, in their JSON form."""
    from ..verify.result import json_safe

    ck = {k: v for k, v in checkpoint.items() if k != "sha256"}
    doc = {"checkpoint": ck, "problem": (settings or {}).get("problem"),
           "model": (settings or {}).get("model")}
    text = json.dumps(json_safe(doc), sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _seal(result, run: dict, model: dict) -> None:
    """Record the run's settings and model in a result about to be written, and seal its
    checkpoint (`checkpoint_digest`): an edited checkpoint is refused by ``--resume``."""
    result.settings["model"] = model
    if result.checkpoint is not None:
        result.checkpoint["cli"] = run
        result.checkpoint["sha256"] = checkpoint_digest(result.checkpoint, result.settings)


def _check_checkpoint(prev, ck: dict, run: dict, path) -> None:
    """Refuse a checkpoint that was edited (its digest) or that does not fit its own settings
    (a digest recomputed after an edit)."""
    from ..errors import HinfOptError

    if not isinstance(ck.get("sha256"), str):
        raise HinfOptError(f"--resume {path}: the checkpoint carries no digest (written by an "
                           "older hinf-opt, or edited); it cannot be checked, so it is not "
                           "continued: start the run again")
    if ck["sha256"] != checkpoint_digest(ck, prev.settings):
        raise HinfOptError(f"--resume {path}: the checkpoint was changed since the run wrote "
                           "it (its SHA-256 does not match); it is not continued: start the "
                           "run again")
    kind = run["solver"] if run["solver"] in ("ipopt", "bfgs") else "pbil"
    if ck.get("kind") != kind:
        raise HinfOptError(f"--resume {path}: a '{ck.get('kind')}' checkpoint for --solver "
                           f"{run['solver']}; it does not fit its own settings")
    if kind == "pbil":
        polish = run["polish"] if run["polish"] is not None else (
            3 if run["solver"] != "pbil" else 0)
        core = ck.get("core") or {}
        if ck.get("phase") not in ("search", "polish") or (ck.get("phase") == "polish"
                                                            and not polish):
            raise HinfOptError(f"--resume {path}: checkpoint phase '{ck.get('phase')}' does "
                               f"not fit --solver {run['solver']} with polish {polish}")
        if core.get("seed") != run["seed"]:
            raise HinfOptError(f"--resume {path}: the checkpoint's seed {core.get('seed')} is "
                               f"not the run's --seed {run['seed']}")
    if prev.seed is not None and run["seed"] is not None and prev.seed != run["seed"]:
        raise HinfOptError(f"--resume {path}: the result's seed {prev.seed} is not the run's "
                           f"--seed {run['seed']}")


def build_solver(run: dict, case, quiet: bool):
    from ..solvers import BFGS, CMAES, PBIL, DifferentialEvolution, IpoptMultistart
    from ..cases.thesis import thesis_pbil_settings

    progress = not quiet  # on stderr: starts done / generation, best so far
    refine = run.get("refine") or 0
    if run["solver"] == "ipopt":
        more = {k: run[k] for k in ("perturbed", "perturb_rounds") if run.get(k) is not None}
        return IpoptMultistart(starts=run["starts"], seed=run["seed"],
                               processes=run["processes"],
                               polish=run["polish"] if run["polish"] is not None else 0,
                               verbose=not quiet, refine=refine, **more)
    if run["solver"] == "bfgs":  # the exact norm: nothing to refine
        more = {k: run[k] for k in ("perturbed", "perturb_rounds") if run.get(k) is not None}
        return BFGS(starts=run["starts"], seed=run["seed"], processes=run["processes"],
                    verbose=not quiet, **more)
    pb = thesis_pbil_settings(case, run["variant"])
    pop = run["population"] if run["population"] is not None else pb.get("population", 30)
    gens = run["generations"] if run["generations"] is not None else pb.get("generations", 100)
    if run["solver"] in ("pbil", "pbil+ipopt", "pbil+bfgs"):
        polish = run["polish"] if run["polish"] is not None else (
            3 if run["solver"] != "pbil" else 0)
        kw = {k: pb[k] for k in ("bits", "learning_rate", "mutation_prob", "mutation_shift")
              if k in pb}
        if run["solver"] != "pbil":  # the shipped global search (PBIL.hybrid)
            kw["log_search"] = 1e-3
            # None: x0 and as many starts as the polish solver's own default
            kw["polish_starts"] = run.get("polish_starts")
        if run["solver"] == "pbil+bfgs":
            kw["polish_solver"] = "bfgs"
        popts = {"processes": run["processes"]}
        if run["solver"] != "pbil":
            popts.update({k: run[k] for k in ("perturbed", "perturb_rounds")
                          if run.get(k) is not None})
        return PBIL(population=pop, generations=gens, seed=run["seed"], polish=polish,
                    progress=progress, polish_options=popts,
                    refine=refine, **kw)
    budget = run["evaluations"] if run["evaluations"] is not None else pop * gens
    if run["solver"] == "cmaes":
        return CMAES(evaluations=budget, seed=run["seed"], refine=refine)
    return DifferentialEvolution(evaluations=budget, seed=run["seed"], refine=refine)


class _Checkpointer:
    """Called by the solver after every generation / start: rewrites --out with the result so
    far when ``every`` seconds have passed.  A checkpoint that cannot be written is a warning,
    not the end of the run."""

    def __init__(self, out, every, run, protect, force, quiet, model=None):
        self.out, self.every, self.run, self.model = out, every, run, model or {}
        self.protect, self.force, self.quiet = protect, force, quiet
        self.last = time.monotonic()
        self.warned = False
        self.written = 0

    def __call__(self, build):
        from ..errors import HinfOptError

        if time.monotonic() - self.last < self.every:
            return
        try:
            r = build()
            _seal(r, self.run, self.model)
            r.save(self.out, force=self.force, protect=self.protect)
            self.written += 1
        except (HinfOptError, OSError) as exc:
            if not self.warned and not self.quiet:
                print(f"hinf-opt: warning: checkpoint not written ({exc})", file=sys.stderr)
            self.warned = True
        self.last = time.monotonic()


def cmd_tune(args) -> int:
    from .. import cases, interrupts
    from ..errors import HinfOptError, ModelError
    from ..verify.result import json_safe
    from ..io.safeio import OutputLock, locked_by_other, check_output

    run, resume, prev_problem = _run_settings(args)
    out = args.out or args.resume
    if not out:
        raise HinfOptError("tune: --out is required (where to write the result JSON)")
    model = cases.model_path(run["case"])
    digest = _model_digest(model)
    if resume is None:
        if cases._looks_like_path(run["case"]):
            run["case"] = os.path.abspath(run["case"])
        run["model_sha256"] = digest
    elif run.get("model_sha256") != digest:
        raise HinfOptError(f"--resume {args.resume}: the model {model} changed since the run "
                           "started; it cannot be continued")
    protect = [model]
    continuing = bool(args.resume and os.path.exists(out) and os.path.exists(args.resume)
                      and os.path.samefile(out, args.resume))
    check_output(out, force=args.force, protect=protect, allow_resumable=continuing)
    if args.resume and not continuing and locked_by_other(os.path.abspath(args.resume)):
        raise HinfOptError(f"--resume {args.resume}: that run is still going on (its file is "
                           "locked by another hinf-opt process)")
    with OutputLock(out):
        check_output(out, force=args.force, protect=protect, allow_resumable=continuing)
        case, read_digest = cases.load_with_digest(model)
        if read_digest != digest:
            raise HinfOptError(f"the model {model} changed while the run started; start it "
                               "again")
        model_rec = {"name": case.name, "sha256": digest,
                     "path": os.path.abspath(model) if cases._looks_like_path(run["case"])
                     else None}
        kw = {} if run["min_damping"] is None else {"min_damping": run["min_damping"]}
        problem = case.problem(run["variant"], **kw)
        solver = build_solver(run, case, args.quiet)
        if resume is not None:
            if _json(prev_problem) != _json(json_safe(problem.settings())):
                raise HinfOptError(f"--resume {args.resume}: the problem differs from the one "
                                   "the run started on; it cannot be continued")
        if not args.quiet:
            print(f"{'resuming' if resume else 'tuning'} {problem} with {run['solver']}",
                  file=sys.stderr)
        ck = _Checkpointer(out, args.checkpoint_every, run, protect, args.force, args.quiet,
                           model_rec)
        resumable = run["solver"] in RESUMABLE
        with interrupts.handling(sigterm=True):
            try:
                if resumable:
                    try:
                        result = solver.solve(problem, resume=resume, checkpoint=ck)
                    except ModelError as exc:
                        if resume is None or exc.source or not str(exc.field or "").startswith(
                                "checkpoint"):
                            raise
                        raise ModelError(exc.problem, source=args.resume, field=exc.field) \
                            from None
                else:
                    result = solver.solve(problem)
            except KeyboardInterrupt:
                sig = interrupts.last_signal()
                print("hinf-opt: interrupted before any result was available", file=sys.stderr)
                return 128 + (sig or 2)
            _seal(result, run, model_rec)
            with interrupts.deferred():
                code = _save(result, out, args, protect)
            sig = interrupts.last_signal()
    if code:
        return code
    if not args.quiet:
        print(result.summary(), file=sys.stderr)
    d = result.to_dict()
    print(json.dumps({k: d[k] for k in (
        "solver", "status", "objective", "hinf_exact", "min_damping", "feasible",
        "evaluations", "wall_time_s", "seed")}))
    if result.status == "interrupted":
        if result.extra.get("stop_reason") == "worker_died":
            print(f"hinf-opt: error: a worker process died ({result.extra.get('error')}); the "
                  f"finished work is saved in {out}: continue with --resume {out}",
                  file=sys.stderr)
            return 2
        if not args.quiet:
            print(f"hinf-opt: interrupted; the result so far is saved in {out}: continue with "
                  f"--resume {out}", file=sys.stderr)
        return 128 + (sig or 2)
    return 0


def _json(o):
    return None if o is None else json.loads(json.dumps(o))


def _save(result, out, args, protect) -> int:
    """Write the result; if that fails, say so and print the whole result on stdout (the run is
    not lost)."""
    from ..errors import HinfOptError

    try:
        result.save(out, force=args.force, protect=protect)
        return 0
    except (HinfOptError, OSError) as exc:
        print(f"hinf-opt: error: the result could not be saved ({exc}); it follows on stdout",
              file=sys.stderr)
        sys.stdout.write(result.to_json())
        sys.stdout.flush()
        return 2
