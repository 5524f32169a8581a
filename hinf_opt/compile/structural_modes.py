"""Modes that no controller of the given structures moves, beyond the plant-only test.

`hinf_opt.compile.modes` finds modes that are uncontrollable or unobservable from the loops (a PBH test
on the plant alone).  Two kinds of mode escape it, and both make every design of a problem fail
a stability or damping constraint:

* a mode that is *nearly* uncontrollable or unobservable: the absolute-angle reference mode of
  a multi-machine model exported by a toolbox is not exactly unobservable from the speeds (its
  residues are ~1e-4 of the others and the linearisation leaves its eigenvalue at +0.0005 ..
  +0.0015 instead of 0), so a PBH tolerance cannot separate it from a real, weakly damped mode;
* a mode at a zero of every controller of the structures: a washout ``Tw s / (Tw s + 1)``
  has K(0) = 0 for every parameter, so a plant eigenvalue at s = 0 stays a closed-loop
  eigenvalue whatever the loops do (and one near 0 barely moves).

What a controller can do to a simple mode ``l`` with right and left eigenvectors ``u``, ``v`` of
the loop plant is, to first order, ``dl = v^H B2 K(l) C2 u / (v^H u) = sum over loops of
tr(K_i(l) R_i)`` with the residue ``R = C2 u v^H B2 / (v^H u)``.  `analyse` bounds that shift
over the parameter bounds (each loop on its own: the corners of its box when it has at most 8
parameters, 64 random points and its start; their sum bounds the joint shift), and a mode is
held (a *held mode*) when a term with ``exclude_fixed=True`` covers it and

1. at its open-loop place it violates a `Damping` or `Stable` term of its model,
2. its shift bound is at most `MOVE_TOL` (1e-3) of the median mode's: scale-free, since both
   are shifts of the same loop plant under the same controllers,
3. the largest displacement seen in sampled closed loops (``x0``, 64 random designs, every
   parameter at each bound) is less than the distance the term needs it to move (its real
   part past ``-margin``, or to the damping floor's line or out of the band): no sampled
   design meets the term (the first-order bound, a sum of per-loop maxima, is larger: on the
   perturbed reference modes of generated 2..6-machine models it is 1.4..7 times the sampled
   displacement, which is 0.08..0.6 of the need), and
4. it stays apart from every other closed-loop mode in those sampled designs (the closest
   other mode at least twice as far as its own displacement): its closed-loop eigenvalue is
   the one nearest its open-loop place, within a radius (`HeldMode.radius`: `SAFETY` (4)
   times the larger of the shift bound and the sampled displacement, at most half the
   distance to the nearest other mode).

A user names held modes with ``exclude=`` on `Damping` / `Stable` (a predicate of the complex
open-loop eigenvalue, or approximate eigenvalues), where the automatic test cannot decide: a
named mode skips tests 2 and 3 (the user says so) but not 1 and 4 (it must need excluding, and
be identifiable in the closed loop).

A held mode is left out of the terms by its value: in every closed loop the eigenvalue nearest
its open-loop place, if within the radius, is not constrained (`EigenvalueMask`); the problem is
not changed, so the other modes and the frequency responses stay exact.  It is listed in
`Result.fixed_modes` with why, and the exact norms of a report are those of the closed-loop
channels with the held modes split off (an additive decomposition: `split_off`), the split-off
part's size reported beside them.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..model.closed_loop import NUMPY_OPS, closed_loop_state_space
from ..errors import ModelError
from .modes import EigCache, damping_of
from ..model.parameters import ParameterSpace

__all__ = ["HeldMode", "EigenvalueMask", "MaskedSpecs", "MaskedEigCache", "analyse",
           "find_held_modes", "named_by", "split_off", "HeldClosedLoop", "MOVE_TOL", "SAFETY"]

MOVE_TOL = 1e-3   # shift bound relative to the median mode's, at most (test 2)
SAFETY = 4.0      # the radius: this many times the shift bound (test 4)
N_RANDOM = 64     # random parameter points per loop and in the joint sample
MAX_CORNERS = 8   # a loop with at most this many parameters contributes its box's corners


@dataclass(frozen=True)
class HeldMode:
    """A mode the loops hold in place (see the module docstring)."""

    model: str
    eigenvalue: complex      # open-loop place (Im >= 0; its conjugate is held too)
    radius: float            # its closed-loop eigenvalue is the nearest one within this
    kind: str                # "unmovable", "structure zero" or "named"
    why: str
    shift_bound: float       # first-order shift over the bounds (rad/s)
    sampled_shift: float     # largest displacement in the sampled designs
    ratio: float             # shift_bound / the median mode's
    excluded_from: tuple = ()

    @property
    def targets(self) -> list[complex]:
        lam = complex(self.eigenvalue)
        return [lam] if lam.imag == 0 else [lam, lam.conjugate()]

    def as_dict(self) -> dict:
        lam = complex(self.eigenvalue)
        return {"model": self.model, "eigenvalue": [lam.real, lam.imag], "kind": self.kind,
                "measure": float(self.ratio), "damping": float(damping_of(lam)), "states": [],
                "why": self.why, "radius": float(self.radius),
                "shift_bound": float(self.shift_bound),
                "sampled_shift": float(self.sampled_shift),
                "excluded_from": list(self.excluded_from)}


# ---------------------------------------------------------------------------------------------
# masking held modes' closed-loop eigenvalues
# ---------------------------------------------------------------------------------------------

class EigenvalueMask:
    """Per closed loop, the eigenvalue nearest each target (within its radius) is held."""

    def __init__(self, held):
        self.targets = np.array([t for h in held for t in h.targets], complex)
        self.radii = np.array([h.radius for h in held for _ in h.targets], float)

    def __bool__(self):
        return bool(self.targets.size)

    def held(self, lam) -> np.ndarray:
        """Boolean array of lam's shape (..., n): True where an eigenvalue is held."""
        lam = np.asarray(lam, complex)
        flat = lam.reshape(-1, lam.shape[-1]) if lam.ndim else lam.reshape(1, 1)
        out = np.zeros(flat.shape, bool)
        if flat.shape[1] == 0:
            return out.reshape(lam.shape)
        for t, r in zip(self.targets, self.radii):
            d = np.abs(flat - t)
            d = np.where(out | ~np.isfinite(d), np.inf, d)
            j = np.argmin(d, axis=1)
            hit = d[np.arange(flat.shape[0]), j] <= r
            out[np.flatnonzero(hit), j[hit]] = True
        return out.reshape(lam.shape)

    def neutral(self, lam) -> np.ndarray:
        """lam with held eigenvalues replaced by a value no term constrains: a real
        eigenvalue far in the left half-plane (damping 1, real part below every margin)."""
        lam = np.asarray(lam, complex)
        h = self.held(lam)
        if not h.any():
            return lam
        fin = np.abs(lam[np.isfinite(lam)])
        far = -10.0 * (1.0 + (float(fin.max()) if fin.size else 0.0))
        return np.where(h, far + 0j, lam)

    def drop(self, lam) -> np.ndarray:
        """The eigenvalues (1-D) that are not held."""
        lam = np.asarray(lam, complex).ravel()
        return lam[~self.held(lam)] if lam.size else lam


