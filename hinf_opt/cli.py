"""The ``hinf-opt`` command."""

from __future__ import annotations

import argparse
import json
import math
import sys

from . import cases
from .analysis import format_damp_table
from .errors import HinfOptError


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


def cmd_analyse(args) -> int:
    case = cases.load(args.case)
    a = case.analyse(args.controller, args.variant)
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
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hinf-opt", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("cases", help="list the shipped cases, one per line (name first)")
    s.set_defaults(func=cmd_cases)
    s = sub.add_parser("analyse", aliases=["analyze"],
                       help="eigenvalue table and thesis objective of a given controller")
    s.add_argument("case", help="case name or path to a model file")
    s.add_argument("--controller", default="none",
                   help="thesis controller (set) name, or 'none' (default)")
    s.add_argument("--variant", default=None, help="problem variant (grid/channels)")
    s.add_argument("--json", action="store_true", help="print a JSON object")
    s.set_defaults(func=cmd_analyse)
    try:
        from .cli_tune import add_tune_parser
    except ImportError:  # tuning not available in this build
        pass
    else:
        add_tune_parser(sub)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (HinfOptError, FileNotFoundError) as exc:
        print(f"hinf-opt: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("hinf-opt: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
