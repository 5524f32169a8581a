"""The sampled objective as one fused, compiled kernel per frequency.

The objective rows of `hinf_opt.compile.symbolic` are CasADi (MX) operations on whole rows over the
grid: each complex multiply of the LFT is one pass over every frequency through memory.  Here
the same algebra (`objectives.CRow`, the package's one `lft`, the Householder solve, the
closed-form sigma-max) is written once for *one* frequency in CasADi SX,

    kernel(c, d) -> weight^2 sigma_max(T(j w))^2,

``c`` the controllers' coefficients (numerator and denominator of a transfer-function structure,
the state-space matrices otherwise; a CasADi function of the unit coordinates u), ``d`` the
frequency's data (the plant response entries P(j w) the channel uses, real and imaginary parts;
the powers (j w)^k; w; fixed controllers' responses).  Every operation is the one the MX rows
apply element-wise, in the same order, so the values are the MX path's to the last bit
(tests/test_fused.py checks them, and independently against python-control).

The kernel's instructions are emitted as C: a loop over the frequencies whose body is the
kernel (the compiler vectorises it), its gradient with respect to c (CasADi's reverse mode on
the SX kernel) for the rows' Jacobian, and drivers for a batch of candidates (objective, norm
constraints and controller matrices in one call, the layout of `batch.BatchEvaluator`), for
objective rows on a subset of frequencies with their Jacobian (IPOPT's active set), and for
the objective's value and gradient.  The per-candidate parts (u -> c, dc/du, the controller
matrices) are CasADi's own C code generation.  The C file is compiled with the system C
compiler in a private temporary directory (``tempfile.mkdtemp``: mode 0700, this process's),
loaded with ctypes and the directory removed: nothing is cached or loaded from a shared place.

`get(problem)` builds it once per problem and process (None when it cannot be: no compiler,
``HINF_OPT_JIT=0``, a channel wider than 2 x 2, which the compiled SVD callback handles, or an
operation the emitter does not know); callers then use the MX functions.  By default
(``HINF_OPT_JIT`` unset or "auto") only problems with at least `AUTO_MIN_ROWS` sampled objective
rows are compiled: there the kernel is several times faster (Eskom's 20000-frequency grids:
PBIL x5.7), while on a 200-point grid it saves ~10 % of an IPOPT start and costs a compile
(0.3-3 s); ``HINF_OPT_JIT=1`` compiles every problem.  The results are those of the MX rows
(bit for bit in batches), but IPOPT's path can differ in the last bits of its Jacobians.
"""

from __future__ import annotations

import ctypes
import os
import shlex
import shutil
import subprocess
import sysconfig
import tempfile
import threading
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .. import config
from ..model.closed_loop import lft
from .objectives import CROW_OPS, CRow, sigma2_rows

__all__ = ["FusedObjective", "get", "disable", "status", "jit_enabled", "jit_mode",
           "NotFusable"]


class NotFusable(Exception):
    """The problem has no fused form (e.g. a channel wider than 2 x 2)."""


# ---------------------------------------------------------------------------------------------
# the controllers' coefficients (per candidate)
# ---------------------------------------------------------------------------------------------

@dataclass
class _LoopCoef:
    kind: str          # "tf", "ss", "static", "fixed"
    offset: int        # into the coefficient column c
    size: int
    shape: tuple = ()  # tf: (len num, len den); static: (p, m); ss: (n, m, p)


def controller_coefficients(structures, parts):
    """The column ``c(theta)`` (MX) of every loop's coefficients and its layout."""
    exprs, layout, off = [], [], 0
    for s, th in zip(structures, parts):
        if getattr(s, "is_fixed", False):
            layout.append(_LoopCoef("fixed", off, 0))
            continue
        if hasattr(s, "num_den_function"):
            num, den = s.num_den_function(th)
            kn, kd = int(num.shape[1]), int(den.shape[1])
            exprs += [ca.vec(num.T), ca.vec(den.T)]
            layout.append(_LoopCoef("tf", off, kn + kd, (kn, kd)))
            off += kn + kd
            continue
        Ak, Bk, Ck, Dk = s.ss_symbolic(th)
        if s.n_states == 0:
            exprs.append(ca.vec(Dk))
            layout.append(_LoopCoef("static", off, s.n_outputs * s.n_inputs,
                                    (s.n_outputs, s.n_inputs)))
            off += s.n_outputs * s.n_inputs
            continue
        n, m, p = s.n_states, s.n_inputs, s.n_outputs
        exprs += [ca.vec(Ak), ca.vec(Bk), ca.vec(Ck), ca.vec(Dk)]
        size = n * n + n * m + p * n + p * m
        layout.append(_LoopCoef("ss", off, size, (n, m, p)))
        off += size
    c = ca.densify(ca.vertcat(*exprs)) if exprs else ca.MX(0, 1)
    return c, layout


# ---------------------------------------------------------------------------------------------
# one frequency in SX
# ---------------------------------------------------------------------------------------------