class MaskedSpecs(list):
    """The batched evaluator's mode specifications of a model, with its mask
    (`hinf_opt.compile.batch` applies ``mask.neutral`` to the eigenvalues first)."""

    def __init__(self, specs, mask: EigenvalueMask):
        super().__init__(specs)
        self.mask = mask


class MaskedEigCache(EigCache):
    """`modes.EigCache` whose decompositions have the held eigenvalues replaced by the
    neutral value and their eigenvectors zeroed (so their rows are constant, derivative 0):
    what the IPOPT mode callbacks see."""

    def __init__(self, mask: EigenvalueMask, size: int = 2):
        super().__init__(size)
        self.mask = mask

    def get(self, A):
        lam, vl, vr = super().get(A)
        h = self.mask.held(lam)
        if not h.any():
            return lam, vl, vr
        vl, vr = vl.copy(), vr.copy()
        vl[:, h] = 0.0
        vr[:, h] = 0.0
        return self.mask.neutral(lam), vl, vr


# ---------------------------------------------------------------------------------------------
# the analysis
# ---------------------------------------------------------------------------------------------

def _unit_points(p: int, rng, *, corners: bool) -> np.ndarray:
    pts = [np.full(p, 0.5)]
    if corners and p <= MAX_CORNERS:
        pts += [np.array(c, float) for c in itertools.product((0.0, 1.0), repeat=p)]
    pts += list(rng.uniform(size=(N_RANDOM, p)))
    return np.array(pts).reshape(-1, p)


