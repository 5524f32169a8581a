"""The objective / minimum-damping trade-off of a thesis case by an epsilon-constraint sweep.

For each damping floor ``z`` in ``floors`` (ascending), minimise the case variant's objective
subject to ``min_damping >= z`` with IPOPT, warm-started from the previous floor's design (the
first floor from a seeded multistart).  A second pass runs the floors downwards, warm-started
from the upper end, and each floor keeps the better feasible design of the two passes (an
epsilon-constraint sweep from one side alone can stay in one basin).  The front is the set of
designs not dominated in (objective: lower is better, achieved minimum damping: higher is
better).  The thesis designs (``case.analyse``) are drawn on it: a design above the front could
have had a lower norm at the same damping, or more damping at the same norm.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

__all__ = ["damping_front", "nondominated", "plot_front"]


def nondominated(points) -> list[dict]:
    """Points (dicts with ``objective`` and ``min_damping``, feasible) that no other point beats
    in both, sorted by damping."""
    pts = sorted((p for p in points if p.get("feasible")),
                 key=lambda p: (-p["min_damping"], p["objective"]))
    front, best = [], math.inf
    for p in pts:  # descending damping: keep those with a lower objective than all before
        if p["objective"] < best - 1e-12:
            front.append(p)
            best = p["objective"]
    return sorted(front, key=lambda p: p["min_damping"])


def _solve(prob, x0, starts, seed, max_iter):
    from ..solvers import IpoptMultistart

    ms = IpoptMultistart(starts=starts, seed=seed, processes=1, include_x0=x0 is not None or
                         starts == 0, max_iter=max_iter)
    return ms.solve(prob, x0=x0) if x0 is not None else ms.solve(prob)


def damping_front(case_name: str, variant: str | None, floors, *, starts: int = 8,
                  seed: int = 0, max_iter: int = 400, progress=None, anchors=()) -> dict:
    """The epsilon-constraint sweep (see the module docstring).  Returns ``{"case",
    "variant", "floors", "passes": {"up": [...], "down": [...]}, "points" (best per floor),
    "front", "thesis" (the case's controllers: objective, min_damping, hinf_exact),
    "wall_time_s"}``; each point has ``floor``, ``objective``, ``min_damping``, ``feasible``,
    ``certified``, ``hinf_exact``, ``theta``, ``evaluations``, ``pass``.

    ``anchors``: further designs (parameter vectors, e.g. the benchmark's best runs) to sweep
    from: from each, one pass up from the highest floor it meets and one pass down, warm-started
    from it (an anchor in a better basin pulls the front down where the plain passes stay
    stuck)."""
    from .. import cases

    t0 = time.perf_counter()
    case = cases.load(case_name)
    variant = variant or case.default_variant()
    floors = [float(z) for z in sorted(floors)]

    def point(z, r, which):
        return {"floor": z, "objective": float(r.objective), "min_damping": float(r.min_damping),
                "feasible": bool(r.feasible), "certified": bool(r.certified),
                "hinf_exact": float(r.hinf_exact), "theta": [float(x) for x in r.theta],
                "evaluations": int(r.evaluations), "pass": which}

    def run(order, which, x0):
        out, misses = [], 0
        for z in order:
            prob = case.problem(variant, min_damping=z)
            r = _solve(prob, x0, starts if x0 is None else 0, seed, max_iter)
            if x0 is not None:  # IPOPT moves x0 off its bounds first and can end worse than
                r0 = prob.make_result(np.asarray(x0, float), solver="given",  # a feasible x0
                                      status="warm start", message="", evaluations=1,
                                      wall_time_s=0.0, seed=seed)
                if (r0.feasible, -r0.objective) > (r.feasible, -r.objective):
                    r = r0
            if x0 is not None and not r.feasible:  # warm start lost: one seeded multistart
                r2 = _solve(prob, None, starts, seed, max_iter)
                if (r2.feasible, -r2.objective) > (r.feasible, -r.objective):
                    r = r2
            p = point(z, r, which)
            out.append(p)
            if progress:
                progress(f"[pareto] {case_name}/{variant} {which} floor {z:.3f}: objective "
                         f"{p['objective']:.5g} damping {p['min_damping']:.4f} "
                         f"{'feasible' if p['feasible'] else 'INFEASIBLE'}")
            if r.feasible:
                x0, misses = np.asarray(r.theta), 0
            else:
                misses += 1
                if misses >= 2:
                    break
        return out, x0

    up, x_top = run(floors, "up", None)
    top = max((p["floor"] for p in up if p["feasible"]), default=None)
    down, _ = run([z for z in reversed(floors) if top is not None and z <= top], "down",
                  x_top) if top is not None else ([], None)
    extra = []
    for k, th in enumerate(anchors):
        th = np.asarray(th, float)
        d = float(case.problem(variant, min_damping=0.0).evaluate(th).min_damping)
        below = [z for z in floors if z <= d]
        if not below:
            continue
        u2, _ = run([z for z in floors if z >= below[-1]], f"anchor{k}-up", th)
        d2, _ = run(list(reversed(below)), f"anchor{k}-down", th)
        extra += u2 + d2
    best = {}
    for p in up + down + extra:
        q = best.get(p["floor"])
        if q is None or (p["feasible"], -p["objective"]) > (q["feasible"], -q["objective"]):
            best[p["floor"]] = p
    points = [best[z] for z in sorted(best)]
    thesis = []
    for ctrl in case.controllers:
        a = case.analyse(ctrl, variant)
        thesis.append({"name": ctrl, "objective": float(a["objective"]),
                       "min_damping": float(a["min_damping"]),
                       "hinf_exact": float(a.get("hinf_exact", math.inf))})
    return {"case": case_name, "variant": variant, "floors": floors,
            "passes": {"up": up, "down": down, "anchors": extra}, "points": points,
            "front": nondominated(points), "thesis": thesis,
            "variant_floor": case.problem_spec(variant).get("min_damping"),
            "wall_time_s": time.perf_counter() - t0}


def plot_front(front: dict, path, *, runs=None, title=None):
    """Plot a `damping_front` result (and optionally benchmark ``runs`` of the same problem:
    records with ``objective``, ``min_damping``, ``feasible``, ``solver``) to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .figures import COLORS, LABELS

    fig, ax = plt.subplots(figsize=(10.5, 4.8))
    if runs:
        for s in dict.fromkeys(r["solver"] for r in runs):
            rr = [r for r in runs if r["solver"] == s and r.get("feasible")]
            if rr:
                ax.scatter([r["min_damping"] for r in rr], [r["objective"] for r in rr], s=12,
                           alpha=0.45, color=COLORS.get(s, "0.5"),
                           label=f"benchmark runs: {LABELS.get(s, s)}")
    pts = [p for p in front["points"] if p["feasible"]]
    cert = [p for p in pts if p.get("certified")]
    unc = [p for p in pts if not p.get("certified")]
    if cert:
        ax.scatter([p["min_damping"] for p in cert], [p["objective"] for p in cert], s=18,
                   color="k", label="epsilon-constraint designs, certified (one per floor)")
    if unc:
        ax.scatter([p["min_damping"] for p in unc], [p["objective"] for p in unc], s=18,
                   facecolors="none", edgecolors="k", lw=0.8,
                   label="epsilon-constraint designs, not certified (exact norm > sampled)")
    fr = front["front"]
    ax.plot([p["min_damping"] for p in fr], [p["objective"] for p in fr], "k-", lw=1.6,
            label="Pareto front (non-dominated)")
    fmax = max((p["objective"] for p in pts), default=1.0)
    ymax = 1.1 * max([fmax] + [t["objective"] for t in front["thesis"]
                               if t["objective"] <= 2 * fmax])
    for i, t in enumerate(front["thesis"]):
        off = t["objective"] > ymax
        y = 0.97 * ymax if off else t["objective"]
        ax.scatter([t["min_damping"]], [y], marker="^" if off else "*", s=110 if off else 160,
                   zorder=5, color=["#e377c2", "#17becf", "#bcbd22", "#8c564b"][i % 4],
                   edgecolors="k", lw=0.6,
                   label=f"thesis design '{t['name']}'" + (f" (off the axis: {t['objective']:.3g})"
                                                           if off else ""))
    vf = front.get("variant_floor")
    if vf:
        ax.axvline(vf, color="0.5", ls=":", lw=0.9)
        ax.text(vf, 0.5, f" variant's floor {vf:g}", transform=ax.get_xaxis_transform(),
                fontsize=7, va="center", color="0.3", rotation=90)
    ax.set_ylim(0, ymax)
    ax.set_xlabel("minimum closed-loop damping ratio (achieved)")
    ax.set_ylabel("objective (sampled H-inf norm on the variant's grid)")
    ax.set_title(title or f"{front['case']} / {front['variant']}: objective vs minimum damping",
                 fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    fig.tight_layout()
    fig.savefig(Path(path), dpi=110)
    plt.close(fig)
