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

from ..model.channels import Channel
from ..verify.analysis import ClosedLoop, controller_ss, damping, hinf_norm
from ..model.closed_loop import NUMPY_OPS, Loop
from ..model.closed_loop import closed_loop_state_space as lft_state_space
from ..compile.fixed_modes import structural_loop_states
from ..errors import ModelError, UnstableClosedLoopError
from ..model.systems import GeneralizedPlant, Plant

__all__ = ["loop_plant", "mode_residues", "lead_lag_pss", "full_order_bound", "lower_bound",
           "channel_lower_bound"]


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


# ----------------------------------------------------------------------------------------------
# the full-order H-infinity bound (control.hinfsyn / SLICOT sb10ad), verified
# ----------------------------------------------------------------------------------------------
_SB10AD_INFO = {
    1: "P12 loses column rank on the imaginary axis ([A - jwI, B2; C1, D12]): the plant or a "
       "weight has a zero (or an uncontrolled pole) on the imaginary axis, e.g. an integrator "
       "in a weight; move it slightly into the left half-plane",
    2: "P21 loses row rank on the imaginary axis ([A - jwI, B1; C2, D21]): an exogenous input "
       "cannot excite, or a measurement cannot see, a mode on the imaginary axis",
    3: "D12 is not full column rank (every control must reach a performance output directly)",
    4: "D21 is not full row rank (every measurement must carry some exogenous noise directly)",
    5: "the SVD in SLICOT did not converge",
    6: "the controller is not admissible (gamma too small)",
    7: "the X-Riccati equation was not solved (gamma too small or numerical difficulties)",
    8: "the Y-Riccati equation was not solved (gamma too small or numerical difficulties)",
    9: "the determinant of Im2 + Tu D11hat Ty D22 is zero",
    10: "numerical problems estimating singular values of the D11 blocks",
    11: "I - D22 Dk is singular",
    12: "no stabilising controller was found",
}


