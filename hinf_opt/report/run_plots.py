"""Figures of solver runs: convergence (the best objective against evaluations, per run) and
the objective / damping trade-off of every candidate a run kept, with the thesis designs."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..errors import ModelError
from .plots import designs_from_results, legend_right, new_figure, palette, plain_log_ticks

__all__ = ["convergence_plot", "tradeoff_scatter", "thesis_points"]


# ----------------------------------------------------------------------------------------------
# solver runs
# ----------------------------------------------------------------------------------------------
def _label_results(results, labels):
    results = list(results)
    return list(zip(designs_from_results(results, labels), results))


def _n_bits(r) -> int | None:
    bits = (r.settings or {}).get("solver", {}).get("bits")
    return int(bits) * len(r.names) if bits and r.names else None


def convergence_plot(results, labels: Sequence[str] | None = None):
    """Objective per generation (PBIL, CMA-ES: best so far, hollow while no feasible sample
    had been found) and, for PBIL, the mean entropy per bit of the probability vector; final
    objective per IPOPT start (filled feasible, hollow infeasible, with the running best),
    all from ``Result.history``."""
    items = _label_results(results, labels)
    gen, ent, starts = [], [], []
    for lab, r in items:
        h = r.history or []
        if h and "generation" in h[0]:
            gen.append((lab, r))
            if "entropy" in h[0]:
                ent.append((lab, r))
        elif h and "start" in h[0]:
            starts.append((lab, r))
        elif h and "evaluations" in h[0] and "best" in h[0]:
            gen.append((lab, r))
    panels = [p for p in (("gen", gen), ("ent", ent), ("start", starts)) if p[1]]
    if not panels:
        raise ModelError("results: no history with generations or starts to plot")
    fig = new_figure(figsize=(5.6 * len(panels), 4.4))
    axes = np.atleast_1d(fig.subplots(1, len(panels), squeeze=False).ravel())
    colors = dict(zip([lab for lab, _ in items], palette(len(items))))
    for ax, (kind, rs) in zip(axes, panels):
        for lab, r in rs:
            c = colors[lab]
            h = r.history
            if kind == "gen":
                if "generation" in h[0]:
                    x = np.array([row["generation"] for row in h], float)
                    y = np.array([row.get("best_ever_objective", row.get("best_objective"))
                                  for row in h], float)
                    feas = np.array([row.get("best_ever_violation", 0.0) <= 0 for row in h])
                    xl = "generation"
                else:
                    x = np.array([row["evaluations"] for row in h], float)
                    y = np.array([row["best"] for row in h], float)
                    feas = np.ones(len(h), bool)
                    xl = "evaluations"
                ax.plot(x, y, "-", color=c, lw=1.5, label=f"{lab} (final {r.objective:.4g})")
                ax.plot(x[~feas], y[~feas], "o", mfc="none", mec=c, ms=4,
                        label=f"{lab}: no feasible sample yet" if (~feas).any()
                        else "_nolegend_")
                if (r.extra or {}).get("polish"):
                    ax.plot([x[-1]], [r.objective], "*", color=c, ms=13, mec="k", mew=0.7,
                            label=f"{lab}: after IPOPT polish {r.objective:.4g}")
                if "restart" in h[0]:
                    rs_ = np.array([row.get("restart", 0) for row in h])
                    for xr in x[1:][np.diff(rs_) > 0]:
                        ax.axvline(xr, color=c, ls=":", lw=0.8)
                ax.set_xlabel(xl)
                ax.set_ylabel("best objective so far")
                ax.set_title("objective per generation")
            elif kind == "ent":
                x = np.array([row["generation"] for row in h], float)
                nb = _n_bits(r)
                e = np.array([row["entropy"] for row in h], float)
                ax.plot(x, e / nb if nb else e, color=c, lw=1.5, label=lab)
                ax.set_xlabel("generation")
                ax.set_ylabel("mean entropy per bit" if nb else "entropy (bits)")
                ax.set_title("PBIL probability-vector entropy")
                if nb:
                    ax.set_ylim(0, 1.02)
            else:
                x = np.array([row["start"] for row in h], float)
                y = np.array([row["objective"] for row in h], float)
                feas = np.array([bool(row.get("feasible", True)) for row in h])
                ax.plot(x[feas], y[feas], "o", color=c, ms=6, label=f"{lab}: feasible")
                ax.plot(x[~feas], y[~feas], "o", mfc="none", mec=c, ms=6,
                        label=f"{lab}: infeasible" if (~feas).any() else "_nolegend_")
                yb = np.where(feas, y, np.inf)
                run = np.minimum.accumulate(yb)
                ok = np.isfinite(run)
                ax.step(x[ok], run[ok], where="post", color=c, lw=1.2,
                        label=f"{lab}: best feasible so far")
                ax.set_xlabel("IPOPT start")
                ax.set_ylabel("final objective")
                ax.set_title("objective per IPOPT start")
                ax.xaxis.get_major_locator().set_params(integer=True)
        if kind in ("gen", "start"):
            ys = [ln.get_ydata() for ln in ax.get_lines()]
            ys = np.concatenate([np.asarray(v, float) for v in ys]) if ys else np.zeros(0)
            ys = ys[np.isfinite(ys) & (ys > 0)]
            if ys.size and ys.max() / ys.min() > 20:
                ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    return fig


def _candidates(r):
    """(objective, min damping, feasible) of every start / candidate a run records."""
    h = r.history or []
    pts = []
    if h and "start" in h[0]:
        pts += [(row["objective"], row["min_damping"], bool(row.get("feasible", True)))
                for row in h if "min_damping" in row]
    if h and "generation" in h[0] and "best_ever_damping" in h[0]:
        pts += [(row["best_ever_objective"], row["best_ever_damping"],
                 row.get("best_ever_violation", 0.0) <= 0) for row in h]
    for row in (r.extra or {}).get("polish", []):
        pts += [(row["objective"], row["min_damping"], bool(row.get("feasible", True)))]
    return [(float(a), float(b), f) for a, b, f in pts
            if np.isfinite(a) and np.isfinite(b)]


def tradeoff_scatter(results, labels: Sequence[str] | None = None, *, reference=None,
                     min_damping: float | None = None):
    """Objective (log) vs minimum closed-loop damping of every start (IPOPT), generation best
    (PBIL, CMA-ES) and polish start a run records; filled feasible, hollow infeasible, the
    final design as a large star.  ``reference``: ``{label: (objective, min damping)}`` (e.g.
    the thesis designs, `thesis_points`) drawn as labelled black diamonds.  The damping
    floor (``min_damping``, default the problem's, from ``Result.settings``) is a line."""
    items = _label_results(results, labels)
    fig = new_figure(figsize=(10.5, 5.4))
    ax = fig.subplots()
    colors = dict(zip([lab for lab, _ in items], palette(len(items))))
    floor = min_damping
    for lab, r in items:
        c = colors[lab]
        pts = _candidates(r)
        if pts:
            o, d, f = (np.array(v) for v in zip(*pts))
            f = f.astype(bool)
            what = _candidate_kind(r)
            ax.plot(o[f], d[f], "o", color=c, ms=5, alpha=0.8,
                    label=f"{lab}: {int(f.sum())} feasible {what}")
            if (~f).any():
                ax.plot(o[~f], d[~f], "o", mfc="none", mec=c, ms=5,
                        label=f"{lab}: {int((~f).sum())} infeasible {what}")
        ax.plot([r.objective], [r.min_damping], "*", color=c, ms=16, mec="k", mew=0.8,
                label=f"{lab}: final {r.objective:.4g}, zeta {r.min_damping:.4f}")
        if floor is None:
            floor = ((r.settings or {}).get("problem") or {}).get("min_damping")
    for k, (lab, val) in enumerate((reference or {}).items()):
        o, d = (val.objective, val.min_damping) if hasattr(val, "objective") else val
        ax.plot([o], [d], "D", color="k", ms=7, label="thesis / reference designs"
                if k == 0 else "_nolegend_")
        ax.annotate(lab, (o, d), textcoords="offset points", xytext=(6, 5), fontsize=8)
    if floor is not None:
        ax.axhline(floor, color="tab:red", lw=1.0, ls="--", label=f"damping floor {floor:g}")
    ax.set_xscale("log")
    plain_log_ticks(ax.xaxis)
    ax.set_xlabel("objective (sampled sigma-max on the grid)")
    ax.set_ylabel("minimum closed-loop damping ratio")
    ax.set_title("objective vs damping of every start / candidate")
    ax.grid(True, which="both", alpha=0.3)
    legend_right(ax)
    return fig


def _candidate_kind(r) -> str:
    h = r.history or []
    kinds = []
    if h and "start" in h[0]:
        kinds.append("starts")
    if h and "generation" in h[0]:
        kinds.append("generation bests")
    if (r.extra or {}).get("polish"):
        kinds.append("polish starts")
    return " / ".join(kinds) or "candidates"


def thesis_points(case, variant: str | None = None, names: Sequence[str] | None = None) -> dict:
    """``{name: (objective on the variant's grid, min damping)}`` of a case's thesis designs,
    for `tradeoff_scatter`'s ``reference``."""
    out = {}
    for n in (case.controllers if names is None else names):
        a = case.analyse(n, variant)
        out[n] = (a["objective"], a["min_damping"])
    return out
