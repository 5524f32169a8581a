"""``hinf-opt cases`` and ``hinf-opt analyse``: the shipped cases, and the closed loop of a case
with a named controller set or a tuned result (eigenvalue table, objective, exact norms, the
result's verdicts recomputed)."""

from __future__ import annotations

import json

from .. import cases
from ..verify.analysis import format_damp_table
from .results import controller_of, finite, json_default, verdicts


def cmd_cases(args) -> int:
    for n in cases.names():
        print(f"{n}\t{cases.title(n)}")
    return 0


def cmd_analyse(args) -> int:
    case, digest = cases.load_with_digest(args.case)
    controller, res = controller_of(case, args.controller, digest)
    variant = args.variant or (res.variant if res is not None else None)
    a = case.analyse(controller, variant)
    if res is not None:
        v = verdicts(case, res, variant)
        a["result"] = {"solver": res.solver, "objective": res.objective, **v}
    if args.json:
        out = {k: v for k, v in a.items() if k != "eigenvalues"}
        out["controller"] = args.controller
        out["eigenvalues"] = [{"re": r["eigenvalue"].real, "im": r["eigenvalue"].imag,
                               "damping": r["damping"], "frequency": r["frequency"]}
                              for r in a["eigenvalues"]]
        for k in ("hinf_exact", "peak_frequency"):
            out[k] = finite(out.get(k))
        print(json.dumps(out, indent=1, default=json_default))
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
