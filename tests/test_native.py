"""The compiled eigenvalue kernel (hinf_opt.compile.native, extension hinf_opt._native._eigvals) against
LAPACK (numpy.linalg.eigvals), its self-test, its fallback, and what it must never do.

Tolerances.  Both codes are backward stable, so every eigenvalue is checked by its backward
error sigma_min(M - lambda I) / ||M||_F, computed here by an SVD (independent of the
self-test's cheaper bounds): the kernel must stay within 10x LAPACK's own worst value on the
same stack (or below 1e-14); measured on the thesis loops: ~1e-17 for both.  The eigenvalues
themselves may differ by their condition number times round-off: on the thesis loops the
smallest damping ratio differs by at most 1.4e-9 (a nearly defective pair of slow modes in some
3M9B candidates), so min damping is compared to 1e-7.  Well-conditioned random stacks are also
matched eigenvalue by eigenvalue (1e-9 relative); a Jordan block of order m only to about
eps^(1/m), so there only the backward error, the trace and a loose distance are checked.
"""

import os
import shutil
import subprocess
import sys
import textwrap
import threading
import types
import zipfile
from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment
from threadpoolctl import threadpool_info

import hinf_opt as ho
from hinf_opt import config
from hinf_opt.compile import native
from hinf_opt.compile.modes import damping_of

needs_kernel = pytest.mark.skipif(not native.available(),
                                  reason=f"compiled kernel unavailable: {native.status()}")

CASES = [("smib", "thesis"), ("ch3_siso", "thesis"), ("wscc_3m9b", "constrained"),
         pytest.param("eskom_2pss", "thesis", marks=pytest.mark.slow),
         pytest.param("eskom_pss_gov", "thesis", marks=pytest.mark.slow)]
# every size up to 12, then both sides of every self-test size (the SVDs of the reference
# backward errors cost n^4 per matrix)
SAMPLED = sorted(set(range(1, 13)) | {n + d for n in native.SELF_TEST_SIZES for d in (-1, 0, 1)
                                      if 12 < n + d <= native.MAX_N})


@pytest.fixture
def fresh_native(monkeypatch):
    """A native module that decides again on next use, and is decided afresh afterwards."""
    native._reset()
    yield monkeypatch
    monkeypatch.undo()
    native._reset()


def backward_error(M, lam):
    """sigma_min(M - lam I) / ||M||_F for every eigenvalue, by SVDs (one BLAS thread: with
    OpenBLAS's own threads these SVDs ran 40x slower at n = 100 on the loaded 2-core machine)."""
    n = M.shape[-1]
    E = M[:, None, :, :] - lam[:, :, None, None] * np.eye(n)
    scale = np.maximum(np.linalg.norm(M, axis=(1, 2)), 1e-300)[:, None]
    with native.blas_threads_limited(1):
        return np.linalg.svd(E, compute_uv=False)[..., -1] / scale


def assert_backward_stable(M, ours, ref):
    """Our backward errors within 10x LAPACK's worst on the stack, or below 1e-14."""
    be, be_ref = backward_error(M, ours), backward_error(M, ref)
    assert be.max() <= max(10 * be_ref.max(), 1e-14), (M.shape, be.max(), be_ref.max())


def matched_error(a, b):
    i, j = linear_sum_assignment(np.abs(a[:, None] - b[None, :]))
    return np.max(np.abs(a[i] - b[j]) / np.maximum(1.0, np.abs(a[i])))


def loop_stack(case, variant, N=120, seed=0):
    p = ho.cases.load(case).problem(variant)
    U = np.random.default_rng(seed).uniform(size=(N, p.n_params))
    return p.loop_matrices(U)


def kernel_direct(M):
    """The kernel function native uses, called without native.eigvals' LAPACK recomputation."""
    fn = native._kernel(M.shape[-1])
    wr, wi = np.empty(M.shape[:2]), np.empty(M.shape[:2])
    assert fn(np.ascontiguousarray(M), wr, wi) == 0
    return wr + 1j * wi


