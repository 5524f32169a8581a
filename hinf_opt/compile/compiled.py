"""The compiled form of a `Problem`: what the model layer declares, made into numbers.

`CompiledProblem(problem)` builds, once, the symbolic closed loop (`symbolic`), the CasADi
functions of the objective rows, norm bounds and loop matrices, and the batch evaluator; it
holds the evaluation and NLP members a `Problem` forwards to it (``problem.evaluate`` is
``problem.compiled_form.evaluate``), and reads the declaration (plants, loops, terms, the
parameter space) from the problem it was built for.  Caches of other compiled pieces (the exact
oracle, the fused kernel) are kept on it.

`analyse(problem)` and `check_responses(problem)` are the analyses a `Problem` runs when it is
constructed, so that a bad input is an error at once: the models with their fixed modes split
off, fixed modes that no constraint may leave out, held modes (`structural_modes`), and the
plants' responses on the terms' grids.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..errors import ModelError
from ..model.problem import Evaluation, NLPParts
from ..model.terms import FEAS_TOL
from .batch import BatchEvaluator
from .modes import ModeBlock, ModeRows, ModeSpec, damping_of
from .structural_modes import (MaskedEigCache, MaskedSpecs, find_held_modes, listed, mask_of,
                               named_by)
from .symbolic import Symbolic, build_models, channel_response, numeric_loop_blocks

__all__ = ["CompiledProblem", "analyse", "check_responses", "check_fixed_modes"]


def _mode_states(gp, lam, among=()) -> tuple:
    """The states a mode lives on: where its eigenvector (the null vector of A - lam I) has at
    least a tenth of its largest entry, largest first; restricted to ``among`` (the states of
    the block a structural fixed mode was found in) when given."""
    names = list(gp.state_names)
    A = np.asarray(gp.A, float)
    if A.size == 0:
        return tuple(among)
    _, _, vh = np.linalg.svd(A - lam * np.eye(A.shape[0]))
    mag = np.abs(vh[-1])
    order = [i for i in np.argsort(-mag) if mag[i] >= 0.1 * mag.max()]
    own = tuple(names[i] for i in order if not among or names[i] in among)
    return own or tuple(among)


def check_fixed_modes(problem) -> list[dict]:
    """Fixed modes violate no constraint that does not exclude them (else: infeasible for
    every controller, an error now); returns those that a constraint leaves out on request
    and would otherwise fail (listed in results)."""
    excluded = []
    for m in problem.models:
        d_terms, s_terms = problem._terms_on(m.name)
        every = np.concatenate([np.linalg.eigvals(m.loop.A) if m.loop.n else [],
                                [f.eigenvalue for f in m.loop.fixed]]).astype(complex)
        for f in m.loop.fixed:
            lam = f.eigenvalue
            own = _mode_states(m.plant, lam, f.states) if f.states else ()
            where = (f"model '{m.name}': fixed mode {lam.real:.6g}{lam.imag:+.6g}j "
                     + (f"(x{f.multiplicity}) " if f.multiplicity > 1 else "")
                     + f"({f.kind}" + (f", on states {', '.join(own[:4])}"
                                       f"{'...' if len(own) > 4 else ''}" if own else
                                       f", PBH measure {f.measure:.2g}") + ")")
            in_weights = bool(f.kind == "structural" and own and
                              all(s.startswith("weight") for s in own))
            excl_by = []  # terms the mode would violate, had they not excluded it
            for c in d_terms + s_terms:
                why = c.fixed_mode_conflict(lam, in_weights)
                if why is None:
                    continue
                if c.exclude_fixed or named_by(c, lam, every):
                    excl_by.append(c)
                else:
                    raise ModelError(f"{where} {why}")
            if excl_by:
                why = (f"on states the loops do not reach or see ({', '.join(f.states[:4])}"
                       f"{'...' if len(f.states) > 4 else ''})" if f.kind == "structural"
                       else f"{f.kind} from the loops (PBH measure {f.measure:.2g})")
                excluded.append({"model": m.name, **f.as_dict(), "why": why,
                                 "excluded_from": [c.describe() for c in excl_by]})
    return excluded


def analyse(problem) -> None:
    """The models of a problem (fixed modes split off, numerically only where a term excludes
    them), the fixed modes a constraint leaves out (others that violate one: an error) and the
    held modes; set on the problem."""
    deflate = {m: any((c.exclude_fixed or c.exclude is not None) and
                      (c.models is None or m in c.models)
                      for c in problem.constraints.damping + problem.constraints.stable)
               for m in problem.plants}
    problem.models = build_models(problem.plants, problem.loops, deflate=deflate,
                                  tol=problem.fixed_tol)
    problem.excluded_fixed = check_fixed_modes(problem)
    # modes no controller of the loops' structures moves, which the plant-only test above
    # cannot see (hinf_opt.compile.structural_modes): left out by their value where a term asks
    problem.held_modes = find_held_modes(problem)
    problem.excluded_fixed += listed(problem.held_modes)


def check_responses(problem) -> None:
    """The plants' responses on the terms' grids (a pole on a grid: an error)."""
    by_name = {m.name: m for m in problem.models}
    for t in problem.terms:
        for mname in t.models or list(by_name):
            channel_response(by_name[mname], t)


class CompiledProblem:
    """The compiled form of one `Problem` (see the module docstring); built by
    ``problem.compiled_form``, once.  Attributes it does not have are the problem's."""

    def __init__(self, problem):
        self.problem = problem
        self.symbolic = Symbolic(problem.space, problem.loops, problem.models, problem.terms)
        self._compile()
        self._batch = BatchEvaluator(self)

    def __getattr__(self, name):
        # only for attributes not found on the compiled form: the declaration's
        if name == "problem":
            raise AttributeError(name)
        return getattr(self.problem, name)

    def _compile(self):
        sym = self.symbolic
        u = sym.u
        obj_ids = {id(t) for t in self.objective_terms}
        obj_rows = [r for (ti, m, r) in sym.rows if id(self.terms[ti]) in obj_ids]
        S2 = ca.horzcat(*obj_rows)
        self.n_sigma = int(S2.shape[1])
        f = ca.sqrt(ca.mmax(S2))
        self._objective_expr = f
        self._objective_rows = S2
        self.sigma2 = ca.Function("sigma2", [u], [S2], ["u"], ["sigma2"])
        self.objective_fn = ca.Function("objective", [u], [f], ["u"], ["f"])
        self.value_and_grad = ca.Function("objective_grad", [u], [f, ca.gradient(f, u)],
                                          ["u"], ["f", "grad"])
        self.norm_bounds = list(self.constraints.norms)
        self.norm_exprs = []
        self._norm_rows = []
        for nb in self.norm_bounds:
            ids = {id(t) for t in nb.terms}
            rows = ca.horzcat(*[r for (ti, m, r) in sym.rows if id(self.terms[ti]) in ids])
            self._norm_rows.append(rows)
            self.norm_exprs.append(ca.sqrt(ca.mmax(rows)))
        self.a_loop = {}
        self._a_jac = {}
        for m in self.models:
            A = sym.loop_matrix(m)
            self.a_loop[m.name] = ca.Function(f"a_loop_{m.name}", [u], [ca.vec(A)])
        self.closed_loop_fn = {}
        self.n_controller_states = sym.nk

    def loop_static_blocks(self, model):
        """(M11, M12, M21, M22, M22 is zero) of a model's loop matrix (numpy)."""
        M11, M12, M21, M22 = numeric_loop_blocks(model, self.n_controller_states)
        return M11, M12, M21, M22, not np.any(M22)

    def mode_specs_batch(self, model: str):
        d_terms, s_terms = self._terms_on(model)
        specs = [("damping", c.zeta, c.band) for c in d_terms] + \
            [("stable", c.margin, None) for c in s_terms]
        mask = mask_of(self, model)
        return MaskedSpecs(specs, mask) if mask else specs

    def mode_specs_nlp(self, model: str, *, ratio: bool = False,
                       continuous: bool = False) -> list[ModeSpec]:
        """The mode constraints IPOPT sees for a model.  Stability margins are left out where a
        damping floor > 0 on every mode already implies Re(l) <= -zeta |l| (they can only bind
        within margin/zeta of the origin, and the final verdict checks them exactly).
        ``continuous``: a band's rows in `ModeSpec`'s continuous form."""
        d_terms, s_terms = self._terms_on(model)
        specs = [ModeSpec(c.zeta, 0.0, c.band, ratio, continuous) for c in d_terms]
        covered = any(c.band is None and c.zeta > 0 for c in d_terms)
        if not covered:
            specs += [ModeSpec(0.0, c.margin, None, False) for c in s_terms]
        return specs

    def objective(self, theta) -> float:
        """The objective at theta: max over terms and models of the sampled norm (max over
        the grid frequencies) or, for exact terms, the exact norm (inf if not stable)."""
        u = self.to_unit(self.check_theta(theta))
        if any(t.exact for t in self.objective_terms):
            from .exact import oracle

            return float(oracle(self).evaluate(u).f)
        return float(self.objective_fn(u))

    def sigma_rows(self, theta) -> np.ndarray:
        """Weighted sigma-max per objective (term, model) pair per frequency: shape (pairs, n)
        when every term has the same grid size, else a list of rows."""
        s2 = np.asarray(self.sigma2(self.to_unit(self.check_theta(theta)))).ravel()
        sizes = [self.terms[ti].grid.size for (ti, m, r) in self.symbolic.rows
                 if any(self.terms[ti] is t for t in self.objective_terms)]
        out = np.split(np.sqrt(np.maximum(s2, 0)), np.cumsum(sizes)[:-1])
        return np.array(out) if len(set(sizes)) == 1 else out

    def evaluate_unit_batch(self, U: np.ndarray) -> dict:
        """Objective, violation, min damping, ... for many unit points (rows of U)."""
        U = np.atleast_2d(np.asarray(U, float))
        if U.ndim != 2 or U.shape[1] != self.n_params:
            raise ModelError(f"U must have shape (N, {self.n_params}), got {np.shape(U)}")
        r = self._batch.evaluate(U)
        return self._exact_numbers(U, r) if self.has_exact else r

    def loop_matrices(self, U: np.ndarray, model=None) -> np.ndarray:
        """The loop matrices (N, n, n) of a model at unit points ``U`` (rows), assembled by the
        batched path; their eigenvalues are the modes the constraints see."""
        names = [m.name for m in self.models]
        return self._batch.loop_matrices(U, names.index(self._model(model).name))

    def evaluate_batch(self, thetas: np.ndarray) -> dict:
        thetas = np.atleast_2d(np.asarray(thetas, float))
        return self.evaluate_unit_batch(self.to_unit(thetas))

    def loop_eigenvalues(self, theta, model=None) -> np.ndarray:
        """Eigenvalues of a model's loop matrix (the modes the constraints see: without the
        held modes of `hinf_opt.compile.structural_modes`)."""
        m = self._model(model)
        a = np.asarray(self.a_loop[m.name](self.to_unit(self.check_theta(theta)))).ravel()
        n = int(round(np.sqrt(a.size)))
        if not n:
            return np.zeros(0, complex)
        if not np.all(np.isfinite(a)):  # an ill-posed loop: no modes to speak of
            return np.full(n, np.nan + 0j)
        lam = np.linalg.eigvals(a.reshape(n, n, order="F"))
        mask = mask_of(self, m.name)
        return mask.drop(lam) if mask else lam

    def _exact_numbers(self, U: np.ndarray, r: dict) -> dict:
        """Batch numbers with the exact terms evaluated exactly (stable candidates only)."""
        from .exact import oracle

        orc = oracle(self)
        f = np.array(r["objective"], float)
        v = np.array(r["violation"], float)
        exact_obj = any(t.exact for t in self.objective_terms)
        exact_nb = [j for j, nb in enumerate(self.norm_bounds) if any(t.exact for t in nb.terms)]
        nbv = r.get("norm_violation")
        for i in np.flatnonzero(np.isfinite(f)):
            # from ab13dd's own start (no peak frequency carried over from an earlier point):
            # a candidate's numbers do not depend on what was evaluated before it
            orc.reset()
            pt = orc.evaluate(U[i], objective=exact_obj)
            if exact_obj:
                f[i] = pt.f
            if exact_nb:
                ex = 0.0
                for j, nb in enumerate(self.norm_bounds):
                    row = pt.c[orc.n_rows - len(self.norm_bounds) + j]
                    scale = nb.upper if nb.upper is not None else max(nb.lower, 1e-300)
                    ex += max(0.0, row) * scale
                v[i] = v[i] - (nbv[i] if nbv is not None else 0.0) + ex
        out = dict(r)
        out["objective"], out["violation"] = f, v
        return out

    def evaluate(self, theta) -> Evaluation:
        theta = self.check_theta(theta)
        r = self.evaluate_batch(theta[None])
        worst, wm, zmin = None, None, np.inf
        for m in self.models:
            lam = self.loop_eigenvalues(theta, m.name)
            if lam.size and np.all(np.isfinite(lam)):
                z = damping_of(lam)
                i = int(np.argmin(z))
                if z[i] < zmin:
                    zmin, worst, wm = z[i], complex(lam[i]), m.name
        v = float(r["violation"][0])
        f = float(r["objective"][0])
        maxre = float(r["max_real"][0])
        ill = bool(r["ill_posed"][0])
        feasible = bool(v <= FEAS_TOL and np.isfinite(f) and not ill and maxre < 0)
        return Evaluation(f, float(r["min_damping"][0]), float(r["controller_max_real"][0]), v,
                          feasible, worst, maxre, ill, wm)

    def nlp(self, u, *, ratio: bool = False, fd_hessian: bool = True,
            continuous: bool = False) -> NLPParts:
        """Squared objective rows and constraints ``g(u) <= 0`` as expressions of ``u`` (MX):
        mode blocks per model (damping floors, stability margins; exact eigenvector
        derivatives), norm constraints, the controllers' pole conditions.  ``continuous``:
        band-limited damping rows in `ModeSpec`'s continuous form."""
        parts = NLPParts(rows=ca.vec(self.sigma2(u)))
        for m in self.models:
            specs = self.mode_specs_nlp(m.name, ratio=ratio, continuous=continuous)
            if not specs:
                continue
            fun = self.a_loop[m.name]
            n = int(round(np.sqrt(fun.size1_out(0))))
            cb = ModeRows(f"modes_{m.name}", n, specs, fd_hessian)
            mask = mask_of(self, m.name)
            if mask:  # held modes: constant rows
                cb.cache = MaskedEigCache(mask)
            parts.callbacks.append(cb)
            parts.constraints.append((cb(fun(u)), f"modes of {m.name}", False))
        rows_f = {}
        for j, nb in enumerate(self.norm_bounds):
            key = f"norm{j}"
            if key not in rows_f:
                rows_f[key] = ca.Function(key, [self.symbolic.u], [self._norm_rows[j]])
            R = ca.vec(rows_f[key](u))
            if nb.upper is not None:
                parts.constraints.append((R - nb.upper ** 2, nb.describe(), True))
            else:
                parts.constraints.append((nb.lower ** 2 - ca.mmax(R), nb.describe(), True))
        g, labels = self.controller_conditions_fn()
        if g is not None:
            parts.constraints.append((g(u), "controller conditions", False))
        return parts

    def controller_conditions_fn(self):
        """(CasADi function u -> rows c <= 0, labels) of the conditions on the controllers: the
        pole conditions of `ControllerStable` that bounds do not guarantee, then the rows of
        every `Constraint` subclass (`custom_fn`); (None, []) without any."""
        if not hasattr(self, "_ctrl_fn"):
            g, labels = self.symbolic.controller_conditions(self.controller_margin)
            cf, clabels = self.custom_fn()
            u = self.symbolic.u
            parts = ([g] if g is not None else []) + ([cf(u)] if cf is not None else [])
            self._ctrl_fn = (None if not parts else
                             ca.Function("controller_conditions", [u], [ca.vertcat(*parts)]),
                             list(labels) + list(clabels))
        return self._ctrl_fn

    def custom_fn(self):
        """(CasADi function u -> rows c <= 0, labels) of the problem's `Constraint`
        subclasses (`terms.Constraint`); (None, []) without any."""
        if not hasattr(self, "_custom_fn"):
            g, labels = self.symbolic.custom_rows(self.constraints.custom)
            fn = None
            if g is not None:
                try:
                    fn = ca.Function("constraints", [self.symbolic.u], [g])
                except RuntimeError as exc:  # free symbols: not made from the view
                    raise ModelError(
                        "a Constraint's rows must be expressions of the ControllerView it is "
                        f"given (its params, ss, theta): {' '.join(str(exc).split())[:300]}"
                    ) from None
            self._custom_fn = (fn, labels)
        return self._custom_fn

    def mode_block(self, model: str, specs, *, fd_hessian: bool = True) -> ModeBlock:
        """A `ModeBlock` callback (u -> rows of the mode constraints ``specs``) of a model."""
        m = self._model(model)
        fun = self.a_loop[m.name]
        if m.name not in self._a_jac:
            uu = ca.MX.sym("u", self.n_params)
            self._a_jac[m.name] = ca.Function(f"{fun.name()}_jac", [uu],
                                              [ca.jacobian(fun(uu), uu)])
        n = int(round(np.sqrt(fun.size1_out(0))))
        block = ModeBlock(f"modes_{m.name}", fun, self._a_jac[m.name], n, specs, fd_hessian)
        mask = mask_of(self, m.name)
        if mask:  # held modes: constant rows
            block.cache = MaskedEigCache(mask)
        return block

    def mode_constraint(self, which: str = "loop", zeta: float | None = None, *,
                        ratio: bool = False, fd_hessian: bool = True, model=None):
        """Back-compatible: the damping rows ``Re + zeta |l| <= 0`` of a model's loop modes
        (``which="loop"``), for tests and researchers."""
        if which != "loop":
            raise ModelError("controller poles are constrained through the structures' pole "
                             "conditions (see Structure.stability_conditions), not eigenvalues")
        if zeta is None:
            d, _ = self._terms_on(self._model(model).name)
            zeta = d[0].zeta if d else 0.0
        return self.mode_block(self._model(model).name, [ModeSpec(zeta, 0.0, None, ratio)],
                               fd_hessian=fd_hessian)

    def closed_loop_ss(self, theta, model=None):
        """The symbolic closed loop (A, B, C, D) from w to z of a model, evaluated at theta."""
        m = self._model(model)
        if m.name not in self.closed_loop_fn:
            self.closed_loop_fn[m.name] = ca.Function(
                f"closed_loop_{m.name}", [self.symbolic.u], list(self.symbolic.closed_loop(m)),
                ["u"], ["A", "B", "C", "D"])
        out = self.closed_loop_fn[m.name](self.to_unit(self.check_theta(theta)))
        return tuple(np.asarray(x) for x in out)