class _Data:
    """The per-frequency data rows of one kernel (real numpy rows over the grid).  A row that
    is one number at every frequency (e.g. the real part of (j w)^0, the imaginary part of
    (j w)^2) becomes that constant, which CasADi folds (x * 1 = x, x * 0 = 0, x + 0 = x: the
    same values for finite x)."""

    def __init__(self, nw: int):
        self.nw = nw
        self.rows: list[np.ndarray] = []
        self.sym: list = []
        self.symbol = None

    def add(self, row) -> int:
        self.rows.append(np.ascontiguousarray(np.asarray(row, float).reshape(-1)))
        return len(self.rows) - 1

    def finish(self) -> np.ndarray:
        keep = [i for i, r in enumerate(self.rows)
                if not (r.size and np.isfinite(r[0]) and np.all(r == r[0]))]
        self.symbol = ca.SX.sym("d", len(keep))
        where = {i: j for j, i in enumerate(keep)}
        self.sym = [self.symbol[where[i]] if i in where else ca.SX(float(r[0]))
                    for i, r in enumerate(self.rows)]
        return np.vstack([self.rows[i] for i in keep]) if keep else np.zeros((0, self.nw))


def _loop_response_spec(s, lc: _LoopCoef, data: _Data, refs: dict, w: np.ndarray):
    """What K(j w) of one loop is made of (resolved to SX once the data symbols exist)."""
    if lc.kind == "fixed":
        from ..model.systems import freqresp

        A, B, C, D = s.ss(np.zeros(0))
        H = freqresp(A, B, C, D, w)
        return [[None if not np.any(H[:, a, b]) else
                 ("data", data.add(H[:, a, b].real), data.add(H[:, a, b].imag))
                 for b in range(s.n_inputs)] for a in range(s.n_outputs)]
    if lc.kind == "tf":
        kn, kd = lc.shape
        deg = max(kn, kd) - 1
        if ("powers", deg) not in refs:
            jw = 1j * w
            pw = np.vstack([jw ** k for k in range(deg + 1)])  # as objectives._powers
            refs[("powers", deg)] = ([data.add(r) for r in pw.real],
                                     [data.add(r) for r in pw.imag])
        return [[("tf", lc, ("powers", deg))]]
    if lc.kind == "static":
        p, m = lc.shape
        return [[("static", lc, a, b) for b in range(m)] for a in range(p)]
    if "w" not in refs:
        refs["w"] = data.add(w)
    n, m, p = lc.shape
    return [[("ss", lc, a, b) for b in range(m)] for a in range(p)]


def _resolve(spec, c, data: _Data, refs: dict, cache: dict):
    """A response spec as a CRow of SX scalars, in the operations of
    `objectives._structure_response` (one frequency instead of a row)."""
    if spec is None:
        return None
    d = data.sym
    kind = spec[0]
    if kind == "data":
        return CRow(d[spec[1]], d[spec[2]])
    if kind == "tf":
        lc, key = spec[1], spec[2]
        if ("tf", lc.offset) not in cache:
            kn, kd = lc.shape
            num = c[lc.offset:lc.offset + kn].T
            den = c[lc.offset + kn:lc.offset + kn + kd].T
            ire, iim = refs[key]
            R = ca.vertcat(*[d[i] for i in ire])
            Im = ca.vertcat(*[d[i] for i in iim])

            def peval(cc):  # coefficients highest power first -> CRow
                k = cc.shape[1]
                low = cc[:, list(range(k - 1, -1, -1))]
                return CRow(ca.mtimes(low, R[:k, :]), ca.mtimes(low, Im[:k, :]))

            cache[("tf", lc.offset)] = peval(num) / peval(den)
        return cache[("tf", lc.offset)]
    if kind == "static":
        lc, a, b = spec[1], spec[2], spec[3]
        p = lc.shape[0]
        # objectives: CRow(Dk[a, b] * ones(1, nw), zeros(1, nw)); vec() is column-major
        return CRow(c[lc.offset + a + p * b] * 1.0, ca.SX(0.0))
    if kind == "ss":
        lc, a, b = spec[1], spec[2], spec[3]
        if ("ss", lc.offset) not in cache:
            from .objectives import ss_response_function

            n, m, p = lc.shape
            o = lc.offset
            Ak = ca.reshape(c[o:o + n * n], n, n)
            o += n * n
            Bk = ca.reshape(c[o:o + n * m], n, m)
            o += n * m
            Ck = ca.reshape(c[o:o + p * n], p, n)
            o += p * n
            Dk = ca.reshape(c[o:o + p * m], p, m)
            cache[("ss", lc.offset)] = ss_response_function(n, m, p)(Ak, Bk, Ck, Dk,
                                                                      d[refs["w"]])
        re, im = cache[("ss", lc.offset)]
        m = lc.shape[1]
        return CRow(re[a * m + b], im[a * m + b])
    raise AssertionError(kind)


@dataclass
class _Group:
    """One objective row (term, model): the kernel and its data, or a zero row."""

    nw: int
    data: np.ndarray                      # (nd, nw), C order
    kernel: ca.Function | None = None     # (c, d) -> s2
    grad: ca.Function | None = None       # (c, d) -> (s2, ds2/dc)
    objective: bool = False
    norms: list = field(default_factory=list)