@needs_kernel
@pytest.mark.parametrize("case,variant", CASES)
def test_thesis_loops_against_lapack(case, variant):
    M = loop_stack(case, variant)
    assert M.shape[1] <= native.MAX_N
    ours, ref = kernel_direct(M), np.linalg.eigvals(M)
    assert np.array_equal(native.eigvals(M), ours)
    assert np.all(np.isfinite(ours))
    assert_backward_stable(M, ours, ref)
    scale = np.linalg.norm(M, axis=(1, 2))
    assert np.max(np.abs(ours.sum(1) - np.trace(M, axis1=1, axis2=2)) / scale) < 1e-13
    assert np.max(np.abs(np.min(damping_of(ours), 1) - np.min(damping_of(ref), 1))) < 1e-7
    for row in ours[:20]:  # conjugate pairs come out as exact pairs
        cplx = row[row.imag != 0]
        assert np.allclose(np.sort_complex(cplx), np.sort_complex(cplx.conj()), rtol=0, atol=0)


def hostile(kind, n, rng):
    """A few matrices of order n of one hostile kind."""
    if kind == "gaussian":
        return rng.standard_normal((3, n, n))
    if kind == "badly scaled":
        D = 10.0 ** rng.uniform(-6, 6, size=(3, n))
        return D[:, :, None] * rng.standard_normal((3, n, n)) / D[:, None, :]
    if kind == "upper triangular":
        return np.triu(rng.standard_normal((2, n, n)))
    if kind == "Hessenberg":
        return np.triu(rng.standard_normal((2, n, n)), -1)
    if kind == "isolated by permutation" and n >= 3:  # by rows (bottom) and columns (top)
        iso = rng.standard_normal((2, n, n))
        iso[:, 1:, 0] = 0.0
        iso[:, 2:, 1] = 0.0
        iso[:, -1, :-1] = 0.0
        P = np.eye(n)[rng.permutation(n)]
        return P @ iso @ P.T
    if kind == "diagonal and zero":
        return np.array([np.diag(rng.standard_normal(n)), np.zeros((n, n))])
    if kind == "isolated by permutation":
        return rng.standard_normal((2, n, n))
    if kind == "rotations":  # exact conjugate pairs in an orthogonal similarity
        R = np.zeros((n, n))
        for k in range(0, n - 1, 2):
            R[k:k + 2, k:k + 2] = [[-0.1 * k, k + 1.0], [-(k + 1.0), -0.1 * k]]
        if n % 2:
            R[-1, -1] = -1.0
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        return (Q @ R @ Q.T)[None]
    if kind == "jordan block":
        J = np.diag(np.full(n, -2.0)) + np.diag(np.ones(n - 1), 1)
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        return np.array([J, Q @ J @ Q.T])
    raise ValueError(kind)


KINDS = ["gaussian", "badly scaled", "upper triangular", "Hessenberg",
         "isolated by permutation", "diagonal and zero", "rotations", "jordan block"]


def check_against_lapack(M, kind=""):
    n = M.shape[-1]
    ours, ref = kernel_direct(M), np.linalg.eigvals(M)
    assert np.all(np.isfinite(ours)), n
    assert_backward_stable(M, ours, ref)
    scale = np.maximum(np.linalg.norm(M, axis=(1, 2)), 1.0)
    assert np.all(np.abs(ours.sum(1) - np.trace(M, axis1=1, axis2=2)) / scale < 1e-12), n
    if kind == "jordan block":  # eigenvalue -2 of multiplicity n: a perturbation d of the
        # matrix moves it by d^(1/n); backward stable: d ~ n eps ||M||_F
        bound = 2 * (n * np.finfo(float).eps * np.linalg.norm(M[-1])) ** (1 / n)
        assert np.max(np.abs(ref + 2.0)) <= bound, n  # the tolerance holds for LAPACK too
        assert np.max(np.abs(ours + 2.0)) <= bound, n
    elif kind != "badly scaled":  # there, only backward errors are meaningful
        for a, b in zip(ours, ref):
            assert matched_error(a, b) < 1e-9, (n, kind)


