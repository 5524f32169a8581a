"""The ``hinf-opt`` command."""

from __future__ import annotations

import argparse
import os
import sys


from .. import config
from .analyse import cmd_analyse, cmd_cases
from .args import CASE_HELP, name_arg
from ..errors import HinfOptError
from .report import cmd_report

# one module per sub-command (analyse: cases and analyse; report; tune; the bench's in
# hinf_opt.bench.cli), the result-file helpers they share in results, argument types in args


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
