"""Recompute the verdicts of finished benchmark runs from their designs, without rerunning them.

Every record of ``runs.jsonl`` holds its final design (``theta``).  `reverdict` rebuilds each
problem once, evaluates the design with this version's checks (`Problem.report`: the sampled
objective, the constraint violation, the exact closed loop's stability and norms, the
certification) and replaces the record's ``objective``, ``feasible``, ``certified``,
``hinf_exact``, ``min_damping`` and ``violation`` where they changed (numbers by more than
`SAME_REL` relative); an IPOPT status that claims feasibility
("feasible_stalled", ...) for a design the verdict finds infeasible becomes "infeasible".
Everything the optimiser produced (theta, trace, evaluations, times) is kept as it is: the
trace records the solver's own best feasible objective as it went, which no verdict changes.
A record whose verdict changed gets ``"reverdict": {field: old value}``.

``hinf-opt bench --out DIR --reverdict`` does this to DIR/runs.jsonl (rewritten atomically,
under the folder's lock) and writes the report from the result.
"""

from __future__ import annotations

import json
import math
import stat

from . import problems as P

__all__ = ["reverdict", "reverdict_file", "VERDICT_FIELDS"]

VERDICT_FIELDS = ("objective", "feasible", "certified", "hinf_exact", "min_damping",
                  "violation")


#: numbers that moved less than this (relative) are kept as stored: ab13dd's own accuracy on
#: the realisations of different versions (1e-8 seen), far below any verdict's tolerance
SAME_REL = 1e-7


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(
            a, bool) and not isinstance(b, bool):
        return a == b or abs(a - b) <= SAME_REL * max(abs(a), abs(b))
    return a == b


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None  # the runs file's convention (JSON has no inf)
    return v


def reverdict(records, *, problems: dict | None = None) -> tuple[list[dict], dict]:
    """The records with their verdicts recomputed (see the module docstring) and a summary
    ``{"runs", "recomputed", "changed", "skipped": [(problem, reason)], "flips": {...}}``."""
    problems = {} if problems is None else problems
    out, changed, skipped, flips, done = [], 0, [], {}, 0
    for rec in records:
        theta = rec.get("theta")
        if rec.get("status") == "error" or not isinstance(theta, list) or not theta:
            out.append(rec)
            continue
        name = rec.get("problem")
        key = name if rec.get("gain_bound") is None else (name, rec["gain_bound"])
        if key not in problems:
            try:
                problems[key] = P.build(name, rec.get("gain_bound"))
            except Exception as exc:  # noqa: BLE001 - a problem that no longer builds
                problems[key] = exc
        prob = problems[key]
        if isinstance(prob, Exception):
            skipped.append((name, f"{type(prob).__name__}: {prob}"))
            out.append(rec)
            continue
        try:
            rep = prob.report(theta)
        except Exception as exc:  # noqa: BLE001 - e.g. a design outside today's bounds
            skipped.append((name, f"{type(exc).__name__}: {exc}"))
            out.append(rec)
            continue
        done += 1
        new = dict(rec)
        for k in VERDICT_FIELDS:
            v = _clean(bool(rep[k]) if k in ("feasible", "certified") else float(rep[k]))
            if not _same(rec.get(k), v):
                new[k] = v
        status = rec.get("status")
        if not new["feasible"] and isinstance(status, str) and status.startswith("feasible_"):
            new["status"] = "infeasible"
        old = {k: rec.get(k) for k in (*VERDICT_FIELDS, "status") if not _same(rec.get(k),
                                                                                 new.get(k))}
        if old:
            changed += 1
            new["reverdict"] = {**rec.get("reverdict", {}), **old}
            key = (name, bool(rec.get("feasible")), bool(new["feasible"]))
            flips[key] = flips.get(key, 0) + 1
        out.append(new)
    return out, {"runs": len(records), "recomputed": done, "changed": changed,
                 "skipped": skipped, "flips": flips}


def reverdict_file(folder) -> tuple[list[dict], dict]:
    """`reverdict` every record of a bench folder's runs file (``folder``: the `OutputFolder`
    `hinf-opt bench` opened and locked) and rewrite it atomically through the folder (never
    through a symbolic link; a file that is not a runs file of ours is refused, and left as it
    is)."""
    from .runner import RUNS, BenchOutputError, RunStore
    from .tasks import nonfinite_to_none

    path = folder.path / RUNS
    st = folder.entry(RUNS)
    if st is None or not stat.S_ISREG(st.st_mode):
        raise BenchOutputError(f"{path}: not a runs file of hinf-opt bench (missing, or not a "
                               "regular file)")
    try:
        records = RunStore(path, folder).load(repair=False, latest=False)
    except ValueError as exc:
        raise BenchOutputError(f"not a runs file of hinf-opt bench: {exc}") from None
    if not records:
        raise BenchOutputError(f"{path}: not a runs file of hinf-opt bench (no run record)")
    new, summary = reverdict(records)
    if summary["changed"]:
        text = "".join(json.dumps(nonfinite_to_none(r), separators=(",", ":")) + "\n" for r in new)
        folder.write(RUNS, text)
    return new, summary
