"""Analysis of given numeric controllers: closed loop, damping table, frequency responses,
sampled sigma-max and exact (optionally band-limited) H-infinity norms."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..model.closed_loop import (NUMPY_OPS, Loop, check_well_posed, closed_loop_state_space, lft,
                                 reduced_blocks)
from ..errors import ModelError, UnstableClosedLoopError
from ..model.channels import Channel, is_single_channel
from ..model.systems import GeneralizedPlant, Plant, freqresp, block_diag, controller_ss

__all__ = ["Channel", "ClosedLoop", "controller_ss", "damping", "damp_table", "hinf_norm",
           "sigma_max", "NormResult"]


def damping(eigs: np.ndarray) -> np.ndarray:
    """zeta = -Re(l)/|l| (MATLAB damp).  An eigenvalue at the origin is marginal: zeta = 0."""
    eigs = np.asarray(eigs)
    mag = np.abs(eigs)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(mag > 0, -eigs.real / np.where(mag > 0, mag, 1.0), 0.0)
    return z


def damp_table(eigs: np.ndarray) -> list[dict]:
    """Rows (eigenvalue, damping, frequency) sorted by frequency, like MATLAB's damp."""
    eigs = np.asarray(eigs)
    order = np.lexsort((eigs.imag, np.abs(eigs)))
    z = damping(eigs)
    return [{"eigenvalue": complex(eigs[i]), "damping": float(z[i]),
             "frequency": float(abs(eigs[i]))} for i in order]


def format_damp_table(rows: Sequence[dict]) -> str:
    lines = [f"{'eigenvalue':>30s} {'damping':>10s} {'freq (rad/s)':>13s}"]
    for r in rows:
        e = r["eigenvalue"]
        ev = f"{e.real:.5g} {'+' if e.imag >= 0 else '-'} {abs(e.imag):.5g}j" if e.imag else f"{e.real:.5g}"
        lines.append(f"{ev:>30s} {r['damping']:10.4f} {r['frequency']:13.5g}")
    return "\n".join(lines)


def sigma_max(H: np.ndarray) -> np.ndarray:
    """Largest singular value of each matrix of a (n_w, p, m) stack."""
    H = np.asarray(H)
    if H.shape[1] == 1 or H.shape[2] == 1:
        return np.sqrt(np.sum(np.abs(H) ** 2, axis=(1, 2)))
    return np.linalg.svd(H, compute_uv=False)[:, 0]


@dataclass(frozen=True)
class NormResult:
    value: float
    peak_frequency: float
    band: tuple[float, float] | None = None

    def as_dict(self):
        return {"value": self.value, "peak_frequency": self.peak_frequency,
                "band": list(self.band) if self.band else None}


def _check_stable(ev: np.ndarray) -> None:
    """Raise `UnstableClosedLoopError` naming the closed right half-plane eigenvalues."""
    bad = ev[ev.real >= 0]
    if bad.size:
        raise UnstableClosedLoopError(
            f"the closed loop is unstable (eigenvalue(s) {', '.join(f'{e:.4g}' for e in bad[:6])}"
            " in the closed right half-plane): its H-infinity norm is infinite", bad)


def hinf_norm(A, B, C, D, band: tuple[float, float] | None = None, *, tol: float = 1e-10,
              check_stable: bool = True) -> NormResult:
    """H-infinity norm with its peak frequency.

    Without ``band``: slycot's ab13dd (through the same library python-control uses).  With
    ``band = (w1, w2)``: max over w1 <= w <= w2 of sigma_max(G(jw)), computed by a dense sample
    and the Bruinsma-Steinbuch Hamiltonian iteration restricted to the band (level-set
    crossings outside the band are ignored), so the result is exact to ``tol`` relative.
    """
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in (A, B, C, D))
    n = A.shape[0] if A.size else 0
    if n and check_stable:
        _check_stable(np.linalg.eigvals(A))
    if n:
        A, B, C = balance_ss(A, B, C)
    if band is None:
        if n == 0:
            s = np.linalg.svd(D, compute_uv=False)
            return NormResult(float(s[0]) if s.size else 0.0, float("inf"))
        import slycot

        gpeak, fpeak = slycot.ab13dd("C", "I", "N", "D", n, B.shape[1], C.shape[0], A,
                                     np.eye(n), B, C, D, tol)
        return NormResult(float(gpeak), float(fpeak))
    w1, w2 = float(band[0]), float(band[1])
    if not (0 <= w1 < w2):
        raise ModelError(f"band must satisfy 0 <= w1 < w2, got {band}")
    return _band_norm(A, B, C, D, w1, w2, tol)


