"""The figures engineers expect for H-infinity / PSS designs, from numeric controllers.

Every function returns a `matplotlib.figure.Figure` built without pyplot (so no global state, no
window, safe under the Agg backend or none); it never shows or saves anything.  matplotlib is
imported only when a figure is made.

Designs are ``{label: [controller per loop, in loop order]}`` with controllers in any form
`hinf_opt.verify.analysis.controller_ss` accepts (the ``controllers`` entries of a `Result`, python-control
systems, ``(num, den)``); a value may also be a `Result`.  `designs_from_results` makes such a dict
from results, `thesis_designs` from a case's thesis controllers.  The system is a
`GeneralizedPlant` with its list of `Loop` (or a `hinf_opt.cases.Case` with ``loops=None``).
Loops close ``u = +K y`` on the generalised plant (see `hinf_opt.model.closed_loop`).
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from ..model.channels import Channel
from ..verify.analysis import ClosedLoop, controller_ss, damping
from ..errors import ModelError
from ..model.systems import GeneralizedPlant, freqresp

__all__ = ["designs_from_results", "thesis_designs", "weights_by_output", "sigma_plot",
           "step_plot", "loop_plots", "eig_map", "OPEN_LOOP"]

#: label of the no-controller (all loops open) curves
OPEN_LOOP = "no controller"
_OPEN_STYLE = {"color": "0.45", "linestyle": "--"}


# ----------------------------------------------------------------------------------------------
# inputs
# ----------------------------------------------------------------------------------------------
def designs_from_results(results, labels: Sequence[str] | None = None) -> dict:
    """``{label: controllers}`` from `Result` objects; label = solver name (made unique with
    ' (2)', ' (3)', ...) unless ``labels`` are given."""
    results = list(results)
    if labels is not None and len(labels) != len(results):
        raise ModelError(f"labels: {len(labels)} labels for {len(results)} results")
    out: dict = {}
    for i, r in enumerate(results):
        if not hasattr(r, "controllers"):
            raise ModelError(f"results[{i}]: expected a hinf_opt.Result, got "
                             f"{type(r).__name__}")
        lab = labels[i] if labels is not None else r.solver
        base, k = lab, 2
        while lab in out:
            lab, k = f"{base} ({k})", k + 1
        out[lab] = list(r.controllers)
    return out


def thesis_designs(case, names: Sequence[str] | None = None) -> dict:
    """``{name: controllers}`` of a case's thesis controller sets (all, or ``names``)."""
    names = list(case.controllers) if names is None else list(names)
    return {n: case.reference(n) for n in names}


def weights_by_output(case) -> dict:
    """``{performance output: weight TF}`` of an augmented case (``augment``'s order
    z = [W1 e; W2 u; W3 y]): which weight each performance output carries."""
    from ..model.weights import weight

    ny, nu = case.plant.n_outputs, case.plant.n_inputs
    names = list(case.generalized.performance)
    out, k = {}, 0
    for key, n in (("W1", ny), ("W2", nu), ("W3", ny)):
        spec = (case.weights or {}).get(key)
        if spec is None:
            continue
        per = spec if isinstance(spec, list) and len(spec) == n else [spec] * n
        for s in per:
            if k < len(names):
                out[names[k]] = (key, weight(s, field=key))
            k += 1
    if k != len(names):
        raise ModelError(f"case '{case.name}': its weights give {k} performance outputs, the "
                         f"generalised plant has {len(names)}")
    return out


def _system(gp, loops):
    from ..cases.reference import as_system as sysf

    g, lps, _ = sysf(gp, loops)
    return g, lps


def _designs(designs, loops) -> dict:
    if not isinstance(designs, Mapping):
        raise ModelError("designs: expected {label: [controller per loop]}, got "
                         f"{type(designs).__name__}")
    out = {}
    for lab, ctrls in designs.items():
        if hasattr(ctrls, "controllers") and hasattr(ctrls, "solver"):
            ctrls = ctrls.controllers
        ctrls = list(ctrls) if isinstance(ctrls, (list, tuple)) else [ctrls]
        if len(ctrls) != len(loops):
            raise ModelError(f"designs['{lab}']: {len(ctrls)} controller(s) for "
                             f"{len(loops)} loop(s) ({', '.join(lp.name for lp in loops)})")
        out[str(lab)] = ctrls
    return out


