"""The exact objective and the spectral constraint functions of a `Problem`, with gradients:
what the nonsmooth solver (`hinf_opt.solvers.bfgs`) sees.

At a point ``u`` (unit coordinates) `Oracle.evaluate` gives

* ``f``: the objective, the maximum over the objective terms and their models of ``weight *
  ||T||`` where ``||T||`` is the *exact* H-infinity norm of the closed-loop channel for a term
  with ``exact=True`` (slycot's ab13dd, the level-set method python-control uses) and the sampled
  maximum over the term's grid otherwise; ``+inf`` when the closed loop is not stable.  Its
  gradient is the gradient of the active piece: for an exact term at its peak frequency w* with
  top singular vectors u1, v1 of T(j w*) = C (j w* - A)^-1 B + D,

      d sigma / dA = Re(conj(y) x^T),  d sigma / dB = Re(conj(y) v1^T),
      d sigma / dC = Re(conj(u1) x^T), d sigma / dD = Re(conj(u1) v1^T),
      x = (j w* - A)^-1 B v1,  y = (j w* - A)^-H C^H u1,

  chained to ``u`` through the compiled CasADi closed loop (one reverse-mode product); a peak at
  w = 0 or w = inf (a D term) uses the same formulas (T(inf) = D);
* ``c``, ``J``: constraint rows ``c <= 0`` with their Jacobian: per model and per `Damping` or
  `Stable` term the largest values of ``Re(l) + zeta |l| + margin`` over the loop modes (in the
  term's band; sorted, so several near-active modes are seen at once: the damping abscissa and
  the spectral abscissa are the first rows; `Oracle.band_rows` switches a band's rows to the
  continuous form, see `ModeSpec`), each with the gradient of its eigenvalue,
  ``dl = v^H dA u / (v^H u)`` (right and left eigenvectors u, v); the controllers' pole
  conditions; norm bounds ``Hinf(...) <= gamma`` (exact or sampled as their terms say);
* ``max_real``: the spectral abscissa of the loop modes (every model), and its gradient.

`Oracle.pieces_at` adds the objective's local pieces at a point the solver accepts: the peak of
every (term, model) and the other local peaks of each sigma_max(T(jw)) that are at least 70 % of
it (the peak frequencies of earlier accepted points, each moved to its local maximum by secant
steps and kept while it stays a local peak), with values and gradients (the same formulas at
their frequencies).  The solver's QP models f by the max of their linearisations: the "peak set"
of Apkarian and Noll's nonsmooth H-infinity methods, which sees a switch of the peak between
models or frequencies before the step makes it.  ab13dd is started at the piece's last peak
frequency (its FPEAK argument), which saves Hamiltonian iterations and gives the same norm.
`Oracle.evaluate`'s ``cutoff`` lets a line search reject a trial by a lower bound, sigma_max at
each piece's last peak frequency (one complex solve), before the exact norm and the gradients
are computed: most rejected trials are rejected that way.

Fixed modes left out on request (``exclude_fixed=True``) are left out here too: they are
deflated from the loop plant, and from a channel when they are not stable but invisible in it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .callbacks import BufferedFunction
from .norms import (channel_norm_gradient, exact_norm, level_set_norm, peak_gradients,
                    refine_peak, sigma_at)
from .modes import (ModeSpec, eig_left_right, mode_rows_theta, mode_rows_values,
                    n_mode_rows)
from .fixed_modes import deflate_modes, pbh_measures

__all__ = ["Oracle", "Point", "oracle", "exact_norm", "channel_norm_gradient"]

ROWS_PER_TERM = 6  # mode rows per (Damping/Stable term, model): the largest values
# relative accuracy of the norms the oracle computes (ab13dd's TOL: the norm lies within
# [value, value (1 + 2 NORM_TOL)]): three orders below the 1e-6 the solvers' tests ask of the
# value, and usually one Hamiltonian eigenvalue problem fewer per norm than 1e-10 when ab13dd
# starts at the last peak.  Measured over 4 x 25 starts of BFGS (benchmarks/bench_norm_tol.py):
# CPU per evaluation 5-18 % less on SMIB and 3M9B, evaluations per start and endings as good
# (1e-8 made SMIB's starts longer: values too coarse near convergence).  A design's reported norms are computed anew
# at 1e-10 (`hinf_opt.verify`).
NORM_TOL = 1e-9
# the objective's local pieces (`Oracle.pieces_at`): at most PIECES_PER_TERM peaks per
# (term, model), the others at least PIECE_LEVEL of its peak and PIECE_SEPARATION (relative)
# apart in frequency, each moved to its local maximum by PIECE_STEPS secant steps
PIECES_PER_TERM = 4
PIECE_LEVEL = 0.7
PIECE_SEPARATION = 0.02
PIECE_STEPS = 2
# the relative margin below sigma_max at a last peak frequency that `Oracle.evaluate`'s lower
# bound keeps (ab13dd's value, within NORM_TOL of the norm, is then never below the bound)
LOW_MARGIN = 1e-8


@dataclass
class Point:
    """Everything the solver needs at one point ``u``."""

    u: np.ndarray
    f: float                       # objective (+inf: not stable, or a term's norm infinite)
    g: np.ndarray                  # its gradient (zeros where f is infinite)
    c: np.ndarray                  # constraint rows, c <= 0 wanted
    J: np.ndarray                  # their Jacobian (rows x p)
    max_real: float                # spectral abscissa of the loop modes (max over models)
    g_max_real: np.ndarray         # its gradient
    peaks: list = field(default_factory=list)   # per objective piece: (name, value, frequency)
    stable: bool = True
    # the objective's local pieces (`Oracle.pieces_at`): the values and gradients of every
    # (term, model) peak and of the other local peaks tracked near it, keyed; f is their max
    F: np.ndarray | None = None
    G: np.ndarray | None = None
    keys: tuple = ()

    # True: f is only a lower bound and g, J, g_max_real are None (`Oracle.evaluate`'s cutoff)
    bounded: bool = False

    @property
    def violation(self) -> float:
        """Sum of the positive parts of the rows (the exact penalty's violation)."""
        return float(np.sum(np.maximum(self.c, 0.0))) if self.c.size else 0.0

    @property
    def max_violation(self) -> float:
        return float(np.max(self.c, initial=-np.inf)) if self.c.size else -np.inf


class _Piece:
    """One (term, model) pair of the objective or of a norm bound.  ``keep``: the closed-loop
    states its channel sees (reachable from its inputs and observable at its outputs in the
    closed loop's structural pattern, for every controller), None for all of them."""

    def __init__(self, term, model, iw, iz, keep=None):
        self.term, self.model, self.iw, self.iz = term, model, iw, iz
        self.ix = np.ix_(iz, iw)  # D's block
        self.name = f"{term.name} on {model}"
        self.keep = keep
        if keep is not None:
            self.kk, self.kw, self.zk = np.ix_(keep, keep), np.ix_(keep, iw), np.ix_(iz, keep)

    def system(self, A, B, C, D):
        """The channel's realisation (A, B, C, D) from the closed loop's, on the states it sees
        (the same transfer function: the others are unreachable from its inputs or unobserved
        at its outputs whatever the controller)."""
        if self.keep is None:
            return A, B[:, self.iw], C[self.iz, :], D[self.ix]
        return A[self.kk], B[self.kw], C[self.zk], D[self.ix]


def seen_states(SA, SB, SC):
    """Indices of the states reachable from the inputs (pattern ``SB``) and observable at the
    outputs (``SC``) through the structural pattern ``SA`` of A (``SA[i, j]``: state j feeds
    state i); None when that is every state.  Exact for the transfer function: an unreachable
    state stays at zero, an unobserved one never reaches an output, and an entry of A that
    links a kept state with a dropped one has no influence on it (so its gradient is zero)."""
    n = SA.shape[0]
    if n == 0:
        return None

    def closure(start, M):
        seen = np.zeros(n, bool)
        seen[start] = True
        frontier = np.flatnonzero(seen)
        while frontier.size:
            nxt = np.flatnonzero(np.any(M[:, frontier], axis=1) & ~seen)
            seen[nxt] = True
            frontier = nxt
        return seen

    reach = closure(np.any(SB, axis=1), SA)          # j -> i where SA[i, j]
    observe = closure(np.any(SC, axis=0), SA.T)      # i -> j where SA[i, j]: j feeds i
    keep = np.flatnonzero(reach & observe)
    return None if keep.size == n else keep


class Oracle:
    """The exact objective and the constraint rows of a problem (see the module docstring).
    Built once per problem (`oracle`); evaluating is thread-unsafe (buffers), so each
    process or thread uses its own (forked workers get a copy)."""

    def __init__(self, problem, *, rows_per_term: int = ROWS_PER_TERM, refine: bool = False,
                 method: str = "ab13dd"):
        self.problem = problem
        self.refine = refine  # polish each peak frequency (values exact to rounding)
        if method not in ("level_set", "ab13dd"):
            raise ValueError(f"method must be 'level_set' or 'ab13dd', got {method!r}")
        # "ab13dd": slycot's every time (the default: faster than ours in Python on the
        # thesis cases); "level_set": our level-set iteration warm-started at the piece's last
        # peak (one Hamiltonian eigenvalue problem confirms an unchanged peak), ab13dd where it
        # does not converge
        self.method = method
        self._hints: dict = {}
        self._tracked: dict = {}  # piece -> [(key, frequency)] of its tracked local peaks
        self._key = 0
        self._kinds: dict = {}  # (model, piece) -> [(eigenvalue, kind)] of excluded fixed modes
        pr = problem
        p = pr.n_params
        self.p = p
        sym = pr.symbolic
        u = sym.u
        self.models = list(pr.models)
        self.mnames = [m.name for m in self.models]
        # ---- the closed loops (A, B, C, D) and their reverse-mode products ----------------
        cl_outs = []
        self._cl_vjp = {}
        patterns = {}  # model -> structural nonzero patterns of A, B, C (numpy bool)
        for m in self.models:
            A, B, C, D = sym.closed_loop(m)
            patterns[m.name] = tuple(np.array(ca.DM(x.sparsity(), 1), dtype=float) != 0
                                     for x in (A, B, C))
            outs = [ca.densify(x) for x in (A, B, C, D)]
            cl_outs += outs
            seeds = [ca.MX.sym(f"G{k}", *x.shape) for k, x in zip("ABCD", outs)]
            dot = sum(ca.dot(sd, x) for sd, x in zip(seeds, outs))
            F = ca.Function(f"cl_vjp_{m.name}_", [u] + seeds, [ca.gradient(dot, u)])
            sizes = [int(x.numel()) for x in outs]
            z = ca.MX.sym("z", p + sum(sizes))
            parts = ca.vertsplit(z, np.cumsum([0, p] + sizes).tolist())
            args = [parts[0]] + [ca.reshape(q, x.shape) for q, x in zip(parts[1:], outs)]
            self._cl_vjp[m.name] = BufferedFunction(
                ca.Function(f"cl_vjp_{m.name}", [z], [F(*args)]))
        # ---- objective and norm-bound pieces ------------------------------------------------
        def pieces(terms):
            out = []
            for t in terms:
                for mname in t.models or self.mnames:
                    gp = pr.plants[mname]
                    iw, iz = gp.exogenous_index(t.inputs), gp.performance_index(t.outputs)
                    SA, SB, SC = patterns[mname]
                    out.append(_Piece(t, mname, iw, iz,
                                      seen_states(SA, SB[:, iw], SC[iz, :])))
            return out

        self.obj_pieces = pieces(pr.objective_terms)
        self.bounds = []  # (NormBound, pieces)
        for nb in pr.constraints.norms:
            self.bounds.append((nb, pieces(nb.terms)))
        # sampled pieces: sqrt(max row) and its gradient, one function for all of them
        sampled = [pc for pc in self.obj_pieces + [q for _, ps in self.bounds for q in ps]
                   if not getattr(pc.term, "exact", False)]
        self._sampled_index = {}
        self._n_cl = len(cl_outs)
        if sampled:
            exprs = []
            for pc in sampled:
                row = None
                for (ti, mname, r) in sym.rows:
                    if pr.terms[ti] is pc.term and mname == pc.model:
                        row = r
                        break
                self._sampled_index[id(pc)] = len(exprs)
                exprs.append(ca.sqrt(ca.mmax(row)))
            vec = ca.vertcat(*exprs)
            cl_outs += [ca.densify(vec), ca.densify(ca.jacobian(vec, u))]
        self._cl = BufferedFunction(ca.Function("closed_loops", [u], cl_outs))
        # ---- loop modes ---------------------------------------------------------------------
        mode_outs = []
        self.n_loop = {}
        self.specs = {}
        self.rows_per_term = rows_per_term
        for m in self.models:
            fun = pr.a_loop[m.name]
            n = int(round(math.sqrt(fun.size1_out(0))))
            self.n_loop[m.name] = n
            a = fun(u)
            mode_outs += [ca.densify(a), ca.densify(ca.jacobian(a, u))]
            d_terms, s_terms = pr._terms_on(m.name)
            specs = [(ModeSpec(c.zeta, 0.0, c.band), c.describe()) for c in d_terms]
            specs += [(ModeSpec(0.0, c.margin, None), c.describe()) for c in s_terms]
            self.specs[m.name] = specs
        self._specs_full = dict(self.specs)
        self.relaxation = 1.0
        g, labels = pr.controller_conditions_fn()
        self.ctrl_labels = list(labels)
        self._has_ctrl = g is not None
        if g is not None:
            gu = g(u)
            mode_outs += [ca.densify(gu), ca.densify(ca.jacobian(gu, u))]
        self._modes = BufferedFunction(ca.Function("loop_modes", [u], mode_outs))
        # models whose closed loop holds excluded fixed modes that are not stable: deflated
        # from each channel before its norm is taken (they are invisible in it, or the
        # problem would have been refused)
        self._unstable_fixed = {}
        for f in pr.excluded_fixed:
            lam = complex(*f["eigenvalue"])
            if lam.real >= -1e-9 * max(1.0, abs(lam)):
                self._unstable_fixed.setdefault(f["model"], []).append(lam)
        self._vis: dict = {}
        self.labels = self._row_labels()
        self.n_rows = len(self.labels)
        self.row_scale = self._row_scales()
        self.evaluations = 0

    def relax(self, factor: float = 1.0):
        """Evaluate the damping rows with every floor zeta scaled by ``factor`` (1: the
        problem's own floors), for a solver's continuation from lower floors."""
        import dataclasses

        self.relaxation = float(factor)
        self.specs = {name: [(dataclasses.replace(sp, zeta=sp.zeta * factor), d)
                             for sp, d in specs] for name, specs in self._specs_full.items()}

    def band_rows(self, continuous: bool):
        """The damping rows of a band in `ModeSpec`'s continuous form (min(g, depth in the
        band) for every mode: no jump when a mode crosses the band's edge) or, False, the
        discrete one (g of the in-band modes: the default).  Measured on the 4- and 8-machine
        PSS problems (benchmarks/RESULTS.md, "A continuous band row"): no better endings, and
        fewer line-search trials rejected by the cheap bound, so the discrete form stays."""
        import dataclasses

        self._specs_full = {name: [(dataclasses.replace(sp, continuous=bool(continuous)), d)
                                   for sp, d in specs]
                            for name, specs in self._specs_full.items()}
        self.relax(self.relaxation)

    def reset(self):
        """Forget the warm-start peak frequencies (each start begins from the same state, so a
        start's path does not depend on which worker ran the starts before it)."""
        self._hints.clear()
        self._tracked.clear()
        self._key = 0

    # ----- row labels --------------------------------------------------------------------
    def _row_labels(self) -> list[str]:
        out = []
        for m in self.models:
            k = min(self.rows_per_term, n_mode_rows(self.n_loop[m.name]))
            for _, desc in self.specs[m.name]:
                out += [f"{desc} on {m.name} (mode {j + 1})" for j in range(k)]
        out += list(self.ctrl_labels)
        for nb, _ in self.bounds:
            out.append(nb.describe())
        return out

    def _row_scales(self) -> np.ndarray:
        """1 / (a frequency of the model) for its mode rows (rad/s -> dimensionless): the
        median modulus of the open-loop loop plant's nonzero eigenvalues, within [1e-3, 1e3];
        1 for the controller and norm-bound rows."""
        out = []
        for m in self.models:
            k = min(self.rows_per_term, n_mode_rows(self.n_loop[m.name]))
            A = m.loop.A
            mags = np.abs(np.linalg.eigvals(A)) if A.size else np.zeros(0)
            mags = mags[mags > 1e-9 * max(1.0, float(np.max(mags, initial=0.0)))]
            w = float(np.median(mags)) if mags.size else 1.0
            w = min(max(w, 1e-3), 1e3)
            out += [1.0 / w] * (k * len(self.specs[m.name]))
        out += [1.0] * (len(self.ctrl_labels) + len(self.bounds))
        return np.array(out)

    # ----- pieces --------------------------------------------------------------------------
    def _piece_value(self, pc, cl, u, sampled):
        """(value, frequency, gradient in u) of one piece (weight included)."""
        w8 = pc.term.weight
        if not getattr(pc.term, "exact", False):
            k = self._sampled_index[id(pc)]
            vals, jac = sampled
            return float(vals[k]) * w8, math.nan, jac[k] * w8
        A, Bc, Cc, Dc, Ad, Bd, Cd = self._channel(pc, cl)
        if Ad is None:
            return math.inf, math.nan, np.zeros(self.p)
        out = None
        if self.method == "level_set":
            h = self._hints.get(id(pc))
            out = level_set_norm(Ad, Bd, Cd, Dc, () if h is None else (h,), tol=NORM_TOL)
        if out is None:
            val, w = exact_norm(Ad, Bd, Cd, Dc, tol=NORM_TOL, hint=self._hints.get(id(pc)))
        else:
            val, w = out[0], out[1]
        if math.isfinite(w):
            self._hints[id(pc)] = w
        if not math.isfinite(val):
            return math.inf, w, np.zeros(self.p)
        if self.refine and 0 < w < math.inf and A.shape[0]:
            w, at = refine_peak(A, Bc, Cc, Dc, w)
            if not math.isfinite(at[0]):
                return math.inf, w, np.zeros(self.p)
            s, GA, GB, GC, GD = peak_gradients(Cc, at)
            val = max(val, s)
        else:
            s, GA, GB, GC, GD = channel_norm_gradient(A, Bc, Cc, Dc, w)
            if not math.isfinite(s):
                return math.inf, w, np.zeros(self.p)
        grad = self._chain(pc, cl, u, GA, GB, GC, GD)
        return val * w8, w, grad * w8

    def _channel(self, pc, cl):
        """The piece's channel (A, B, C, D) at this evaluation's closed loop ``cl`` and its
        realisation without the invisible fixed modes (`_visible`), found once per evaluation
        (the lower bound and the exact norm use the same)."""
        got = self._vis.get(id(pc))
        if got is None:
            A, Bc, Cc, Dc = pc.system(*cl[pc.model])
            got = (A, Bc, Cc, Dc) + tuple(self._visible(pc.model, A, Bc, Cc, key=id(pc)))
            self._vis[id(pc)] = got
        return got

    def _chain(self, pc, cl, u, GA, GB, GC, GD):
        """d sigma / d u from its gradients with respect to the channel's A, B, C, D (those of
        `_Piece.system`: on the states the channel sees)."""
        A, B, C, D = cl[pc.model]
        GBf = np.zeros_like(B)
        GCf = np.zeros_like(C)
        if pc.keep is None:
            GAf = GA
            GBf[:, pc.iw] = GB
            GCf[pc.iz, :] = GC
        else:
            GAf = np.zeros_like(A)
            GAf[pc.kk] = GA
            GBf[pc.kw] = GB
            GCf[pc.zk] = GC
        GDf = np.zeros_like(D)
        GDf[pc.ix] = GD
        z = np.concatenate([u] + [G.ravel(order="F") for G in (GAf, GBf, GCf, GDf)])
        return self._cl_vjp[pc.model](z).ravel()

    def _local_peaks(self, pc, cl, u, val, w):
        """The other local peaks of sigma_max(T(j w)) tracked for this piece (the peak
        frequencies of earlier evaluations that are still local peaks at least
        ``PIECE_LEVEL`` of this one, each moved to its local maximum by secant steps), as
        (key, value, gradient), with the key of this point's peak; the piece's list updated.  A peak frequency's key stays
        with it while it is tracked, so the solver sees the same piece at the next point."""
        if not getattr(pc.term, "exact", False) or not math.isfinite(val):
            return ("top", id(pc)), []
        A, Bc, Cc, Dc = pc.system(*cl[pc.model])
        w8 = pc.term.weight
        old = self._tracked.get(id(pc), [])
        out, keep = [], []

        def same(a, b):
            if not (math.isfinite(a) and math.isfinite(b)):
                return a == b
            return abs(a - b) <= PIECE_SEPARATION * max(abs(a), abs(b), 1e-12)

        top_key = next((key for key, w0 in old if same(w0, w)), None)
        if top_key is None:
            self._key += 1
            top_key = self._key
        for key, w0 in old:
            if key == top_key or same(w0, w) or any(same(w0, w1) for _, w1 in keep):
                continue
            if math.isfinite(w0) and w0 > 0:
                w1, at = refine_peak(A, Bc, Cc, Dc, w0, steps=PIECE_STEPS)
                if at[0] is None or not math.isfinite(at[0]):
                    continue
                if same(w1, w) or any(same(w1, w2) for _, w2 in keep):
                    continue
                v, GA, GB, GC, GD = peak_gradients(Cc, at)
            else:
                w1 = w0
                v, GA, GB, GC, GD = channel_norm_gradient(A, Bc, Cc, Dc, w0)
            if not math.isfinite(v) or v * w8 < PIECE_LEVEL * val:
                continue
            keep.append((key, w1))
            out.append((key, v * w8, self._chain(pc, cl, u, GA, GB, GC, GD) * w8))
            if len(keep) >= PIECES_PER_TERM - 1:
                break
        self._tracked[id(pc)] = [(top_key, w)] + keep
        return top_key, out

    def _visible(self, model, A, B, C, key=None):
        """The channel's realisation without the excluded fixed modes that are not stable
        (they are uncontrollable from its input or unobservable from its output); None when
        such a mode shows in the channel.  A mode's kind (unobservable, uncontrollable or
        visible) does not change with the controller, so it is found once per channel
        (``key``) and eigenvalue, and later calls only deflate."""
        bad = self._unstable_fixed.get(model)
        if not bad:
            return A, B, C
        lam = np.linalg.eigvals(A)
        tol = 1e-9 * np.maximum(1.0, np.abs(lam))
        cand = lam[lam.real >= -tol]
        if cand.size == 0:
            return A, B, C
        known = self._kinds.setdefault((model, key), []) if key is not None else []
        kinds = []
        todo = []
        for mu in cand:
            hit = next((kd for m0, kd in known if abs(m0 - mu) <= 1e-6 * max(1.0, abs(mu))),
                       None)
            kinds.append(hit)
            if hit is None:
                todo.append(len(kinds) - 1)
        if todo:
            for i, (c, o) in zip(todo, pbh_measures(A, B, C, cand[todo])):
                kd = "unobs" if o <= 1e-6 else "unctrl" if c <= 1e-6 else "visible"
                kinds[i] = kd
                if key is not None:
                    known.append((complex(cand[i]), kd))
        if "visible" in kinds:
            # the whole-channel test may cluster an axis mode with a close stable neighbour:
            # the candidates split off exactly decide (`structural_modes.hidden_apart`)
            from .structural_modes import hidden_apart

            apart = hidden_apart(A, B, C, np.zeros((C.shape[0], B.shape[1])), lam,
                                 lam.real >= -tol, 1e-6)
            if apart is None:
                return None, None, None
            return apart[1]
        unobs = [complex(mu) for mu, kd in zip(cand, kinds) if kd == "unobs"]
        unctrl = [complex(mu) for mu, kd in zip(cand, kinds) if kd == "unctrl"]
        A, B, C = deflate_modes(A, B, C, unobs, left=False)
        A, B, C = deflate_modes(A, B, C, unctrl, left=True)
        return A, B, C

    # ----- evaluation ------------------------------------------------------------------------
    def _lower_bound(self, cl, sampled):
        """A lower bound of the objective at a stable point (see `evaluate`'s ``cutoff``), or
        None when no exact piece has a last peak frequency yet; +inf where a piece's channel
        shows a fixed mode that is not stable (its norm is then infinite)."""
        low, any_hint = -math.inf, False
        for pc in self.obj_pieces:
            w8 = pc.term.weight
            if not getattr(pc.term, "exact", False):
                low = max(low, float(sampled[0][self._sampled_index[id(pc)]]) * w8)
                continue
            h = self._hints.get(id(pc))
            if h is None:
                continue
            any_hint = True
            _, _, _, Dc, Ad, Bd, Cd = self._channel(pc, cl)
            if Ad is None:
                return math.inf
            s = sigma_at(Ad, Bd, Cd, Dc, h, deriv=False)[0] if Ad.shape[0] else \
                float(np.linalg.norm(Dc, 2)) if Dc.size else 0.0
            # the exact norm (ab13dd, to NORM_TOL) is never below this
            low = max(low, s * (1.0 - LOW_MARGIN) * w8)
        return low if any_hint else None

    def evaluate(self, u, *, objective: bool = True, cutoff=None) -> Point:
        """Objective, constraint rows and spectral abscissa at ``u`` (see module docstring);
        ``objective=False`` skips the norms (f = nan) when only the modes are wanted.

        ``cutoff(f_low, c) -> bool``: asked, before any exact norm is computed, with a lower
        bound of the objective (the largest of sigma_max(T(jw)) at each exact piece's last peak
        frequency, within 1e-8 below, and each sampled piece's value) and the constraint rows;
        True returns at once a `Point` with ``bounded=True``, f that lower bound and no
        gradients (a line search's trial that the bound already rejects).  Not asked where the
        problem has norm bounds (their rows need the norms) or no piece has a last peak yet."""
        self.evaluations += 1
        self._vis = {}  # per piece: its channel at this point (`_channel`)
        u = np.asarray(u, float)
        p = self.p
        rows, jacs = [], []
        max_real, g_mr = -math.inf, np.zeros(p)
        stable = True
        mo = self._modes(u)
        mo = mo if isinstance(mo, tuple) else (mo,)
        # per model with modes: (its first row's position in rows, its eigen-decomposition,
        # specs, rows per spec, mode_rows_values' (values, picks), Ja, its terms' spec count)
        later = []
        mr_at = None  # (index in later, spec) of the spectral abscissa's row, for g_mr
        for mi, m in enumerate(self.models):
            n = self.n_loop[m.name]
            specs = self.specs[m.name]
            k = min(self.rows_per_term, n_mode_rows(n))
            if n == 0:
                for _ in specs:
                    rows.append(np.full(k, -1.0))
                    jacs.append(np.zeros((k, p)))
                continue
            A = mo[2 * mi].reshape(n, n, order="F")
            if not np.all(np.isfinite(A)):
                stable = False
                for _ in specs:
                    rows.append(np.full(k, math.inf))
                    jacs.append(np.zeros((k, p)))
                max_real = math.inf
                continue
            Ja = mo[2 * mi + 1]
            lam, vl, vr = eig_left_right(A)
            sp = [spec for spec, _ in specs]
            abscissa = next((j for j, spec in enumerate(sp) if spec.zeta == 0 and
                             spec.band is None and not spec.ratio), None)
            if abscissa is None:  # the spectral abscissa's row, for max_real
                sp.append(ModeSpec(0.0, 0.0, None))
            vals, picks = mode_rows_values(lam, sp, k)
            later.append((len(rows), (lam, vl, vr), sp, k, (vals, picks), Ja, len(specs)))
            for v in vals[:len(specs)]:
                rows.append(v)
                jacs.append(None)  # filled below
            j = len(specs) if abscissa is None else abscissa
            if vals[j][0] - sp[j].shift > max_real:  # the first row: spectral abscissa + margin
                max_real, mr_at = float(vals[j][0] - sp[j].shift), (len(later) - 1, j)
        if max_real >= 0:
            stable = False
        if self._has_ctrl:
            rows.append(mo[-2].ravel())
            jacs.append(mo[-1].reshape(-1, p))
        cl = {}
        sampled = None
        if stable and (objective or self.bounds):
            out = self._cl(u)
            out = out if isinstance(out, tuple) else (out,)
            for mi, m in enumerate(self.models):
                cl[m.name] = out[4 * mi:4 * mi + 4]
            if self._sampled_index:
                sampled = (out[-2].ravel(), out[-1].reshape(-1, p))
        c = None  # the rows' values, when the cutoff needed them (no norm-bound rows follow)
        if cutoff is not None and objective and stable and not self.bounds:
            low = self._lower_bound(cl, sampled)
            if low is not None:
                c = np.concatenate(rows) if rows else np.zeros(0)
                if cutoff(low, c):
                    return Point(u.copy(), low, None, c, None, max_real, None, [], stable,
                                 bounded=True)
        # the rows' derivatives (the same numbers as computing them with the values)
        for li, (pos, (lam, vl, vr), sp, k, values, Ja, nspec) in enumerate(later):
            got = mode_rows_theta(lam, vl, vr, sp, k, Ja, values=values)
            for i, (_, J) in enumerate(got[:nspec]):
                jacs[pos + i] = J
            if mr_at is not None and mr_at[0] == li:
                g_mr = got[mr_at[1]][1][0]
        f, g, peaks = math.nan, np.zeros(p), []
        Fs = []  # per objective piece: (piece, value, frequency, gradient)
        if objective:
            if not stable:
                f = math.inf
            else:
                f = -math.inf
                for pc in self.obj_pieces:
                    v, w, gr = self._piece_value(pc, cl, u, sampled)
                    peaks.append((pc.name, v, w))
                    if v > f:
                        f, g = v, gr
                    Fs.append((pc, v, w, gr))
                if not math.isfinite(f):
                    f, g = math.inf, np.zeros(p)
                    Fs = []
        for nb, ps in self.bounds:
            if not stable:
                rows.append(np.array([math.inf]))
                jacs.append(np.zeros((1, p)))
                continue
            best, gb = -math.inf, np.zeros(p)
            for pc in ps:
                v, w, gr = self._piece_value(pc, cl, u, sampled)
                if v > best:
                    best, gb = v, gr
            if nb.upper is not None:
                rows.append(np.array([(best - nb.upper) / nb.upper]))
                jacs.append((gb / nb.upper)[None, :])
            else:  # max >= lower: lower - max <= 0
                rows.append(np.array([(nb.lower - best) / max(nb.lower, 1e-300)]))
                jacs.append((-gb / max(nb.lower, 1e-300))[None, :])
        if c is None:
            c = np.concatenate(rows) if rows else np.zeros(0)
        J = np.vstack(jacs) if jacs else np.zeros((0, p))
        pt = Point(u.copy(), f, g, c, J, max_real, g_mr, peaks, stable)
        if Fs:
            pt._tops, pt._cl = Fs, cl  # for `pieces_at`
        return pt

    def pieces_at(self, pt: Point) -> Point:
        """``pt`` with the objective's local pieces (F, G, keys): every (term, model) peak and
        the other local peaks of its sigma_max(T(jw)) tracked from the points given here
        before (see `_local_peaks`).  Called at the points a solver accepts (its line-search
        trials need f and g only), so the tracked peaks follow the solver's iterates."""
        tops = getattr(pt, "_tops", None)
        if not tops or not math.isfinite(pt.f):
            return pt
        Fs, Gs, keys = [], [], []
        for pc, v, w, gr in tops:
            key, extra = self._local_peaks(pc, pt._cl, pt.u, v, w)
            Fs.append(v)
            Gs.append(gr)
            keys.append(key)
            for kk, vv, gg in extra:
                Fs.append(vv)
                Gs.append(gg)
                keys.append(kk)
        if len(Fs) > 1:
            pt.F, pt.G, pt.keys = np.array(Fs), np.array(Gs), tuple(keys)
        return pt


def oracle(problem) -> Oracle:
    """The problem's `Oracle`, built on first use and kept on its compiled form."""
    problem = getattr(problem, "compiled_form", problem)  # a Problem: its compiled form
    o = problem.__dict__.get("_oracle")
    if o is None:
        o = Oracle(problem)
        problem.__dict__["_oracle"] = o
    return o
