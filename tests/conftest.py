import os
import shutil
import tempfile
from collections import defaultdict

# matplotlib writes its font cache and config where MPLCONFIGDIR says (else into $HOME): a
# folder of this test session's own, set before anything imports matplotlib, removed at the end
_MPL_DIR = tempfile.mkdtemp(prefix="hinf_opt_tests_mpl_")
os.environ["MPLCONFIGDIR"] = _MPL_DIR

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

import hinf_opt as ho  # noqa: E402

# A test run started in the background by a non-interactive shell (`cmd &`, nohup) inherits
# SIGINT ignored, and hinf_opt then (rightly) leaves it ignored: the Ctrl+C tests would see no
# signal at all. The tests assume a terminal's Ctrl+C, so put Python's default handler back.
import signal  # noqa: E402

if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# Property tests draw the same examples on every run (a CI run that passes today passes
# tomorrow) and keep no example database in the working tree; HYPOTHESIS_PROFILE=explore
# draws new examples and remembers failures, for looking for trouble on purpose.
settings.register_profile("deterministic", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))


@pytest.fixture(scope="session")
def all_cases():
    return {n: ho.cases.load(n) for n in ho.cases.names()}


def nearest_relative_errors(computed, table):
    """For every thesis eigenvalue (re, im) the relative distance to the nearest computed one."""
    ev = np.asarray(computed)
    ev = ev[ev.imag >= -1e-9]
    out = []
    for re_, im_ in table:
        t = complex(re_, im_)
        out.append(float(np.min(np.abs(ev - t)) / abs(t)))
    return np.array(out)


# ----- skipped tests, by module ----------------------------------------------------------------
# CI (.ci/run) sets HINF_OPT_REQUIRE_COMPILED=1 on a machine with a C compiler: there the compiled
# kernels (tests/test_fused.py: the fused objective; tests/test_native.py: the eigenvalue
# extension) must be tested, so a skip in those modules fails the run instead of passing quietly.
REQUIRE_COMPILED = ("test_fused.py", "test_native.py")
_SKIPS: dict = defaultdict(list)   # module -> [reason]
_RAN: dict = defaultdict(int)      # module -> tests that ran (passed or failed)


def _module(nodeid: str) -> str:
    return os.path.basename(nodeid.split("::", 1)[0])


def pytest_runtest_logreport(report):
    mod = _module(report.nodeid)
    if report.skipped and report.when in ("setup", "call"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else \
            str(report.longrepr)
        _SKIPS[mod].append(reason.removeprefix("Skipped: "))
    elif report.when == "call":
        _RAN[mod] += 1


def _required_skips():
    if os.environ.get("HINF_OPT_REQUIRE_COMPILED") != "1":
        return {}
    return {m: r for m, r in _SKIPS.items() if m in REQUIRE_COMPILED}


def pytest_terminal_summary(terminalreporter):
    if not _SKIPS:
        return
    tr = terminalreporter
    tr.section("skipped tests by module")
    for mod in sorted(_SKIPS):
        reasons = defaultdict(int)
        for r in _SKIPS[mod]:
            reasons[r] += 1
        whole = " (the whole module)" if _RAN[mod] == 0 else ""
        tr.write_line(f"{mod}: {len(_SKIPS[mod])} skipped{whole}, {_RAN[mod]} ran")
        for r, k in sorted(reasons.items(), key=lambda x: -x[1]):
            tr.write_line(f"    {k} x {r}")
    bad = _required_skips()
    if bad:
        tr.write_line(f"FAILED: HINF_OPT_REQUIRE_COMPILED=1 (a C compiler is present) but tests "
                      f"of the compiled kernels were skipped in {', '.join(sorted(bad))}",
                      red=True, bold=True)


def pytest_sessionfinish(session, exitstatus):
    if _required_skips() and session.exitstatus == pytest.ExitCode.OK:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def pytest_unconfigure(config):
    shutil.rmtree(_MPL_DIR, ignore_errors=True)