def _zero_controllers(loops):
    return [np.zeros((len(lp.controls), len(lp.measurements))) for lp in loops]


def as_channels(channels) -> list[Channel]:
    from ..model.channels import is_single_channel

    if isinstance(channels, (Channel, dict)) or is_single_channel(channels):
        return [Channel.coerce(channels)]
    chs = [Channel.coerce(c) for c in channels]
    if not chs:
        raise ModelError("channels: empty")
    return chs


def palette(n):
    import matplotlib as mpl

    cyc = mpl.colormaps["tab10"]
    return [cyc(i % 10) for i in range(n)]


def new_figure(**kw):
    from matplotlib.figure import Figure

    return Figure(layout="constrained", **kw)


def _fmt_w(w) -> str:
    if w is None:
        return "?"
    if w == 0:
        return "DC"
    if not math.isfinite(w):
        return "infinite frequency"
    return f"{w:.3g} rad/s"


def _default_omega(extra=(), grid=None, n=1500):
    pts = [1e-2, 1e2] + [float(x) for x in extra if x and np.isfinite(x) and x > 0]
    if grid is not None and len(grid):
        pts += [float(np.min(grid)), float(np.max(grid))]
    lo, hi = min(pts) / 10, max(pts) * 10
    return np.geomspace(lo, hi, n)


def _gp_with_outputs(gp: GeneralizedPlant, names: Sequence[str]) -> GeneralizedPlant:
    """A copy whose performance outputs also include the given measurements (as 'y:<name>')."""
    extra = [s for s in names if s not in gp.performance]
    if not extra:
        return gp
    im = gp.measurement_index(extra)
    C = np.vstack([gp.C1, gp.C2[im], gp.C2])
    D = np.vstack([gp.D[: gp.n_z], gp.D[gp.n_z:][im], gp.D[gp.n_z:]])
    return GeneralizedPlant(gp.A, gp.B, C, D, gp.n_w, gp.n_z + len(im),
                            state_names=gp.state_names, exogenous=gp.exogenous,
                            controls=gp.controls,
                            performance=tuple(gp.performance) + tuple(f"y:{s}" for s in extra),
                            measurements=gp.measurements, name=gp.name,
                            damping_states=gp.damping_states)


def plain_log_ticks(axis):
    """Tick labels 0.5, 1, 2, 5 instead of 2x10^0 on a log axis spanning few decades."""
    from matplotlib.ticker import FuncFormatter, LogLocator

    lo, hi = axis.get_view_interval()
    if lo > 0 and hi / lo < 1e3:
        axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
        axis.set_minor_locator(LogLocator(base=10, subs=np.arange(1, 10)))
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        axis.set_minor_formatter(FuncFormatter(lambda v, _: ""))


def legend_below(ax):
    ax.legend(fontsize=7.5, loc="upper left", bbox_to_anchor=(0.0, -0.16), borderaxespad=0.0)


def legend_right(ax):
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)


