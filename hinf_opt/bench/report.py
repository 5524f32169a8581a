"""The benchmark report: Markdown + self-contained HTML (figures inlined) + PNG figures.

``write_report(records, out)`` writes ``out/report.md``, ``out/report.html``,
``out/figures/*.png`` and ``out/summary.json`` (the tables as data).
"""

from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import math
from collections import defaultdict

import numpy as np

from . import metrics as M
from .figures import (COLORS, FAMILY_TITLES, LABELS, families_of, fig_ecdf, fig_family_ecdf,
                      fig_objectives, fig_sweep, fig_wall, solvers_in)

__all__ = ["write_report", "COLORS", "LABELS"]



# ------------------------------------------------------------------------------------------------
def _fmt(v, digits=4):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}"


def _secs(v):
    """Seconds with their unit where finite ("inf" and "-" alone)."""
    t = _fmt(v, 3)
    return t + " s" if v is not None and math.isfinite(float(v)) else t


def _pct(v):
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.0f} %"


class _Doc:
    """Blocks rendered to Markdown and to HTML."""

    def __init__(self):
        self.blocks: list[tuple] = []

    def h(self, level, text):
        self.blocks.append(("h", level, text))

    def p(self, text):
        self.blocks.append(("p", text))

    def table(self, header, rows):
        self.blocks.append(("table", header, rows))

    def img(self, path, caption):
        self.blocks.append(("img", path, caption))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            if b[0] == "h":
                out.append("#" * b[1] + " " + b[2])
            elif b[0] == "p":
                out.append(b[1])
            elif b[0] == "table":
                out.append("| " + " | ".join(b[1]) + " |")
                out.append("|" + "|".join("---" for _ in b[1]) + "|")
                out.extend("| " + " | ".join(str(c) for c in r) + " |" for r in b[2])
            elif b[0] == "img":
                out.append(f"![{b[2]}]({b[1]})\n\n*{b[2]}*")
            out.append("")
        return "\n".join(out)

    def html(self, pngs: dict, title: str) -> str:
        def inline(t):  # `code` and **bold** only
            t = html.escape(t)
            parts = t.split("`")
            t = "".join(f"<code>{s}</code>" if i % 2 else s for i, s in enumerate(parts))
            parts = t.split("**")
            return "".join(f"<b>{s}</b>" if i % 2 else s for i, s in enumerate(parts))

        body = []
        for b in self.blocks:
            if b[0] == "h":
                body.append(f"<h{b[1]}>{inline(b[2])}</h{b[1]}>")
            elif b[0] == "p":
                paras = b[1].split("\n")
                if all(s.startswith("- ") for s in paras if s.strip()):
                    body.append("<ul>" + "".join(f"<li>{inline(s[2:])}</li>" for s in paras
                                                 if s.strip()) + "</ul>")
                else:
                    body.append(f"<p>{inline(' '.join(paras))}</p>")
            elif b[0] == "table":
                head = "".join(f"<th>{inline(c)}</th>" for c in b[1])
                rows = "".join("<tr>" + "".join(f"<td>{inline(str(c))}</td>" for c in r) +
                               "</tr>" for r in b[2])
                body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody>"
                            "</table>")
            elif b[0] == "img":
                data = base64.b64encode(pngs[b[1]].getvalue()).decode()
                body.append(f'<figure><img src="data:image/png;base64,{data}" '
                            f'alt="{html.escape(b[2])}"><figcaption>{inline(b[2])}'
                            "</figcaption></figure>")
        css = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;"
               "line-height:1.4}table{border-collapse:collapse;margin:1em 0;font-size:90%}"
               "td,th{border:1px solid #bbb;padding:3px 7px;text-align:right}"
               "th{background:#eee}td:first-child,td:nth-child(2){text-align:left}"
               "img{max-width:100%}figure{margin:1.5em 0}figcaption{font-style:italic;"
               "font-size:90%}code{background:#f4f4f4;padding:0 2px}")
        return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
                f"</title><style>{css}</style></head><body>{''.join(body)}</body></html>\n")