@needs_kernel
@pytest.mark.parametrize("kind", KINDS)
def test_hostile_stacks(kind):
    rng = np.random.default_rng(KINDS.index(kind))
    for n in SAMPLED:
        M = hostile(kind, n, rng)
        check_against_lapack(M if n <= 41 else M[:1], kind)


@needs_kernel
@pytest.mark.slow  # (quick tier under 2 minutes)
def test_every_served_size():
    """Every size up to 64, every 8th above: a badly scaled Gaussian matrix."""
    rng = np.random.default_rng(11)
    for n in [*range(1, 65), *range(72, native.MAX_N, 8), native.MAX_N]:
        check_against_lapack(hostile("badly scaled", n, rng)[:1], "badly scaled")


@needs_kernel
def test_known_roots_of_a_companion_matrix():
    roots = np.array([-1, -2, -3, -0.5 + 4j, -0.5 - 4j, -0.1 + 1j, -0.1 - 1j])
    c = np.real(np.poly(roots))
    C = np.zeros((7, 7))
    C[0] = -c[1:]
    C[1:, :-1] = np.eye(6)
    assert matched_error(native.eigvals(C[None])[0], roots) < 1e-10


@needs_kernel
def test_a_double_pair_of_roots_converges():
    """Defective eigenvalues converge only linearly in the QR iteration (the kernel used to give
    up after 30 iterations and leave these matrices to LAPACK)."""
    roots = np.array([-0.2 + 3j, -0.2 - 3j, -0.2 + 3j, -0.2 - 3j, -1.0, -2.0, -0.5])
    C = np.zeros((7, 7))
    C[0] = -np.real(np.poly(roots))[1:]
    C[1:, :-1] = np.eye(6)
    lam = kernel_direct(C[None])  # asserts that the kernel reported no failure
    assert matched_error(lam[0], roots) < 1e-6  # a double root: error ~ sqrt(eps)
    assert backward_error(C[None], lam).max() < 1e-14


def test_non_finite_rows_and_large_matrices():
    rng = np.random.default_rng(1)
    M = rng.standard_normal((4, 6, 6))
    M[2, 1, 3] = np.nan
    out = native.eigvals(M)
    assert out.dtype == complex and out.shape == (4, 6)
    assert np.all(np.isnan(out[2])) and np.all(np.isfinite(out[[0, 1, 3]]))
    huge = rng.standard_normal((2, 6, 6)) * 1e200  # overflow inside the kernel -> LAPACK
    assert matched_error(native.eigvals(huge)[0] / 1e200, np.linalg.eigvals(huge)[0] / 1e200) < 1e-9
    big = rng.standard_normal((3, native.MAX_N + 1, native.MAX_N + 1))  # LAPACK above MAX_N
    assert np.array_equal(native.eigvals(big), np.linalg.eigvals(big))
    assert native.eigvals(np.zeros((0, 5, 5))).shape == (0, 5)
    with pytest.raises(ValueError, match="stack"):
        native.eigvals(np.zeros((3, 4)))


@needs_kernel
def test_the_extension_checks_its_buffers():
    fn = native._kernel(3)
    a, wr = np.zeros((2, 3, 3)), np.empty((2, 3))
    with pytest.raises(ValueError, match="shape"):
        fn(a, wr, np.empty((2, 4)))
    with pytest.raises(ValueError, match="float64"):
        fn(a.astype(np.float32), wr, np.empty((2, 3)))
    with pytest.raises((ValueError, BufferError)):
        fn(np.zeros((2, 3, 6))[:, :, ::2], wr, np.empty((2, 3)))  # not contiguous
    with pytest.raises(ValueError, match="overlap"):
        fn(a, wr, wr)
    ro = np.empty((2, 3))
    ro.flags.writeable = False
    with pytest.raises((ValueError, BufferError)):
        fn(a, wr, ro)


