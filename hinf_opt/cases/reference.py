"""Reference designs to measure tuned controllers against, on any case or generalised plant.

- `lead_lag_pss`: the classical phase-compensation (lead-lag) PSS of the thesis' App. A, designed
  at the dominant (least-damped electromechanical) mode of one loop;
- `full_order_bound`: the full-order H-infinity controller of `control.hinfsyn` (SLICOT sb10ad)
  on chosen channels, always verified by the closed-loop norm its own controller reaches.
  That level is what one (centralised, full-order) controller demonstrably reaches: an
  estimate *from above* of the full-order optimum, and so no bound on anything a
  fixed-structure design reaches (sb10ad's gamma iteration, the regularisation and the
  residualised fast poles can leave it far above the optimum);
- `lower_bound`: a verified lower bound on every controller's sampled objective and exact
  norm (any structure, any order): at each frequency, the part of P11 that no P12 X P21
  can cancel (Parrott);
- `loop_plant`: the plant one loop sees (its controls -> its measurements) with the other loops
  closed, the transfer function both designs (and `hinf_opt.report.plots.loop_plots`) start from.

Sign convention (as everywhere in hinf_opt): a loop closes ``u = +K(s) y`` on the generalised
plant, so the closed-loop characteristic equation of a SISO loop is ``1 - G(s) K(s) = 0`` with
``G`` the `loop_plant`.  The negative-feedback loop gain, whose margins mean the usual thing, is
``L = -G K``.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from ..verify.analysis import ClosedLoop, controller_ss, damping
from ..model.closed_loop import NUMPY_OPS, Loop
from ..model.closed_loop import closed_loop_state_space as lft_state_space
from ..compile.fixed_modes import structural_loop_states
from ..errors import ModelError
from ..model.systems import GeneralizedPlant, Plant

__all__ = ["as_system", "loop_plant", "mode_residues", "lead_lag_pss"]


# ----------------------------------------------------------------------------------------------
# inputs: a Case or a generalised plant with loops
# ----------------------------------------------------------------------------------------------
def as_system(system, loops=None, loop=None) -> tuple[GeneralizedPlant, list[Loop], object]:
    """(generalised plant, loops, case or None) from a `Case` or a `GeneralizedPlant`."""
    from . import Case

    if isinstance(system, str):
        from .. import cases

        system = cases.load(system)
    if isinstance(system, Case):
        return system.generalized, list(loops) if loops is not None else list(system.loops), \
            system
    if isinstance(system, GeneralizedPlant):
        if loops is None and isinstance(loop, Loop):
            loops = [loop]
        if loops is None:
            raise ModelError("loops: a GeneralizedPlant needs the loops (hinf_opt.Loop, "
                             "measurements -> controls); got none")
        if isinstance(loops, Loop):
            loops = [loops]
        return system, list(loops), None
    raise ModelError(f"system: expected a hinf_opt.cases.Case, a case name or a "
                     f"GeneralizedPlant, got {type(system).__name__}")


def _loop_index(loops: Sequence[Loop], loop) -> int:
    if loop is None:
        if len(loops) != 1:
            raise ModelError(f"loop: the system has {len(loops)} loops "
                             f"({', '.join(lp.name for lp in loops)}); say which one")
        return 0
    if isinstance(loop, Loop):
        for i, lp in enumerate(loops):
            if lp == loop:
                return i
        raise ModelError(f"loop: {loop} is not one of the system's loops")
    if isinstance(loop, (int, np.integer)):
        if not 0 <= int(loop) < len(loops):
            raise ModelError(f"loop: index {loop} out of range 0..{len(loops) - 1}")
        return int(loop)
    names = [lp.name for lp in loops]
    if loop not in names:
        raise ModelError(f"loop: no loop named '{loop}'; loops: {', '.join(names)}")
    return names.index(loop)


def _other_controllers(loops, index, controllers) -> list:
    """Controllers of the loops other than ``index`` (zero when not given: that loop open)."""
    out = []
    for i, lp in enumerate(loops):
        if i == index:
            continue
        K = None
        if isinstance(controllers, Mapping):
            K = controllers.get(lp.name)
        elif controllers is not None:
            if len(controllers) != len(loops):
                raise ModelError(f"controllers: give one per loop ({len(loops)}) or a dict by "
                                 f"loop name; got {len(controllers)}")
            K = controllers[i]
        out.append(np.zeros((len(lp.controls), len(lp.measurements))) if K is None else K)
    return out


def loop_plant(gp, loops=None, loop=None, controllers=None, *,
               loop_states_only: bool = True) -> Plant:
    """The plant loop ``loop`` sees: from its controls to its measurements, the other loops
    closed with ``controllers`` (a list in loop order or a dict by loop name; a loop without a
    controller is open).  ``gp`` may be a `Case` (its loops are used).

    With ``loop_states_only`` the states that cannot reach the loop (augw's weight states: not
    reachable from its controls or not reaching its measurements) are dropped; the transfer
    function is the same.  Closing
    ``u = +K y`` around this plant gives the closed loop of `hinf_opt.ClosedLoop`.
    """
    gp, loops, _ = as_system(gp, loops, loop)
    i = _loop_index(loops, loop)
    lp = loops[i]
    im = gp.measurement_index(lp.measurements)
    ic = gp.control_index(lp.controls)
    others = [loops[j] for j in range(len(loops)) if j != i]
    names_in = tuple(lp.controls)
    names_out = tuple(lp.measurements)
    if not others:
        mask = (structural_loop_states(gp.A, gp.B2[:, ic], gp.C2[im]) if loop_states_only
                else np.ones(gp.n_states, bool))
        return Plant(gp.A[np.ix_(mask, mask)], gp.B2[mask][:, ic], gp.C2[im][:, mask],
                     gp.D22[np.ix_(im, ic)],
                     state_names=tuple(np.array(gp.state_names)[mask]), input_names=names_in,
                     output_names=names_out, name=f"{gp.name or 'plant'}:{lp.name}")
    # a generalised plant whose exogenous input is this loop's control injection and whose
    # performance output is this loop's measurement; the other loops close around it
    B = np.hstack([gp.B2[:, ic], gp.B2])
    C = np.vstack([gp.C2[im], gp.C2])
    D = np.block([[gp.D22[np.ix_(im, ic)], gp.D22[im]], [gp.D22[:, ic], gp.D22]])
    g2 = GeneralizedPlant(gp.A, B, C, D, len(ic), len(im), state_names=gp.state_names,
                          exogenous=tuple(f"{s}@in" for s in names_in), controls=gp.controls,
                          performance=tuple(f"{s}@out" for s in names_out),
                          measurements=gp.measurements, name=gp.name,
                          damping_states=gp.damping_states)
    cl = ClosedLoop(g2, others, _other_controllers(loops, i, controllers))
    mask = cl.loop_mask if loop_states_only else np.ones(cl.A.shape[0], bool)
    return Plant(cl.A[np.ix_(mask, mask)], cl.B[mask], cl.C[:, mask], cl.D,
                 state_names=tuple(np.array(cl.state_names)[mask]), input_names=names_in,
                 output_names=names_out, name=f"{gp.name or 'plant'}:{lp.name}")


def mode_residues(G: Plant) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues of a SISO plant and the residue of its transfer function at each:
    G(s) = sum_i R_i / (s - lambda_i) + D (A diagonalisable)."""
    if G.n_inputs != 1 or G.n_outputs != 1:
        raise ModelError(f"mode_residues needs a SISO plant, got {G.n_outputs}x{G.n_inputs}")
    ev, V = np.linalg.eig(G.A)
    W = np.linalg.solve(V, np.eye(V.shape[0]))
    R = (G.C @ V)[0] * (W @ G.B)[:, 0]
    return ev, R