def _group(spec, structures, layout, nc: int) -> _Group:
    term = spec.term
    w = np.asarray(term.grid, float)
    nw = w.size
    data = _Data(nw)
    refs: dict = {}
    H = spec.H

    def entry(i, j):
        x = H[:, i, j]
        if not np.any(x):
            return None
        return ("data", data.add(x.real), data.add(x.imag))

    nz, nwi, nu, ny = spec.nz, spec.nwi, spec.nu, spec.ny
    P11 = [[entry(i, j) for j in range(nwi)] for i in range(nz)]
    P12 = [[entry(i, nwi + j) for j in range(nu)] for i in range(nz)]
    P21 = [[entry(nz + i, j) for j in range(nwi)] for i in range(ny)]
    P22 = [[entry(nz + i, nwi + j) for j in range(nu)] for i in range(ny)]
    Kspec = [[None] * ny for _ in range(nu)]
    r0 = c0 = 0
    for s, lc in zip(structures, layout):
        blk = _loop_response_spec(s, lc, data, refs, w)
        for a in range(s.n_outputs):
            for b in range(s.n_inputs):
                Kspec[r0 + a][c0 + b] = blk[a][b]
        r0 += s.n_outputs
        c0 += s.n_inputs
    D = data.finish()
    csym = ca.SX.sym("c", nc)
    cache: dict = {}

    def res(M):
        return [[_resolve(x, csym, data, refs, cache) for x in r] for r in M]

    P11, P12, P21, P22, K = res(P11), res(P12), res(P21), res(P22), res(Kspec)
    p22_zero = all(x is None for r in P22 for x in r)
    T = lft(CROW_OPS, P11, P12, P21, P22, K, M22_zero=p22_zero)
    if all(x is None for r in T for x in r):
        return _Group(nw, np.zeros((0, nw)))
    p, m = len(T), len(T[0])
    if min(p, m) > 2:
        raise NotFusable(f"a {p}x{m} channel (compiled SVD) has no fused form")
    s2 = ca.SX(sigma2_rows(T, nw=1))
    if term.weight != 1.0:
        s2 = s2 * term.weight ** 2
    kern = ca.Function("kernel", [csym, data.symbol], [s2], {"cse": True})
    grad = ca.Function("kernel_grad", [csym, data.symbol],
                       [s2, ca.densify(ca.gradient(s2, csym))], {"cse": True})
    return _Group(nw, np.ascontiguousarray(D), kern, grad)


# ---------------------------------------------------------------------------------------------
# SX instructions -> C
# ---------------------------------------------------------------------------------------------

_OPS = {
    ca.OP_ASSIGN: "{0}", ca.OP_ADD: "({0}+{1})", ca.OP_SUB: "({0}-{1})",
    ca.OP_MUL: "({0}*{1})", ca.OP_DIV: "({0}/{1})", ca.OP_NEG: "(-{0})",
    ca.OP_EXP: "exp({0})", ca.OP_LOG: "log({0})", ca.OP_POW: "pow({0},{1})",
    ca.OP_CONSTPOW: "pow({0},{1})", ca.OP_SQRT: "sqrt({0})", ca.OP_SQ: "({0}*{0})",
    ca.OP_TWICE: "(2.*{0})", ca.OP_SIN: "sin({0})", ca.OP_COS: "cos({0})",
    ca.OP_TAN: "tan({0})", ca.OP_ASIN: "asin({0})", ca.OP_ACOS: "acos({0})",
    ca.OP_ATAN: "atan({0})", ca.OP_LT: "({0}<{1})", ca.OP_LE: "({0}<={1})",
    ca.OP_EQ: "({0}=={1})", ca.OP_NE: "({0}!={1})", ca.OP_NOT: "(!{0})",
    ca.OP_AND: "({0}&&{1})", ca.OP_OR: "({0}||{1})", ca.OP_FABS: "fabs({0})",
    ca.OP_SIGN: "({0}<0 ? -1. : {0}>0 ? 1. : {0})", ca.OP_IF_ELSE_ZERO: "({0} ? {1} : 0.)",
    ca.OP_FMIN: "fmin({0},{1})", ca.OP_FMAX: "fmax({0},{1})", ca.OP_INV: "(1./{0})",
    ca.OP_SINH: "sinh({0})", ca.OP_COSH: "cosh({0})", ca.OP_TANH: "tanh({0})",
    ca.OP_ATAN2: "atan2({0},{1})", ca.OP_HYPOT: "hypot({0},{1})",
    ca.OP_COPYSIGN: "copysign({0},{1})", ca.OP_LOG1P: "log1p({0})", ca.OP_EXPM1: "expm1({0})",
    ca.OP_FLOOR: "floor({0})", ca.OP_CEIL: "ceil({0})", ca.OP_FMOD: "fmod({0},{1})",
}


def _const(x: float) -> str:
    if np.isnan(x):
        return "NAN"
    if np.isinf(x):
        return "INFINITY" if x > 0 else "(-INFINITY)"
    return float(x).hex()


def _emit(f: ca.Function, inp, out) -> list[str]:
    """Straight-line C for an SX function: ``inp(i, nz)`` is the C expression of input i's
    nonzero nz, ``out(i, nz, var)`` the statement storing a result."""
    if not f.is_a("SXFunction"):
        raise NotFusable("not an SX function")
    lines = [f"double {', '.join(f'w{i}' for i in range(max(f.sz_w(), 1)))};"]
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        o = f.instruction_output(k)
        i = f.instruction_input(k)
        if op == ca.OP_INPUT:
            lines.append(f"w{o[0]} = {inp(i[0], i[1])};")
        elif op == ca.OP_OUTPUT:
            lines.append(out(o[0], o[1], f"w{i[0]}"))
        elif op == ca.OP_CONST:
            lines.append(f"w{o[0]} = {_const(f.instruction_constant(k))};")
        elif op in _OPS:
            lines.append(f"w{o[0]} = {_OPS[op].format(*[f'w{x}' for x in i])};")
        else:
            raise NotFusable(f"operation {op} has no C form here")
    return lines


