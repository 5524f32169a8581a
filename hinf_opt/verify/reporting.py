"""From a design to what an engineer reads: exact norms, modes, verdicts, the `Result`.

Everything here uses the independent numeric closed loop (`analysis.ClosedLoop`), not the
compiled functions the solvers optimised, so a report checks the optimiser's numbers:

* exact H-infinity norms (slycot's ab13dd) of every objective term on every model, with the peak
  frequency, and the norm restricted to the term's grid band (Hamiltonian iteration);
* the verdict ``feasible``: every constraint met (violation <= 1e-6), the whole closed loop
  (weights' states included) strictly stable apart from fixed modes that a term excludes on
  request (listed in ``fixed_modes``), and a finite exact norm;
* ``certified``: feasible, and the sampled objective agrees with the exact norm of each
  objective term within ``certify_tol`` (default 1e-3 relative); otherwise ``certification``
  says why for each term: the peak lies between grid points, below or above the grid, at DC
  where no controller of the structure has authority, or the loop is unstable.
"""

from __future__ import annotations

import math

import numpy as np

from .analysis import hinf_norm
from ..errors import UnstableClosedLoopError
from ..compile.modes import damping_of
from ..compile.fixed_modes import balance, split_hidden
from ..model.terms import FEAS_TOL

__all__ = ["report", "make_result", "unmet_constraints", "controller_dicts",
           "problem_settings", "damping_rows", "CERTIFY_TOL"]

CERTIFY_TOL = 1e-3


def numeric_closed_loop(problem, theta, model=None):
    """The independent numeric closed loop (analysis path) of a model of ``problem`` at theta:
    the controllers realised from their structures, the loop closed by `ClosedLoop`."""
    from .analysis import ClosedLoop

    m = problem._model(model)
    ks = [tuple(lp.structure.ss(th)) for lp, th in
          zip(problem.loops, problem.split(problem.check_theta(theta)))]
    return ClosedLoop(m.plant, problem.loops, ks)


def controller_dicts(problem, theta) -> list[dict]:
    out = []
    for lp, th in zip(problem.loops, problem.split(problem.check_theta(theta))):
        s = lp.structure
        d = {"loop": lp.name, "structure": type(s).__name__,
             "parameters": dict(zip(s.names, map(float, th)))}
        if s.tied:
            d["tied"] = {k: (v if isinstance(v, str) else "<function>") for k, v in
                         s.tied.items()}
        if hasattr(s, "num_den"):
            num, den = s.num_den(th)
            d.update(num=[float(x) for x in num], den=[float(x) for x in den],
                     text=s.describe(th))
        else:
            A, B, C, D = s.ss(th)
            d.update(A=A.tolist(), B=B.tolist(), C=C.tolist(), D=D.tolist(),
                     text=" ".join(s.describe(th).split()))
        out.append(d)
    return out


def _axis_tol(A, lam):
    """How close to the imaginary axis an eigenvalue counts as on it: 1e-9 relative to its
    modulus, or 100 eps ||A_b||_1 (the accuracy of a computed eigenvalue), whichever is
    larger, where A_b is A balanced by a diagonal similarity, as LAPACK balances it before
    computing eigenvalues: the raw norm of a closed loop with a companion-form controller can
    be 1e15 (a pole at -0.1 would count as on the axis) where the balanced one is 1e3."""
    Ab = balance(np.asarray(A, float), np.zeros((A.shape[0], 0)), np.zeros((0, A.shape[0])))[0]
    return np.maximum(1e-9 * np.maximum(1.0, np.abs(lam)),
                      100 * np.finfo(float).eps * np.linalg.norm(Ab, 1))


def _take(pool, mu, radius=None):
    """Remove from ``pool`` (a list of eigenvalues) the nearest one to ``mu`` if it is within
    ``radius`` (by default 1e-5 relative); False if none is."""
    if not pool:
        return False
    d = np.abs(np.array(pool) - mu)
    j = int(np.argmin(d))
    if d[j] <= (1e-5 * max(1.0, abs(mu)) if radius is None else radius):
        pool.pop(j)
        return True
    return False


