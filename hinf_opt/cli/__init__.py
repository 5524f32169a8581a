"""The ``hinf-opt`` command."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys


from .. import cases, config
from ..verify.analysis import format_damp_table
from .args import CASE_HELP, name_arg
from ..errors import HinfOptError

def _json_default(o):
    if isinstance(o, complex):
        return [o.real, o.imag]
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _finite(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def cmd_cases(args) -> int:
    for n in cases.names():
        print(f"{n}\t{cases.title(n)}")
    return 0


def _load_result(path: str):
    from ..verify.result import Result

    if not os.path.exists(path):
        raise HinfOptError(f"{path}: no such result file")
    return Result.load(path)


def _model_of(r) -> dict:
    """What a result file records of the model it was tuned on (``settings.model``: name,
    path or None for a shipped case, SHA-256); {} for a file written before it did."""
    m = (r.settings or {}).get("model")
    return m if isinstance(m, dict) and isinstance(m.get("sha256"), str) else {}


def _check_model(r, path: str, case, digest: str, what: str) -> None:
    """Refuse a result tuned on another case or another model file than ``case``."""
    if r.problem and r.problem != case.name:
        raise HinfOptError(f"{what} {path}: the result was tuned on case '{r.problem}', not "
                           f"'{case.name}'")
    m = _model_of(r)
    if not m:
        print(f"hinf-opt: warning: {path} records no model digest (an older result file); "
              f"it is taken to be of the model of case '{case.name}' by its name alone",
              file=sys.stderr)
        return
    if m["sha256"] != digest:
        where = m.get("path") or f"the shipped case '{m.get('name', r.problem)}'"
        raise HinfOptError(f"{what} {path}: the result was tuned on {where} (model SHA-256 "
                           f"{m['sha256'][:12]}), not on this model file of case "
                           f"'{case.name}' ({case.source}, SHA-256 {digest[:12]}); give the "
                           "model file it was tuned on")


def _verdicts(case, r, variant) -> dict:
    """The result's feasible / certified verdicts recomputed on the case's problem (never
    copied from the file; an edited file is refused)."""
    from ..report import result_verdict

    v = result_verdict(case, r, variant)
    cert = v["certification"]
    return {"feasible": v["feasible"], "certified": v["certified"],
            "certification": cert.get("reason", "") if isinstance(cert, dict) else ""}


def _controller(case, name: str, digest: str):
    """A controller set name of the case, 'none', or a result file (its tuned controllers,
    and the result itself)."""
    if name == "none" or name in case.controllers:
        return name, None
    if name.lower().endswith(".json") or os.sep in name:
        r = _load_result(name)
        _check_model(r, name, case, digest, "--controller")
        if len(r.controllers) != len(case.loops):
            raise HinfOptError(f"--controller {name}: {len(r.controllers)} controller(s) for "
                               f"the {len(case.loops)} loop(s) of case '{case.name}'")
        return r.transfer_functions(), r
    return name, None  # Case.analyse names the known sets


def cmd_analyse(args) -> int:
    case, digest = cases.load_with_digest(args.case)
    controller, res = _controller(case, args.controller, digest)
    variant = args.variant or (res.variant if res is not None else None)
    a = case.analyse(controller, variant)
    if res is not None:
        v = _verdicts(case, res, variant)
        a["result"] = {"solver": res.solver, "objective": res.objective, **v}
    if args.json:
        out = {k: v for k, v in a.items() if k != "eigenvalues"}
        out["controller"] = args.controller
        out["eigenvalues"] = [{"re": r["eigenvalue"].real, "im": r["eigenvalue"].imag,
                               "damping": r["damping"], "frequency": r["frequency"]}
                              for r in a["eigenvalues"]]
        for k in ("hinf_exact", "peak_frequency"):
            out[k] = _finite(out.get(k))
        print(json.dumps(out, indent=1, default=_json_default))
        return 0
    print(f"case {case.name} ({case.title}), controller '{args.controller}', "
          f"variant '{a['variant']}'")
    print(format_damp_table(a["eigenvalues"]))
    print(f"minimum damping (plant + controller states): {a['min_damping']:.4f}")
    print(f"objective (sampled sigma-max on the thesis grid): {a['objective']:.6g}")
    if a["stable"]:
        print(f"exact H-infinity norm: {a['hinf_exact']:.6g} at {a['peak_frequency']:.4g} rad/s;"
              f" within the grid's band {a['band'][0]:.4g}..{a['band'][1]:.4g} rad/s: "
              f"{a['hinf_band']:.6g} at {a['hinf_band_peak_frequency']:.4g} rad/s")
    else:
        print("the closed loop is UNSTABLE: its H-infinity norm is infinite")
    if "result" in a:
        r = a["result"]
        verdict = "certified" if r["certified"] else "NOT certified"
        print(f"result file: {r['solver']}, objective {r['objective']:.6g}; recomputed here: "
              f"{'feasible' if r['feasible'] else 'infeasible'}, {verdict}"
              + (f": {r['certification']}" if r["certification"] else ""))
    return 0


def cmd_report(args) -> int:
    from ..report import write_report

    results = [_load_result(p) for p in args.results]
    if args.case is not None:
        case_ref = args.case
    else:
        models = {json.dumps(_model_of(r), sort_keys=True) for r in results}
        names = {r.problem for r in results}
        if len(names) != 1 or len(models) != 1:
            raise HinfOptError(f"report: the results are of different problems or model files "
                               f"({sorted(names)}); report one case at a time or give --case")
        m = _model_of(results[0])
        case_ref = m.get("path") or m.get("name") or names.pop()
    case, digest = cases.load_with_digest(case_ref)
    for p, r in zip(args.results, results):
        _check_model(r, p, case, digest, "report:")
    variants = {r.variant for r in results}
    variant = args.variant or (variants.pop() if len(variants) == 1 else None)
    floors = {(r.settings.get("problem") or {}).get("min_damping") for r in results}
    kw = {"min_damping": floors.pop()} if len(floors) == 1 else {}
    labels, designs = [], {}
    for p, r in zip(args.results, results):
        lab = r.solver if r.solver not in labels else f"{r.solver} ({os.path.basename(p)})"
        labels.append(lab)
        designs[lab] = r
    rep = write_report(case, designs, args.out, variant=variant, thesis=not args.no_thesis,
                       figures=not args.no_figures, **kw)
    print(rep["markdown"])
    print(rep["html"])
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hinf-opt", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("cases", help="list the shipped cases, one per line (name first)")
    s.set_defaults(func=cmd_cases)
    s = sub.add_parser("analyse", aliases=["analyze"],
                       help="eigenvalue table and thesis objective of a given controller")
    s.add_argument("case", help=CASE_HELP)
    s.add_argument("--controller", default="none",
                   help="thesis controller (set) name, a result file of `hinf-opt tune` "
                        "(RESULT.json: its tuned controllers), or 'none' (default)")
    s.add_argument("--variant", type=name_arg, default=None,
                   help="problem variant (grid/channels)")
    s.add_argument("--json", action="store_true", help="print a JSON object")
    s.set_defaults(func=cmd_analyse)
    s = sub.add_parser("report", help="a Markdown + self-contained HTML design report of "
                                      "result files, with figures, eigenvalue tables and "
                                      "certification verdicts")
    s.add_argument("results", nargs="+", metavar="RESULT.json", help="result files of one case")
    s.add_argument("--out", required=True, help="folder for report.md, report.html, PNGs")
    s.add_argument("--case", default=None, help="the case (default: the results' own); "
                                                + CASE_HELP)
    s.add_argument("--variant", type=name_arg, default=None,
                   help="problem variant (default: the results' own)")
    s.add_argument("--no-thesis", action="store_true", help="leave out the thesis designs")
    s.add_argument("--no-figures", action="store_true", help="tables only")
    s.set_defaults(func=cmd_report)
    try:
        from .tune import add_tune_parser
    except ImportError:  # tuning not available in this build
        pass
    else:
        add_tune_parser(sub)
    from ..bench.cli import add_bench_parser

    add_bench_parser(sub)
    return p


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text or type(exc).__name__


def main(argv=None) -> int:
    """Run the command; a `HinfOptError`, `OSError` or `ValueError` (bad input: JSON errors are
    ValueErrors) prints one line ``hinf-opt: error: ...`` and exits 2.  Anything else is a bug
    and shows its traceback; so does everything with HINF_OPT_DEBUG=1."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        print("hinf-opt: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `hinf-opt cases | head -1`: the reader left
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 1
    except MemoryError as exc:  # a budget or grid too large for this machine
        print(f"hinf-opt: error: out of memory ({_one_line(exc)}); ask for a smaller "
              "population, grid or number of starts", file=sys.stderr)
        return 2
    except (HinfOptError, OSError, ValueError) as exc:
        if config.defaults["debug"]:
            raise
        print(f"hinf-opt: error: {_one_line(exc)}", file=sys.stderr)
        return 2
