"""What the ``hinf-opt`` sub-commands share about result files: loading one, the model it was
tuned on (refused when it is another), its verdicts recomputed on the case, a controller given
as a set name or a result file, and JSON output of numbers."""

from __future__ import annotations

import math
import os
import sys

from ..errors import HinfOptError


def json_default(o):
    if isinstance(o, complex):
        return [o.real, o.imag]
    if hasattr(o, "tolist"):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def finite(x):
    return None if x is None or (isinstance(x, float) and not math.isfinite(x)) else x


def load_result(path: str):
    from ..verify.result import Result

    if not os.path.exists(path):
        raise HinfOptError(f"{path}: no such result file")
    return Result.load(path)


def model_of(r) -> dict:
    """What a result file records of the model it was tuned on (``settings.model``: name,
    path or None for a shipped case, SHA-256); {} for a file written before it did."""
    m = (r.settings or {}).get("model")
    return m if isinstance(m, dict) and isinstance(m.get("sha256"), str) else {}


def check_model(r, path: str, case, digest: str, what: str) -> None:
    """Refuse a result tuned on another case or another model file than ``case``."""
    if r.problem and r.problem != case.name:
        raise HinfOptError(f"{what} {path}: the result was tuned on case '{r.problem}', not "
                           f"'{case.name}'")
    m = model_of(r)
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


def verdicts(case, r, variant) -> dict:
    """The result's feasible / certified verdicts recomputed on the case's problem (never
    copied from the file; an edited file is refused)."""
    from ..report import result_verdict

    v = result_verdict(case, r, variant)
    cert = v["certification"]
    return {"feasible": v["feasible"], "certified": v["certified"],
            "certification": cert.get("reason", "") if isinstance(cert, dict) else ""}


def controller_of(case, name: str, digest: str):
    """A controller set name of the case, 'none', or a result file (its tuned controllers,
    and the result itself)."""
    if name == "none" or name in case.controllers:
        return name, None
    if name.lower().endswith(".json") or os.sep in name:
        r = load_result(name)
        check_model(r, name, case, digest, "--controller")
        if len(r.controllers) != len(case.loops):
            raise HinfOptError(f"--controller {name}: {len(r.controllers)} controller(s) for "
                               f"the {len(case.loops)} loop(s) of case '{case.name}'")
        return r.transfer_functions(), r
    return name, None  # Case.analyse names the known sets