def _excluded_eigenvalues(problem, model, radii: bool = False) -> list:
    """The excluded fixed and held modes of a model, one entry per copy; with ``radii``,
    ``(eigenvalue, radius)`` pairs (a held mode's radius: how far a design may move it; it is
    listed once per conjugate pair, so its conjugate is added)."""
    out = []
    for f in problem.excluded_fixed:
        if f["model"] != model:
            continue
        mu, r = complex(*f["eigenvalue"]), f.get("radius")
        out += [(mu, r)] * int(f.get("multiplicity", 1))
        if r is not None and mu.imag != 0:
            out.append((mu.conjugate(), r))
    return out if radii else [mu for mu, _ in out]


def _channel_norm(cl, term, band=None, tol=1e-6, excluded=()):
    """Exact norm of a closed-loop channel; infinite unless every closed-loop mode on or right
    of the imaginary axis (weights' states included) is one of the fixed modes a term
    ``excluded`` (the design is otherwise internally unstable, whatever the channel's transfer
    function) and those do not appear in the channel's transfer function (the scale-free PBH
    test of `hinf_opt.compile.fixed_modes.split_hidden`: with its hidden modes split off, none of them may be
    left).  The norm is then that of the channel with only those modes split off (an additive
    decomposition, exact): the other modes split_hidden finds hidden are stable and may be
    only nearly hidden (on the four-machine example a washout mode with PBH measure 1e-8 of
    ||C|| is 2e-6 of the channel's norm at its peak), so they stay in."""
    from ..compile.structural_modes import hidden_apart, split_off_selected

    ch = cl.channel((term.inputs, term.outputs))
    A, B, C, D = ch.A, ch.B, ch.C, ch.D
    if A.size:
        lam = np.linalg.eigvals(A)
        on = lam.real >= -_axis_tol(A, lam)  # on (numerically at) the axis, or beyond
        bad = lam[on]
        if bad.size:
            pool = list(excluded)
            if not all(_take(pool, mu) for mu in bad):
                return math.inf, None  # an unstable mode no term excludes
            Ah, Bh, Ch, _ = split_hidden(A, B, C, tol)
            if Ah.size:
                lh = np.linalg.eigvals(Ah)
                if np.any(lh.real >= -_axis_tol(Ah, lh)):
                    # seen by the PBH test of the whole channel; where it cannot tell an
                    # axis mode from a close neighbour (a nearly defective pair is one cluster
                    # there), the test on the axis modes split off exactly decides
                    apart = hidden_apart(A, B, C, D, lam, on, tol)
                    if apart is None:
                        return math.inf, None  # an excluded fixed mode the channel sees
                    A, B, C = apart[1]
                    Ah = None
            if Ah is not None:
                (A2, B2, C2, _), part = split_off_selected(A, B, C, D, lam, on)
                # the ordered Schur form cannot separate them (not seen): the PBH reduction
                A, B, C = (A2, B2, C2) if part is not None else (Ah, Bh, Ch)
    try:
        r = hinf_norm(A, B, C, D, band)
    except UnstableClosedLoopError:
        return math.inf, None
    return float(r.value), float(r.peak_frequency)


def _dc_value(problem, model, term, controllers):
    from .analysis import ClosedLoop

    cl = ClosedLoop(model.plant, problem.loops, controllers)
    try:
        H = cl.frequency_response(np.array([1e-9]), (term.inputs, term.outputs))
    except Exception:
        return math.nan
    return float(np.linalg.svd(H[0], compute_uv=False)[0])


def _zero_controllers(problem):
    out = []
    for lp in problem.loops:
        s = lp.structure
        if s.is_fixed:
            out.append(tuple(s.ss(np.zeros(0))))
        else:
            out.append(np.zeros((len(lp.controls), len(lp.measurements))))
    return out


