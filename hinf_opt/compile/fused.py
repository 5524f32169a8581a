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

import casadi as ca
import numpy as np

from .. import config
from .fused_source import (KERNEL_DRIVER_C, NotFusable, controller_coefficients, group_of,
                           kernel_source)

__all__ = ["FusedObjective", "get", "disable", "status", "jit_enabled", "jit_mode",
           "NotFusable"]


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
            g = group_of(spec, structures, layout, self.nc)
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
            src += kernel_source(r, g, self.nc)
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
        src += KERNEL_DRIVER_C % {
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