@needs_kernel
def test_problem_results_with_and_without_the_kernel(fresh_native):
    """The batched evaluation gives the same numbers with the kernel and with numpy."""
    p = ho.cases.load("wscc_3m9b").problem("constrained")
    U = np.random.default_rng(2).uniform(size=(200, p.n_params))
    a = p.evaluate_unit_batch(U)
    assert native.available()
    fresh_native.setitem(config.defaults, "native", False)
    native._reset()
    b = p.evaluate_unit_batch(U)
    assert not native.available()
    assert np.array_equal(a["objective"], b["objective"])
    assert np.max(np.abs(a["min_damping"] - b["min_damping"])) < 1e-7


@needs_kernel
def test_the_real_kernel_passes_its_self_test():
    native.eigvals(np.zeros((1, native.MAX_N, native.MAX_N)))  # the large classes too
    assert native.status().startswith("compiled kernel hinf_opt._native._eigvals")
    assert native.status().endswith("self-test passed on n = 1, 2, 3, 4, 7, 12, 24, 40, 64, 100")
    native._self_test(native._kernel(1))  # raises on failure


def _fake(eigvals, api=native.KERNEL_API):
    return types.SimpleNamespace(KERNEL_API=api, eigvals=eigvals, __file__="<fake kernel>")


def _real_then(edit):
    """A fake kernel: numpy's eigenvalues, then `edit(n, wr, wi)` may spoil them."""
    def fn(a, wr, wi):
        lam = np.linalg.eigvals(a).astype(complex)
        wr[...], wi[...] = lam.real, lam.imag
        return edit(a.shape[-1], wr, wi) or 0
    return fn


def _shift_one(n, wr, wi):  # one wrong eigenvalue, by 1e-6 relative
    if n == 12:  # the largest of the dense (Gaussian) test matrix
        i = np.argmax(np.abs(wr[0] + 1j * wi[0]))
        wr[0, i] *= 1 + 1e-6


def _shift_all(n, wr, wi):  # every eigenvalue a little off at n = 40
    if n == 40:
        wr += 1e-6 * (1 + np.abs(wr))


def _duplicate(n, wr, wi):  # an eigenvalue twice, another missing, at n = 64
    if n == 64:  # in the triangular test matrix; each eigenvalue alone is right, only the
        wr[0, 1] = wr[0, 0]  # multiset check can see this


def _no_convergence(n, wr, wi):
    if n == 24:
        wr[1], wi[1] = np.nan, np.nan
        return 1


def _raises(a, wr, wi):
    raise MemoryError("the fake kernel ran out of memory")


@pytest.mark.parametrize("fake,expect", [
    (_fake(_real_then(_shift_one)), "n = 12, dense test matrix: eigenvalue"),
    (_fake(_real_then(_shift_all)), "n = 40"),
    (_fake(_real_then(_duplicate)), "n = 64"),
    (_fake(_real_then(_no_convergence)), "n = 24"),
    (_fake(_raises), "ran out of memory"),
    (_fake(_real_then(lambda *a: None), api=0), "KERNEL_API"),
])
def test_a_wrong_kernel_is_rejected(fresh_native, fake, expect):
    fresh_native.setitem(config.defaults, "native", True)
    fresh_native.setattr(native, "_import_kernel", lambda: fake)
    assert not native.available()
    assert native.status().startswith("numpy fallback") and expect in native.status()
    M = np.random.default_rng(4).standard_normal((5, 40, 40))
    assert np.array_equal(native.eigvals(M), np.linalg.eigvals(M))


def test_a_kernel_wrong_only_on_large_matrices_is_rejected_at_the_first_one(fresh_native):
    def wrong_at_100(n, wr, wi):
        if n == 100:
            wr[:, 0] += 1.0

    fresh_native.setitem(config.defaults, "native", True)
    fresh_native.setattr(native, "_import_kernel", lambda: _fake(_real_then(wrong_at_100)))
    assert native.available()  # the classes up to 64 pass
    assert native.status().endswith("n = 1, 2, 3, 4, 7, 12, 24, 40, 64; n = 65..100 tested at "
                                    "the first such matrix")
    M = np.random.default_rng(4).standard_normal((3, 80, 80))
    assert np.array_equal(native.eigvals(M), np.linalg.eigvals(M))
    assert not native.available()
    assert "self-test failed: n = 100" in native.status()


