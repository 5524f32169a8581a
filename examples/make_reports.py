"""The example design reports in examples/reports/: the thesis designs against ours on the
thesis settings of SMIB (App. D) and the 3-machine system (App. F, damping floor 0.202), with
the classical lead-lag PSS of App. A as a reference (the verified full-order H-infinity level is
shown where it means something: both channels here vanish with no controller, so it is 0).

    python examples/make_reports.py [--out examples/reports]

Ours: the IPOPT multistart (24 starts) and PBIL.hybrid, both with grid refinement (`refine=3`),
seed 1.  The results are saved beside the reports (`<case>/<solver>.json`), so
`hinf-opt report examples/reports/smib/*.json --out DIR` redraws them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import hinf_opt as ho
from hinf_opt.cases.reference import lead_lag_pss
from hinf_opt.cases.bounds import full_order_bound
from hinf_opt.report import write_report

SETTINGS = {"smib": ("thesis", None), "wscc_3m9b": ("constrained", 0.202)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "reports"))
    ap.add_argument("--cases", default="smib,wscc_3m9b")
    args = ap.parse_args(argv)
    for name in args.cases.split(","):
        variant, zmin = SETTINGS[name]
        case = ho.cases.load(name)
        kw = {} if zmin is None else {"min_damping": zmin}
        prob = case.problem(variant, **kw)
        out = Path(args.out) / name
        out.mkdir(parents=True, exist_ok=True)
        runs = {}
        for label, solver in (("ipopt", ho.IpoptMultistart(starts=24, seed=1, refine=3)),
                              ("pbil.hybrid", ho.PBIL.hybrid(seed=1, refine=3,
                                                             progress=False,
                                                             polish_starts=0))):
            r = solver.solve(prob)
            r.save(out / f"{label}.json")
            runs[f"ours: {label}"] = r
            print(r.summary(), file=sys.stderr)
        (num, den), info = lead_lag_pss(case, case.loops[0].name, target_damping=0.3)
        designs = {**runs, "lead-lag (App. A)": [(num, den)]}
        bound = None
        if case.analyse("none", variant)["objective"] > 0:
            # (the thesis' SMIB/3M9B channels vanish with no controller: their full-order
            # level is 0, and only the damping floor makes the problem meaningful)
            try:
                bound = full_order_bound(case, case.channels(variant))
            except ho.HinfOptError as exc:
                print(f"{name}: no full-order bound ({exc})", file=sys.stderr)
        rep = write_report(case, designs, out, variant=variant, thesis=True, bound=bound,
                           min_damping=prob.constraints.damping[0].zeta,
                           title=f"{case.title}: thesis designs vs ours")
        print(f"{name}: {rep['markdown']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