def _kernel_c(r: int, g: _Group, nc: int) -> str:
    """C of group r: values over a frequency range (vectorisable), their maximum, and the value
    with its gradient at one frequency."""
    nd = g.data.shape[0]
    load_d = "".join(f"  const double* restrict d{i} = D + {i}L * nw;\n" for i in range(nd))
    load_c = "".join(f"  const double c{i} = c[{i}];\n" for i in range(nc))
    body = _emit(g.kernel, lambda i, nz: f"c{nz}" if i == 0 else f"d{nz}[k]",
                 lambda i, nz, v: f"out[k - k0] = {v};")
    vals = (f"static void kv{r}(const double* restrict c, const double* restrict D, long nw, "
            f"long k0, long k1, double* restrict out) {{\n{load_c}{load_d}"
            f"  for (long k = k0; k < k1; ++k) {{\n    " + "\n    ".join(body) + "\n  }\n}\n")
    body = _emit(g.grad, lambda i, nz: f"c[{nz}]" if i == 0 else f"D[{nz}L * nw + k]",
                 lambda i, nz, v: f"*s2 = {v};" if i == 0 else f"g[{nz}] = {v};")
    grad = (f"static void kg{r}(const double* restrict c, const double* restrict D, long nw, "
            f"long k, double* restrict s2, double* restrict g) {{\n  "
            + "\n  ".join(body) + "\n}\n")
    return vals + grad