# ----------------------------------------------------------------------------------------------
# singular values
# ----------------------------------------------------------------------------------------------
def sigma_plot(gp, loops, designs, channels, grid=None, weights=None, *, omega=None,
               open_loop: bool = False, bound: float | None = None):
    """Singular values of each channel vs frequency (log-log), one panel per channel.

    Per design every singular value of ``T_channel(j w)`` (thin) and sigma-max (bold), with the
    exact H-infinity peak of that channel (`ClosedLoop.hinf_norm`, slycot ab13dd) marked by a
    star and given in the legend (a peak at DC is drawn at the left edge with a '<').  The
    sampling grid of the tuning objective is shaded, with a rug of its points.  ``bound``
    (a verified lower bound, e.g. `hinf_opt.cases.bounds.lower_bound`'s) is a horizontal line.

    ``weights``: ``{name: weight TF}`` draws ``1/|W(j w)|`` on each panel; a key that is one of
    the channel's performance outputs (as `weights_by_output` gives, values ``TF`` or
    ``(label, TF)``) instead adds a second row of panels with that output unweighted,
    ``|T_z(j w)| / |W_z(j w)|``, against ``1/|W_z|``: since ``||T||_inf < gamma`` implies
    ``|T_z| < gamma/|W_z|``, that is the thesis' comparison of S, T (or KS) with the inverse
    weights.
    """
    gp, loops = _system(gp, loops)
    chs = as_channels(channels)
    ds = _designs(designs, loops)
    cases = ([(OPEN_LOOP, _zero_controllers(loops))] if open_loop else []) + list(ds.items())
    cls = [(lab, ClosedLoop(gp, loops, K)) for lab, K in cases]
    peaks = {}
    for lab, cl in cls:
        for ch in chs:
            peaks[(lab, ch.name)] = cl.hinf_norm(ch) if cl.is_stable() else None
    if omega is None:
        omega = _default_omega([p.peak_frequency for p in peaks.values() if p], grid)
    omega = np.asarray(omega, float)
    wts_line, wts_out = {}, {}
    for key, W in (weights or {}).items():
        lab, tf = W if isinstance(W, tuple) else (key, W)
        if key in gp.performance:
            wts_out[key] = (lab, tf)
        else:
            wts_line[lab] = tf
    rows_out = [[z for z in ch.outputs if z in wts_out] for ch in chs]
    two_rows = any(rows_out)
    nrow, ncol = (2 if two_rows else 1), len(chs)
    fig = new_figure(figsize=(10.5 * ncol, 4.4 * nrow))
    axes = np.atleast_2d(fig.subplots(nrow, ncol, squeeze=False))
    colors = dict(zip([lab for lab, _ in cases if lab != OPEN_LOOP], palette(len(ds))))
    for j, ch in enumerate(chs):
        ax = axes[0, j]
        for lab, cl in cls:
            H = cl.frequency_response(omega, ch)
            sv = np.linalg.svd(H, compute_uv=False)  # (n_w, min(p, m)), descending
            style = _OPEN_STYLE if lab == OPEN_LOOP else {"color": colors[lab]}
            pk = peaks[(lab, ch.name)]
            txt = "unstable" if pk is None else f"peak {pk.value:.4g} at {_fmt_w(pk.peak_frequency)}"
            ax.loglog(omega, sv[:, 0], lw=2.2, label=f"{lab}: sigma_max ({txt})", **style)
            for k in range(1, sv.shape[1]):
                ax.loglog(omega, sv[:, k], lw=0.8, alpha=0.7, label="_nolegend_", **style)
            if pk is not None and pk.value > 0:
                wp, marker = pk.peak_frequency, "*"
                if not (wp > 0 and math.isfinite(wp)):
                    wp, marker = (omega[0], "<") if wp == 0 else (omega[-1], ">")
                ax.plot([wp], [pk.value], marker=marker, ms=13, mec="k", mew=0.8,
                        ls="none", label="_nolegend_", color=style["color"], zorder=5)
        for lab, tf in wts_line.items():
            wr = np.abs(_tf_resp(tf, omega))
            ax.loglog(omega, 1.0 / wr, color="k", ls=":", lw=1.4, label=f"1/|{lab}|")
        if bound is not None:
            ax.axhline(bound, color="k", lw=1.0, ls="-.", zorder=1.5,
                       label=f"lower bound {bound:.4g} (any controller)")
        _grid_marks(ax, grid)
        ax.set_title(f"channel {ch.name}: singular values")
        ax.set_xlabel("frequency (rad/s)")
        ax.set_ylabel("singular value (weighted channel)")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlim(omega[0], omega[-1])
        legend_right(ax)
        if two_rows:
            ax2 = axes[1, j]
            outs = rows_out[j]
            if not outs:
                ax2.set_axis_off()
                continue
            styles = ["-", "--", "-.", ":"]
            for lab, cl in cls:
                style = _OPEN_STYLE if lab == OPEN_LOOP else {"color": colors[lab]}
                H = cl.frequency_response(omega, ch)
                for k, z in enumerate(outs):
                    wl, tf = wts_out[z]
                    row = np.sqrt(np.sum(np.abs(H[:, ch.outputs.index(z), :]) ** 2, axis=1))
                    ax2.loglog(omega, row / np.abs(_tf_resp(tf, omega)),
                               color=style["color"], ls=styles[k % 4], lw=1.6,
                               label=f"{lab}: |{z}|/|{wl}|")
            for k, z in enumerate(outs):
                wl, tf = wts_out[z]
                ax2.loglog(omega, 1.0 / np.abs(_tf_resp(tf, omega)), color="k",
                           ls=styles[k % 4], lw=1.0, alpha=0.8, label=f"1/|{wl}| (limit on {z} at gamma = 1)")
            _grid_marks(ax2, grid)
            ax2.set_title(f"channel {ch.name}: outputs unweighted vs inverse weights")
            ax2.set_xlabel("frequency (rad/s)")
            ax2.set_ylabel("gain (unweighted)")
            ax2.grid(True, which="both", alpha=0.3)
            ax2.set_xlim(omega[0], omega[-1])
            legend_right(ax2)
    return fig