def term_norms(problem, theta, *, certify_tol: float = CERTIFY_TOL) -> list[dict]:
    """Sampled vs exact (weighted) norms of every objective term on every model."""
    theta = problem.check_theta(theta)
    out = []
    cls = {m.name: _without_held(problem, problem.numeric_closed_loop(theta, m.name), m.name)
           for m in problem.models}
    ks = None
    for t in problem.objective_terms:
        for mname in t.models or problem.model_names:
            cl = cls[mname]
            w = t.grid
            sampled = float(np.max(cl.sigma_max(w, (t.inputs, t.outputs)))) * t.weight
            excl = _excluded_eigenvalues(problem, mname)
            exact, peak = _channel_norm(cl, t, excluded=excl)
            exact = exact * t.weight if math.isfinite(exact) else math.inf
            if getattr(t, "exact", False):  # the term is the exact norm: nothing sampled
                sampled = exact
            band, bpeak = _channel_norm(cl, t, (float(w[0]), float(w[-1])), excluded=excl)
            band = band * t.weight if math.isfinite(band) else math.inf
            row = {"term": t.name, "model": mname, "weight": t.weight, "sampled": sampled,
                   "exact": exact, "peak_frequency": peak, "band": band,
                   "band_peak_frequency": bpeak,
                   "grid": [float(w[0]), float(w[-1]), int(w.size)]}
            if hasattr(cl, "split_off_size"):  # held modes split off: their part's size
                row["held_part"] = max(cl.split_off_size.values(), default=0.0) * t.weight
            if not math.isfinite(exact):
                row.update(status="unstable", reason="the closed loop is unstable: the exact "
                           "norm is infinite")
            elif exact <= sampled * (1 + certify_tol) or exact - sampled <= 1e-12:
                row.update(status="ok", reason="")
            else:
                gap = (exact - sampled) / exact
                where = (f"exact norm {exact:.6g} at {peak:.4g} rad/s vs sampled {sampled:.6g} "
                         f"({100 * gap:.3g} % above)")
                if peak is None or peak < w[0]:
                    if ks is None:
                        ks = _zero_controllers(problem)
                    dc = _dc_value(problem, problem._model(mname), t,
                                   [tuple(lp.structure.ss(th)) for lp, th in
                                    zip(problem.loops, problem.split(theta))])
                    dc0 = _dc_value(problem, problem._model(mname), t, ks)
                    if peak is not None and peak <= 1e-6 * max(1.0, w[0]):
                        if math.isfinite(dc) and abs(dc - dc0) <= 1e-6 * max(dc0, 1e-300):
                            row.update(status="dc_no_authority", reason=(
                                f"{where}: the peak is at DC (0 rad/s), where the value "
                                f"{dc * t.weight:.6g} is the same with the controllers removed: "
                                "no controller of this structure has authority there; the "
                                "sampled objective leaves it out"))
                        else:
                            row.update(status="peak_at_dc", reason=(
                                f"{where}: the peak is at DC (0 rad/s), below the grid (from "
                                f"{w[0]:.4g} rad/s); extend the grid down or refine"))
                    else:
                        row.update(status="peak_below_grid", reason=(
                            f"{where}: the peak lies below the grid (from {w[0]:.4g} rad/s)"))
                elif peak > w[-1]:
                    row.update(status="peak_above_grid", reason=(
                        f"{where}: the peak lies above the grid (up to {w[-1]:.4g} rad/s)"))
                else:
                    row.update(status="between_grid_points", reason=(
                        f"{where}: the peak lies between grid points; refine the grid there"))
            out.append(row)
    return out


def _without_held(problem, cl, model):
    """The closed loop, with the held modes split off its channels (structural_modes)."""
    from ..compile.structural_modes import HeldClosedLoop, mask_of

    mask = mask_of(problem, model)
    return HeldClosedLoop(cl, mask) if mask else cl