def test_a_correct_fake_kernel_is_accepted(fresh_native):
    """The self-test's positive control: LAPACK's own eigenvalues pass it."""
    fresh_native.setitem(config.defaults, "native", True)
    fresh_native.setattr(native, "_import_kernel", lambda: _fake(_real_then(lambda *a: None)))
    assert native.available(), native.status()
    assert "<fake kernel>" in native.status()


def test_without_the_extension_numpy_is_used(fresh_native):
    def missing():
        raise ImportError("No module named 'hinf_opt._native._eigvals'")

    fresh_native.setitem(config.defaults, "native", True)
    fresh_native.setattr(native, "_import_kernel", missing)
    assert not native.available()
    assert native.status().startswith("numpy fallback: the optional compiled kernel")
    M = np.random.default_rng(0).standard_normal((3, 5, 5))
    assert np.array_equal(native.eigvals(M), np.linalg.eigvals(M))
    p = ho.cases.load("smib").problem("thesis")
    assert np.isfinite(p.evaluate_unit_batch(np.full((20, p.n_params), 0.5))["min_damping"]).all()


def test_disabled_by_environment(tmp_path):
    code = "import hinf_opt as ho; print(ho.native.available(), ho.native.status())"
    env = dict(os.environ, HINF_OPT_NATIVE="0", MPLCONFIGDIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300, cwd=tmp_path)
    assert out.stdout.strip() == "False disabled by HINF_OPT_NATIVE", out.stderr


NO_WRITES = textwrap.dedent("""
    import os, sys
    import numpy as np
    import control  # noqa: F401  (python-control imports matplotlib, which writes its font
    # cache on first import: that is matplotlib's, sent to MPLCONFIGDIR, before the hook)
    import hinf_opt as ho  # imports hinf_opt.compile.native; the kernel is imported on first use

    def mapped():
        try:
            with open("/proc/self/maps") as f:
                return {line.split(None, 5)[-1].strip() for line in f if "/" in line}
        except OSError:
            return None

    before = mapped()
    events = []
    WATCH = {"subprocess.Popen", "os.system", "os.posix_spawn", "os.exec", "os.fork",
             "os.mkdir", "os.rename", "os.replace", "os.remove", "os.rmdir", "os.symlink",
             "os.link", "os.chmod", "os.truncate", "shutil.copyfile", "shutil.rmtree",
             "tempfile.mkstemp", "tempfile.mkdtemp", "ctypes.dlopen"}

    def hook(event, args):
        if event == "open":
            path, mode, flags = args
            if (mode and any(c in mode for c in "wax+")) or (
                    flags and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT)):
                events.append((event, str(path), mode))
        elif event == "ctypes.dlopen":  # threadpoolctl: handles of libraries already mapped
            if before is not None and str(args[0]) not in before:
                events.append((event, str(args[0])))
        elif event in WATCH:
            events.append((event,) + tuple(map(str, args)))

    sys.addaudithook(hook)
    print(ho.native.status())
    rng = np.random.default_rng(0)
    for n in (1, 5, 24, 64, 65, 100, 101):
        ho.native.eigvals(rng.standard_normal((4, n, n)))
        ho.native.eigvals(rng.standard_normal((4, n, n)), threaded=True)
    with ho.native.blas_threads_limited(1):
        p = ho.cases.load("smib").problem("thesis")
        p.evaluate_unit_batch(np.full((50, p.n_params), 0.5))
    print("EVENTS", events)
""")