def _tf_resp(tf, omega):
    import control

    sys = control.ss(tf)
    return freqresp(np.asarray(sys.A, float).reshape(sys.nstates, sys.nstates),
                     np.asarray(sys.B, float).reshape(sys.nstates, -1),
                     np.asarray(sys.C, float).reshape(-1, sys.nstates),
                     np.asarray(sys.D, float), omega)[:, 0, 0]


def _grid_marks(ax, grid):
    if grid is None:
        return
    g = np.asarray(grid, float)
    if g.size == 0:
        return
    ax.axvspan(g[0], g[-1], color="0.9", zorder=0,
               label=f"tuning grid {g[0]:.3g}-{g[-1]:.3g} rad/s ({g.size} points)")
    show = g if g.size <= 400 else g[np.unique(np.linspace(0, g.size - 1, 400).astype(int))]
    ax.plot(show, np.full(show.size, 0.0), "|", color="0.35", ms=7, mew=0.6,
            transform=ax.get_xaxis_transform(), clip_on=False, label="_nolegend_")


# ----------------------------------------------------------------------------------------------
# step responses
# ----------------------------------------------------------------------------------------------
def step_plot(gp, loops, designs, channels, *, T=None, open_loop: bool = True):
    """Closed-loop unit-step responses, one panel per (exogenous input, output) pair of the
    channels, with the open loop (every controller zero) as a grey dashed line.

    Outputs may be performance outputs or measurements of the generalised plant.  Computed by
    python-control's ``step_response`` on the closed-loop state space (`ClosedLoop`).  ``T``:
    a time vector or a final time (s); default 5 time constants of the slowest closed-loop
    mode, between 5 and 60 s, each panel then zoomed to where its responses settle (2 %).
    """
    import control

    gp, loops = _system(gp, loops)
    chs = as_channels(channels)
    ds = _designs(designs, loops)
    outs = [z for ch in chs for z in ch.outputs]
    g2 = _gp_with_outputs(gp, outs)

    def name2(z):
        return z if z in gp.performance else f"y:{z}"

    cases = ([(OPEN_LOOP, _zero_controllers(loops))] if open_loop else []) + list(ds.items())
    cls = [(lab, ClosedLoop(g2, loops, K)) for lab, K in cases]
    user_T = T is not None
    if T is None or np.ndim(T) == 0:
        if T is None:
            slow = [np.min(np.abs(cl.eigenvalues(False).real)) for _, cl in cls
                    if cl.A.size and cl.is_stable()]
            tf_ = float(np.clip(5.0 / max(min(slow), 1e-9), 5.0, 60.0)) if slow else 10.0
        else:
            tf_ = float(T)
        T = np.linspace(0.0, tf_, 2001)
    T = np.asarray(T, float)
    pairs = [(ch, w, z) for ch in chs for w in ch.inputs for z in ch.outputs]
    ncol = 1 if len(pairs) == 1 else 2
    nrow = math.ceil(len(pairs) / ncol)
    fig = new_figure(figsize=(6.2 * ncol, 3.6 * nrow))
    axes = np.atleast_1d(fig.subplots(nrow, ncol, squeeze=False).ravel())
    colors = dict(zip(ds, palette(len(ds))))
    for ax, (_ch, w, z) in zip(axes, pairs):
        t_set = T[0]
        ys = []
        for lab, cl in cls:
            sub = cl.channel(Channel((w,), (name2(z),))).to_control()
            r = control.step_response(sub, T)
            y = np.squeeze(r.outputs)
            ys.append(y)
            style = _OPEN_STYLE if lab == OPEN_LOOP else {"color": colors[lab]}
            ax.plot(r.time, y, lw=1.6, label=lab, **style)
        dev = [np.abs(y - y[-1]) for y in ys]
        thr = 0.02 * max(float(np.max(d)) for d in dev)
        for d in dev:  # zoom each panel to where its responses settle (2 % band)
            big = np.flatnonzero(d > thr)
            if big.size:
                t_set = max(t_set, float(T[big[-1]]))
        ax.set_title(f"step {w} -> {z}")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(f"{z}")
        ax.grid(True, alpha=0.3)
        x_end = T[-1]
        if not user_T and thr > 0:
            x_end = float(np.clip(1.5 * t_set, min(T[-1], 2.0), T[-1]))
        ax.set_xlim(T[0], x_end)
        ax.legend(fontsize=8)
    for ax in axes[len(pairs):]:
        ax.set_axis_off()
    return fig


