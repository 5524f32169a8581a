"""The benchmark report's figures: objectives per problem, runtime ECDFs per problem and per
family (in evaluations or CPU seconds), budget sweeps and wall times."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from . import metrics as M
from .solvers import SOLVERS

__all__ = ["COLORS", "LABELS", "FAMILY_TITLES", "fig_objectives", "fig_ecdf", "fig_family_ecdf",
           "fig_sweep", "fig_wall", "solvers_in", "families_of"]

COLORS = {"ipopt": "#1f77b4", "pbil": "#d62728", "pbil+ipopt": "#9467bd", "cmaes": "#2ca02c",
          "de": "#ff7f0e", "bfgs": "#17becf", "pbil+bfgs": "#8c564b"}
LABELS = {"ipopt": "IPOPT multistart (SQP)", "bfgs": "BFGS multistart (exact norm)",
          "pbil": "PBIL", "pbil+ipopt": "PBIL + IPOPT polish",
          "pbil+bfgs": "PBIL + BFGS polish", "cmaes": "CMA-ES (IPOP)",
          "de": "Differential evolution"}
FAMILY_TITLES = {"thesis": "Thesis cases", "sof": "Random static output feedback (random_sof)",
                 "power": "Multi-machine power systems (power_system_problem)",
                 "compleib": "COMPleib files"}


# ------------------------------------------------------------------------------------------------
def solvers_in(records):
    have = {r["solver"] for r in records}
    return [s for s in SOLVERS if s in have] + sorted(have - set(SOLVERS))


def families_of(records):
    fam = defaultdict(list)
    for r in records:
        fam[r.get("family", r["problem"].split("/")[0])].append(r)
    order = ["thesis", "sof", "power", "compleib"]
    return {f: fam[f] for f in sorted(fam, key=lambda f: (order.index(f) if f in order else 9,
                                                         f))}


def panel_grid(n):
    cols = min(n, 3)
    rows = int(math.ceil(n / cols))
    return rows, cols


def plain_log_ticks(ax, ratio):
    from matplotlib.ticker import FuncFormatter, NullFormatter

    fmt = FuncFormatter(lambda v, _: f"{v:g}")
    ax.yaxis.set_major_formatter(fmt)
    ax.yaxis.set_minor_formatter(fmt if ratio < 12 else NullFormatter())


def fig_title(fig, text, legend=False):
    """A wrapped title above the axes (and room for a legend row below them)."""
    import textwrap

    w, _ = fig.get_size_inches()
    lines = textwrap.wrap(text, width=max(40, int(w * 11.5)))
    fig.suptitle("\n".join(lines), fontsize=9)  # the figure's constrained layout places it


def title_height(n_problems, text) -> float:
    """Inches the wrapped `fig_title` of a figure of ``n_problems`` panels takes."""
    import textwrap

    w = 4.6 * panel_grid(n_problems)[1]
    return 0.17 * len(textwrap.wrap(text, width=max(40, int(w * 11.5))))


def problem_panels(plt, recs, height, extra=0.0):
    """One panel per problem of a family: (runs by problem and solver, figure, axes, and per
    problem (axis, name, every run of it)); ``extra``: inches added (a legend, a title)."""
    g = M.group(recs)
    rows, cols = panel_grid(len(g))
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, height * rows + extra),
                             squeeze=False, layout="constrained")
    panels = [(ax, prob, [r for rs in g[prob].values() for r in rs])
              for ax, prob in zip(axes.flat, g)]
    return g, fig, axes, panels


def legend_cols(n_labels, n_cols):
    return min(n_labels, {1: 2, 2: 3}.get(n_cols, 4))


def fig_objectives(plt, fam, recs, refs, path, solvers, fstars=None):
    title = (f"{FAMILY_TITLES.get(fam, fam)}: final objective per run relative to the best "
             "known f* (dots: seeds; bar: median; dotted / dashed: the 1 % and 5 % targets; "
             + ("dash-dot: thesis designs; " if fam == "thesis" else "")
             + "solid: the verified lower bound for any controller, where positive; "
             + "n/N under each solver: feasible runs / runs; infeasible runs are not drawn)")
    g, fig, axes, panels = problem_panels(plt, recs, 3.7,
                                           extra=title_height(len(M.group(recs)), title))
    for ax, prob, allruns in panels:
        fstar, src = (fstars or {}).get(prob) or M.best_known(allruns)
        rel = math.isfinite(fstar) and fstar > 0
        top = 1.0
        plotted = []
        for i, s in enumerate(solvers):
            runs = g[prob].get(s, [])
            vals = np.array([M._obj(r) for r in runs if r.get("feasible")], float)
            vals = vals[np.isfinite(vals)]
            y = vals / fstar if rel else vals
            rng = np.random.default_rng(i)
            plotted.extend(y.tolist())
            if y.size:
                ax.scatter(i + rng.uniform(-0.18, 0.18, y.size), y, s=14, alpha=0.75,
                           color=COLORS.get(s, "k"), zorder=3)
                ax.plot([i - 0.3, i + 0.3], [np.median(y)] * 2, color="k", lw=1.5, zorder=4)
                top = max(top, float(np.quantile(y, 0.9)))
        if rel:
            ax.set_yscale("log")
            for eps, ls in ((0.01, ":"), (0.05, "--")):
                ax.axhline(1 + eps, color="0.5", ls=ls, lw=0.8, zorder=1)
        hidden, notes = 0, []
        for ref in refs.get(prob, []):
            v = ref.get("objective")
            if v is None or not math.isfinite(v):
                continue
            yv = v / fstar if rel else v
            if rel and yv > max(8.0, 3 * top):
                hidden += 1  # far above every run: in the table, not on the axis
                continue
            if ref["kind"] == "full_order":
                continue  # one centralised controller's level, no bound: in the table only
            if ref["kind"] == "lower_bound":
                if rel and yv < 0.98:  # below the axis: said in the corner, not drawn
                    notes.append(f"lower bound {yv:.3g} f* (any controller)")
                    continue
                ax.axhline(yv, color="k", lw=1.2, zorder=2)
                ax.text(len(solvers) - 0.5, yv, "lower bound (any controller)", fontsize=7,
                        ha="right", va="top")
                continue
            ok = ref.get("meets_floor")
            if rel and yv < 0.98:  # a thesis design below every run: said, not drawn
                notes.append(f"thesis {ref['name']} at {yv:.3g} f*"
                             + ("" if ok in (None, True) else " (below floor)"))
                continue
            ax.axhline(yv, color="0.2", ls="-.", lw=0.9, zorder=2)
            ax.text(-0.45, yv, f"thesis {ref['name']}" + ("" if ok in (None, True) else
                                                         " (below floor)"),
                    fontsize=7, ha="left", va="bottom", color="0.2")
            top = max(top, yv)
        if hidden:
            notes.append(f"{hidden} thesis design(s) above the axis")
        if rel:
            hi = max(1.12, top * 1.15)
            ax.set_ylim(0.98, hi)
            plain_log_ticks(ax, hi / 0.98)
            above = sum(v > hi for v in plotted)
            if above:
                notes.append(f"{above} run(s) above the axis (max {max(plotted):.3g} f*)")
        if notes:
            ax.text(0.99, 0.99, "\n".join(notes), fontsize=7, ha="right", va="top",
                    transform=ax.transAxes, color="0.3")
        ax.set_xticks(range(len(solvers)))
        feas = [f"{sum(bool(r.get('feasible')) for r in g[prob].get(s, []))}/"
                f"{len(g[prob].get(s, []))}" for s in solvers]
        ax.set_xticklabels([f"{s}\n{n}" for s, n in zip(solvers, feas)], fontsize=7)
        ax.set_xlim(-0.5, len(solvers) - 0.5)
        budget = int(np.median([r.get("budget") or 0 for r in allruns]))
        ax.set_title(f"{prob}  (budget {budget})", fontsize=9)
        ax.set_ylabel("objective / f*" if rel else "objective", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, axis="y", which="both", alpha=0.25)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig_title(fig, title)
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def seconds_range(runs):
    """(lo, hi) CPU seconds for a seconds axis over the timed ``runs`` (None: none timed)."""
    tr = [r for r in runs if M.timed(r)]
    if not tr:
        return None
    hi = max(max(M.used_seconds(r) for r in tr), 1e-3)
    pts = [p[2] for r in tr for p in r.get("trace") or [] if p[2] > 0]
    lo = min(pts) if pts else hi / 1e3
    lo = min(lo, hi / 10)
    return 10 ** math.floor(math.log10(lo)), hi * 1.05


def fig_ecdf(plt, fam, recs, path, solvers, currency="evaluations", fstars=None):
    n_leg = len(solvers)
    n_probs = len(M.group(recs))
    ncol = legend_cols(n_leg, panel_grid(n_probs)[1])
    what = ("evaluations (dotted: budget)" if currency == "evaluations" else
            "CPU seconds of one worker (time.process_time of the run; dot: the solver's "
            "median run time, its budget spent)")
    title = (f"{FAMILY_TITLES.get(fam, fam)}: runtime ECDFs over {what}, targets "
             f"f* (1 + eps) for eps in {', '.join(f'{e:g}' for e in M.ECDF_PRECISIONS)}")
    g, fig, axes, panels = problem_panels(plt, recs, 3.4,
                                           extra=0.25 * math.ceil(n_leg / ncol) + 0.3
                                           + title_height(n_probs, title))
    for ax, prob, allruns in panels:
        fstar = ((fstars or {}).get(prob) or M.best_known(allruns))[0]
        tg = [M.target(fstar, e) for e in M.ECDF_PRECISIONS]
        if currency == "evaluations":
            budget = max(int(r.get("budget") or 1) for r in allruns)
            x = np.logspace(0, math.log10(max(budget, 2)), 200)
            ax.axvline(budget, color="0.5", ls=":", lw=0.8)
            ax.set_xlabel("evaluations", fontsize=8)
        else:
            rng = seconds_range(allruns)
            ax.set_xlabel("CPU seconds", fontsize=8)
            if rng is None:
                ax.text(0.5, 0.5, "no run has seconds\n(records of an older version)",
                        ha="center", va="center", fontsize=8, transform=ax.transAxes)
                x = None
            else:
                x = np.logspace(math.log10(rng[0]), math.log10(rng[1]), 200)
        for s in solvers:
            runs = g[prob].get(s, [])
            if runs and x is not None:
                y = M.ecdf(runs, tg, x, currency=currency)
                if not np.all(np.isnan(y)):
                    ax.step(x, y, where="post", color=COLORS.get(s, "k"), label=s, lw=1.4)
                    if currency == "seconds":  # where the solver's budget ends, in seconds
                        end = float(np.median([M.used_seconds(r) for r in runs
                                               if M.timed(r)]))
                        ax.plot([end], [float(np.interp(end, x, y))], "o", ms=4,
                                color=COLORS.get(s, "k"))
        if x is not None:
            ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(prob, fontsize=9)
        ax.set_ylabel("fraction of (run, target)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", alpha=0.25)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    handles, labels = [], []
    for ax, _, _ in panels:  # every solver drawn on some panel, once
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    order = sorted(range(len(labels)), key=lambda i: solvers.index(labels[i])
                   if labels[i] in solvers else 99)
    if handles:
        fig.legend([handles[i] for i in order], [LABELS.get(labels[i], labels[i]) for i in order],
                   loc="outside lower center", ncol=legend_cols(len(labels), axes.shape[1]),
                   fontsize=8)
    fig_title(fig, title, legend=True)
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def fig_family_ecdf(plt, fams, path, solvers, currency="evaluations", fstars=None):
    n = len(fams)
    fig, axes = plt.subplots(1, n, figsize=(max(4.6 * n, 7.0), 4.0), squeeze=False,
                             layout="constrained")
    if currency == "evaluations":
        x = np.logspace(-3, 0, 200)
    for ax, (fam, recs) in zip(axes.flat, fams.items()):
        g = M.group(recs)
        if currency == "seconds":
            rng = seconds_range(recs)
            if rng is None:
                ax.text(0.5, 0.5, "no run has seconds\n(records of an older version)",
                        ha="center", va="center", fontsize=8, transform=ax.transAxes)
                ax.set_title(f"{FAMILY_TITLES.get(fam, fam)}\n({len(g)} problems)", fontsize=9)
                continue
            x = np.logspace(math.log10(rng[0]), math.log10(rng[1]), 200)
        for s in solvers:
            curve = np.zeros_like(x)
            pairs = 0
            for prob, by in g.items():
                runs = by.get(s, [])
                if currency == "seconds":
                    runs = [r for r in runs if M.timed(r)]
                if not runs:
                    continue
                allruns = [r for rs in by.values() for r in rs]
                fstar = ((fstars or {}).get(prob) or M.best_known(allruns))[0]
                tg = [M.target(fstar, e) for e in M.ECDF_PRECISIONS]
                k = len(runs) * len(tg)
                if currency == "evaluations":
                    curve += k * M.ecdf(runs, tg, x, scale=[r.get("budget") or 1 for r in runs])
                else:
                    curve += k * M.ecdf(runs, tg, x, currency="seconds")
                pairs += k
            if pairs:
                ax.step(x, curve / pairs, where="post", color=COLORS.get(s, "k"),
                        label=LABELS.get(s, s), lw=1.5)
        ax.set_xscale("log")
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(f"{FAMILY_TITLES.get(fam, fam)}\n({len(g)} problems)", fontsize=9)
        ax.set_xlabel("evaluations / budget" if currency == "evaluations" else
                      "CPU seconds (one worker)", fontsize=8)
        ax.set_ylabel("fraction of (problem, run, target)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", alpha=0.25)
    figure_legend(fig, axes)
    fig_title(fig, "Runtime ECDFs aggregated over each family, over "
           + ("evaluations / budget" if currency == "evaluations" else
              "CPU seconds of one worker")
           + f" (targets f* (1 + eps), eps = {', '.join(f'{e:g}' for e in M.ECDF_PRECISIONS)})")
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def figure_legend(fig, axes):
    """One legend below the panels: every label of any panel, once, in order of appearance."""
    handles, labels = [], []
    for ax in axes.flat:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(handles, labels, loc="outside lower center", fontsize=7,
                   ncol=min(len(labels), 4))


def fig_sweep(plt, sweep_rows, fams, scales, path, solvers):
    """Success at the 1 % target against the budget scale, one panel per family."""
    n = len(fams)
    fig, axes = plt.subplots(1, n, figsize=(max(4.6 * n, 7.0), 3.9), squeeze=False,
                             layout="constrained")
    xs = [sc for sc in scales if sc is not None]
    for ax, fam in zip(axes.flat, fams):
        for i, s in enumerate(solvers):
            pts = [(r["budget_scale"], r["success"]) for r in sweep_rows
                   if r["family"] == fam and r["solver"] == s and r["budget_scale"] is not None]
            if pts:
                pts.sort()
                dodge = 1 + 0.025 * (i - (len(solvers) - 1) / 2)  # ties stay visible
                ax.plot([p[0] * dodge for p in pts], [p[1] for p in pts], "o-",
                        color=COLORS.get(s, "k"), label=LABELS.get(s, s), lw=1.4, ms=4)
        ax.set_xscale("log")
        ax.set_xticks(xs)
        ax.set_xticklabels([f"{v:g}" for v in xs], fontsize=7)
        ax.minorticks_off()
        ax.set_ylim(-0.02, 1.02)
        ax.set_title(FAMILY_TITLES.get(fam, fam), fontsize=9)
        ax.set_xlabel("budget scale (x the default budgets)", fontsize=8)
        ax.set_ylabel("success at the 1 % target", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, which="both", alpha=0.25)
    figure_legend(fig, axes)
    fig_title(fig, "Budget sweep: pooled success at the 1 % target (f* over every budget) per "
           "family against the budget scale")
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def fig_wall(plt, rows, path, solvers):
    probs = list(dict.fromkeys(r["problem"] for r in rows))
    fig, ax = plt.subplots(figsize=(max(8.5, 0.5 * len(probs) + 3.5), 4.6), layout="constrained")
    w = 0.8 / max(1, len(solvers))
    for i, s in enumerate(solvers):
        v = [next((r["median_wall_s"] for r in rows if r["problem"] == p and r["solver"] == s),
                  np.nan) for p in probs]
        ax.bar(np.arange(len(probs)) + (i - (len(solvers) - 1) / 2) * w, v, w,
               color=COLORS.get(s, "k"), label=LABELS.get(s, s))
    ax.set_yscale("log")
    ax.set_xticks(range(len(probs)))
    ax.set_xticklabels(probs, rotation=55, ha="right", fontsize=7)
    ax.set_ylabel("median wall time per run (s)", fontsize=8)
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_formatter(NullFormatter())
    fig.suptitle("Wall time per run at equal evaluation budgets (one core per run, shared "
                 "machine)", fontsize=9)
    fig.legend(fontsize=7, loc="outside lower center", ncol=4)
    ax.grid(True, axis="y", which="both", alpha=0.25)
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)
