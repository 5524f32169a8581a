"""The fused objective's C source: the controllers' coefficients per candidate, the loop and
channel responses as a spec resolved to CasADi functions, their grouping by shape, and the C
kernel (value, rows and Jacobian per frequency) generated from them."""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..model.closed_loop import lft
from .objectives import CROW_OPS, CRow, sigma2_rows

__all__ = ["NotFusable", "controller_coefficients", "group_of", "kernel_source", "KERNEL_DRIVER_C"]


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


def group_of(spec, structures, layout, nc: int) -> _Group:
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


def kernel_source(r: int, g: _Group, nc: int) -> str:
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


KERNEL_DRIVER_C = r"""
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