# ----------------------------------------------------------------------------------------------
# loop transfer functions: Bode, Nyquist, margins
# ----------------------------------------------------------------------------------------------
def _loop_gain(gp, loops, ctrls, i):
    """python-control SISO state space of L = -G K for loop i, the other loops closed."""
    import control

    from ..cases.reference import loop_plant

    G = loop_plant(gp, loops, i, ctrls)
    Ak, Bk, Ck, Dk = controller_ss(ctrls[i])
    K = control.ss(Ak, Bk, Ck, Dk) if Ak.size else control.ss([], [], [], Dk)
    Gs = control.ss(G.A, G.B, G.C, G.D) if G.A.size else control.ss([], [], [], G.D)
    return -1 * control.series(K, Gs)


def loop_plots(gp, loops, designs, *, omega=None):
    """Per loop: Bode magnitude and phase and the Nyquist plot of the loop transfer function
    with the other loops closed, gain and phase margins marked (python-control
    ``stability_margins``).

    Sign convention: the loops close ``u = +K y`` on the generalised plant, so with ``G`` the
    plant the loop sees (`hinf_opt.cases.reference.loop_plant`) the closed-loop characteristic
    equation is ``1 - G K = 0``.  What is drawn is the negative-feedback loop gain
    ``L = -G K`` (``1 + L = 0``), so the critical point is -1 and the margins mean the usual
    thing: GM the gain factor (dB) at the phase crossover (-180 deg), PM the phase distance
    from -180 deg at the gain crossover (0 dB), and s.m. = min |1 + L(j w)| the distance of
    the Nyquist curve from -1.  SISO loops only (a MIMO loop is left blank with a note).
    """
    import control

    gp, loops = _system(gp, loops)
    ds = _designs(designs, loops)
    if not ds:
        raise ModelError("designs: loop_plots needs at least one design")
    nl = len(loops)
    fig = new_figure(figsize=(15.5, 5.4 * nl))
    axes = fig.subplots(nl, 3, squeeze=False)
    colors = dict(zip(ds, palette(len(ds))))
    for i, lp in enumerate(loops):
        axm, axp, axn = axes[i]
        if len(lp.measurements) != 1 or len(lp.controls) != 1:
            for ax in (axm, axp, axn):
                ax.set_axis_off()
            axm.text(0.5, 0.5, f"loop '{lp.name}' is MIMO: not drawn", ha="center",
                     transform=axm.transAxes)
            continue
        Ls, w_all = {}, []
        for lab, ctrls in ds.items():
            L = _loop_gain(gp, loops, ctrls, i)
            Ls[lab] = L
            p = np.abs(np.concatenate([L.poles(), L.zeros()]))
            w_all += list(p[(p > 0) & np.isfinite(p)])
        w = np.asarray(omega, float) if omega is not None else _default_omega(
            [x for x in w_all if 1e-3 < x < 1e4], n=3000)
        for lab, L in Ls.items():
            c = colors[lab]
            Lw = _ss_resp(L, w)
            mag = 20 * np.log10(np.maximum(np.abs(Lw), 1e-300))
            ph = np.degrees(np.unwrap(np.angle(Lw)))
            ph -= 360.0 * np.round(ph[0] / 360.0)
            gm, pm, _sm, wpc, wgc, _wms = control.stability_margins(L, returnall=False)
            smv = float(np.min(np.abs(1 + Lw)))
            gm_t = "GM inf" if not np.isfinite(gm) else f"GM {20 * np.log10(gm):.3g} dB at " \
                f"{wpc:.3g} rad/s"
            pm_t = "PM inf" if not np.isfinite(pm) else f"PM {pm:.3g} deg at {wgc:.3g} rad/s"
            axm.semilogx(w, mag, color=c, lw=1.6, label=f"{lab}: {gm_t}; {pm_t}")
            axp.semilogx(w, ph, color=c, lw=1.6, label=lab)
            if np.isfinite(pm) and np.isfinite(wgc) and wgc > 0:
                axm.axvline(wgc, color=c, ls=":", lw=1)
                axp.axvline(wgc, color=c, ls=":", lw=1)
                phg = np.interp(np.log(wgc), np.log(w), ph)
                k180 = -180.0 + 360.0 * np.round((phg + 180.0) / 360.0)
                axp.annotate("", xy=(wgc, phg), xytext=(wgc, k180),
                             arrowprops={"arrowstyle": "<->", "color": c, "lw": 1.2})
                axp.plot([wgc], [phg], "o", color=c, ms=5)
            if np.isfinite(gm) and np.isfinite(wpc) and wpc > 0:
                axp.axvline(wpc, color=c, ls="-.", lw=0.8)
                axm.axvline(wpc, color=c, ls="-.", lw=0.8)
                mg = np.interp(np.log(wpc), np.log(w), mag)
                axm.annotate("", xy=(wpc, mg), xytext=(wpc, 0.0),
                             arrowprops={"arrowstyle": "<->", "color": c, "lw": 1.2})
                axm.plot([wpc], [mg], "s", color=c, ms=5)
            axn.plot(Lw.real, Lw.imag, color=c, lw=1.6, label=f"{lab} (s.m. {smv:.3g})")
            axn.plot(Lw.real, -Lw.imag, color=c, lw=0.9, ls="--", alpha=0.6,
                     label="_nolegend_")
            k = int(np.argmin(np.abs(1 + Lw)))
            axn.plot([-1, Lw.real[k]], [0, Lw.imag[k]], color=c, lw=0.8, ls=":")
        axm.axhline(0.0, color="k", lw=0.8)
        axm.set_ylabel("|L| (dB)")
        axm.set_xlabel("frequency (rad/s)")
        axm.set_title(f"loop '{lp.name}': L = -G K, magnitude (: gain, -. phase crossover)")
        legend_below(axm)
        lo, hi = axp.get_ylim()
        for k180 in np.arange(-180.0 + 360.0 * math.ceil((lo + 180) / 360), hi, 360.0):
            axp.axhline(k180, color="k", lw=0.8)
        axp.set_ylim(lo, hi)
        axp.set_ylabel("phase of L (deg)")
        axp.set_xlabel("frequency (rad/s)")
        axp.set_title(f"loop '{lp.name}': phase (black: -180 deg mod 360)")
        axp.yaxis.set_major_locator(_deg_locator())
        legend_below(axp)
        for ax in (axm, axp):
            ax.grid(True, which="both", alpha=0.3)
            ax.set_xlim(w[0], w[-1])
        t = np.linspace(0, 2 * np.pi, 200)
        axn.plot(np.cos(t), np.sin(t), color="0.6", lw=0.7, ls=":", label="unit circle")
        axn.plot([-1], [0], "r+", ms=14, mew=2, label="critical point -1")
        axn.set_xlim(-2.5, 1.5)
        axn.set_ylim(-2.0, 2.0)
        axn.set_aspect("equal", adjustable="box")
        axn.axhline(0, color="k", lw=0.5)
        axn.axvline(0, color="k", lw=0.5)
        axn.set_xlabel("Re L(jw)")
        axn.set_ylabel("Im L(jw)")
        axn.set_title(f"loop '{lp.name}': Nyquist (w > 0 solid, w < 0 dashed)")
        axn.grid(True, alpha=0.3)
        legend_below(axn)
    return fig


