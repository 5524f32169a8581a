"""Run a piece of work with the baseline code (main at 2dd7fdc) or this checkout, in a fresh
subprocess, and return what it prints as JSON.

The baseline is a git worktree of 2dd7fdc (default /work/wt-speed-base, or $HINF_OPT_BASELINE);
``python benchmarks/_baseline.py`` makes it if missing.  Each benchmark script calls `run(which,
code)` alternately for the two sides, so both see the same machine load.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent.parent
BASE_COMMIT = "2dd7fdc"
BASE = Path(os.environ.get("HINF_OPT_BASELINE", "/work/wt-speed-base"))


def ensure_baseline() -> Path:
    if not (BASE / "hinf_opt" / "__init__.py").exists():
        subprocess.run(["git", "-C", str(HERE), "worktree", "add", "--detach", str(BASE),
                        BASE_COMMIT], check=True)
    return BASE


def run(which: str, code: str, env: dict | None = None, timeout: float = 3600) -> dict:
    """Execute ``code`` (which must print one JSON object on its last line) with the baseline
    ("base") or this checkout ("new") first on sys.path."""
    root = ensure_baseline() if which == "base" else HERE
    prelude = (f"import sys; sys.path.insert(0, {str(root)!r}); import hinf_opt; "
               f"assert hinf_opt.__file__.startswith({str(root)!r}), hinf_opt.__file__\n")
    e = dict(os.environ)
    e.update(env or {})
    r = subprocess.run([sys.executable, "-c", prelude + code], capture_output=True, text=True,
                       env=e, timeout=timeout, cwd=str(root))
    if r.returncode != 0:
        raise RuntimeError(f"{which} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def load() -> str:
    la = os.getloadavg()
    return f"load average {la[0]:.2f} {la[1]:.2f} {la[2]:.2f} on {os.cpu_count()} cores"


def ratio_line(label: str, ratios, unit: str = "") -> str:
    import numpy as np

    r = np.asarray(ratios, float)
    return f"{label}: median {np.median(r):.3g}{unit} [{r.min():.3g}, {r.max():.3g}]"


if __name__ == "__main__":
    print(ensure_baseline())