_DRIVER = r"""
/* ---- drivers (hinf_opt.compile.fused) ---- */
#define NG %(ng)d
#define NC %(nc)d
#define NP %(np)d
#define NNORM %(nnorm)d
#define NOUT %(nout)d
#define NOBJ %(nobj)d
#define CHUNK 256
static const long GNW[NG > 0 ? NG : 1] = {%(gnw)s};
static const int GKIND[NG > 0 ? NG : 1] = {%(gkind)s};   /* 1: kernel, 0: zero row */
static const int GOBJ[NG > 0 ? NG : 1] = {%(gobj)s};     /* objective group */
static const long GOFF[NG > 0 ? NG : 1] = {%(goff)s};    /* offset in the objective rows */
static const int NORMG[NNORM > 0 ? NNORM : 1][NG > 0 ? NG : 1] = {%(normg)s};
static const double* DATA[NG > 0 ? NG : 1];

int hinf_set_data(int r, const double* D) { if (r < 0 || r >= NG) return 1; DATA[r] = D; return 0; }
int hinf_sizes(long* out) { out[0] = NG; out[1] = NC; out[2] = NP; out[3] = NNORM; out[4] = NOUT; out[5] = NOBJ; return 0; }

static void kv(int r, const double* c, long k0, long k1, double* out) {
  switch (r) {
%(kv_cases)s
  default: for (long k = k0; k < k1; ++k) out[k - k0] = 0.;
  }
}
static void kg(int r, const double* c, long k, double* s2, double* g) {
  switch (r) {
%(kg_cases)s
  default: *s2 = 0.; for (int i = 0; i < NC; ++i) g[i] = 0.;
  }
}
/* the maximum of a group's row (fmax: NaN entries are ignored, as casadi_mmax) */
static double gmax(int r, const double* c, double* buf) {
  double m = -INFINITY;
  long nw = GNW[r];
  for (long k0 = 0; k0 < nw; k0 += CHUNK) {
    long k1 = k0 + CHUNK < nw ? k0 + CHUNK : nw;
    kv(r, c, k0, k1, buf);
    for (long k = 0; k < k1 - k0; ++k) m = fmax(m, buf[k]);
  }
  return m;
}

typedef struct { casadi_int sz_arg, sz_res, sz_iw, sz_w; } worksz;
static worksz wmax(worksz a, worksz b) {
  worksz r = {a.sz_arg > b.sz_arg ? a.sz_arg : b.sz_arg, a.sz_res > b.sz_res ? a.sz_res : b.sz_res,
              a.sz_iw > b.sz_iw ? a.sz_iw : b.sz_iw, a.sz_w > b.sz_w ? a.sz_w : b.sz_w};
  return r;
}
typedef struct { const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w; void* mem; } work;
static int work_alloc(work* wk) {
  worksz a, b, c;
  hinf_coef_work(&a.sz_arg, &a.sz_res, &a.sz_iw, &a.sz_w);
  hinf_coef_jac_work(&b.sz_arg, &b.sz_res, &b.sz_iw, &b.sz_w);
  hinf_kmats_work(&c.sz_arg, &c.sz_res, &c.sz_iw, &c.sz_w);
  a = wmax(wmax(a, b), c);
%(loop_work)s
  size_t n = (a.sz_arg + a.sz_res + 1) * sizeof(void*) + (a.sz_iw + 1) * sizeof(casadi_int) + (a.sz_w + 1) * sizeof(casadi_real);
  char* p = (char*) malloc(n);
  if (!p) return 1;
  wk->mem = p;
  wk->arg = (const casadi_real**) p; p += (a.sz_arg + 1) * sizeof(void*);
  wk->res = (casadi_real**) p; p += a.sz_res * sizeof(void*);
  wk->iw = (casadi_int*) p; p += (a.sz_iw + 1) * sizeof(casadi_int);
  wk->w = (casadi_real*) p;
  return 0;
}
static int coef(work* wk, const double* u, double* c) {
  wk->arg[0] = u; wk->res[0] = c; return hinf_coef(wk->arg, wk->res, wk->iw, wk->w, 0);
}
static int coef_jac(work* wk, const double* u, double* J) {
  wk->arg[0] = u; wk->res[0] = J; return hinf_coef_jac(wk->arg, wk->res, wk->iw, wk->w, 0);
}

/* N candidates (rows of U, N x NP) -> OUT (N x NOUT): objective, norms, vec(Ak, Bk, Ck, Dk);
   LOOPS[i] (N x n_i x n_i): the loop matrices of the models assembled here */
int hinf_batch(long N, const double* U, double* OUT, double** LOOPS) {
  work wk;
  double c[NC > 0 ? NC : 1], m[NG > 0 ? NG : 1], buf[CHUNK];
  if (work_alloc(&wk)) return 1;
  for (long j = 0; j < N; ++j) {
    const double* u = U + j * NP;
    double* o = OUT + j * NOUT;
    if (coef(&wk, u, c)) { free(wk.mem); return 2; }
    wk.arg[0] = u; wk.res[0] = o + 1 + NNORM;
    if (NOUT > 1 + NNORM && hinf_kmats(wk.arg, wk.res, wk.iw, wk.w, 0)) { free(wk.mem); return 3; }
%(loop_calls)s
    for (int r = 0; r < NG; ++r) m[r] = GKIND[r] ? gmax(r, c, buf) : (GNW[r] > 0 ? 0. : -INFINITY);
    double f = -INFINITY;
    for (int r = 0; r < NG; ++r) if (GOBJ[r]) f = fmax(f, m[r]);
    o[0] = sqrt(f);
    for (int i = 0; i < NNORM; ++i) {
      double v = -INFINITY;
      for (int r = 0; r < NG; ++r) if (NORMG[i][r]) v = fmax(v, m[r]);
      o[1 + i] = sqrt(v);
    }
  }
  free(wk.mem);
  return 0;
}

/* the objective alone (N candidates -> N values): the fused sigma-max without the rest */
int hinf_objective_batch(long N, const double* U, double* F) {
  work wk;
  double c[NC > 0 ? NC : 1], buf[CHUNK];
  if (work_alloc(&wk)) return 1;
  for (long j = 0; j < N; ++j) {
    if (coef(&wk, U + j * NP, c)) { free(wk.mem); return 2; }
    double f = -INFINITY;
    for (int r = 0; r < NG; ++r) if (GOBJ[r]) f = fmax(f, GKIND[r] ? gmax(r, c, buf) : (GNW[r] > 0 ? 0. : -INFINITY));
    F[j] = sqrt(f);
  }
  free(wk.mem);
  return 0;
}

static int locate(long i, long* k) {
  for (int r = NG - 1; r >= 0; --r) if (GOBJ[r] && i >= GOFF[r]) { *k = i - GOFF[r]; return r; }
  return -1;
}

/* objective rows at u: all (idx NULL, M ignored) or M of them (indices into the rows) */
int hinf_rows(const double* u, long M, const long* idx, double* s2) {
  work wk;
  double c[NC > 0 ? NC : 1];
  if (work_alloc(&wk)) return 1;
  if (coef(&wk, u, c)) { free(wk.mem); return 2; }
  free(wk.mem);
  if (!idx) {
    for (int r = 0; r < NG; ++r) if (GOBJ[r]) kv(r, c, 0, GNW[r], s2 + GOFF[r]);
    return 0;
  }
  for (long j = 0; j < M; ++j) {
    long k; int r = locate(idx[j], &k);
    if (r < 0 || k >= GNW[r]) return 4;
    kv(r, c, k, k + 1, s2 + j);
  }
  return 0;
}

/* M objective rows and their Jacobian J (M x NP, row-major) at u */
int hinf_rows_jac(const double* u, long M, const long* idx, double* s2, double* J) {
  work wk;
  double c[NC > 0 ? NC : 1], g[NC > 0 ? NC : 1];
  double* Jc = (double*) malloc(sizeof(double) * (NC * NP + 1));
  if (!Jc || work_alloc(&wk)) { free(Jc); return 1; }
  if (coef(&wk, u, c) || coef_jac(&wk, u, Jc)) { free(wk.mem); free(Jc); return 2; }
  free(wk.mem);
  for (long j = 0; j < M; ++j) {
    long k; int r = locate(idx[j], &k);
    if (r < 0 || k >= GNW[r]) { free(Jc); return 4; }
    kg(r, c, k, s2 + j, g);
    for (int q = 0; q < NP; ++q) {
      double acc = 0.;
      for (int i = 0; i < NC; ++i) acc += g[i] * Jc[i + NC * q];
      J[j * NP + q] = acc;
    }
  }
  free(Jc);
  return 0;
}

/* the objective sqrt(max rows) and its gradient (ties share it equally, as CasADi's mmax) */
int hinf_value_grad(const double* u, double* f, double* grad) {
  long n = 0;
  for (int r = 0; r < NG; ++r) if (GOBJ[r]) n += GNW[r];
  double* s = (double*) malloc(sizeof(double) * (n + 1));
  double* Jc = (double*) malloc(sizeof(double) * (NC * NP + 1));
  double c[NC > 0 ? NC : 1], g[NC > 0 ? NC : 1], acc[NC > 0 ? NC : 1], s2;
  work wk;
  if (!s || !Jc || work_alloc(&wk)) { free(s); free(Jc); return 1; }
  if (coef(&wk, u, c) || coef_jac(&wk, u, Jc)) { free(wk.mem); free(s); free(Jc); return 2; }
  free(wk.mem);
  double m = -INFINITY;
  for (int r = 0; r < NG; ++r) if (GOBJ[r]) {
    kv(r, c, 0, GNW[r], s + GOFF[r]);
    for (long k = 0; k < GNW[r]; ++k) m = fmax(m, s[GOFF[r] + k]);
  }
  *f = sqrt(m);
  for (int i = 0; i < NC; ++i) acc[i] = 0.;
  long ties = 0;
  for (int r = 0; r < NG; ++r) if (GOBJ[r]) for (long k = 0; k < GNW[r]; ++k) {
    if (s[GOFF[r] + k] != m) continue;
    ++ties;
    kg(r, c, k, &s2, g);
    for (int i = 0; i < NC; ++i) acc[i] += g[i];
  }
  double scale = ties ? 1. / (2. * (*f) * ties) : 0.;
  for (int q = 0; q < NP; ++q) {
    double a = 0.;
    for (int i = 0; i < NC; ++i) a += acc[i] * Jc[i + NC * q];
    grad[q] = a * scale;
  }
  free(s); free(Jc);
  return 0;
}
"""