@pytest.mark.slow  # quick tier under 2 minutes: moved to the slow tier
def test_using_native_writes_no_file(tmp_path):
    """Import, self-test and use with HOME, XDG_CACHE_HOME, TMPDIR and the working directory
    pointed at empty folders: they stay empty, and an audit hook sees no file opened for
    writing, no folder made, no process started, no library loaded by path.  (python-control
    imports matplotlib, which writes its font cache: MPLCONFIGDIR sends that elsewhere.)"""
    dirs = {k: tmp_path / k for k in ("home", "cache", "tmp", "cwd", "hinf_cache")}
    for d in dirs.values():
        d.mkdir()
    (tmp_path / "mpl").mkdir()
    env = dict(os.environ, HOME=str(dirs["home"]), XDG_CACHE_HOME=str(dirs["cache"]),
               TMPDIR=str(dirs["tmp"]), HINF_OPT_CACHE=str(dirs["hinf_cache"]),
               MPLCONFIGDIR=str(tmp_path / "mpl"), PYTHONDONTWRITEBYTECODE="1")
    env.pop("HINF_OPT_NATIVE", None)
    out = subprocess.run([sys.executable, "-c", NO_WRITES], capture_output=True, text=True,
                         env=env, cwd=dirs["cwd"], timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "EVENTS []", out.stdout
    for name, d in dirs.items():
        assert list(d.rglob("*")) == [], name


@needs_kernel
def test_the_kernel_releases_the_gil():
    """While the kernel runs, another Python thread makes progress.  With a switch interval of
    minutes, the main thread never hands the GIL over by itself, so a kernel holding the GIL
    leaves the counter exactly unchanged; the other thread gives the GIL back by sleeping."""
    fn = native._kernel(24)
    M = np.ascontiguousarray(np.random.default_rng(0).standard_normal((3000, 24, 24)))
    wr, wi = np.empty(M.shape[:2]), np.empty(M.shape[:2])
    count = [0]
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            for _ in range(1000):
                count[0] += 1
            stop.wait(1e-4)  # blocks: releases the GIL for the main thread

    old = sys.getswitchinterval()
    sys.setswitchinterval(100.0)
    t = threading.Thread(target=spin)
    t.start()
    try:
        deltas = []
        for _ in range(3):
            stop.wait(0.01)  # let the spinner run and block once; we hold the GIL after
            c0 = count[0]
            fn(M, wr, wi)
            deltas.append(count[0] - c0)
            if deltas[-1] > 0:
                break
    finally:
        stop.set()
        t.join()
        sys.setswitchinterval(old)
    assert deltas[-1] > 0, deltas


def test_blas_threads_limited():
    def counts():
        return [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]

    before = counts()
    lim = native.blas_threads_limited(1)
    with lim:
        assert all(k == 1 for k in counts())
        with native.blas_threads_limited(1):  # nested
            assert all(k == 1 for k in counts())
        assert all(k == 1 for k in counts())
    assert counts() == before
    with lim:  # reusable
        assert all(k == 1 for k in counts())
    assert counts() == before
    # entered on one thread while another holds it: the last exit restores
    inside, release = threading.Event(), threading.Event()

    def worker():
        with lim:
            inside.set()
            release.wait(30)

    t = threading.Thread(target=worker)
    t.start()
    inside.wait(30)
    with native.blas_threads_limited(1):
        assert all(k == 1 for k in counts())
    assert all(k == 1 for k in counts())  # the worker still holds the limit
    release.set()
    t.join()
    assert counts() == before
    for bad in (0, -1, 1.5, True, "1"):
        with pytest.raises(ValueError, match="n: expected a positive integer"):
            native.blas_threads_limited(bad)


def test_numpy_path_padding_for_the_gil():
    """The numpy fallback pads small stacks with zero matrices (so numpy releases the GIL);
    the eigenvalues of the real matrices are untouched."""
    from hinf_opt.compile.native import _eigvals_releasing_gil

    M = np.random.default_rng(5).standard_normal((3, 5, 5))
    assert np.array_equal(_eigvals_releasing_gil(M), np.linalg.eigvals(M))
    M = np.random.default_rng(5).standard_normal((30, 24, 24))  # no padding needed
    assert np.array_equal(_eigvals_releasing_gil(M), np.linalg.eigvals(M))


ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
@pytest.mark.skipif(not (ROOT / "setup.py").exists(), reason="needs the source tree")
def test_the_wheel_builds_and_works_without_a_compiler(tmp_path):
    """CC=false: the build warns, the wheel has no extension, and the package installed from it
    says so and computes with numpy."""
    pytest.importorskip("setuptools")
    import setuptools

    if tuple(int(x) for x in setuptools.__version__.split(".")[:2]) < (70, 1):
        pytest.importorskip("wheel")
    src = tmp_path / "src"
    ignore = shutil.ignore_patterns("*.so", "*.pyd", "__pycache__", "*.egg-info", "build")
    src.mkdir()
    for name in ("setup.py", "pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for name in ("hinf_opt", "models"):
        shutil.copytree(ROOT / name, src / name, ignore=ignore)
    env = dict(os.environ, CC="false", PIP_NO_INPUT="1")
    out = subprocess.run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps",
                          "--no-build-isolation", "-w", str(tmp_path / "dist")],
                         cwd=src, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "optional compiled kernel hinf_opt._native._eigvals was not built" in (
        out.stdout + out.stderr)
    (whl,) = (tmp_path / "dist").glob("hinf_opt-*.whl")
    names = zipfile.ZipFile(whl).namelist()
    assert "hinf_opt/compile/native.py" in names
    assert not [n for n in names if "_eigvals" in n or n.endswith((".c", ".h"))], names
    site = tmp_path / "site"
    out = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-index",
                          "--target", str(site), str(whl)], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    code = ("import numpy as np, hinf_opt as ho\n"
            "print(ho.__file__)\n"
            "print(ho.native.available(), ho.native.status())\n"
            "M = np.random.default_rng(0).standard_normal((3, 5, 5))\n"
            "print(np.array_equal(ho.native.eigvals(M), np.linalg.eigvals(M)))\n")
    env = dict(os.environ, PYTHONPATH=str(site), MPLCONFIGDIR=str(tmp_path))
    env.pop("HINF_OPT_NATIVE", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, cwd=tmp_path, timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[0].startswith(str(site))
    assert lines[1].startswith("False numpy fallback: the optional compiled kernel")
    assert lines[2] == "True"


def _blas_script(body: str) -> str:
    """Run ``body`` in a fresh Python with OpenBLAS defaulting to 2 threads; ``counts()`` there
    maps each loaded BLAS library's path to its thread count.  Its stdout."""
    code = ("import numpy as np, sys\n"
            "from threadpoolctl import threadpool_info\n"
            "counts = lambda: {d['filepath']: d['num_threads'] for d in threadpool_info() "
            "if d['user_api'] == 'blas'}\n" + body)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=dict(os.environ, OPENBLAS_NUM_THREADS="2"))
    assert out.returncode == 0, out.stderr
    return out.stdout