def _realisations(structure, thetas) -> tuple:
    """Stacks (S, ...) of the realisations (Ak, Bk, Ck, Dk) at the parameter points."""
    return structure.ss_stack(np.asarray(thetas, float).reshape(len(thetas), -1))


def _gains_at(reals, lam: complex) -> np.ndarray:
    """K(lam) of every realisation of a stack (S, outputs, inputs)."""
    Ak, Bk, Ck, Dk = reals
    if Ak.shape[1] == 0:
        return Dk.astype(complex)
    M = lam * np.eye(Ak.shape[1])[None] - Ak
    try:
        return Ck @ np.linalg.solve(M, Bk) + Dk
    except np.linalg.LinAlgError:  # lam is a pole of one of them
        out = np.empty(Dk.shape, complex)
        for j in range(M.shape[0]):
            try:
                out[j] = Ck[j] @ np.linalg.solve(M[j], Bk[j]) + Dk[j]
            except np.linalg.LinAlgError:
                out[j] = np.inf
        return out


def loop_samples(loops, *, seed: int = 0) -> list[tuple]:
    """Per loop: its realisations over its own parameter box (the corners when it has at
    most `MAX_CORNERS` parameters, `N_RANDOM` random points, the middle)."""
    rng = np.random.default_rng(seed)
    out = []
    for lp in loops:
        s = lp.structure
        if s.n_params:
            sp = ParameterSpace([lp])
            out.append(_realisations(s, sp.from_unit(_unit_points(s.n_params, rng,
                                                                     corners=True))))
        else:
            out.append(_realisations(s, [np.zeros(0)]))
    return out


@dataclass
class _Analysis:
    """First-order shifts of a model's loop-plant modes over the parameter bounds."""

    ev: np.ndarray            # loop-plant eigenvalues
    shift: np.ndarray         # first-order shift bound per eigenvalue
    residue: np.ndarray       # ||R|| per eigenvalue
    gain: np.ndarray          # max over loops and samples of ||K_i(l)|| where R_i != 0
    gain_scale: float         # max over modes of gain: the controllers' typical gain
    median_shift: float
    blocks: list = field(default_factory=list)