# ---------------------------------------------------------------------------------------------
# compiling, privately
# ---------------------------------------------------------------------------------------------

_LOCK = threading.Lock()
_STATUS = {"status": "not tried"}
COMPILE_TIMEOUT = 120  # seconds; a hanging compiler ends in the MX rows, once per problem
FLAGS = ["-O1", "-march=native", "-ffp-contract=off", "-fno-math-errno", "-fPIC", "-shared"]


AUTO_MIN_ROWS = 2000  # "auto": compile for problems with at least this many sampled rows


def jit_mode() -> str:
    """$HINF_OPT_JIT: "auto" (default: compile where it pays, problems with at least
    `AUTO_MIN_ROWS` sampled objective rows, e.g. 20000-frequency grids), "1" (always) or "0"
    (never: the CasADi MX rows)."""
    return config.defaults["jit"]  # hinf_opt.config: $HINF_OPT_JIT, or set_defaults(jit=...)


def jit_enabled(problem=None) -> bool:
    """Whether the fused objective is compiled (for ``problem``, under "auto")."""
    mode = jit_mode()
    if mode == "auto":
        return problem is None or int(getattr(problem, "n_sigma", 0)) >= AUTO_MIN_ROWS
    return mode == "1"


def status() -> str:
    """One line: whether the last problem's fused kernel was compiled, and why not."""
    return _STATUS["status"]


def _expanded(f: ca.Function) -> ca.Function:
    """An MX function as straight-line SX (sparsity exploited), where it can be."""
    try:
        return f.expand()
    except RuntimeError:
        return f


def _compiler() -> list[str]:
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    return shlex.split(cc)


def _run_compiler(cmd) -> subprocess.CompletedProcess:
    """Run the compiler in a process group of its own; on `COMPILE_TIMEOUT` the whole group is
    killed (the compiler driver's own children, cc1, as, ld, or whatever a CC wrapper
    started, too: nothing is left running) and ``subprocess.TimeoutExpired`` raised."""
    import signal

    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        out, err = p.communicate(timeout=COMPILE_TIMEOUT)
    except BaseException:  # the timeout, or an interrupt: end the group, reap the compiler
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except OSError:
            pass
        p.kill()
        p.communicate()
        raise
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def _compile(src: str) -> ctypes.CDLL:
    tmp = tempfile.mkdtemp(prefix="hinf_opt_")  # mode 0700: this process's own
    try:
        c = os.path.join(tmp, "fused.c")
        lib = os.path.join(tmp, "fused.so")
        with open(c, "w") as fh:
            fh.write(src)
        flags = FLAGS
        cmd = _compiler() + flags + ["-o", lib, c, "-lm"]
        r = _run_compiler(cmd)
        if r.returncode != 0 and "march" in r.stderr:  # a compiler without -march=native
            cmd = [x for x in cmd if x != "-march=native"]
            r = _run_compiler(cmd)
        if r.returncode != 0:
            raise OSError(f"{' '.join(cmd)} failed: {r.stderr.strip()[:800]}")
        return ctypes.CDLL(lib)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)  # the library stays mapped


# ---------------------------------------------------------------------------------------------
# the compiled objective of one problem
# ---------------------------------------------------------------------------------------------

