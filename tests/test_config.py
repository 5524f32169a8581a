"""The settings (`hinf_opt.config`): read from the environment once, changed in code, checked."""

import os
import subprocess
import sys

import pytest

from hinf_opt.compile import batch
from hinf_opt import config
from hinf_opt.compile import fused, native


def test_set_and_reset(monkeypatch):
    saved = dict(config.defaults)
    try:
        config.set_defaults(threads=3, jit=False, native=False, debug=True)
        assert batch.threads() == 3 and fused.jit_mode() == "0" and native._disabled()
        assert config.defaults["debug"] is True
        config.set_defaults(jit="auto")
        assert fused.jit_mode() == "auto"
        for bad in ({"threads": 0}, {"threads": 1.5}, {"threads": True}, {"jit": "sometimes"},
                    {"native": "no"}, {"colour": 1}):
            before = dict(config.defaults)
            with pytest.raises(ValueError):
                config.set_defaults(**bad)
            assert config.defaults == before  # nothing changed
        monkeypatch.setenv("HINF_OPT_THREADS", "2")
        monkeypatch.setenv("HINF_OPT_JIT", "off")
        monkeypatch.setenv("HINF_OPT_NATIVE", "0")
        config.reset_defaults()
        assert batch.threads() == 2 and fused.jit_mode() == "0" and native._disabled()
    finally:
        config.defaults.clear()
        config.defaults.update(saved)


def test_the_environment_is_read_once_and_a_bad_value_is_reported_where_used():
    code = ("import os, hinf_opt.config as c, hinf_opt.compile.batch as b\n"
            "os.environ['HINF_OPT_THREADS'] = '1'\n"  # too late: read at import
            "print(c.defaults['threads'])\n"
            "try:\n    b.threads()\nexcept ValueError as e:\n    print(e)\n")
    env = {**os.environ, "HINF_OPT_THREADS": "x", "HINF_OPT_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["x", "HINF_OPT_THREADS must be a positive integer, got 'x'"]