def balance_ss(A, B, C):
    """``(D^-1 A D, D^-1 B, C D)`` with D diagonal (powers of 2: exact) balancing A, the same
    transfer function: a companion-form controller makes ||A|| of a closed loop 1e15 where
    the balanced one is 1e3, and ab13dd (called without its own equilibration) and the
    Hamiltonian iteration lose digits on the unbalanced form."""
    import scipy.linalg

    A = np.asarray(A, float)
    if A.shape[0] == 0:
        return A, B, C
    _, (sc, _perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    return (A * (1.0 / sc)[:, None] * sc[None, :], np.asarray(B, float) / sc[:, None],
            np.asarray(C, float) * sc[None, :])


def _svmax_at(A, B, C, D, w):
    return sigma_max(freqresp(A, B, C, D, np.atleast_1d(w)))


def _band_norm(A, B, C, D, w1, w2, tol):
    n = A.shape[0]
    lo = max(w1, 1e-12) if w2 > 1e-6 else w1
    hi = w2 if np.isfinite(w2) else 1e8
    grid = np.unique(np.concatenate([
        np.geomspace(max(lo, 1e-8 * hi), hi, 400), [w1, min(w2, 1e8)],
        np.abs(np.linalg.eigvals(A).imag) if n else []]))
    grid = grid[(grid >= w1) & (grid <= min(w2, 1e8))]
    s = _svmax_at(A, B, C, D, grid)
    k = int(np.argmax(s))
    best, wbest = float(s[k]), float(grid[k])
    if n == 0 or best == 0.0:
        return NormResult(best, wbest, (w1, w2))
    for _ in range(60):
        gamma = best * (1 + 2 * tol)
        cross = _hamiltonian_crossings(A, B, C, D, gamma)
        pts = np.unique(np.concatenate([[w1, min(w2, 1e8)], cross[(cross > w1) & (cross < w2)]]))
        if pts.size < 2:
            break
        mids = np.sqrt(pts[:-1] * pts[1:]) if pts[0] > 0 else 0.5 * (pts[:-1] + pts[1:])
        sm = _svmax_at(A, B, C, D, mids)
        j = int(np.argmax(sm))
        if sm[j] <= gamma:
            break
        best, wbest = float(sm[j]), float(mids[j])
    return NormResult(best, wbest, (w1, w2))


def _hamiltonian_crossings(A, B, C, D, gamma):
    """Frequencies w >= 0 where gamma is a singular value of G(jw)."""
    m, p = B.shape[1], C.shape[0]
    R = D.T @ D - gamma ** 2 * np.eye(m)
    S = D @ D.T - gamma ** 2 * np.eye(p)
    try:
        Ri = np.linalg.inv(R)
        Si = np.linalg.inv(S)
    except np.linalg.LinAlgError:  # gamma is a singular value of D: nudge the level
        return _hamiltonian_crossings(A, B, C, D, gamma * (1 + 1e-9))
    H = np.block([[A - B @ Ri @ D.T @ C, -gamma * B @ Ri @ B.T],
                  [gamma * C.T @ Si @ C, -A.T + C.T @ D @ Ri @ B.T]])
    ev = np.linalg.eigvals(H)
    scale = max(1.0, np.max(np.abs(ev)))
    on_axis = ev[(np.abs(ev.real) < 1e-7 * scale) & (ev.imag >= 0)]
    return np.sort(on_axis.imag)


class ClosedLoop:
    """Numeric closed loop of a generalised plant with N given controllers."""

    def __init__(self, gp: GeneralizedPlant, loops: Sequence[Loop], controllers: Sequence):
        loops = list(loops)
        controllers = list(controllers)
        if len(loops) != len(controllers):
            raise ModelError(f"{len(loops)} loops but {len(controllers)} controllers")
        self.plant = gp
        self.loops = loops
        parts = []
        for lp, K in zip(loops, controllers):
            Ak, Bk, Ck, Dk = controller_ss(K)
            if Bk.shape[1] != len(lp.measurements) or Ck.shape[0] != len(lp.controls):
                raise ModelError(
                    f"loop '{lp.name}': controller is {Ck.shape[0]}x{Bk.shape[1]} (outputs x "
                    f"inputs) but the loop has {len(lp.controls)} control(s) and "
                    f"{len(lp.measurements)} measurement(s)")
            parts.append((Ak, Bk, Ck, Dk))
        Ak = block_diag([p[0] for p in parts])
        Bk = block_diag([p[1] for p in parts])
        Ck = block_diag([p[2] for p in parts])
        Dk = block_diag([p[3] for p in parts])
        P = reduced_blocks(gp, loops)
        check_well_posed(P[8], Dk)
        self.A, self.B, self.C, self.D = closed_loop_state_space(NUMPY_OPS, P, Ak, Bk, Ck, Dk)
        self.n_controller_states = Ak.shape[0]
        ctrl_names = [f"{lp.name}.x{i + 1}" for lp, p in zip(loops, parts)
                      for i in range(p[0].shape[0])]
        self.state_names = tuple(gp.state_names) + tuple(ctrl_names)
        from ..compile.fixed_modes import structural_loop_states

        # the loop's own modes: plant states the loops reach and see (not, e.g., the weights'),
        # and the controllers'
        self.loop_mask = np.concatenate([structural_loop_states(P[0], P[2], P[4]),
                                         np.ones(self.n_controller_states, bool)])
        self._P = P
        self._K = (Ak, Bk, Ck, Dk)

    # ----- modes --------------------------------------------------------------------------
    def eigenvalues(self, loop_only: bool = True) -> np.ndarray:
        """Closed-loop eigenvalues; by default of the loop states (plant + controllers)."""
        A = self.A[np.ix_(self.loop_mask, self.loop_mask)] if loop_only else self.A
        return np.linalg.eigvals(A) if A.size else np.zeros(0, complex)

    def damp_table(self, loop_only: bool = True) -> list[dict]:
        return damp_table(self.eigenvalues(loop_only))

    def min_damping(self, loop_only: bool = True) -> float:
        ev = self.eigenvalues(loop_only)
        return float(np.min(damping(ev))) if ev.size else 1.0

    def is_stable(self, margin: float = 0.0) -> bool:
        """Every closed-loop eigenvalue (weights' states included) has real part < -margin
        (``margin`` = 0: strictly in the open left half-plane)."""
        ev = np.linalg.eigvals(self.A) if self.A.size else np.zeros(0)
        return bool(np.all(ev.real < -margin))

    # ----- channels -----------------------------------------------------------------------
    def channel(self, channel) -> Plant:
        ch = Channel.coerce(channel)
        iw = self.plant.exogenous_index(ch.inputs)
        iz = self.plant.performance_index(ch.outputs)
        return Plant(self.A, self.B[:, iw], self.C[iz, :], self.D[np.ix_(iz, iw)],
                     state_names=self.state_names, input_names=ch.inputs,
                     output_names=ch.outputs, name=ch.name)

    def frequency_response(self, omega, channel) -> np.ndarray:
        return self.channel(channel).frequency_response(omega)

    def frequency_response_lft(self, omega, channel) -> np.ndarray:
        """The same response from P(jw) and K(jw): P11 + P12 K (I - P22 K)^-1 P21."""
        ch = Channel.coerce(channel)
        iw = self.plant.exogenous_index(ch.inputs)
        iz = self.plant.performance_index(ch.outputs)
        A, B1, B2, C1, C2, D11, D12, D21, D22 = self._P
        Pw = freqresp(A, np.hstack([B1[:, iw], B2]), np.vstack([C1[iz], C2]),
                       np.block([[D11[np.ix_(iz, iw)], D12[iz]], [D21[:, iw], D22]]), omega)
        K = freqresp(*self._K, omega)
        nz, nw = len(iz), len(iw)
        P11, P12, P21, P22 = Pw[:, :nz, :nw], Pw[:, :nz, nw:], Pw[:, nz:, :nw], Pw[:, nz:, nw:]
        return lft(NUMPY_OPS, P11, P12, P21, P22, K)

    def sigma_max(self, omega, channels) -> np.ndarray:
        """max over channels of sigma_max(T_channel(j w)) for each w."""
        chs = [channels] if isinstance(channels, (Channel, dict)) or is_single_channel(channels) else channels
        out = None
        for ch in chs:
            s = sigma_max(self.frequency_response(omega, ch))
            out = s if out is None else np.maximum(out, s)
        return out

    def objective(self, omega, channels) -> float:
        return float(np.max(self.sigma_max(omega, channels)))

    def hinf_norm(self, channels, band=None) -> NormResult:
        """Exact H-infinity norm (max over channels) with its peak frequency."""
        if self.A.size:
            _check_stable(np.linalg.eigvals(self.A))
        chs = [channels] if isinstance(channels, (Channel, dict)) or is_single_channel(channels) else channels
        best = None
        for ch in chs:
            p = self.channel(ch)
            r = hinf_norm(p.A, p.B, p.C, p.D, band, check_stable=False)
            if best is None or r.value > best.value:
                best = r
        return best