def _max_real_excluding(A, excluded, tol=1e-6):
    """Largest real part of A's eigenvalues after removing (by value) the excluded ones (one
    entry per copy; ``(eigenvalue, radius)`` pairs: the nearest eigenvalue within the radius,
    by default 1e-5 relative)."""
    lam = list(np.linalg.eigvals(A)) if A.size else []
    for mu in excluded:
        mu, radius = mu if isinstance(mu, tuple) else (mu, None)
        _take(lam, mu, radius)
    return max((x.real for x in lam), default=-math.inf)


def report(problem, theta, *, certify_tol: float = CERTIFY_TOL) -> dict:
    """Objective on the grid, exact and band-limited norms, damping, verdicts (see module)."""
    theta = problem.check_theta(theta)
    ev = problem.evaluate(theta)
    if ev.ill_posed:
        msg = ("the loop is ill-posed: I - P22(inf) K(inf) is singular (no unique loop "
               "solution at infinite frequency)")
        return {"objective": ev.objective, "min_damping": ev.min_damping,
                "min_damping_all_modes": ev.min_damping, "damping": [],
                "controller_max_real": ev.controller_max_real, "violation": ev.violation,
                "feasible": False, "worst_mode": None, "hinf_exact": math.inf,
                "peak_frequency": None, "hinf_band": math.inf, "band_peak_frequency": None,
                "unmet": [msg], "models": {}, "fixed_modes": list(problem.excluded_fixed),
                "certified": False, "certification": {"tolerance": certify_tol,
                                                      "certified": False, "terms": [],
                                                      "reason": msg}}
    norms = term_norms(problem, theta, certify_tol=certify_tol)
    models = {}
    full_max_real = -math.inf
    for m in problem.models:
        cl = problem.numeric_closed_loop(theta, m.name)
        mr = _max_real_excluding(cl.A, _excluded_eigenvalues(problem, m.name, radii=True))
        full_max_real = max(full_max_real, mr)
        lam = problem.loop_eigenvalues(theta, m.name)
        z = damping_of(lam) if lam.size else np.ones(0)
        i = int(np.argmin(z)) if z.size else None
        mine = [r for r in norms if r["model"] == m.name]
        best = max(mine, key=lambda r: r["exact"]) if mine else None
        models[m.name] = {
            "objective": max((r["sampled"] for r in mine), default=None),
            "hinf_exact": best["exact"] if best else None,
            "peak_frequency": best["peak_frequency"] if best else None,
            "min_damping": float(z[i]) if i is not None else None,
            "worst_mode": None if i is None else [float(lam[i].real), float(lam[i].imag)],
            "max_real": mr}
    top = max(norms, key=lambda r: (r["exact"], r["sampled"]))
    topb = max(norms, key=lambda r: r["band"])
    stable = full_max_real < 0
    finite = all(math.isfinite(r["exact"]) for r in norms)
    feasible = bool(ev.feasible and stable and finite)
    unmet = unmet_constraints(problem, theta, ev)
    if not stable and not any("unstable" in u for u in unmet):
        unmet.append(f"closed loop (weights' states included) not strictly stable: largest real "
                     f"part {full_max_real:.4g}")
    if not finite and stable:
        unmet.append("an objective term has an infinite exact norm")
    damping = damping_rows(problem, theta)
    certified = feasible and all(r["status"] == "ok" for r in norms)
    reasons = [f"{r['term']} on {r['model']}: {r['reason']}" for r in norms
               if r["status"] != "ok"]
    if not feasible:
        reasons.insert(0, "not feasible" + (": " + "; ".join(unmet) if unmet else ""))
    return {"objective": ev.objective, "min_damping": ev.min_damping,
            "min_damping_all_modes": ev.min_damping, "damping": damping,
            "controller_max_real": ev.controller_max_real, "violation": ev.violation,
            "feasible": feasible,
            "worst_mode": None if ev.worst_mode is None else [ev.worst_mode.real,
                                                               ev.worst_mode.imag],
            "hinf_exact": top["exact"], "peak_frequency": top["peak_frequency"],
            "hinf_band": topb["band"], "band_peak_frequency": topb["band_peak_frequency"],
            "unmet": unmet, "models": models, "fixed_modes": list(problem.excluded_fixed),
            "certified": bool(certified),
            "certification": {"tolerance": certify_tol, "certified": bool(certified),
                              "terms": norms, "reason": "; ".join(reasons)}}