def analyse(loop_plant, loops, samples=None, *, seed: int = 0) -> _Analysis:
    """Eigenvalues of a loop plant (`fixed_modes.LoopPlant`) and the bound, over each loop's
    parameter bounds, of the first-order shift of each (see the module docstring);
    ``samples``: `loop_samples` of the loops (made here if not given)."""
    A, B, C = loop_plant.A, loop_plant.B2, loop_plant.C2
    n = A.shape[0]
    _, (sc, _perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    Ab = A * (1.0 / sc)[:, None] * sc[None, :]
    Bb = B / sc[:, None]
    Cb = C * sc[None, :]
    ev, vl, vr = scipy.linalg.eig(Ab, left=True, right=True)
    samples = loop_samples(loops, seed=seed) if samples is None else samples
    blocks, r0, c0 = [], 0, 0
    for lp, reals in zip(loops, samples):
        ny, nu = len(lp.measurements), len(lp.controls)
        blocks.append((slice(r0, r0 + ny), slice(c0, c0 + nu), reals))
        r0, c0 = r0 + ny, c0 + nu
    shift = np.zeros(n)
    residue = np.zeros(n)
    gain = np.zeros(n)
    for i in range(n):
        u, v = vr[:, i], vl[:, i]
        s = np.conj(v) @ u
        if abs(s) <= 1e-14 * np.linalg.norm(u) * np.linalg.norm(v):  # defective: movable
            shift[i] = residue[i] = gain[i] = np.inf
            continue
        R = np.outer(Cb @ u, np.conj(v) @ Bb) / s
        residue[i] = np.linalg.norm(R)
        for rs, cs, reals in blocks:
            Ri = R[rs, cs]
            if not np.any(Ri):
                continue
            Ks = _gains_at(reals, ev[i])
            shift[i] += float(np.max(np.abs(np.einsum("sab,ba->s", Ks, Ri))))  # |tr(K R_i)|
            gain[i] = max(gain[i], float(np.max(np.linalg.norm(Ks, axis=(1, 2)))))
    fin = shift[np.isfinite(shift)]
    med = float(np.median(fin)) if fin.size else 0.0
    g = gain[np.isfinite(gain)]
    return _Analysis(ev, shift, residue, gain, float(g.max()) if g.size else 0.0, med, blocks)


def _needed(term, lam: complex) -> float:
    """How far ``lam`` must move to meet ``term`` (0 if it does)."""
    from ..model.terms import Damping

    if isinstance(term, Damping):
        y = abs(lam.imag)
        if term.band is not None and not term.band[0] <= y <= term.band[1]:
            return 0.0
        if damping_of(lam) >= term.zeta - 1e-6:
            return 0.0
        z = term.zeta
        cone = abs(lam.real * math.sqrt(1.0 - z * z) + y * z)
        if term.band is None:
            return cone
        return min(cone, y - term.band[0], term.band[1] - y) if term.band[0] > 0 else \
            min(cone, term.band[1] - y)
    return max(0.0, lam.real + term.margin)


def named_by(term, lam: complex, ev: np.ndarray) -> bool:
    """Does ``term.exclude`` name the open-loop mode ``lam`` (an eigenvalue of ``ev``)?"""
    ex = getattr(term, "exclude", None)
    if ex is None:
        return False
    if callable(ex):
        try:
            return bool(ex(complex(lam))) or bool(ex(complex(lam).conjugate()))
        except Exception as exc:  # noqa: BLE001 - the user's predicate: say which and why
            raise ModelError(f"{type(term).__name__} exclude: the predicate failed on the "
                             f"mode {complex(lam):.6g}: {type(exc).__name__}: {exc}") from None
    return any(_nearest(ev, x) in (complex(lam), complex(lam).conjugate()) for x in ex)


def _nearest(ev: np.ndarray, x: complex) -> complex:
    d = np.abs(ev - x)
    return complex(ev[int(np.argmin(d))])


def check_named(term, ev: np.ndarray, model: str) -> None:
    """Each approximate eigenvalue of ``term.exclude`` must name one mode, clearly."""
    ex = getattr(term, "exclude", None)
    if ex is None or callable(ex):
        return
    for x in ex:
        d = np.abs(ev - x)
        if not d.size:
            raise ModelError(f"{type(term).__name__} exclude={x:.6g}: model '{model}' has no "
                             "loop modes")
        order = np.argsort(d)
        i = order[0]
        others = [j for j in order[1:] if abs(ev[j] - np.conj(ev[i])) > 1e-12 * max(
            1.0, abs(ev[i])) or ev[i].imag == 0]
        d2 = d[others[0]] if others else math.inf
        if d[i] <= 0.5 * d2:
            continue
        if d[i] > 0.5 * max(abs(x), abs(ev[i]), 1.0):
            raise ModelError(f"{type(term).__name__} exclude={x:.6g}: no mode of model "
                             f"'{model}' near it (the nearest is {ev[i]:.6g})")
        raise ModelError(f"{type(term).__name__} exclude={x:.6g} on model '{model}': "
                             f"the modes {ev[i]:.6g} and {ev[others[0]]:.6g} are about as "
                             "near; give the eigenvalue more precisely")


def _joint_samples(space, rng) -> np.ndarray:
    U = [np.asarray(space.to_unit(space.x0), float)]
    U += list(rng.uniform(size=(N_RANDOM, space.n)))
    for j in range(space.n):
        for b in (0.0, 1.0):
            u = U[0].copy()
            u[j] = b
            U.append(u)
    return space.from_unit(np.array(U))


def _closed_loop_modes(model, loops, space, thetas) -> list[np.ndarray]:
    from ..model.systems import block_diag

    out = []
    P = model.loop_blocks
    for th in thetas:
        parts = space.split(th) if space.n else [np.zeros(0)] * len(loops)
        ks = [tuple(np.asarray(x, float) for x in lp.structure.ss(t))
              for lp, t in zip(loops, parts)]
        Ak, Bk, Ck, Dk = (block_diag([k[j] for k in ks]) for j in range(4))
        try:
            Acl = closed_loop_state_space(NUMPY_OPS, P, Ak, Bk, Ck, Dk)[0]
            out.append(np.linalg.eigvals(Acl) if Acl.size else np.zeros(0, complex))
        except (np.linalg.LinAlgError, ValueError):  # an ill-posed sample: skip it
            continue
    return out


def _fmt(x: float) -> str:
    return f"{x:.2g}"


def find_held_modes(problem) -> dict[str, list[HeldMode]]:
    """The held modes of each model of ``problem`` (see the module docstring); raises
    `ModelError` where one violates a term that does not exclude it, or where a named mode
    cannot be told apart in the closed loop."""
    out: dict[str, list[HeldMode]] = {}
    rng_seed = 0
    per_loop = None
    for m in problem.models:
        d_terms, s_terms = problem._terms_on(m.name)
        terms = d_terms + s_terms
        if not any(c.exclude_fixed or getattr(c, "exclude", None) is not None for c in terms):
            continue
        lp = m.loop
        if lp.n == 0:
            continue
        if per_loop is None:
            per_loop = loop_samples(problem.loops, seed=rng_seed)
        ana = analyse(lp, problem.loops, per_loop)
        for c in terms:
            check_named(c, ana.ev, m.name)
        known = [f.eigenvalue for f in lp.fixed] if not lp.deflated else \
            [f.eigenvalue for f in lp.fixed if f.kind == "structural"]
        held: list[HeldMode] = []
        samples = None
        for i in np.flatnonzero(ana.ev.imag >= 0):
            lam = complex(ana.ev[i])
            if any(abs(lam - k) <= 1e-9 * max(1.0, abs(k)) for k in known):
                continue  # the PBH test has it already
            needs = {id(c): _needed(c, lam) for c in terms}
            violated = [c for c in terms if needs[id(c)] > 0]
            if not violated:
                continue
            naming = [c for c in violated if named_by(c, lam, ana.ev)]
            ratio = ana.shift[i] / ana.median_shift if ana.median_shift > 0 else \
                (0.0 if ana.shift[i] == 0 else math.inf)
            need = min(needs[id(c)] for c in violated)
            unmovable = ratio <= MOVE_TOL  # test 2 (test 3 on the sampled designs below)
            if not naming and not unmovable:
                continue
            if samples is None:
                samples = _closed_loop_modes(m, problem.loops, problem.space,
                                             _joint_samples(problem.space,
                                                            np.random.default_rng(rng_seed)))
            d_max, gap = 0.0, math.inf
            rho = 0.0
            for cl in samples:
                if not cl.size:
                    continue
                d = np.sort(np.abs(cl - lam))
                d_max = max(d_max, float(d[0]))
                if d.size > 1:
                    gap = min(gap, float(d[1]))
                rho = max(rho, float(np.max(np.abs(cl))))
            floor = 1e-8 * max(1.0, rho)
            radius = min(SAFETY * max(d_max, ana.shift[i]) + floor, 0.5 * gap)
            identifiable = d_max < radius and 2 * d_max < gap
            if naming and not identifiable:
                raise ModelError(
                    f"model '{m.name}': the mode {lam:.6g} named by {naming[0].describe()} "
                    f"moves with the controllers (by up to {_fmt(d_max)} in sampled designs, "
                    f"while another mode comes within {_fmt(gap)}): it cannot be told apart "
                    "in the closed loop, so it cannot be left out by its place")
            if not naming and not (identifiable and d_max < need):
                continue
            excl = naming + [c for c in violated if c.exclude_fixed and c not in naming]
            for c in violated:
                if c in excl:
                    continue
                raise ModelError(
                    f"model '{m.name}': the mode {lam:.6g} (damping {damping_of(lam):.4g}) "
                    f"violates {c.describe()} and no controller of the loops' structures "
                    f"moves it enough (by {_fmt(d_max)} at most in {len(samples)} sampled "
                    f"designs, {_fmt(need)} needed); pass exclude_fixed=True (or exclude=) to "
                    "leave it out (it is then listed in the result)")
            if naming:
                kind = "named"
            elif ana.gain[i] <= 1e-9 * ana.gain_scale:
                kind = "structure zero"
            else:
                kind = "unmovable"
            why = _why(kind, lam, ana, i, ratio, d_max, len(samples), need, naming)
            held.append(HeldMode(m.name, lam, float(radius), kind, why, float(ana.shift[i]), d_max,
                                 float(ratio), tuple(c.describe() for c in excl)))
        if held:
            out[m.name] = held
    return out


def _why(kind, lam, ana, i, ratio, d_max, n_samples, need, naming) -> str:
    move = (f"the loops move it by {_fmt(d_max)} at most in {n_samples} sampled designs (the "
            f"term needs {_fmt(need)}); its first-order shift over the parameter bounds, "
            f"{_fmt(ana.shift[i])}, is {_fmt(ratio)} of the median mode's "
            f"{_fmt(ana.median_shift)}")
    rel_res = ana.residue[i] / max(np.max(ana.residue[np.isfinite(ana.residue)]), 1e-300)
    rel_gain = ana.gain[i] / max(ana.gain_scale, 1e-300)
    if kind == "named":
        return (f"named by {naming[0].describe()}; " + move)
    if kind == "structure zero":
        return (f"every controller of the loops' structures has a zero at s = {lam:.3g} "
                f"(K(s) = 0 there for all parameters, e.g. a washout's zero at s = 0), so the "
                f"closed loop keeps this eigenvalue; " + move)
    return ("no controller of the loops' structures moves it: " + move +
            f"; its residue in the loops is {_fmt(rel_res)} of the largest and the "
            f"controllers' gain there {_fmt(rel_gain)} of their largest at a mode")


def listed(held: dict[str, list[HeldMode]]) -> list[dict]:
    """The entries of ``Result.fixed_modes`` for the held modes."""
    return [h.as_dict() for hs in held.values() for h in hs]


# ---------------------------------------------------------------------------------------------
# reports: closed-loop channels with the held modes split off
# ---------------------------------------------------------------------------------------------

def split_off(A, B, C, D, mask: EigenvalueMask):
    """(A2, B2, C2, D) of ``(A, B, C, D)`` without the held eigenvalues (an additive
    decomposition G = G_held + G_rest: ordered real Schur form, then a Sylvester equation
    decouples the blocks), and the split-off part (A1, B1, C1)."""
    lam = np.linalg.eigvals(A) if A.size else np.zeros(0, complex)
    return split_off_selected(A, B, C, D, lam, mask.held(lam))


def split_off_selected(A, B, C, D, lam, h):
    """`split_off` of the eigenvalues ``lam[h]`` (``lam``: A's eigenvalues, ``h`` a boolean
    array over them): ``(A2, B2, C2, D)`` of the rest and the part ``(A1, B1, C1)``, with
    G = C1 (sI - A1)^-1 B1 + G_rest exactly (up to rounding); ``None`` for the part when
    nothing is chosen or the ordered Schur form cannot separate the chosen eigenvalues."""
    h = np.asarray(h, bool)
    if not h.any():
        return (A, B, C, D), None
    chosen = lam[h]
    rest = lam[~h]
    sep = np.min(np.abs(chosen[:, None] - rest[None, :])) if rest.size else math.inf

    def pick(re, im):
        mu = re + 1j * im
        return bool(np.min(np.abs(chosen - mu)) <= 0.25 * sep)

    T, Z, k = scipy.linalg.schur(A, output="real", sort=pick)
    if k != chosen.size:  # the sort could not separate them: keep everything
        return (A, B, C, D), None
    T11, T12, T22 = T[:k, :k], T[:k, k:], T[k:, k:]
    X = scipy.linalg.solve_sylvester(T11, -T22, -T12)
    Bz, Cz = Z.T @ B, C @ Z
    B1 = Bz[:k] - X @ Bz[k:]
    C2 = Cz[:, :k] @ X + Cz[:, k:]
    return (T22, Bz[k:], C2, D), (T11, B1, Cz[:, :k])


def hidden_apart(A, B, C, D, lam, on, tol: float = 1e-6):
    """Whether every eigenvalue ``lam[on]`` (``lam``: A's eigenvalues, ``on`` a boolean array
    over them) is
    hidden in (A, B, C) when it is split off exactly (`split_off_selected`, on the balanced
    system): per mode ``"unobs"`` or ``"unctrl"`` (its right eigenvector unobservable, or its
    left one uncontrollable, at ``tol``, with C's rows and B's columns normalised as
    `fixed_modes.unit_rows` does), and the rest ``(A2, B2, C2)``; None when one of them is
    seen or they cannot be split off.  The whole-system PBH test (`fixed_modes.pbh_clusters`)
    clusters a mode with a close, nearly defective neighbour (a four-machine system's angle
    reference at 0 and a slow mode at -0.0076) and then sees neither hidden; apart, the
    hidden one is."""
    from .fixed_modes import balance, unit_rows

    Ab, Bb, Cb = balance(np.asarray(A, float), np.asarray(B, float), np.asarray(C, float))
    lamb = np.linalg.eigvals(Ab)
    want = np.asarray(lam)[np.asarray(on, bool)]
    if want.size == 0:
        return [], (Ab, Bb, Cb)
    # the same eigenvalues in the balanced system's order (a diagonal similarity)
    pick = np.zeros(lamb.size, bool)
    for mu in want:
        d = np.abs(lamb - mu) + np.where(pick, np.inf, 0.0)
        pick[int(np.argmin(d))] = True
    (A2, B2, C2, _), part = split_off_selected(Ab, Bb, Cb, D, lamb, pick)
    if part is None:
        return None
    A1, B1, C1 = part
    Cn1 = unit_rows(C1, like=Cb)          # the part's output rows, scaled as C's
    Bn1 = unit_rows(B1.T, like=Bb.T).T    # its input columns, scaled as B's
    mu, vl, vr = scipy.linalg.eig(A1, left=True, right=True)
    kinds = []
    for i in range(mu.size):
        u = vr[:, i] / max(np.linalg.norm(vr[:, i]), 1e-300)
        w = vl[:, i] / max(np.linalg.norm(vl[:, i]), 1e-300)
        obs = float(np.linalg.norm(Cn1 @ u)) if Cn1.size else 0.0
        ctr = float(np.linalg.norm(np.conj(w) @ Bn1)) if Bn1.size else 0.0
        if obs <= tol:
            kinds.append("unobs")
        elif ctr <= tol:
            kinds.append("unctrl")
        else:
            return None
    return kinds, (A2, B2, C2)


def part_size(part) -> float:
    """The largest singular value of the split-off part's response on the imaginary axis
    (sampled at 0 and around its eigenvalues: a few modes, one peak each)."""
    if part is None:
        return 0.0
    A1, B1, C1 = part
    lam = np.linalg.eigvals(A1)
    w = {0.0}
    for x in lam:
        for f in (0.5, 1.0, 2.0):
            w.add(abs(x.imag) * f)
        w.add(abs(x))
    best = 0.0
    for x in sorted(w):
        try:
            H = C1 @ np.linalg.solve(1j * x * np.eye(A1.shape[0]) - A1, B1)
        except np.linalg.LinAlgError:
            return math.inf
        best = max(best, float(np.linalg.svd(H, compute_uv=False)[0]) if H.size else 0.0)
    return best


class HeldClosedLoop:
    """An `analysis.ClosedLoop` whose ``channel`` leaves out the held modes (for exact norms);
    every other attribute is the closed loop's own (sampled responses stay complete)."""

    def __init__(self, cl, mask: EigenvalueMask):
        self._cl = cl
        self._mask = mask
        self.split_off_size: dict = {}

    def __getattr__(self, name):
        return getattr(self._cl, name)

    def channel(self, channel):
        from ..model.systems import Plant

        p = self._cl.channel(channel)
        (A, B, C, D), part = split_off(p.A, p.B, p.C, p.D, self._mask)
        self.split_off_size[(tuple(p.input_names), tuple(p.output_names))] = part_size(part)
        if part is None:
            return p
        return Plant(A, B, C, D, input_names=p.input_names, output_names=p.output_names,
                     name=p.name)


def mask_of(problem, model: str) -> EigenvalueMask | None:
    held = getattr(problem, "held_modes", {}).get(model)
    return EigenvalueMask(held) if held else None