def _one_blas_thread():
    """slycot ships its own threaded OpenBLAS; on these small matrices its threads only
    contend (sb10ad took 2.3 s instead of 0.16 s per call on a loaded 2-core machine)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - a declared dependency
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _sb10ad(P, ny, nu, gamma, job):
    import slycot
    from slycot.exceptions import SlycotArithmeticError, SlycotParameterError

    A, B, C, D = P
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    try:
        with _one_blas_thread():
            out = slycot.sb10ad(n, m, p, nu, ny, gamma, A, B, C, D, job=job)
    except SlycotArithmeticError as exc:
        info = getattr(exc, "info", None)
        return None, info, _SB10AD_INFO.get(info, str(exc))
    except SlycotParameterError as exc:
        return None, getattr(exc, "info", None), str(exc)
    return out, 0, ""


def _cl_blocks(P, nw, nz, K):
    """Lower LFT (u = +K y) of P = (A, B, C, D) with inputs [w (nw); u] and outputs
    [z (nz); y]."""
    A, B, C, D = P
    blocks = (A, B[:, :nw], B[:, nw:], C[:nz], C[nz:], D[:nz, :nw], D[:nz, nw:], D[nz:, :nw],
              D[nz:, nw:])
    return lft_state_space(NUMPY_OPS, blocks, *K)


def _verify(P, nw, nz, K):
    """The closed-loop H-inf norm and peak frequency reached by K on P (inf if unstable).

    slycot's ab13dd, checked against a dense frequency sweep: on the flat (nearly all-pass)
    sigma curves of H-inf optimal loops ab13dd can stop below the sampled maximum; then the
    band-limited Hamiltonian iteration of `hinf_norm` refines from the sampled peak.
    """
    from ..verify.analysis import sigma_max
    from ..model.systems import freqresp

    Acl, Bcl, Ccl, Dcl = _cl_blocks(P, nw, nz, K)
    try:
        r = hinf_norm(Acl, Bcl, Ccl, Dcl)
    except UnstableClosedLoopError:
        return float("inf"), None
    ev = np.abs(np.linalg.eigvals(Acl)) if Acl.size else np.ones(1)
    lo, hi = max(ev.min(), 1e-6) * 1e-3, ev.max() * 1e3
    w = np.unique(np.concatenate([np.geomspace(lo, hi, 4000), ev]))
    s = sigma_max(freqresp(Acl, Bcl, Ccl, Dcl, w))
    k = int(np.argmax(s))
    if s[k] > r.value * (1 + 1e-9):
        rb = hinf_norm(Acl, Bcl, Ccl, Dcl, band=(0.0, float(hi)), check_stable=False)
        if rb.value > r.value:
            return rb.value, rb.peak_frequency
    return r.value, r.peak_frequency


def _tidy_controller(K, cutoff):
    """Residualise the controller's stable poles faster than ``cutoff`` rad/s.

    sb10ad's controllers for regularised problems (eps on D12/D21) carry poles near
    1/eps^2 times the plant's speed (e.g. -3e9 on ch3_siso with eps = 1e-3) that make the closed
    loop so stiff that ab13dd's answer depends on its scaling option by 1 %.  Those states act
    as static gains over every frequency that matters: block-diagonalise (ordered real Schur
    form + Sylvester equation) and replace the fast block by its DC gain.
    """
    import scipy.linalg as sl

    Ak, Bk, Ck, Dk = K
    n = Ak.shape[0]
    if n == 0:
        return K, 0
    ev = np.linalg.eigvals(Ak)
    fast = (np.abs(ev) > cutoff) & (ev.real < 0)
    nf = int(np.sum(fast))
    if nf == 0:
        return K, 0
    T, Z, ns = sl.schur(Ak, output="real", sort=lambda re, im: abs(complex(re, im)) <= cutoff
                        or re >= 0)
    if ns != n - nf:
        return K, 0
    T11, T12, T22 = T[:ns, :ns], T[:ns, ns:], T[ns:, ns:]
    X = sl.solve_sylvester(T11, -T22, -T12)  # T11 X - X T22 + T12 = 0 decouples the blocks
    Bz, Cz = Z.T @ Bk, Ck @ Z
    B1 = Bz[:ns] - X @ Bz[ns:]
    B2 = Bz[ns:]
    C1 = Cz[:, :ns]
    C2 = Cz[:, :ns] @ X + Cz[:, ns:]
    D = Dk - C2 @ np.linalg.solve(T22, B2)
    return (T11, B1, C1, D), nf


def _restricted(gp, ch: Channel, meas, ctrls):
    iw = gp.exogenous_index(ch.inputs)
    iz = gp.performance_index(ch.outputs)
    im = gp.measurement_index(meas)
    ic = gp.control_index(ctrls)
    B = np.hstack([gp.B1[:, iw], gp.B2[:, ic]])
    C = np.vstack([gp.C1[iz], gp.C2[im]])
    D = np.block([[gp.D11[np.ix_(iz, iw)], gp.D12[np.ix_(iz, ic)]],
                  [gp.D21[np.ix_(im, iw)], gp.D22[np.ix_(im, ic)]]])
    return (gp.A.copy(), B, C, D), len(iw), len(iz)


def _regularise(P, nw, nz, ny, nu, eps, regularize):
    """Add eps*u outputs when D12 lacks column rank, eps noise on y when D21 lacks row rank."""
    A, B, C, D = P
    n = A.shape[0]
    D12, D21 = D[:nz, nw:], D[nz:, :nw]
    tol = math.sqrt(np.finfo(float).eps)

    def rank(M):
        if M.size == 0:
            return 0
        s = np.linalg.svd(M, compute_uv=False)
        return int(np.sum(s > tol * max(1.0, s[0])))

    reg = {}
    if rank(D12) < nu:
        reg["D12"] = f"{nu} output(s) {eps:g} u added to the performance (D12 had rank " \
                     f"{rank(D12)} < {nu} controls)"
    if rank(D21) < ny:
        reg["D21"] = f"{ny} input(s) {eps:g} v added to the measurements (D21 had rank " \
                     f"{rank(D21)} < {ny} measurements)"
    if reg and not regularize:
        raise ModelError("regularize: hinfsyn's assumptions fail (" + "; ".join(reg.values())
                         + ") and regularize=False")
    if "D12" in reg:
        C = np.vstack([C[:nz], np.zeros((nu, n)), C[nz:]])
        D = np.vstack([D[:nz], np.hstack([np.zeros((nu, nw)), eps * np.eye(nu)]), D[nz:]])
        nz += nu
    if "D21" in reg:
        B = np.hstack([B[:, :nw], np.zeros((n, ny)), B[:, nw:]])
        D = np.hstack([D[:, :nw], np.vstack([np.zeros((nz, ny)), eps * np.eye(ny)]), D[:, nw:]])
        nw += ny
    return (A, B, C, D), nw, nz, reg


def _check_assumptions(P, nw, nz, ny, nu, label):
    """hinfsyn's (A1), (A3), (A4), checked before SLICOT (whose gamma iteration can hang on a
    plant that violates them)."""
    import control

    A, B, C, D = P
    n = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 1))) if n else 1.0
    parts = [(B[:, nw:], C[:nz], D[:nz, nw:], 1), (B[:, :nw], C[nz:], D[nz:, :nw], 2)]
    for Bx, Cx, Dx, info in parts:
        if n == 0:
            continue
        z = control.ss(A, Bx, Cx, Dx).zeros()
        bad = z[np.isfinite(z) & (np.abs(z.real) <= 1e-9 * scale)]
        if bad.size:
            raise ModelError(f"channels: hinfsyn cannot be applied to {label}: "
                             f"{_SB10AD_INFO[info]} (zeros at "
                             + ", ".join(f"{b:.4g}" for b in bad[:4]) + ")")
    ev = np.linalg.eigvals(A) if n else np.zeros(0)
    for lam in ev[ev.real >= -1e-9 * scale]:
        M = A - lam * np.eye(n)
        if np.linalg.matrix_rank(np.hstack([M, B[:, nw:]]), tol=1e-9 * scale) < n:
            raise ModelError(f"channels: hinfsyn cannot be applied to {label}: the mode "
                             f"{lam:.4g} is not stabilisable from the controls")
        if np.linalg.matrix_rank(np.vstack([M, C[nz:]]), tol=1e-9 * scale) < n:
            raise ModelError(f"channels: hinfsyn cannot be applied to {label}: the mode "
                             f"{lam:.4g} is not detectable from the measurements")


def _bound_one(gp, ch, meas, ctrls, eps, regularize, rtol, max_iter, fast_pole_cutoff):
    import control

    P0, nw0, nz0 = _restricted(gp, ch, meas, ctrls)
    ny, nu = len(meas), len(ctrls)
    P, nw, nz, reg = _regularise(P0, nw0, nz0, ny, nu, eps, regularize)
    label = f"channel {ch.name} with {', '.join(meas)} -> {', '.join(ctrls)}"
    _check_assumptions(P, nw, nz, ny, nu, label)
    out, info, msg = _sb10ad(P, ny, nu, 1e100, 3)  # what control.hinfsyn does
    if out is None:
        raise ModelError(f"channels: hinfsyn failed on channel {ch.name} with "
                         f"{', '.join(meas)} -> {', '.join(ctrls)} (sb10ad info {info}: {msg})"
                         + ("; regularised: " + "; ".join(reg.values()) if reg else ""))
    claimed = float(out[0])
    ev_p = np.abs(np.linalg.eigvals(P[0])) if P[0].size else np.ones(1)
    cutoff = fast_pole_cutoff if fast_pole_cutoff is not None else 1e4 * max(1.0, ev_p.max())

    def controller(res):
        K = tuple(np.atleast_2d(np.asarray(m, float)) for m in res[1:5])
        return _tidy_controller(K, cutoff)[0]

    K0 = controller(out)
    v0, pk0 = _verify(P0, nw0, nz0, K0)
    best = (v0, pk0, K0)
    infeasible_below = None
    tried = 0
    # sb10ad's own gamma iteration may stop at a level its controller does not reach: bisect
    # on gamma with single sub-optimal syntheses (job 4), accepting a level only when the
    # controller verifiably reaches it on the unregularised channel
    if not v0 <= claimed * (1 + rtol):
        lo = claimed
        hi = v0 if math.isfinite(v0) else None
        g = claimed * 1.01 if hi is None else 0.5 * (lo + hi)
        while tried < max_iter:
            tried += 1
            res, _info, _ = _sb10ad(P, ny, nu, g, 4)
            ok = False
            if res is not None:
                K = controller(res)
                v, pk = _verify(P0, nw0, nz0, K)
                if v < best[0]:
                    best = (v, pk, K)
                ok = v <= g * (1 + rtol)
            if ok:
                hi = g
            else:
                lo = g
                if res is None:
                    infeasible_below = g if infeasible_below is None else max(infeasible_below,
                                                                              g)
            if hi is None:
                g = g * 2.0
                if g > 1e12 * max(claimed, 1.0):
                    break
                continue
            if hi - lo <= rtol * hi:
                break
            g = 0.5 * (lo + hi)
    v, pk, K = best
    if not math.isfinite(v):
        raise ModelError(f"channels: hinfsyn found no controller that stabilises channel "
                         f"{ch.name} (claimed level {claimed:.6g})")
    Ks = control.ss(*K)
    return {"channel": ch.name, "claimed": claimed, "verified": float(v),
            "peak_frequency": None if pk is None else float(pk), "controller": Ks,
            "controller_order": int(K[0].shape[0]), "fast_pole_cutoff": cutoff,
            "hinfsyn_verified": float(v0), "infeasible_below": infeasible_below,
            "bisection_steps": tried, "regularization": reg or None,
            "measurements": list(meas), "controls": list(ctrls)}


def full_order_bound(system, channels=None, loops=None, *, eps: float = 1e-3,
                     regularize: bool = True, rtol: float = 1e-4, max_iter: int = 40,
                     fast_pole_cutoff: float | None = None) -> dict:
    """The full-order H-infinity controller of ``control.hinfsyn`` (SLICOT sb10ad) on the
    generalised plant restricted to ``channels`` (exogenous -> performance) and the loops'
    measurements -> controls (one centralised controller over all loops), verified.

    sb10ad's gamma iteration can claim a level its own controller does not reach (SMIB, w2 ->
    [z2; z6], e2 -> Vref: 0.868 claimed, 9.37 reached).  So ``verified`` is always the exact
    closed-loop norm (slycot ab13dd) that the returned controller reaches on the
    *unregularised* channel, and when it exceeds the claim by more than ``rtol``, single
    syntheses at fixed gamma (sb10ad job 4) are bisected between the claim and the verified
    level, keeping the controller with the smallest verified norm.  ``verified`` is what a
    full-order controller demonstrably reaches: an upper estimate of the full-order optimum
    (which is itself a lower bound for any fixed-structure controller on that channel), so
    ``verified`` bounds nothing a fixed-structure design reaches; for a verified lower bound
    see `lower_bound`.

    When D12 lacks column rank (a control reaching no performance output directly) or D21
    lacks row rank, ``eps`` * u is added to the performance outputs / ``eps`` * v noise to the
    measurements (``regularize=False`` raises instead); the output says so in
    ``regularization``.  Stable controller poles faster than ``fast_pole_cutoff`` rad/s (default
    1e4 times the fastest plant pole) are residualised (replaced by their DC gain), since they
    make the closed loop too stiff for a trustworthy norm; the verified norm is that of the
    controller returned.  hinfsyn failures (e.g. imaginary-axis zeros) raise `ModelError` with
    SLICOT's reason.

    ``system``: a `Case` (``channels`` and ``loops`` default to the case's) or a
    `GeneralizedPlant` with ``channels`` and ``loops``.  Returns ``{"claimed", "verified",
    "peak_frequency", "controller" (control.StateSpace, u = +K y), "controller_order",
    "hinfsyn_verified" (the norm hinfsyn's own controller reaches), "infeasible_below",
    "regularization", "channel", ...}``; for several channels, each is bounded on its own
    (``"channels"``: one dict each) and the top level is that of the channel with the largest
    verified norm.
    """
    gp, lps, case = as_system(system, loops)
    if channels is None:
        if case is None:
            raise ModelError("channels: give the channel(s) (inputs, outputs) to bound")
        channels = case.channels()
    if isinstance(channels, (Channel, dict)) or _single(channels):
        chs = [Channel.coerce(channels)]
    else:
        chs = [Channel.coerce(c) for c in channels]
    if not chs:
        raise ModelError("channels: empty")
    if not eps > 0:
        raise ModelError(f"eps: expected a positive regularisation, got {eps!r}")
    meas, ctrls = [], []
    for lp in lps:
        meas += [m for m in lp.measurements if m not in meas]
        ctrls += [c for c in lp.controls if c not in ctrls]
    with _one_blas_thread():
        rows = [_bound_one(gp, ch, meas, ctrls, eps, regularize, rtol, max_iter,
                           fast_pole_cutoff) for ch in chs]
    if len(rows) == 1:
        return rows[0]
    top = dict(max(rows, key=lambda r: r["verified"]))
    top["channels"] = rows
    return top


def _single(channels) -> bool:
    from ..model.channels import is_single_channel

    return is_single_channel(channels)


def lower_bound(problem, grid=None) -> dict:
    """A lower bound on the objective of ``problem`` (a `hinf_opt.Problem`) that holds for
    every controller from the loops' measurements to their controls, whatever its structure
    or order (centralised too), and so for every design's sampled objective on ``grid``
    (default: each objective term's own grid) and its exact norm.

    At each frequency the closed loop is ``T = P11 + P12 X P21`` with ``X = K (I - P22
    K)^-1`` (the loops' controls and measurements only), and ``min over X of ||P11 + P12 X
    P21|| = max(||N12^H P11||, ||P11 N21||)`` (Parrott), N12 spanning the left null space of
    P12 (the performance directions no control reaches: at least nz - nu of them) and N21 the
    right null space of P21 (the disturbance directions no measurement sees).  Only those
    structural null spaces are used (the nz - nu smallest left singular vectors of P12, the
    nw - ny smallest right ones of P21), so the bound does not rest on a rank decision; it is
    0 where the loops have as many controls as performance outputs and as many measurements
    as disturbances.  Times each term's weight, maximised over the grid, the terms and the
    models.

    Returns ``{"value", "term", "model", "frequency"}`` (``value`` 0 and the rest None when
    no term has a structural null space)."""
    best = {"value": 0.0, "term": None, "model": None, "frequency": None}
    for m in problem.models:
        for t in problem.objective_terms:
            if t.models is not None and m.name not in t.models:
                continue
            v, wk = _parrott(m.plant, m.P, t.inputs, t.outputs,
                             t.grid if grid is None else grid)
            if v * t.weight > best["value"]:
                best = {"value": float(v * t.weight), "term": t.name, "model": m.name,
                        "frequency": wk}
    return best


def channel_lower_bound(gp, loops, channels, grid) -> float:
    """`lower_bound` of the channels (max over them) of a generalised plant with loops, on
    ``grid`` (rad/s)."""
    from ..model.closed_loop import reduced_blocks

    P = reduced_blocks(gp, list(loops))
    chs = [channels] if isinstance(channels, (Channel, dict)) or _single(channels) else channels
    return max((_parrott(gp, P, c.inputs, c.outputs, grid)[0]
                for c in map(Channel.coerce, chs)), default=0.0)


def _parrott(gp, P, inputs, outputs, grid) -> tuple[float, float | None]:
    """max over ``grid`` of Parrott's bound (see `lower_bound`) on inputs -> outputs of the
    reduced blocks ``P``, and its frequency."""
    from ..model.systems import freqresp

    A, B1, B2, C1, C2, D11, D12, D21, _ = (np.asarray(x, float) for x in P)
    iw = gp.exogenous_index(inputs)
    iz = gp.performance_index(outputs)
    nw, nz, nu, ny = len(iw), len(iz), B2.shape[1], C2.shape[0]
    if nz <= nu and nw <= ny:
        return 0.0, None
    w = np.asarray(grid, float).ravel()
    H = freqresp(A, np.hstack([B1[:, iw], B2]), np.vstack([C1[iz], C2]),
                  np.block([[D11[np.ix_(iz, iw)], D12[iz]],
                            [D21[:, iw], np.zeros((ny, nu))]]), w)
    ok = np.all(np.isfinite(H), axis=(1, 2))  # not on a pole of the plant
    H, w = H[ok], w[ok]
    if not w.size:
        return 0.0, None
    P11, P12, P21 = H[:, :nz, :nw], H[:, :nz, nw:], H[:, nz:, :nw]
    v = np.zeros(w.size)
    if nz > nu:
        N12 = (np.linalg.svd(P12, full_matrices=True)[0][:, :, nu:] if nu else
               np.broadcast_to(np.eye(nz), (w.size, nz, nz)))
        v = np.maximum(v, np.linalg.svd(np.conj(np.swapaxes(N12, 1, 2)) @ P11,
                                        compute_uv=False)[:, 0])
    if nw > ny:
        N21 = (np.conj(np.swapaxes(np.linalg.svd(P21, full_matrices=True)[2][:, ny:, :], 1, 2))
               if ny else np.broadcast_to(np.eye(nw), (w.size, nw, nw)))
        v = np.maximum(v, np.linalg.svd(P11 @ N21, compute_uv=False)[:, 0])
    k = int(np.argmax(v))
    return float(v[k]), float(w[k])