EDGE_NEAR = 0.01  # a mode this close (relative) outside a band's edge is "at the edge"


def damping_rows(problem, theta) -> list[dict]:
    """Per damping constraint and model, the damping it constrains: the smallest damping ratio
    of the loop modes it sees (those with |Im| in its band; fixed modes it excludes left out),
    ``{"constraint", "model", "floor", "band", "min_damping" (None: no mode in the band),
    "mode" ([re, im] of that mode), "met", "edge_modes"}``.  ``edge_modes``: the modes below
    the floor that lie outside the band but within `EDGE_NEAR` (relative) of an edge, as
    [re, |im|, damping] (the floor does not hold them, and a design can meet it by parking a
    mode there; a small change of the model or of the band's edge brings it in).
    `report`'s ``min_damping_all_modes`` is the smallest over every loop mode, whatever the
    constraints."""
    rows = []
    for c in problem.constraints.damping:
        for m in problem.models:
            if c.models is not None and m.name not in c.models:
                continue
            lam = problem.loop_eigenvalues(theta, m.name)
            edge = []
            if c.band is not None:
                a = np.abs(lam.imag)
                inside = (a >= c.band[0]) & (a <= c.band[1])
                near = ~inside & (a >= c.band[0] * (1 - EDGE_NEAR)) & \
                    (a <= c.band[1] * (1 + EDGE_NEAR)) & (lam.imag >= 0)
                zn = damping_of(lam[near]) if near.any() else np.zeros(0)
                edge = [[float(e.real), abs(float(e.imag)), float(z)]
                        for e, z in zip(lam[near], zn) if z < c.zeta - 1e-6]
                lam = lam[inside]
            z = damping_of(lam) if lam.size else np.zeros(0)
            ok = np.isfinite(z)
            i = int(np.argmin(np.where(ok, z, np.inf))) if ok.any() else None
            zmin = None if i is None else float(z[i])
            rows.append({"constraint": c.describe(), "model": m.name, "floor": float(c.zeta),
                         "band": None if c.band is None else [float(b) for b in c.band],
                         "min_damping": zmin,
                         "mode": None if i is None else [float(lam[i].real),
                                                         abs(float(lam[i].imag))],
                         "met": bool(zmin is None or zmin >= c.zeta - 1e-6),
                         "edge_modes": edge})
    return rows


