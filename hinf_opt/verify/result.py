"""One Result type for every solver, saved to and loaded from JSON.

A result file is a JSON object with ``"format": "hinf_opt.result/1"`` (the marker by which
``hinf-opt`` recognises its own files: it never replaces a file without it unless forced) and
the fields of `Result`; its schema is hinf_opt/io/schema/result.schema.json (further fields are
allowed).  ``status`` "running" (a periodic checkpoint of a run in progress) and "interrupted"
come with a ``checkpoint`` from which ``hinf-opt tune --resume`` continues the run.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..io.safeio import RESULT_FORMAT

__all__ = ["Result", "compare"]


def json_safe(o):
    """JSON-safe: numpy -> python, complex -> [re, im], inf/nan -> strings."""
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_safe(o.tolist())
    if isinstance(o, (np.floating,)):
        o = float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, complex):
        return [json_safe(o.real), json_safe(o.imag)]
    if isinstance(o, float) and not math.isfinite(o):
        return "inf" if o > 0 else ("-inf" if o < 0 else "nan")
    return o


def _unclean(o):
    if isinstance(o, dict):
        return {k: _unclean(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_unclean(v) for v in o]
    if o in ("inf", "-inf", "nan"):
        return float(o)
    return o


@dataclass
class Result:
    """The outcome of a tuning run, whatever the solver.

    ``theta`` are the structure parameters in problem order (``names``); ``controllers`` one
    dict per loop (``loop``, ``num``/``den`` or ``A..D``, ``parameters``, ``text``).
    """

    solver: str
    status: str
    message: str
    problem: str
    variant: str | None
    names: list[str]
    theta: list[float]
    controllers: list[dict]
    objective: float
    hinf_exact: float
    peak_frequency: float | None
    hinf_band: float
    band_peak_frequency: float | None
    min_damping: float
    feasible: bool
    violation: float
    unmet: list[str]
    evaluations: int
    wall_time_s: float
    seed: int | None
    settings: dict = field(default_factory=dict)
    history: list[dict] = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    #: the sampled objective agrees with the exact norm of every objective term (within
    #: ``certification["tolerance"]``) and the design is feasible; None in older files
    certified: bool | None = None
    certification: dict = field(default_factory=dict)
    #: per model (operating point): objective, exact norm, peak frequency, min damping, ...
    models: dict = field(default_factory=dict)
    #: fixed modes (no loop moves them) left out of a constraint on request
    fixed_modes: list = field(default_factory=list)
    checkpoint: dict | None = None
    #: per damping constraint and model, the damping it constrains (the loop modes in its
    #: band): ``{"constraint", "model", "floor", "band", "min_damping", "mode", "met",
    #: "edge_modes"}`` (edge_modes: modes below the floor just outside the band, see
    #: `hinf_opt.verify.reporting.damping_rows`)
    damping: list = field(default_factory=list)
    #: the smallest damping ratio over every loop mode (plant + controller states), whatever
    #: the constraints' bands; ``min_damping`` is the same number (its older name)
    min_damping_all_modes: float | None = None

    def __post_init__(self):
        if self.min_damping_all_modes is None:  # an older file: min_damping meant all modes
            self.min_damping_all_modes = self.min_damping

    def constrained_damping(self) -> dict | None:
        """The damping row (see ``damping``) closest to its floor, or None without damping
        constraints."""
        rows = [d for d in self.damping if d.get("min_damping") is not None]
        return min(rows, key=lambda d: d["min_damping"] - d["floor"]) if rows else None

    @property
    def x(self) -> np.ndarray:
        return np.asarray(self.theta, float)

    @property
    def success(self) -> bool:
        """Feasible, ended normally, and not shown wrong by its exact norm (``certified`` is
        not False: a sampled objective far below the exact norm is no success)."""
        return (self.feasible and self.certified is not False and
                self.status in ("success", "acceptable", "converged", "budget"))

    def transfer_functions(self) -> list:
        import control

        out = []
        for c in self.controllers:
            if "num" in c:
                out.append(control.tf(c["num"], c["den"]))
            else:
                out.append(control.ss(c["A"], c["B"], c["C"], c["D"]))
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"format": RESULT_FORMAT, **json_safe(asdict(self))}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, allow_nan=False) + "\n"

    def save(self, path, *, force: bool = False, protect=()) -> Path:
        """Write the result to ``path`` atomically (see `hinf_opt.io.safeio`): a uniquely named
        temporary file in the same folder, fsync, rename.  The folder must exist; ``path``, if
        it exists, must be a result file of ours unless ``force``; ``protect`` lists files that
        are never replaced (e.g. the input model).  Raises `OutputError`."""
        from ..io.safeio import atomic_write_text

        return atomic_write_text(path, self.to_json(), force=force, protect=protect)

    @classmethod
    def from_dict(cls, d: dict, source: str = "<dict>") -> "Result":
        """A Result from its JSON form; validated against the result schema (`ModelError`
        naming the field otherwise).  Unknown fields are ignored."""
        from ..errors import ModelError
        from ..io.validation import validate_document

        if isinstance(d, dict) and d.get("format") == "hinf_opt.model/1":
            raise ModelError("is a model file (format hinf_opt.model/1), not a result file",
                             source=source)
        validate_document(d, "result", source)
        if len(d["names"]) != len(d["theta"]):
            raise ModelError(f"{len(d['names'])} names for {len(d['theta'])} parameters",
                             source=source, field="theta")
        d = _unclean(dict(d))
        known = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in d.items() if k in known})

    @classmethod
    def load(cls, path) -> "Result":
        """Read a result file (a truncated or corrupted one gives a `ModelError` naming it)."""
        from ..io.validation import load_json

        return cls.from_dict(load_json(path, what="result file"), source=str(path))

    def _damping_text(self) -> str:
        d = self.constrained_damping()
        allm = f"min damping (all loop modes) {self.min_damping_all_modes:.4f}"
        if d is None:
            return allm
        band = "" if d.get("band") is None else \
            f" in {d['band'][0]:.3g}..{d['band'][1]:.3g} rad/s"
        return (f"damping{band} {d['min_damping']:.4f} (floor {d['floor']:g}"
                f"{'' if d.get('met', True) else ', NOT MET'}); {allm}")

    def summary(self) -> str:
        lines = [f"{self.solver} on {self.problem}{'/' + self.variant if self.variant else ''}: "
                 f"{self.status} ({self.message})",
                 f"  objective {self.objective:.6g}   exact H-inf {self.hinf_exact:.6g}"
                 + (f" at {self.peak_frequency:.4g} rad/s" if self.peak_frequency is not None
                    else "")
                 + "   " + self._damping_text() + f"   feasible {self.feasible}",
                 f"  {self.evaluations} evaluations, {self.wall_time_s:.2f} s, seed {self.seed}"]
        for c in self.controllers:
            lines.append(f"  {c['loop']}: {c.get('text', c.get('structure'))}")
        for u in self.unmet:
            lines.append(f"  unmet: {u}")
        for d in self.damping:
            for re_, im, z in d.get("edge_modes") or []:
                lo, hi = d["band"]
                where = f"{100 * (im / hi - 1):.2g} % above {hi:g}" if im > hi else \
                    f"{100 * (1 - im / lo):.2g} % below {lo:g}"
                lines.append(f"  note: on {d['model']} the mode {re_:.4g}{im:+.6g}j has damping "
                             f"{z:.4f} < {d['floor']:g} but sits {where} rad/s, just outside "
                             "the band, so the floor does not hold it")
        if self.certified is False and self.feasible:
            lines.append("  NOT CERTIFIED: " + str(self.certification.get("reason", "")))
        elif self.certified:
            lines.append(f"  certified: sampled objective = exact norm within "
                         f"{self.certification.get('tolerance', 1e-3):g} relative")
        return "\n".join(lines)


def compare(results) -> str:
    """A table of results side by side."""
    rows = [f"{'solver':18s} {'status':16s} {'objective':>11s} {'H-inf':>11s} {'peak w':>8s} "
            f"{'zeta/floor':>15s} {'zeta all':>9s} {'feas':>5s} {'evals':>8s} {'time s':>8s}"]
    for r in results:
        pw = "" if r.peak_frequency is None else f"{r.peak_frequency:.3g}"
        d = r.constrained_damping()
        zc = "-" if d is None else f"{d['min_damping']:.4f}/{d['floor']:g}"
        rows.append(f"{r.solver:18s} {r.status:16s} {r.objective:11.5g} {r.hinf_exact:11.5g} "
                    f"{pw:>8s} {zc:>15s} {r.min_damping_all_modes:9.4f} {str(r.feasible):>5s} "
                    f"{r.evaluations:8d} {r.wall_time_s:8.2f}")
    return "\n".join(rows)