# ----------------------------------------------------------------------------------------------
# the classical lead-lag PSS (thesis App. A)
# ----------------------------------------------------------------------------------------------
def _siso_lft_eigs(G: Plant, num, den, k: float) -> np.ndarray:
    """Eigenvalues of the loop u = +k C(s) y around the SISO plant G."""
    Ak, Bk, Ck, Dk = controller_ss((num, den))
    n = G.n_states
    z = np.zeros
    P = (G.A, z((n, 0)), G.B, z((0, n)), G.C, z((0, 0)), z((0, 1)), z((1, 0)), G.D)
    if np.any(G.D):
        q = 1.0 - float(G.D[0, 0]) * k * float(Dk[0, 0])
        if abs(q) < 1e-12:
            return np.full(n + Ak.shape[0], np.nan + 0j)
    A = lft_state_space(NUMPY_OPS, P, Ak, Bk, k * Ck, k * Dk)[0]
    return np.linalg.eigvals(A)


def _wrap(phi: float) -> float:
    """An angle in radians wrapped to (-pi, pi]."""
    phi = math.fmod(phi + math.pi, 2 * math.pi)
    if phi <= 0:
        phi += 2 * math.pi
    return phi - math.pi


def lead_lag_pss(system, loop=None, *, loops=None, controllers=None, mode=None,
                 band=(0.6, 20.0), target_damping: float = 0.3,
                 max_phase_per_stage: float = 60.0, stages: int | None = None,
                 washout: float | None = None, phase_from: str = "residue",
                 allow_negative_gain: bool = True, criterion: str = "mode",
                 gain_range: tuple[float, float] | None = None):
    """The classical phase-compensation PSS of the thesis' App. A for one loop.

    The thesis' procedure (App. A.1): at the frequency of the dominant mode read the phase of
    the loop, cover the phase requirement with phase-lead stages ``(1 + a T s)/(1 + T s)`` whose
    maximum lead ``asin((a - 1)/(a + 1))`` is the phase per stage at ``w_max = 1/(T sqrt a)``
    equal to the mode frequency (two stages when one would need a large ``a``), and choose the
    gain ``k`` on the root locus of the critical poles.  Here, generally:

    1. ``G`` = `loop_plant` (this loop's controls -> measurements, other loops closed with
       ``controllers``, open when not given); it must be SISO.
    2. The dominant mode: the least-damped complex mode with natural frequency in ``band``
       (rad/s; default 0.6-20, i.e. 0.1-3 Hz) that the loop can see (non-negligible residue);
       or ``mode`` (an eigenvalue, the nearest is taken).
    3. The phase to compensate: with ``u = +K y`` the mode moves by ``dlambda = R K(lambda)``
       for a small gain (``R`` the residue of ``G`` at ``lambda``), straight to the left when
       ``arg(R K) = 180 deg``.  So ``phi = 180 - arg(R)`` (``phase_from="residue"``) or
       ``180 - arg G(j w_d)`` (``"bode"``, the thesis' Bode reading; nearly equal for a lightly
       damped mode), minus the washout's lead when ``washout`` (T_w, s) is given.  With
       ``allow_negative_gain`` a requirement beyond +-90 deg is met with a negative gain
       instead (phi - 180).
    4. Stages: ``stages`` or the fewest with ``|phi|/stages <= max_phase_per_stage`` (deg);
       each gives ``phi/stages`` at ``w_d = Im(lambda)`` (lag stages, a < 1, for a negative
       requirement).
    5. The gain: a root locus in k (log grid, then bisection) following the mode continuously
       from k = 0: the smallest k at which its damping (``criterion="mode"``) or the minimum
       damping of all loop modes (``"all"``) reaches ``target_damping`` while the loop stays
       stable; if it never does, the k of the best damping on the locus.

    ``system`` is a `hinf_opt.cases.Case` (or a case name) with ``loop`` a loop name, or a
    `GeneralizedPlant` with ``loop`` a `Loop` (and ``loops``, all the loops, when others
    exist).

    Returns ``((num, den), info)``: the controller (u = +K y, numpy coefficients, highest power
    first) and a dict of what was done (mode, frequency, phases, stages, a, T, gain, achieved
    damping of the mode and of all loop modes, whether the target was reached).
    """
    gp, loops, _ = as_system(system, loops, loop)
    i = _loop_index(loops, loop)
    lp = loops[i]
    if phase_from not in ("residue", "bode"):
        raise ModelError(f"phase_from: expected 'residue' or 'bode', got {phase_from!r}")
    if criterion not in ("mode", "all"):
        raise ModelError(f"criterion: expected 'mode' or 'all', got {criterion!r}")
    if not 0 < max_phase_per_stage < 90:
        raise ModelError(f"max_phase_per_stage: expected 0 < deg < 90, got {max_phase_per_stage}")
    if not 0 < target_damping < 1:
        raise ModelError(f"target_damping: expected 0 < zeta < 1, got {target_damping}")
    if stages is not None and (int(stages) != stages or stages < 1):
        raise ModelError(f"stages: expected a positive integer, got {stages!r}")
    if washout is not None and not washout > 0:
        raise ModelError(f"washout: expected a time constant T_w > 0 (s), got {washout!r}")
    G = loop_plant(gp, loops, i, controllers)
    if G.n_inputs != 1 or G.n_outputs != 1:
        raise ModelError(f"loop '{lp.name}': a lead-lag PSS needs a SISO loop, this one has "
                         f"{G.n_outputs} measurement(s) and {G.n_inputs} control(s)")
    ev, R = mode_residues(G)
    zeta = damping(ev)
    seen = np.abs(R) > 1e-8 * max(np.max(np.abs(R)), 1e-300)
    if mode is not None:
        j = int(np.argmin(np.abs(ev - complex(mode)) + 1e300 * (ev.imag < 0)))
        if not seen[j]:
            raise ModelError(f"mode: the loop '{lp.name}' cannot see the mode {ev[j]:.4g} "
                             "(its residue is zero: uncontrollable or unobservable)")
    else:
        lo, hi = band
        cand = np.flatnonzero((ev.imag > 0) & (np.abs(ev) >= lo) & (np.abs(ev) <= hi) & seen)
        if cand.size == 0:
            raise ModelError(f"band: no complex mode the loop '{lp.name}' can see has a natural "
                             f"frequency in [{lo}, {hi}] rad/s; modes: "
                             + ", ".join(f"{e:.3g}" for e in ev[ev.imag >= 0]))
        j = int(cand[np.argmin(zeta[cand])])
    lam = complex(ev[j])
    wd = abs(lam.imag)
    if wd <= 0:
        raise ModelError(f"mode: {lam:.4g} is real; phase compensation needs an oscillatory "
                         "mode")
    Rj = complex(R[j])
    g_jw = complex(G.frequency_response([wd])[0, 0, 0])
    ref_angle = math.atan2(Rj.imag, Rj.real) if phase_from == "residue" else \
        math.atan2(g_jw.imag, g_jw.real)
    wash_phase = math.atan2(1.0, wd * washout) if washout else 0.0  # s Tw/(1 + s Tw) at j wd
    phi = _wrap(math.pi - ref_angle - wash_phase)
    sign = 1.0
    if allow_negative_gain and abs(phi) > math.pi / 2:
        sign, phi = -1.0, _wrap(phi - math.pi)
    n_st = int(stages) if stages is not None else \
        max(1, math.ceil(abs(math.degrees(phi)) / max_phase_per_stage - 1e-12))
    ps = phi / n_st
    if abs(ps) >= math.radians(89.0):
        raise ModelError(f"stages: {n_st} stage(s) would each need {math.degrees(ps):.1f} deg; "
                         "give more stages")
    a = (1 + math.sin(ps)) / (1 - math.sin(ps))
    T = 1.0 / (wd * math.sqrt(a))
    num, den = np.array([1.0]), np.array([1.0])
    for _ in range(n_st):
        num = np.polymul(num, [a * T, 1.0])
        den = np.polymul(den, [T, 1.0])
    if washout:
        num = np.polymul(num, [washout, 0.0])
        den = np.polymul(den, [washout, 1.0])
    num = sign * num
    k, locus = _choose_gain(G, num, den, lam, Rj, target_damping, criterion, gain_range)
    K = (k * num, den.copy())
    # the achieved closed loop, through the same ClosedLoop the rest of hinf_opt uses
    Ks = _other_controllers(loops, -1, controllers)  # every loop's, in order
    Ks[i] = K
    cl = ClosedLoop(gp, loops, Ks)
    ev_cl = cl.eigenvalues()
    jm = int(np.argmin(np.abs(ev_cl - locus["final"])))
    info = {
        "loop": lp.name,
        "method": "thesis App. A phase compensation at the dominant mode "
                  f"(phase from the {phase_from}; gain on the root locus, criterion "
                  f"'{criterion}')",
        "mode": lam, "frequency": wd, "natural_frequency": abs(lam),
        "open_loop_damping": float(zeta[j]),
        "residue": Rj, "residue_phase_deg": math.degrees(math.atan2(Rj.imag, Rj.real)),
        "bode_phase_deg": math.degrees(math.atan2(g_jw.imag, g_jw.real)),
        "washout": washout, "washout_phase_deg": math.degrees(wash_phase),
        "phase_to_compensate_deg": math.degrees(phi), "gain_sign": int(sign),
        "stages": n_st, "phase_per_stage_deg": math.degrees(ps), "a": a, "T": T,
        "gain": k, "target_damping": target_damping,
        "target_reached": locus["reached"],
        "achieved_mode": complex(ev_cl[jm]),
        "achieved_damping": float(damping(ev_cl[jm:jm + 1])[0]),
        "min_damping": cl.min_damping(),
        "stable": cl.is_stable(),
        "text": _lead_lag_text(k * sign, a, T, n_st, washout),
    }
    return K, info