def unmet_constraints(problem, theta, ev=None) -> list[str]:
    ev = ev or problem.evaluate(theta)
    msgs = []
    if ev.ill_posed:
        msgs.append("the loop is ill-posed (I - P22(inf) K(inf) singular)")
    for c in problem.constraints.damping:
        for m in problem.models:
            if c.models is not None and m.name not in c.models:
                continue
            lam = problem.loop_eigenvalues(theta, m.name)
            z = damping_of(lam)
            if c.band is not None:
                keep = (np.abs(lam.imag) >= c.band[0]) & (np.abs(lam.imag) <= c.band[1])
                lam, z = lam[keep], z[keep]
            if z.size and np.min(z) < c.zeta - 1e-6:
                mu = lam[int(np.argmin(z))]
                short = (z < c.zeta - 1e-6).sum() // 1
                msgs.append(f"{c.describe()} not met on {m.name}: mode {mu.real:.4g}"
                            f"{mu.imag:+.4g}j ({abs(mu.imag) / (2 * np.pi):.3g} Hz) has damping "
                            f"{np.min(z):.4g}, {c.zeta - np.min(z):.3g} short"
                            + (f" ({short} modes below the floor)" if short > 1 else ""))
    for c in problem.constraints.stable:
        for m in problem.models:
            if c.models is not None and m.name not in c.models:
                continue
            lam = problem.loop_eigenvalues(theta, m.name)
            if lam.size and np.max(lam.real) > -c.margin + 1e-6:
                mu = lam[int(np.argmax(lam.real))]
                msgs.append(f"closed loop unstable on {m.name}: mode {mu.real:.4g}"
                            f"{mu.imag:+.4g}j has real part > -{c.margin:g}")
    margin = problem.controller_margin
    if margin is not None and ev.controller_max_real > -margin + 1e-6:
        msgs.append(f"controller pole with real part {ev.controller_max_real:.4g} > -{margin:g}")
    if problem.norm_bounds:
        for nb in problem.norm_bounds:
            vals = []
            for t in nb.terms:
                for mname in t.models or problem.model_names:
                    cl = problem.numeric_closed_loop(theta, mname)
                    vals.append(float(np.max(cl.sigma_max(t.grid, (t.inputs, t.outputs)))) *
                                t.weight)
            v = max(vals)
            if nb.upper is not None and v > nb.upper * (1 + 1e-6):
                msgs.append(f"{nb.describe()} not met: {v:.6g}")
            if nb.lower is not None and v < nb.lower * (1 - 1e-6):
                msgs.append(f"{nb.describe()} not met: {v:.6g}")
    cf, clabels = problem.custom_fn()
    if cf is not None:  # the `Constraint` subclasses' rows
        vals = np.asarray(cf(problem.to_unit(theta)), float).ravel()
        for lab, v in zip(clabels, vals):
            if not v <= FEAS_TOL:
                msgs.append(f"{lab} not met: row {v:.4g} > 0")
    if not math.isfinite(ev.objective):
        msgs.append("the objective is not finite (an ill-posed or non-finite loop)")
    return msgs


def active_set(problem, theta, *, rel: float = 1e-3) -> dict:
    """Which constraints and bounds hold the design where it is: objective frequencies within
    ``rel`` of the maximum (the peaks that tie), modes at their damping floor or stability
    margin, controller pole conditions at zero, parameters at a bound."""
    from ..compile.modes import damping_of

    theta = problem.check_theta(theta)
    u = problem.to_unit(theta)
    out: dict = {"peaks": [], "damping": [], "stability": [], "controller": [], "bounds": []}
    rows = problem.sigma_rows(theta)
    rows = rows if isinstance(rows, list) else list(rows)
    pairs = [(ti, m) for (ti, m, _r) in problem.symbolic.rows
             if any(problem.terms[ti] is t for t in problem.objective_terms)]
    top = max(float(np.max(r)) for r in rows)
    for (ti, m), r in zip(pairs, rows):
        t = problem.terms[ti]
        hit = np.flatnonzero(r >= top * (1 - rel))
        out["peaks"] += [{"term": t.name, "model": m, "frequency": float(t.grid[i]),
                          "value": float(r[i])} for i in hit[:8]]
    for mname in problem.model_names:
        lam = problem.loop_eigenvalues(theta, mname)
        d_terms, s_terms = problem._terms_on(mname)
        z = damping_of(lam)
        for c in d_terms:
            sel = np.abs(z - c.zeta) <= 1e-3 * max(c.zeta, 1e-3)
            if c.band is not None:
                sel &= (np.abs(lam.imag) >= c.band[0]) & (np.abs(lam.imag) <= c.band[1])
            out["damping"] += [{"model": mname, "eigenvalue": [float(x.real), float(x.imag)],
                                "damping": float(zz), "floor": c.zeta}
                               for x, zz in zip(lam[sel], z[sel]) if x.imag >= 0]
        for c in s_terms:
            sel = np.abs(lam.real + c.margin) <= 1e-6 * max(1.0, c.margin * 1e3)
            out["stability"] += [{"model": mname, "eigenvalue": [float(x.real), float(x.imag)],
                                  "margin": c.margin} for x in lam[sel] if x.imag >= 0]
    g, labels = problem.controller_conditions_fn()
    if g is not None:
        vals = np.asarray(g(u)).ravel()
        out["controller"] = [{"condition": lab, "value": float(v)}
                             for lab, v in zip(labels, vals) if v >= -1e-6]
    for name, ui in zip(problem.param_names, u):
        if ui <= 1e-9 or ui >= 1 - 1e-9:
            out["bounds"].append({"parameter": name, "at": "lower" if ui <= 1e-9 else "upper"})
    return out


