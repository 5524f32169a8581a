"""The package's settings in one place, as python-control's ``control.config``: `defaults`
holds them; the environment gives their first values, read once when this module is first
imported; code changes them with `set_defaults` and goes back to the environment's values with
`reset_defaults`.

| key | environment | meaning |
|---|---|---|
| `jit` | `HINF_OPT_JIT` | compile the fused objective: "auto" (default: where it pays, see `hinf_opt.compile.fused`), "1" (always) or "0" (never) |
| `native` | `HINF_OPT_NATIVE` | use the compiled eigenvalue kernel where it is built (True, default; "0" in the environment: numpy's) |
| `threads` | `HINF_OPT_THREADS` | worker threads of the batched evaluation (None, default: min(2, cores)) |
| `debug` | `HINF_OPT_DEBUG` | the command line raises errors (with the traceback) instead of printing one line |
| `debug_qp` | `HINF_OPT_DEBUG_QP` | the nonsmooth solver prints a line for each failed QP |

An environment value that is not valid is kept as given and reported where it is used (e.g.
``HINF_OPT_THREADS=x``: the first batched evaluation raises a ValueError that names it), so
that importing the package never fails on it.
"""

from __future__ import annotations

import os

__all__ = ["defaults", "set_defaults", "reset_defaults", "threads_setting"]

_ENV = {"jit": "HINF_OPT_JIT", "native": "HINF_OPT_NATIVE", "threads": "HINF_OPT_THREADS",
        "debug": "HINF_OPT_DEBUG", "debug_qp": "HINF_OPT_DEBUG_QP"}
_OFF = ("0", "false", "no", "off")
_ON = ("1", "true", "yes", "on", "always")

defaults: dict = {}


def _jit(v, strict: bool):
    if v is True or v is False:
        return "1" if v else "0"
    s = str(v).strip().lower()
    if s in _OFF:
        return "0"
    if s in _ON:
        return "1"
    if s == "auto" or not strict:  # the environment: anything else is "auto", as before
        return "auto"
    raise ValueError(f"jit: expected 'auto', '1' / True or '0' / False, got {v!r}")


def _flag(v, strict: bool, key: str):
    if isinstance(v, bool):
        return v
    if not strict:
        return bool(str(v).strip())  # an environment variable: set and not empty
    raise ValueError(f"{key}: expected True or False, got {v!r}")


def _threads(v, strict: bool):
    if v is None:
        return None
    if not strict:  # the environment's text: checked where it is used
        s = str(v).strip()
        if not s:
            return None
        try:
            n = int(s)
        except ValueError:
            return s
        return n if n >= 1 else s
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"threads: expected a positive integer or None, got {v!r}")
    return int(v)


def _parse(key: str, v, strict: bool):
    if key == "jit":
        return _jit(v, strict)
    if key == "native":
        if not strict:
            return str(v).strip().lower() not in _OFF
        return _flag(v, strict, key)
    if key == "threads":
        return _threads(v, strict)
    return _flag(v, strict, key)


def reset_defaults() -> None:
    """Every setting as the environment gives it (its default where unset)."""
    env = {"jit": "auto", "native": "1", "threads": None, "debug": "", "debug_qp": ""}
    for key, var in _ENV.items():
        raw = os.environ.get(var)
        defaults[key] = _parse(key, env[key] if raw is None else raw, strict=False)


def set_defaults(**settings) -> None:
    """Change settings by key (see the module docstring), e.g. ``set_defaults(threads=1)``;
    an unknown key or a value that is not valid raises ValueError and changes nothing."""
    unknown = sorted(set(settings) - set(_ENV))
    if unknown:
        raise ValueError(f"unknown setting(s) {unknown}; the settings are {sorted(_ENV)}")
    new = {k: _parse(k, v, strict=True) for k, v in settings.items()}
    defaults.update(new)


def threads_setting() -> int | None:
    """The ``threads`` setting checked: a positive integer or None (automatic)."""
    n = defaults["threads"]
    if n is None or (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
        return n
    raise ValueError(f"HINF_OPT_THREADS must be a positive integer, got {n!r}")


reset_defaults()