LOOP_MATRIX_MAX = 32  # loop matrices up to this size are assembled in the compiled batch
_P = ctypes.c_void_p
_L = ctypes.c_long


class FusedObjective:
    """The compiled objective of a problem (see the module docstring).

    ``batch(U)`` -> (N, 1 + norms + controller entries) like `BatchEvaluator`'s CasADi map;
    ``rows(u, idx=None)`` the squared objective rows (all, in `Problem.sigma2` order, or the
    given indices); ``rows_jac(u, idx)`` those rows and their Jacobian in u;
    ``value_and_grad(u)``.  Thread-safe (no shared mutable state; ctypes releases the GIL)."""

    def __init__(self, problem):
        t0 = time.perf_counter()
        sym = problem.symbolic
        u = sym.u
        structures = [lp.structure for lp in problem.loops]
        c, layout = controller_coefficients(structures, sym.parts)
        self.nc = int(c.shape[0])
        self.p = problem.n_params
        if len(sym.row_specs) != len(sym.rows):
            raise NotFusable("row bookkeeping")
        obj_ids = {id(t) for t in problem.objective_terms}
        groups = []
        for spec in sym.row_specs:
            g = _group(spec, structures, layout, self.nc)
            g.objective = id(spec.term) in obj_ids
            g.norms = [j for j, nb in enumerate(problem.norm_bounds)
                       if any(t is spec.term for t in nb.terms)]
            groups.append(g)
        self.groups = groups
        off, goff = 0, []
        for g in groups:
            goff.append(off if g.objective else 0)
            off += g.nw if g.objective else 0
        self.n_rows = off
        if self.n_rows != problem.n_sigma:
            raise NotFusable("row count")
        self.n_norms = len(problem.norm_bounds)
        kparts = [ca.vec(m) for m in (sym.Ak, sym.Bk, sym.Ck, sym.Dk)]
        self.loop_sizes = {}  # model index -> n: loop matrices assembled here (row-major)
        loop_fns = []
        for mi, m in enumerate(problem.models):
            n = m.loop.n + sym.nk
            if 0 < n <= LOOP_MATRIX_MAX:  # larger ones: numpy assembles them (no big constants)
                self.loop_sizes[mi] = n
                loop_fns.append(_expanded(ca.Function(
                    f"hinf_loop{len(loop_fns)}", [u], [ca.densify(ca.vec(sym.loop_matrix(m).T))])))
        self.loop_models = list(self.loop_sizes)
        kmats = ca.densify(ca.vertcat(*kparts))
        self.n_out = 1 + self.n_norms + int(kmats.shape[0])
        fns = [_expanded(ca.Function("hinf_coef", [u], [c])),
               _expanded(ca.Function("hinf_coef_jac", [u], [ca.densify(ca.jacobian(c, u))])),
               _expanded(ca.Function("hinf_kmats", [u], [kmats]))] + loop_fns
        cg = ca.CodeGenerator("fused", {"with_header": False, "with_export": True})
        for f in fns:
            cg.add(f)
        tmp = tempfile.mkdtemp(prefix="hinf_opt_cg_")
        try:
            cg.generate(tmp + os.sep)
            with open(os.path.join(tmp, "fused.c")) as fh:
                src = fh.read()
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        src = "#include <math.h>\n#include <stdlib.h>\n" + src + "\n"
        # CasADi's parts compile at -O1 (straight-line code), the kernels and drivers at -O3
        src += '\n#pragma GCC optimize ("O3")\n'
        kv_cases, kg_cases = [], []
        for r, g in enumerate(groups):
            if g.kernel is None:
                continue
            src += _kernel_c(r, g, self.nc)
            kv_cases.append(f"  case {r}: kv{r}(c, DATA[{r}], GNW[{r}], k0, k1, out); return;")
            kg_cases.append(f"  case {r}: kg{r}(c, DATA[{r}], GNW[{r}], k, s2, g); return;")
        ng = len(groups)
        nl = len(loop_fns)
        loop_calls = "\n".join(
            f"    wk.arg[0] = u; wk.res[0] = LOOPS[{i}] + j * {self.loop_sizes[mi] ** 2}L;\n"
            f"    if (hinf_loop{i}(wk.arg, wk.res, wk.iw, wk.w, 0)) {{ free(wk.mem); return 5; }}"
            for i, mi in enumerate(self.loop_models))
        loop_work = "\n".join(
            f"  hinf_loop{i}_work(&b.sz_arg, &b.sz_res, &b.sz_iw, &b.sz_w); a = wmax(a, b);"
            for i in range(nl))
        normg = ", ".join("{" + ", ".join(str(int(j in g.norms)) for g in groups) + "}"
                          for j in range(self.n_norms)) or "{0}"
        src += _DRIVER % {
            "ng": ng, "nc": self.nc, "np": self.p, "nnorm": self.n_norms, "nout": self.n_out,
            "nobj": sum(g.objective for g in groups),
            "gnw": ", ".join(str(g.nw) for g in groups) or "0",
            "gkind": ", ".join(str(int(g.kernel is not None)) for g in groups) or "0",
            "gobj": ", ".join(str(int(g.objective)) for g in groups) or "0",
            "goff": ", ".join(str(x) for x in goff) or "0",
            "normg": normg, "kv_cases": "\n".join(kv_cases), "kg_cases": "\n".join(kg_cases),
            "loop_calls": loop_calls, "loop_work": loop_work, "nl": nl}
        self.source = src
        lib = _compile(src)
        for name, args in (("hinf_set_data", [ctypes.c_int, _P]), ("hinf_sizes", [_P]),
                           ("hinf_batch", [_L, _P, _P, _P]), ("hinf_rows", [_P, _L, _P, _P]),
                           ("hinf_rows_jac", [_P, _L, _P, _P, _P]),
                           ("hinf_value_grad", [_P, _P, _P]),
                           ("hinf_objective_batch", [_L, _P, _P])):
            fn = getattr(lib, name)
            fn.restype = ctypes.c_int
            fn.argtypes = args
        self._lib = lib
        for r, g in enumerate(groups):
            if lib.hinf_set_data(r, g.data.ctypes.data if g.data.size else None):
                raise RuntimeError("hinf_set_data")
        self.compile_seconds = time.perf_counter() - t0

    # ----- calls -------------------------------------------------------------------------------
    @staticmethod
    def _check(rc, what):
        if rc:
            raise RuntimeError(f"fused {what}: error {rc}")

    def batch(self, U: np.ndarray):
        """(N, n_out) candidate outputs and {model index: (N, n, n) loop matrices}."""
        U = np.ascontiguousarray(U, dtype=float)
        N = U.shape[0]
        out = np.empty((N, self.n_out))
        loops = {mi: np.empty((N, n, n)) for mi, n in self.loop_sizes.items()}
        ptrs = (ctypes.c_void_p * max(1, len(loops)))(*[loops[mi].ctypes.data
                                                          for mi in self.loop_models])
        self._check(self._lib.hinf_batch(N, U.ctypes.data, out.ctypes.data, ptrs), "batch")
        return out, loops

    def objective_batch(self, U: np.ndarray) -> np.ndarray:
        """The objective alone for N candidates (the fused sigma-max, for benchmarks)."""
        U = np.ascontiguousarray(U, dtype=float)
        out = np.empty(U.shape[0])
        self._check(self._lib.hinf_objective_batch(U.shape[0], U.ctypes.data, out.ctypes.data),
                    "objective_batch")
        return out

    def rows(self, u, idx=None) -> np.ndarray:
        u = np.ascontiguousarray(u, dtype=float).ravel()
        if idx is None:
            out = np.empty(self.n_rows)
            self._check(self._lib.hinf_rows(u.ctypes.data, 0, None, out.ctypes.data), "rows")
            return out
        idx = np.ascontiguousarray(idx, dtype=np.int_)
        out = np.empty(idx.size)
        self._check(self._lib.hinf_rows(u.ctypes.data, idx.size, idx.ctypes.data,
                                        out.ctypes.data), "rows")
        return out

    def rows_jac(self, u, idx):
        u = np.ascontiguousarray(u, dtype=float).ravel()
        idx = np.ascontiguousarray(idx, dtype=np.int_)
        s2 = np.empty(idx.size)
        J = np.empty((idx.size, self.p))
        self._check(self._lib.hinf_rows_jac(u.ctypes.data, idx.size, idx.ctypes.data,
                                            s2.ctypes.data, J.ctypes.data), "rows_jac")
        return s2, J

    def value_and_grad(self, u):
        u = np.ascontiguousarray(u, dtype=float).ravel()
        f = np.empty(1)
        g = np.empty(self.p)
        self._check(self._lib.hinf_value_grad(u.ctypes.data, f.ctypes.data, g.ctypes.data),
                    "value_grad")
        return float(f[0]), g