def make_result(problem, theta, *, solver: str, status: str, message: str, evaluations: int,
                wall_time_s: float, seed=None, settings=None, history=None, extra=None):
    from .result import Result

    theta = problem.check_theta(np.clip(theta, problem.lower, problem.upper))
    rep = report(problem, theta)
    extra = dict(extra or {})
    try:
        extra.setdefault("active", active_set(problem, theta))
    except Exception as exc:  # noqa: BLE001 - a diagnostic must not lose a result
        extra.setdefault("active", {"error": f"{type(exc).__name__}: {exc}"})
    return Result(
        solver=solver, status=status, message=message, problem=problem.name,
        variant=problem.variant, names=list(problem.param_names), theta=theta.tolist(),
        controllers=controller_dicts(problem, theta), objective=rep["objective"],
        hinf_exact=rep["hinf_exact"], peak_frequency=rep["peak_frequency"],
        hinf_band=rep["hinf_band"], band_peak_frequency=rep["band_peak_frequency"],
        min_damping=rep["min_damping"], min_damping_all_modes=rep["min_damping_all_modes"],
        damping=rep["damping"], feasible=bool(rep["feasible"]),
        violation=rep["violation"], unmet=rep["unmet"], evaluations=int(evaluations),
        wall_time_s=float(wall_time_s), seed=seed,
        settings={"problem": problem_settings(problem), "solver": settings or {}},
        history=history or [], extra=extra, certified=rep["certified"],
        certification=rep["certification"], models=rep["models"],
        fixed_modes=rep["fixed_modes"])


def problem_settings(problem) -> dict:
    c = problem.constraints
    d = {"problem": problem.name, "variant": problem.variant,
         "models": problem.model_names,
         "objective": [{"inputs": list(t.inputs), "outputs": list(t.outputs),
                        "weight": t.weight, "models": list(t.models) if t.models else None,
                        "grid": {"n": int(t.grid.size), "min": float(t.grid[0]),
                                 "max": float(t.grid[-1])}} for t in problem.objective_terms],
         "constraints": [x.describe() for x in c.items()],
         "parameters": problem.param_names,
         "lower": problem.lower.tolist(), "upper": problem.upper.tolist(),
         "log_scale": problem.log_scale.tolist()}
    try:
        d["structures"] = {lp.name: lp.structure.to_dict() for lp in problem.loops}
    except ValueError as exc:  # a Custom structure cannot be saved
        d["structures"] = {"unsaved": str(exc)}
    # the single-model shorthand's fields, kept for readers of older result files
    for k in ("min_damping", "controller_pole_margin", "objective_lower_bound"):
        if hasattr(problem, k):
            d[k] = getattr(problem, k)
    if hasattr(problem, "grid"):
        d["grid"] = {"n": int(problem.grid.size), "min": float(problem.grid[0]),
                     "max": float(problem.grid[-1])}
        d["channels"] = [{"inputs": list(ch.inputs), "outputs": list(ch.outputs)}
                         for ch in problem.channels]
    return d
