"""The test session's own hygiene (tests/conftest.py): matplotlib's cache in a temporary folder,
and skipped tests reported by module, a skip of the compiled kernels' tests failing CI."""

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def test_matplotlib_writes_into_a_temporary_folder_of_the_session():
    import matplotlib

    d = os.environ["MPLCONFIGDIR"]
    assert matplotlib.get_configdir() == d
    assert Path(d).is_relative_to(tempfile.gettempdir())
    assert not Path(d).is_relative_to(Path.home()) or Path.home() == Path("/")


def _session(tmp_path, env_extra):
    """An inner pytest session with this conftest and two small modules: test_native.py (one
    skipped test, one that passes) and test_other.py (skipped as a whole)."""
    shutil.copy(HERE / "conftest.py", tmp_path / "conftest.py")
    (tmp_path / "test_native.py").write_text(
        "import pytest\n\n"
        "@pytest.mark.skipif(True, reason='compiled kernel unavailable: no compiler')\n"
        "def test_a():\n    pass\n\n"
        "def test_b():\n    pass\n")
    (tmp_path / "test_other.py").write_text(
        "import pytest\n\npytestmark = pytest.mark.skip(reason='not here')\n\n"
        "def test_c():\n    pass\n")
    env = {k: v for k, v in os.environ.items() if k != "HINF_OPT_REQUIRE_COMPILED"}
    env.update(env_extra)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "--rootdir", str(tmp_path), str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)


def test_skips_are_listed_by_module_and_fail_where_the_compiled_kernels_are_required(tmp_path):
    plain = _session(tmp_path, {})
    assert plain.returncode == 0, plain.stdout + plain.stderr
    out = plain.stdout
    assert "skipped tests by module" in out
    assert "test_native.py: 1 skipped, 1 ran" in out
    assert "1 x compiled kernel unavailable: no compiler" in out
    assert "test_other.py: 1 skipped (the whole module), 0 ran" in out
    required = _session(tmp_path, {"HINF_OPT_REQUIRE_COMPILED": "1"})
    assert required.returncode == 1, required.stdout + required.stderr
    assert "tests of the compiled kernels were skipped in test_native.py" in required.stdout