def get(problem, build: bool = True) -> FusedObjective | None:
    """The problem's compiled objective, built on first use (None if it cannot be; the reason
    is in `status`).  ``build=False``: only if it was built already.  Kept on the problem's
    compiled form."""
    problem = getattr(problem, "compiled_form", problem)  # a Problem: its compiled form
    st = problem.__dict__.get("_fused_state")  # a forked child keeps its parent's library
    if st is not None:
        return st[0]
    if not build:
        return None
    with _LOCK:
        st = problem.__dict__.get("_fused_state")
        if st is not None:
            return st[0]
        obj = None
        if not jit_enabled(problem):
            _STATUS["status"] = ("disabled by HINF_OPT_JIT" if jit_mode() == "0" else
                                 f"MX rows: {getattr(problem, 'n_sigma', 0)} sampled rows, "
                                 f"below the {AUTO_MIN_ROWS} from which compiling pays "
                                 "(HINF_OPT_JIT=1 forces it)")
        else:
            try:
                obj = FusedObjective(problem)
                _STATUS["status"] = f"compiled ({obj.compile_seconds:.2f} s)"
            except NotFusable as exc:
                _STATUS["status"] = f"MX rows: {exc}"
            except (OSError, subprocess.SubprocessError, RuntimeError, AttributeError) as exc:
                _STATUS["status"] = f"MX rows: not compiled ({type(exc).__name__}: {exc})"
        problem.__dict__["_fused_state"] = (obj,)
        return obj


def disable(problem) -> None:
    """Use the MX functions for this problem (comparisons, and the no-compiler route)."""
    problem = getattr(problem, "compiled_form", problem)
    problem.__dict__["_fused_state"] = (None,)