def _lead_lag_text(k, a, T, n, washout):
    st = f"((1 + {a * T:.4g} s)/(1 + {T:.4g} s))" + (f"^{n}" if n > 1 else "")
    wo = f" {washout:.4g} s/(1 + {washout:.4g} s)" if washout else ""
    return f"{k:.4g}{wo} {st}"


def _track(G, num, den, lam, ks):
    """Follow the mode starting at ``lam`` along the gains ``ks`` (ascending)."""
    cur = lam
    out = []
    for k in ks:
        e = _siso_lft_eigs(G, num, den, float(k))
        if not np.all(np.isfinite(e)):
            out.append((k, cur, np.nan, np.nan, False))
            continue
        up = e[e.imag >= -1e-12]
        cur = complex(up[np.argmin(np.abs(up - cur))])
        d = damping(e)
        out.append((k, cur, float(damping(np.array([cur]))[0]), float(np.min(d)),
                    bool(np.all(e.real < 0))))
    return out


def _choose_gain(G, num, den, lam, R, target, criterion, gain_range):
    z0 = float(damping(np.array([lam]))[0])
    if gain_range is None:
        s = abs(R * complex(np.polyval(num, lam) / np.polyval(den, lam)))
        k0 = abs(lam) * max(target - z0, 0.05) / max(s, 1e-300)
        lo, hi = k0 * 1e-3, k0 * 1e3
    else:
        lo, hi = (float(g) for g in gain_range)
        if not 0 < lo < hi:
            raise ModelError(f"gain_range: expected 0 < k_lo < k_hi, got {gain_range}")
    ks = np.geomspace(lo, hi, 241)
    col = 2 if criterion == "mode" else 3
    path = _track(G, num, den, lam, ks)
    prev = (0.0, lam)
    for row in path:
        k, cur, zm, za, stable = row
        if not stable:
            break
        if row[col] >= target:
            a, b, start = prev[0], k, prev[1]
            for _ in range(60):  # bisection, re-tracking from the last point below the target
                mid = 0.5 * (a + b) if a == 0 else math.sqrt(a * b)
                sub = np.geomspace(max(a, mid * 1e-3), mid, 8) if a > 0 else np.array([mid])
                r = _track(G, num, den, start, sub)[-1]
                if r[4] and r[col] >= target:
                    b = mid
                else:
                    a, start = mid, r[1]
                if b - a <= 1e-9 * b:
                    break
            fin = _track(G, num, den, start, np.array([b]))[-1]
            return b, {"reached": True, "final": fin[1]}
        prev = (k, cur)
    ok = [r for r in path if r[4]]
    if not ok:
        raise ModelError("gain_range: the loop is unstable for every gain on the locus "
                         f"[{lo:.3g}, {hi:.3g}]")
    best = max(ok, key=lambda r: r[col])
    return float(best[0]), {"reached": False, "final": best[1]}