# ------------------------------------------------------------------------------------------------
def write_report(records, out, *, references=None, planned: int | None = None,
                 quick: bool = False, notes: list[str] | None = None,
                 title="Benchmark: IPOPT multistart (SQP) and BFGS vs PBIL, CMA-ES, DE and the PBIL "
                       "hybrids"
                 ) -> dict:
    """Write the report of ``records`` under ``out``; return the paths.  ``references``
    (``{problem: [reference dicts]}``) defaults to `problems.references` of every thesis
    problem; ``planned`` is the number of runs the sweep was to make (to say what is left)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from . import problems as P

    from .runner import REPORT_MARK, OutputFolder, check_targets, lock_out_dir, open_out_dir

    if isinstance(out, OutputFolder):  # opened (and locked) by the caller
        return _write_report(plt, P, out, records, references, planned, quick, notes, title,
                             REPORT_MARK, check_targets)
    with open_out_dir(out) as folder:
        lock = lock_out_dir(folder)
        try:
            return _write_report(plt, P, folder, records, references, planned, quick, notes,
                                 title, REPORT_MARK, check_targets)
        finally:
            lock.release()


def _scale_text(sc) -> str:
    return "as planned" if sc is None else f"{sc:g}"


def _labelled(records) -> list[dict]:
    """Runs with a gain bound of their own are another problem: ``name [gains +-G]``."""
    out = []
    for r in records:
        gb = r.get("gain_bound")
        out.append(r if gb is None else {**r, "problem": f"{r['problem']} [gains +-{gb:g}]",
                                         "base_problem": r["problem"]})
    return out


def _bounds_text(b) -> tuple[str, str]:
    if not b:
        return "-", "-"
    lo, hi = b["lower"], b["upper"]
    return ((_fmt(lo[0]) if lo[0] == lo[1] else f"{_fmt(lo[0])} .. {_fmt(lo[1])}"),
            (_fmt(hi[0]) if hi[0] == hi[1] else f"{_fmt(hi[0])} .. {_fmt(hi[1])}"))


def _budget_rows(P, records, solvers) -> list[dict]:
    """Per problem: family, parameters, budgets (evaluations, one per budget scale), runs (and
    runs per solver), gain bound, the parameter bounds summary (from the runs' records, else
    from the problem built here)."""
    out = []
    by = defaultdict(list)
    for r in records:
        by[r["problem"]].append(r)
    for prob, runs in by.items():
        base = runs[0].get("base_problem", prob)
        gb = runs[0].get("gain_bound")
        b = next((r["bounds"] for r in runs if isinstance(r.get("bounds"), dict)), None)
        if b is None:
            try:
                b = P.bounds_summary(P.build(base, gb))
            except Exception:  # noqa: BLE001 - a problem that no longer builds: unknown
                b = None
        per = defaultdict(int)
        for r in runs:
            per[r["solver"]] += 1
        budgets = sorted({int(r.get("budget") or 0) for r in runs})
        out.append({"problem": prob, "family": runs[0].get("family", prob.split("/")[0]),
                    "n_params": (b or {}).get("n_params") or runs[0].get("n_params"),
                    "budgets": budgets, "runs": len(runs),
                    "runs_per_solver": {s: per[s] for s in solvers if per[s]},
                    "gain_bound": gb, "bounds": b})
    return out


def _write_report(plt, P, folder, records, references, planned, quick, notes, title, mark,
                  check_targets):
    import io

    check_targets(folder)  # a planted link is refused before the figures are drawn
    out = folder.path
    pngs: dict[str, io.BytesIO] = {}

    class _Figs:  # figures/NAME.png -> the PNG's bytes, written at the end with the rest
        def __truediv__(self, name):
            return pngs.setdefault(f"figures/{name}", io.BytesIO())

    figs = _Figs()
    records = _labelled([r for r in records if r.get("status") != "error"]) + \
        [r for r in records if r.get("status") == "error"]
    solvers = solvers_in(records)
    # a budget sweep: the targets (f*) over every budget; the main tables and figures at the
    # default budgets (scale 1) where the sweep has them, else at its largest scale
    scales = sorted({r.get("budget_scale") for r in records},
                    key=lambda v: (v is None, v or 0))
    numeric = [sc for sc in scales if sc is not None]
    main = scales[0] if len(scales) == 1 else (1.0 if 1.0 in numeric else
                                               (max(numeric) if numeric else None))
    fstars = M.best_known_by_problem(records)
    all_records = records
    if len(scales) > 1:
        records = [r for r in records if r.get("budget_scale") == main]
    fams = families_of(records)
    rows = M.summary_rows(records, fstars=fstars)
    frows = M.family_rows(records, 0.01, fstars=fstars)
    frows5 = {(r["family"], r["solver"]): r for r in M.family_rows(records, 0.05, fstars=fstars)}
    if references is None:
        references = {}
        for prob, base in dict.fromkeys((r["problem"], r.get("base_problem", r["problem"]))
                                        for r in all_records):
            try:
                references[prob] = P.references(base)
            except Exception as exc:  # a reference that cannot be computed is reported
                references[prob] = [{"kind": "error", "name": str(exc)}]

    doc = _Doc()
    doc.h(1, title)
    n_probs = len({r["problem"] for r in all_records})
    seeds = sorted({r["seed"] for r in all_records})
    doc.p(f"Generated {_dt.datetime.now(_dt.timezone.utc):%Y-%m-%d %H:%M} UTC from "
          f"{len(all_records)} runs: {n_probs} problems, solvers {', '.join(solvers)}, seeds "
          f"{_seed_text(seeds)}"
          + (f", budget scale{'s' if len(scales) > 1 else ''} "
             f"{', '.join(_scale_text(sc) for sc in scales)}"
             if len(scales) > 1 or main is not None else "") + "."
          + (f" The sweep planned {planned} runs; "
             f"{planned - len(all_records)} are not done yet (the sweep "
             "resumes where it stopped)." if planned else "")
          + (" This is a `--quick` smoke run: budgets and seeds are far too small for "
             "conclusions." if quick else "")
          + (f" A budget sweep: the tables and figures below are at budget scale "
             f"{_scale_text(main)}, the section 'Budget sweep' compares the scales; the "
             "targets (f*) are over every scale's runs." if len(scales) > 1 else ""))
    n_untimed = M.untimed([r for r in all_records if r.get("status") != "error"])
    if n_untimed:
        doc.p(f"{n_untimed} of {len(all_records)} runs have no CPU seconds (records of an older "
              "version: their trace has evaluations only): they are left out of the ECDFs over "
              "seconds and of every ERT in seconds, and counted everywhere else.")
    doc.h(2, "How to read it")
    doc.p("- Every solver gets the same budget of objective evaluations on a problem (the budget "
          "table below). One "
          "evaluation = the sampled objective and the constraints at one point: one row of a "
          "population (PBIL, CMA-ES, DE), one call of IPOPT's constraint function or of its "
          "Jacobian, or of every objective row (the active-set check at each IPOPT iterate); the "
          "epigraph objective and its gradient are free. A Jacobian thus counts "
          "as one evaluation: at equal evaluations IPOPT gets its derivatives for nothing; the "
          "seconds show what they cost.\n"
          "- Two currencies: evaluations, and CPU seconds of one worker (`time.process_time` of "
          "the worker process from the run's start, one run per process; the problem's build is "
          "not counted). Each trace point carries both, so every ECDF and ERT comes in both.\n"
          "- `ipopt`: seeded Sobol starts (not the problem's x0) one after another until the "
          "budget is spent (each start stopped before it passes what is left; a start that would "
          "overshoot is dropped). `pbil`: the thesis PBIL (the case's settings where the thesis "
          "gives them, else population 30, 22 bits), generations = budget / population. "
          "`pbil+ipopt`: `PBIL.hybrid` (log-uniform search of positive parameters) with 60 % of "
          "the budget, then the IPOPT polish of its best 3 candidates with the rest. `bfgs`: "
          "seeded Sobol starts like `ipopt`, each a BFGS-SQP run on the exact norm (one "
          "evaluation = one call of the exact oracle, with all its gradients); `pbil+bfgs`: "
          "`pbil+ipopt` with the BFGS polish. `cmaes` "
          "(IPOP restarts, seeded random start) and `de` (scipy): `evaluations=budget`.\n"
          "- f* (best known) = the lowest objective over all solvers, seeds and budgets among "
          "runs whose "
          "design is **certified** (feasible, and the sampled objective agrees with the exact "
          "H-infinity norm); where no run is certified, the lowest feasible objective (the "
          "tables say which). Targets: f* (1 + 1 %) and f* (1 + 5 %).\n"
          "- success = the run's best feasible objective reaches the target within the budget; "
          "ERT (COCO's aRT) = evaluations (or CPU seconds) spent by all runs until success (or "
          "their whole budget when they fail) / successes; inf when no run succeeds. The trace "
          "of a population method has a point per evaluation; IPOPT's and BFGS's have one at "
          "the end of each start (their iterates inside a start need not be feasible), so their "
          "ERT counts whole starts, and a hybrid's polish counts as one block at its end.\n"
          "- best / median / worst: the final objective over seeds, an infeasible run counting "
          "as inf.")
    for n in notes or []:
        doc.p(n)

    brows = _budget_rows(P, all_records, solvers)
    doc.h(2, "Budgets and parameter bounds")
    btab = []
    for b in brows:
        lo, hi = _bounds_text(b["bounds"])
        btab.append([b["problem"], b["family"], _fmt(b["n_params"]),
                     " / ".join(str(v) for v in b["budgets"]), b["runs"],
                     ", ".join(f"{s} {n}" for s, n in b["runs_per_solver"].items()),
                     lo, hi])
    doc.table(["problem", "family", "parameters", "budget (evaluations per run)", "runs",
               "runs per solver", "lower bounds (min .. max)", "upper bounds (min .. max)"],
              btab)
    doc.p("Default budgets: a thesis case gets the thesis' own PBIL budget (population x "
          "generations: 3M9B 3000, Eskom 6400, ch. 3 9000; SMIB 3000), a generated instance or "
          f"COMPleib file {P.BUDGET_PER_PARAMETER} evaluations per parameter; `--budget-scale` "
          "multiplies them (several budgets per problem: a budget sweep), `--budget` replaces "
          "them. Bounds: every parameter is searched in [lower, upper]; the static gains of the "
          "SOF instances keep `random_sof`'s own bound (max(10, ceil(5 max |K0|)) for its known "
          f"stabilising gain K0) and COMPleib gains +-{P.COMPLEIB_GAIN_BOUND:g} unless "
          "`--gain-bound G` sets +-G (a problem run with its own gain bound is listed as "
          "`name [gains +-G]`); the thesis cases and power systems keep their own bounds. A "
          "design on a bound is a hint that the bound, not the problem, limits it.")

    doc.h(2, "Headline: success rate and ERT at the 1 % target, per family and solver")
    doc.table(["family", "solver", "problems", "runs", "success 1 %", "ERT 1 % (evals)",
               "ERT 1 % (CPU s)", "ERT 1 % / budget", "solved problems", "success 5 %"],
              [[r["family"], r["solver"], r["problems"], r["runs"], _pct(r["success"]),
                _fmt(r["ert"], 3), _fmt(r["ert_s"], 3), _fmt(r["ert_budget_fraction"], 2),
                f"{r['solved_problems']}/{r['problems']}",
                _pct(frows5[(r["family"], r["solver"])]["success"])]
               for r in sorted(frows, key=lambda r: (list(fams).index(r["family"])
                                                     if r["family"] in fams else 9,
                                                     solvers.index(r["solver"])))])
    doc.p("Pooled over the family's problems (each problem's own f* and budget): success = all "
          "successful runs / all runs; ERT = all evaluations spent / all successes; ERT in CPU "
          "seconds = all CPU seconds spent (to the success, or the whole run) / all successes, "
          "over the runs that have seconds; ERT / budget pools each run's evaluations divided "
          "by its problem's budget."
          + (f" Budget scale {_scale_text(main)}." if len(scales) > 1 else ""))
    doc.h(2, "Who wins where (1 % target)")
    win = []
    for prob in dict.fromkeys(r["problem"] for r in rows):
        mine = [r for r in rows if r["problem"] == prob]
        rank = sorted(mine, key=lambda r: (-(r["success_0.01"] or 0), r["ert_0.01"],
                                           r["median"]))
        a = rank[0]
        b = rank[1] if len(rank) > 1 else None
        win.append([prob, a["runs"], f"{a['solver']} ({_pct(a['success_0.01'])}, ERT "
                    f"{_fmt(a['ert_0.01'], 3)}, {_fmt(a['ert_s_0.01'], 3)} s)",
                    "-" if b is None else f"{b['solver']} ({_pct(b['success_0.01'])}, ERT "
                    f"{_fmt(b['ert_0.01'], 3)}, {_fmt(b['ert_s_0.01'], 3)} s)",
                    ", ".join(f"{r['solver']} {_pct(r['success_0.01'])}" for r in mine)])
    doc.table(["problem", "runs per solver", "best (success, ERT evals, ERT s)", "second",
               "all"], win)
    doc.p("Ranked by success rate at the 1 % target, then ERT in evaluations, then median "
          "objective.")
    fig_family_ecdf(plt, fams, figs / "ecdf_families.png", solvers, fstars=fstars)
    doc.img("figures/ecdf_families.png", "Runtime ECDFs aggregated over each family: the "
            "fraction of (problem, run, target) triples reached against the fraction of the "
            "budget spent (log scale); higher and further left is better.")
    fig_family_ecdf(plt, fams, figs / "ecdf_families_seconds.png", solvers,
                     currency="seconds", fstars=fstars)
    doc.img("figures/ecdf_families_seconds.png", "Runtime ECDFs aggregated over each family "
            "against CPU seconds of one worker (log scale): what a user waits for; higher and "
            "further left is better.")

    sweep_rows = []
    if len(scales) > 1:
        doc.h(2, "Budget sweep: how the ranking changes with the budget")
        for sc in scales:
            at = [r for r in all_records if r.get("budget_scale") == sc]
            for fr in M.family_rows(at, 0.01, fstars=fstars):
                sweep_rows.append({**fr, "budget_scale": sc})
        fam_order = list(families_of(all_records))
        tab, ranks = [], []
        cell = {(r["family"], r["solver"], r["budget_scale"]): r for r in sweep_rows}
        for fam in fam_order:
            for s in solvers:
                got = [cell.get((fam, s, sc)) for sc in scales]
                if not any(got):
                    continue
                tab.append([fam, s] + ["-" if r is None else
                                       f"{_pct(r['success'])}, {_fmt(r['ert'], 3)}, "
                                       f"{_secs(r['ert_s'])} ({r['runs']})" for r in got])
            for sc in scales:
                here = [r for r in sweep_rows if r["family"] == fam and r["budget_scale"] == sc]
                if not here:
                    continue
                won = sorted((r for r in here if r["success"]),
                             key=lambda r: (-r["success"], r["ert_s"]
                                            if not math.isnan(r["ert_s"]) else r["ert"]))
                none = [r["solver"] for r in sorted(here, key=lambda r: solvers.index(r["solver"]))
                        if not r["success"]]
                ranks.append([fam, _scale_text(sc),
                              " > ".join(f"{r['solver']} ({_pct(r['success'])}, "
                                         f"{_secs(r['ert_s'])})" for r in won) or "-",
                              ", ".join(none) or "-"])
        doc.table(["family", "solver"] + [f"scale {_scale_text(sc)}: success 1 %, ERT evals, "
                                          "ERT CPU s (runs)" for sc in scales], tab)
        doc.table(["family", "budget scale", "ranking (success at 1 %, then ERT in CPU s)",
                   "no success"], ranks)
        fig_sweep(plt, sweep_rows, fam_order, scales, figs / "budget_sweep.png", solvers)
        doc.img("figures/budget_sweep.png", "Pooled success at the 1 % target per family "
                "against the budget scale (the same targets at every scale).")

    for fam, recs in fams.items():
        doc.h(2, FAMILY_TITLES.get(fam, fam))
        frows_p = [r for r in rows if r["family"] == fam]
        table = []
        for r in frows_p:
            table.append([r["problem"], r["solver"], r["runs"], _pct(r["feasible_rate"]),
                          _pct(r["certified_rate"]), _fmt(r["best"]), _fmt(r["median"]),
                          _fmt(r["worst"]), _pct(r["success_0.01"]), _fmt(r["ert_0.01"], 3),
                          _fmt(r["ert_s_0.01"], 3), _pct(r["success_0.05"]),
                          _fmt(r["ert_0.05"], 3), _fmt(r["median_cpu_s"], 3),
                          _fmt(r["median_wall_s"], 3)])
        doc.table(["problem", "solver", "runs", "feasible", "certified", "best", "median",
                   "worst", "success 1 %", "ERT 1 %", "ERT 1 % (s)", "success 5 %", "ERT 5 %",
                   "CPU s (median)", "wall s (median)"], table)
        probs = list(dict.fromkeys(r["problem"] for r in frows_p))
        info = []
        for prob in probs:
            r0 = next(r for r in frows_p if r["problem"] == prob)
            refs = references.get(prob, [])
            ref_txt = "; ".join(
                f"{x['name']}: {_fmt(x.get('objective'))}"
                + (f" (min damping {_fmt(x['min_damping'], 3)}"
                   + (", below the floor" if x.get("meets_floor") is False else "") + ")"
                   if x.get("min_damping") is not None else "")
                for x in refs if x.get("objective") is not None) or "-"
            info.append([prob, r0["n_params"], r0["budget"], _fmt(r0["fstar"], 6),
                         r0["fstar_source"], ref_txt])
        doc.table(["problem", "parameters", "budget", "f*", "f* from", "reference designs "
                   "(objective on the variant's grid)"], info)
        ftag = fam.replace("/", "_")
        fig_objectives(plt, fam, recs, references, figs / f"objectives_{ftag}.png", solvers,
                        fstars=fstars)
        doc.img(f"figures/objectives_{ftag}.png",
                f"{FAMILY_TITLES.get(fam, fam)}: final objective of every run relative to f*.")
        fig_ecdf(plt, fam, recs, figs / f"ecdf_{ftag}.png", solvers, fstars=fstars)
        doc.img(f"figures/ecdf_{ftag}.png",
                f"{FAMILY_TITLES.get(fam, fam)}: runtime ECDF per problem (fraction of (run, "
                "target) pairs reached against evaluations, log scale).")
        fig_ecdf(plt, fam, recs, figs / f"ecdf_seconds_{ftag}.png", solvers,
                  currency="seconds", fstars=fstars)
        doc.img(f"figures/ecdf_seconds_{ftag}.png",
                f"{FAMILY_TITLES.get(fam, fam)}: runtime ECDF per problem against CPU seconds "
                "of one worker (log scale).")

    doc.h(2, "Wall time")
    fig_wall(plt, rows, figs / "wall_time.png", solvers)
    doc.img("figures/wall_time.png", "Median wall time per run at equal evaluation budgets.")
    errs = [r for r in all_records if r.get("status") == "error"]
    if errs:
        doc.h(2, "Runs that failed")
        doc.table(["problem", "solver", "seed", "error"],
                  [[r["problem"], r["solver"], r["seed"], r.get("error", "")[:200]]
                   for r in errs])

    md = mark + "\n" + doc.markdown()
    page = doc.html(pngs, title).replace("<!DOCTYPE html>", "<!DOCTYPE html>" + mark, 1)
    summary = json.dumps({"problems": _clean(rows), "families": _clean(frows),
                          "budget_scale": main, "budget_sweep": _clean(sweep_rows),
                          "budgets": _clean(brows), "untimed_runs": n_untimed,
                          "references": _clean(references)}, indent=1)
    with folder.sub("figures") as fdir:
        for name, buf in pngs.items():
            fdir.write(name.split("/", 1)[1], buf.getvalue())
    folder.write("report.md", md)
    folder.write("report.html", page)
    folder.write("summary.json", summary)
    return {"markdown": out / "report.md", "html": out / "report.html",
            "figures": sorted(str(out / n) for n in pngs), "rows": rows,
            "family_rows": frows, "budget_rows": brows, "sweep_rows": sweep_rows}


def _clean(o):
    if isinstance(o, float):
        return o if math.isfinite(o) else (None if math.isnan(o) else str(o))
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


def _seed_text(seeds):
    if not seeds:
        return "none"
    if seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}..{seeds[-1]} ({len(seeds)})"
    return ", ".join(map(str, seeds))
