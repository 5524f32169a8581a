"""``hinf-opt report``: a design report (Markdown and self-contained HTML) of result files of one
case."""

from __future__ import annotations

import json
import os

from .. import cases
from ..errors import HinfOptError
from .results import check_model, load_result, model_of


def cmd_report(args) -> int:
    from ..report import write_report

    results = [load_result(p) for p in args.results]
    if args.case is not None:
        case_ref = args.case
    else:
        models = {json.dumps(model_of(r), sort_keys=True) for r in results}
        names = {r.problem for r in results}
        if len(names) != 1 or len(models) != 1:
            raise HinfOptError(f"report: the results are of different problems or model files "
                               f"({sorted(names)}); report one case at a time or give --case")
        m = model_of(results[0])
        case_ref = m.get("path") or m.get("name") or names.pop()
    case, digest = cases.load_with_digest(case_ref)
    for p, r in zip(args.results, results):
        check_model(r, p, case, digest, "report:")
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