def test_blas_threads_limited_covers_a_blas_loaded_later():
    """A BLAS library loaded after the first limit (slycot brings its own OpenBLAS, loaded
    when exact norms are first computed) is limited too."""
    out = _blas_script(
        "import hinf_opt.compile.native as nat\n"
        "with nat.blas_threads_limited(1): pass\n"
        "n0 = len(counts())\n"
        "import slycot\n"
        "with nat.blas_threads_limited(1):\n"
        "    inside = counts()\n"
        "print(n0, len(inside), all(k == 1 for k in inside.values()))\n").split()
    assert out[2] == "True", out


def test_blas_threads_limited_covers_slycot_first_loaded_inside_the_limit():
    """The first exact norm loads slycot (and its own OpenBLAS) inside BFGS's per-start limit:
    the limit covers it from its first entry (the first start of every process ran ab13dd on
    the default thread count before), and the count is restored on exit."""
    out = _blas_script(
        "from hinf_opt.blas import blas_threads_limited\n"
        "from hinf_opt.compile.norms import exact_norm\n"
        "assert 'slycot' not in sys.modules\n"
        "with blas_threads_limited(1):\n"
        "    exact_norm(-np.eye(2), np.ones((2, 1)), np.ones((1, 2)), np.zeros((1, 1)))\n"
        "    inside = counts()\n"
        "after = counts()\n"
        "sly = [f for f in inside if 'slycot' in f]\n"
        "print(len(sly), all(k == 1 for k in inside.values()), [after[f] for f in sly])\n")
    n, capped, restored = out.strip().split(" ", 2)
    if n == "0":
        pytest.skip("this slycot brings no BLAS of its own")
    assert capped == "True", out
    assert restored == "[2]", out