def _deg_locator():
    from matplotlib.ticker import MultipleLocator

    return MultipleLocator(90)


def _ss_resp(sys, w):
    A = np.asarray(sys.A, float).reshape(sys.nstates, sys.nstates)
    B = np.asarray(sys.B, float).reshape(sys.nstates, -1)
    C = np.asarray(sys.C, float).reshape(-1, sys.nstates)
    D = np.asarray(sys.D, float).reshape(C.shape[0] if C.size else 1, -1)
    return freqresp(A, B, C, D, w)[:, 0, 0]


# ----------------------------------------------------------------------------------------------
# eigenvalues
# ----------------------------------------------------------------------------------------------
def eig_map(gp, loops, designs, *, zeta_min: float | None = None, band=None,
            open_loop: bool = True, region=(0.5, 20.0)):
    """Closed-loop eigenvalues (plant + controller states, as the damping constraint sees
    them) per design and with no controller, in the complex plane.

    Left: the electromechanical region (modes with natural frequency in ``region`` rad/s,
    upper half plane); right: every mode.  The cone ``zeta = zeta_min`` is drawn with the
    region it forbids shaded; ``band = (w1, w2)`` adds the arcs ``|s| = w1, w2`` (a
    constraint applied only to modes in that frequency band).
    """
    gp, loops = _system(gp, loops)
    ds = _designs(designs, loops)
    cases = ([(OPEN_LOOP, _zero_controllers(loops))] if open_loop else []) + list(ds.items())
    evs = [(lab, ClosedLoop(gp, loops, K).eigenvalues()) for lab, K in cases]
    colors = dict(zip(ds, palette(len(ds))))
    fig = new_figure(figsize=(13.5, 6.4))
    axz, axf = fig.subplots(1, 2, width_ratios=[1.25, 1])
    lo, hi = region
    sel = np.concatenate([e[(np.abs(e) >= lo) & (np.abs(e) <= hi) & (e.imag > 1e-9)]
                          for _, e in evs]) if evs else np.zeros(0)
    if sel.size:
        ymax = 1.15 * float(np.max(sel.imag))
        xmin = min(1.15 * float(np.min(sel.real)), -0.05 * ymax)
    else:
        ymax, xmin = hi, -hi
    xmax = 0.12 * max(ymax, -xmin)
    labelled: list = []
    for ax, zoom in ((axz, True), (axf, False)):
        for lab, e in evs:
            pts = e[e.imag >= -1e-9] if zoom else e
            z = damping(pts)
            if lab == OPEN_LOOP:
                ax.plot(pts.real, pts.imag, "o", mfc="none", mec="0.4", ms=7, mew=1.2,
                        ls="none", label=f"{lab} (min zeta {np.min(damping(e)):.3f})")
            else:
                ax.plot(pts.real, pts.imag, "x", color=colors[lab], ms=8, mew=2, ls="none",
                        label=f"{lab} (min zeta {np.min(damping(e)):.3f})")
            if zoom:
                for p, zz in zip(pts, z):
                    if any(abs(p - q) < 0.01 * ymax for q in labelled):
                        continue  # the same mode in several designs: label it once
                    labelled.append(p)
                    if xmin <= p.real <= xmax and 1e-9 < p.imag <= ymax and lo <= abs(p) <= hi:
                        ax.annotate(f"{zz:.3f}", (p.real, p.imag), textcoords="offset points",
                                    xytext=(5, 4), fontsize=7,
                                    color="0.35" if lab == OPEN_LOOP else colors[lab])
    axz.set_xlim(xmin, xmax)
    axz.set_ylim(0.0, ymax)
    axf.margins(0.08)
    axf.autoscale_view()
    for ax in (axz, axf):
        X0, X1 = ax.get_xlim()
        Y0, Y1 = ax.get_ylim()
        R = 2 * max(abs(X0), abs(X1), abs(Y0), abs(Y1))
        if zeta_min is not None and 0 < zeta_min < 1:
            sx, sy = -zeta_min * R, math.sqrt(1 - zeta_min ** 2) * R
            ax.fill([0, sx, R, R, sx], [0, sy, sy, -sy, -sy], color="tab:red", alpha=0.08,
                    lw=0, label=f"zeta < {zeta_min:g} (forbidden)")
            ax.plot([sx, 0, sx], [sy, 0, -sy], color="tab:red", lw=1.2,
                    label=f"zeta = {zeta_min:g}")
        if band is not None:
            t = np.linspace(0, 2 * np.pi, 400)
            for k, r in enumerate(band):
                ax.plot(r * np.cos(t), r * np.sin(t), color="tab:purple", lw=0.9, ls="--",
                        label=f"band {band[0]:g}-{band[1]:g} rad/s" if k == 0 else "_nolegend_")
        ax.axvline(0, color="k", lw=0.8)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_xlim(X0, X1)
        ax.set_ylim(Y0, Y1)
        ax.set_xlabel("real part (1/s)")
        ax.set_ylabel("imaginary part (rad/s)")
        ax.grid(True, alpha=0.3)
    axz.set_title(f"closed-loop modes, {lo:g}-{hi:g} rad/s (labels: damping ratio)")
    axf.set_title("all closed-loop modes (plant + controllers)")
    axz.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0.0, -0.13), ncols=3)
    return fig
