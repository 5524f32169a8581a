"""What no controller can beat, and what a full-order one reaches: the full-order hinfsyn level
of a channel (slycot sb10ad, verified on the closed loop it gives) and a verified lower bound for
any controller of the problem's loops (Parrott's theorem on the grid)."""

from __future__ import annotations

import math

import numpy as np

from ..model.channels import Channel
from ..verify.analysis import hinf_norm
from ..model.closed_loop import NUMPY_OPS
from ..model.closed_loop import closed_loop_state_space as lft_state_space
from ..errors import ModelError, UnstableClosedLoopError
from .reference import as_system

__all__ = ["full_order_bound", "lower_bound", "channel_lower_bound"]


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
