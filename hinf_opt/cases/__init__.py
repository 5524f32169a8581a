"""The thesis case studies (and user model files of the same format), read from models/.

``names()`` lists the shipped cases; ``load(name_or_path)`` gives a `Case`: the plant, the
generalised plant with the loops wired as the thesis scripts wire them, the weights, grids,
thesis controllers, eigenvalue tables and reference values.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..model.channels import Channel, grid_from_spec
from ..verify.analysis import ClosedLoop
from ..model.closed_loop import Loop
from ..errors import ModelError, SignalError
from ..model.systems import GeneralizedPlant, Plant, parse_linear_combination
from ..io.safeio import RESULT_FORMAT
from ..io.validation import load_json, parse_json_bytes, read_json_bytes, validate_document
from ..model.weights import augment
from . import thesis as _thesis  # noqa: F401  (registers the thesis' structures and policies)

__all__ = ["names", "load", "load_with_digest", "model_digest", "Case", "model_path"]

FORMAT = "hinf_opt.model/1"


def _models_dir() -> Path:
    """The shipped model files: hinf_opt/_models in an installed wheel, models/ in a checkout."""
    here = Path(__file__).resolve().parent.parent  # the package's folder
    for cand in (here / "_models", here.parent / "models"):
        if cand.is_dir() and any(cand.glob("*.json")):
            return cand
    raise ModelError(f"no model files found next to {here} (looked in _models/ and ../models/)")


def names() -> list[str]:
    """Names of the shipped cases, in thesis order."""
    order = ["smib", "ch3_siso", "wscc_3m9b", "eskom_2pss", "eskom_pss_gov"]
    found = sorted(p.stem for p in _models_dir().glob("*.json"))
    return [n for n in order if n in found] + [n for n in found if n not in order]


def _looks_like_path(name_or_path) -> bool:
    """A PATH is a path object, or a string with a ``.json`` suffix or a path separator; any
    other string is a case NAME, looked up among the shipped cases only (so a file or folder
    named like a case in the working directory never hijacks it)."""
    if isinstance(name_or_path, os.PathLike):
        return True
    s = str(name_or_path)
    return s.lower().endswith(".json") or os.sep in s or bool(os.altsep and os.altsep in s)


def model_path(name_or_path) -> Path:
    """The model file of a shipped case NAME, or the given model file PATH (see `load`)."""
    if not isinstance(name_or_path, (str, os.PathLike)):
        raise ModelError(f"a case is named by a string or a path, got {name_or_path!r}")
    if _looks_like_path(name_or_path):
        p = Path(name_or_path)
        if not p.exists():
            raise ModelError("no such model file", source=str(p))
        if p.is_dir():
            raise ModelError("is a folder, not a model file", source=str(p))
        return p
    name = str(name_or_path)
    if not name.strip():
        raise ModelError(f"no case given: name a shipped case ({', '.join(names())}) or give "
                         "the path of a model file")
    if name not in names():
        raise ModelError(f"unknown case '{name}'; known cases: {', '.join(names())} (or give "
                         "the path of a model file: a name ending in .json or containing a "
                         f"'{os.sep}', e.g. ./{name}.json)")
    return _models_dir() / f"{name}.json"


def title(name_or_path) -> str:
    """A case's title, read from its model file without building the case (no python-control:
    what ``hinf-opt cases`` lists)."""
    doc = load_json(model_path(name_or_path), what="model file")
    return str(doc.get("title", "")) if isinstance(doc, dict) else ""


def load(name_or_path) -> "Case":
    """A shipped case by NAME (``"smib"``), or a model file by PATH (``"my_system.json"``,
    ``"models/x.json"``, a `pathlib.Path`).  The file is checked against the model schema
    (hinf_opt/io/schema/model.schema.json) before it is built."""
    return load_with_digest(name_or_path)[0]


def load_with_digest(name_or_path) -> tuple["Case", str]:
    """`load`, and the SHA-256 of the very bytes the case was built from (what a result
    records, so that a changed model file is noticed)."""
    import hashlib

    path = model_path(name_or_path)
    data = read_json_bytes(path, what="model file")
    doc = parse_json_bytes(data, str(path), what="model file")
    return Case.from_dict(doc, source=str(path)), hashlib.sha256(data).hexdigest()


def model_digest(name_or_path) -> str:
    """The SHA-256 of a case's model file (read as `load` reads it: a regular file only)."""
    import hashlib

    return hashlib.sha256(read_json_bytes(model_path(name_or_path), what="model file")
                          ).hexdigest()


def _require(d: dict, key: str, src: str, where: str = ""):
    if not isinstance(d, dict) or key not in d:
        raise ModelError("missing", source=src, field=f"{where}{key}")
    return d[key]


@dataclass
class Case:
    name: str
    title: str
    plant: Plant
    generalized: GeneralizedPlant
    loops: list[Loop]
    weights: dict
    problems: dict
    controllers: dict
    tables: dict
    targets: dict
    provenance: dict = field(default_factory=dict)
    ocr_corrections: list = field(default_factory=list)
    loop_specs: list = field(default_factory=list)
    source: str = ""

    # ----- construction -------------------------------------------------------------------
    @classmethod
    def from_dict(cls, doc: dict, source: str = "<dict>") -> "Case":
        src = source
        if isinstance(doc, dict) and doc.get("format") == RESULT_FORMAT:
            raise ModelError(f"is a result file (format {RESULT_FORMAT}), not a model file",
                             source=src)
        validate_document(doc, "model", src)
        fmt = doc.get("format", FORMAT)
        if fmt != FORMAT:
            raise ModelError(f"unsupported format '{fmt}' (expected '{FORMAT}')", source=src,
                             field="format")
        name = str(_require(doc, "name", src))
        pl = _require(doc, "plant", src)
        plant = Plant(_require(pl, "A", src, "plant."), _require(pl, "B", src, "plant."),
                      _require(pl, "C", src, "plant."), pl.get("D", np.zeros((
                          len(pl["C"]), len(pl["B"][0]) if pl["B"] else 0))),
                      state_names=pl.get("states"), input_names=pl.get("inputs"),
                      output_names=pl.get("outputs"), name=name, source=src)
        w = doc.get("weights") or {}
        gp = augment(plant, w.get("W1"), w.get("W2"), w.get("W3"), name=name)
        loop_specs = _require(doc, "loops", src)
        if not isinstance(loop_specs, list) or not loop_specs:
            raise ModelError("must be a non-empty list", source=src, field="loops")
        loops = []
        seen = set()
        for i, ls in enumerate(loop_specs):
            where = f"loops[{i}]"
            lname = str(ls.get("name", f"K{i + 1}"))
            if lname in seen:
                raise ModelError(f"duplicate loop name '{lname}'", source=src, field=where)
            seen.add(lname)
            try:
                gp, meas = _wire_measurement(gp, plant, ls, lname)
                ctrl = plant.input_names[plant.input_index(_require(ls, "to_input", src,
                                                                    where + "."))[0]]
            except SignalError as exc:
                raise ModelError(str(exc), source=src, field=where) from None
            except ModelError as exc:
                if exc.source:
                    raise
                raise ModelError(exc.problem, source=src, field=where) from None
            loops.append(Loop((meas,), (ctrl,), lname))
        case = cls(name=name, title=doc.get("title", name), plant=plant, generalized=gp,
                   loops=loops, weights=w, problems=doc.get("problems", {}),
                   controllers=doc.get("controllers", {}), tables=doc.get("tables", {}),
                   targets=doc.get("targets", {}), provenance=doc.get("provenance", {}),
                   ocr_corrections=doc.get("ocr_corrections", []), loop_specs=loop_specs,
                   source=src)
        case._validate_controllers()
        return case

    def _validate_controllers(self):
        lnames = [lp.name for lp in self.loops]
        for cname, c in self.controllers.items():
            loops = c.get("loops", {})
            missing = [n for n in lnames if n not in loops]
            extra = [n for n in loops if n not in lnames]
            if missing or extra:
                raise ModelError(f"controller set '{cname}' must give one controller per loop "
                                 f"{lnames}; missing {missing}, unknown {extra}",
                                 source=self.source, field=f"controllers.{cname}")

    # ----- thesis reference -------------------------------------------------------------------
    def reference(self, name: str) -> list:
        """The thesis controller set ``name`` as `control.TransferFunction` objects, loop order."""
        import control

        c = self._controller_set(name)
        return [control.tf(c["loops"][lp.name]["num"], c["loops"][lp.name]["den"])
                for lp in self.loops]

    def _controller_set(self, name: str) -> dict:
        if name not in self.controllers:
            raise ModelError(f"case '{self.name}' has no controller '{name}'; it has: "
                             f"{', '.join(self.controllers) or 'none'}")
        return self.controllers[name]

    # ----- problems --------------------------------------------------------------------------
    def variants(self) -> list[str]:
        return list(self.problems)

    def default_variant(self) -> str | None:
        return next(iter(self.problems), None)

    def problem_spec(self, variant: str | None = None) -> dict:
        if not self.problems:
            raise ModelError(f"case '{self.name}' defines no optimisation problem",
                             source=self.source, field="problems")
        variant = variant or self.default_variant()
        if variant not in self.problems:
            raise ModelError(f"case '{self.name}' has no variant '{variant}'; variants: "
                             f"{', '.join(self.problems)}")
        return self.problems[variant]

    def grid(self, variant: str | None = None) -> np.ndarray:
        return grid_from_spec(self.problem_spec(variant)["grid"])

    def channels(self, variant: str | None = None) -> list[Channel]:
        return [Channel.coerce(c) for c in self.problem_spec(variant)["channels"]]

    def problem(self, variant: str | None = None, *, min_damping=..., bounds=None,
                structures=None, grid=None, channels=None, controller_pole_margin=1e-6,
                objective_lower_bound=..., exact=False):
        """The thesis optimisation problem ``variant`` as a `TuningProblem`.

        ``exact=True`` gives ``problem.exact()``: every Hinf term the exact H-infinity norm of
        its channel instead of the maximum over the frequency grid.

        ``min_damping``, ``objective_lower_bound``, ``grid`` and ``channels`` override the
        thesis values; ``bounds`` is ``{loop: {param: (lo, hi)}}``; ``structures`` replaces a
        loop's structure (``{loop: Structure}``).
        """
        from ..model.tuning_problem import TuningProblem
        from ..model.structures import Structure

        spec = self.problem_spec(variant)
        variant = variant or self.default_variant()
        loops = []
        x0 = []
        for lp in self.loops:
            ls = spec["loops"].get(lp.name)
            if structures and lp.name in structures:
                s = structures[lp.name]
            elif ls is None:
                raise ModelError(f"variant '{variant}' gives no structure for loop '{lp.name}'",
                                 source=self.source, field=f"problems.{variant}.loops")
            else:
                sd = ls["structure"]
                cls = Structure._registry.get(sd.get("type"))
                if cls is None:
                    raise ModelError(f"unknown structure type '{sd['type']}'", source=self.source,
                                     field=f"problems.{variant}.loops.{lp.name}")
                try:
                    s = cls(**sd.get("args", {}), **{k: tuple(v) for k, v in
                                                      sd.get("bounds", {}).items()})
                    if sd.get("log_scale"):
                        s = s.with_log_scale(*sd["log_scale"])
                except (TypeError, ValueError) as exc:
                    raise ModelError(str(exc), source=self.source,
                                     field=f"problems.{variant}.loops.{lp.name}.structure") \
                        from None
            if bounds and lp.name in bounds:
                s = s.bounds(**{k: tuple(v) for k, v in bounds[lp.name].items()})
            if ls is not None and "x0" in ls and not (structures and lp.name in structures):
                v = np.asarray(ls["x0"], float).ravel()
                if v.size != s.n_params:
                    raise ModelError(f"x0 has {v.size} entries, the structure has {s.n_params} "
                                     f"free parameters ({', '.join(s.names)})",
                                     source=self.source,
                                     field=f"problems.{variant}.loops.{lp.name}.x0")
                x0.append(v)
            else:
                x0.append(s.x0)
            loops.append(lp.with_structure(s))
        md = spec.get("min_damping") if min_damping is ... else min_damping
        olb = spec.get("objective_lower_bound") if objective_lower_bound is ... else \
            objective_lower_bound
        theta0 = np.concatenate(x0)
        if not isinstance(exact, bool):
            raise ModelError(f"exact must be True or False, got {exact!r}")
        try:
            prob = TuningProblem(
                self.generalized, loops,
                channels if channels is not None else self.channels(variant),
                grid if grid is not None else self.grid(variant), min_damping=md,
                controller_pole_margin=controller_pole_margin, objective_lower_bound=olb,
                name=self.name, variant=variant, notes=spec.get("notes", []),
                x0=np.clip(theta0, np.concatenate([lp.structure.lower for lp in loops]),
                           np.concatenate([lp.structure.upper for lp in loops])))
            return prob.exact() if exact else prob
        except (ModelError, SignalError) as exc:
            if exc.args and self.source and self.source in str(exc):
                raise
            given = [k for k, v in (("channels", channels), ("grid", grid)) if v is not None]
            given += ["min_damping"] if min_damping is not ... else []
            where = f"problems.{variant}" + (f" (with {', '.join(given)} given)" if given
                                             else "")
            cls = SignalError if isinstance(exc, SignalError) else ModelError
            if cls is SignalError:
                raise SignalError(f"{self.source}: field '{where}': {exc}") from None
            raise ModelError(str(exc), source=self.source, field=where) from None

    # ----- analysis -----------------------------------------------------------------------
    def closed_loop(self, controllers) -> ClosedLoop:
        """Closed loop with a named thesis controller set, or a list (one per loop)."""
        if isinstance(controllers, str):
            controllers = self.reference(controllers) if controllers != "none" else None
        if controllers is None:
            controllers = [0.0] * len(self.loops)
        return ClosedLoop(self.generalized, self.loops, controllers)

    def analyse(self, controllers, variant: str | None = None) -> dict:
        """The thesis objective on the case's grid, exact norm, peak frequency, damping table."""
        cl = self.closed_loop(controllers)
        chans = self.channels(variant)
        w = self.grid(variant)
        out: dict[str, Any] = {"case": self.name, "variant": variant or self.default_variant()}
        out["objective"] = float(cl.objective(w, chans))
        out["stable"] = cl.is_stable()
        if out["stable"]:
            r = cl.hinf_norm(chans)
            rb = cl.hinf_norm(chans, band=(float(w[0]), float(w[-1])))
            out.update(hinf_exact=r.value, peak_frequency=r.peak_frequency,
                       hinf_band=rb.value, hinf_band_peak_frequency=rb.peak_frequency,
                       band=[float(w[0]), float(w[-1])])
        else:
            out.update(hinf_exact=float("inf"), peak_frequency=None)
        out["min_damping"] = cl.min_damping()
        out["eigenvalues"] = cl.damp_table()
        return out


def _wire_measurement(gp: GeneralizedPlant, plant: Plant, spec: dict, lname: str):
    """Turn a loop's plant-side description into a measurement of the generalised plant.

    One meaning, two ways to write it:

    * ``from_output`` with ``sign`` (default -1): the loop ``u += sign K y[from_output]``, the
      reference w entering as augw's e = w - y: sign -1 feeds the controller e_k = w_k - y_k,
      sign +1 feeds it y_k - w_k = -e_k.
    * ``measurement`` (e.g. ``"w1 - y2"``): any combination of plant outputs (``y<k>`` or by
      name; y_k = w_k - e_k), the augw measurements ``e<k>`` and exogenous inputs ``w<k>``.
      Given with it, ``from_output`` and ``sign`` must say the same: the measurement's only
      plant-output term is ``sign * y[from_output]`` (an ``e<k>`` term counts as ``-y_k``).
      A contradiction is an error; ``sign`` without ``from_output`` is one too.
    """
    if "from_output" not in spec and "measurement" not in spec:
        raise ModelError(f"loop '{lname}' needs 'from_output' (or 'measurement')")
    k_out = None
    if "from_output" in spec:
        k_out = plant.output_index(spec["from_output"])[0] + 1
    sign = spec.get("sign", -1)
    if isinstance(sign, bool) or sign not in (-1, 1):
        raise ModelError(f"loop '{lname}': sign must be -1 or +1, got {sign!r}")
    if "measurement" not in spec:
        if sign == -1:
            return gp, f"e{k_out}"
        expr = f"y{k_out} - w{k_out}"
    else:
        expr = spec["measurement"]
        if "sign" in spec and k_out is None:
            raise ModelError(f"loop '{lname}': 'sign' is the sign of the 'from_output' term; "
                             "with only a 'measurement', write the sign into it (e.g. "
                             "\"w1 - y2\") and drop 'sign'")
    terms = parse_linear_combination(expr) if isinstance(expr, str) else dict(expr)
    combo: dict[str, float] = {}
    on_y: dict[int, float] = {}  # coefficient of each plant output y_k in the measurement
    for sig, c in terms.items():
        k = None
        if sig in plant.output_names:
            k = plant.output_names.index(sig) + 1
        elif sig.startswith("y") and sig[1:].isdigit():
            k = int(sig[1:])
            if not 1 <= k <= plant.n_outputs:
                raise SignalError(f"loop '{lname}': {sig} names a missing plant output "
                                  f"(the plant has {plant.n_outputs})")
        if k is not None:  # y_k = w_k - e_k
            combo[f"w{k}"] = combo.get(f"w{k}", 0.0) + c
            combo[f"e{k}"] = combo.get(f"e{k}", 0.0) - c
        else:
            combo[sig] = combo.get(sig, 0.0) + c
    combo = {k: v for k, v in combo.items() if v != 0.0}
    for sig, c in combo.items():
        if sig.startswith("e") and sig[1:].isdigit() and sig in gp.measurements:
            on_y[int(sig[1:])] = -c
    if "measurement" in spec and k_out is not None and on_y != {k_out: float(sign)}:
        def term(k, c):
            return f"{'+' if c > 0 else '-'}{'' if abs(c) == 1 else f'{abs(c):g} '}y{k}"

        said = " ".join(term(k, c) for k, c in sorted(on_y.items())) or "no plant output"
        raise ModelError(
            f"loop '{lname}': 'measurement' {expr!r} has {said} but 'from_output' "
            f"{spec['from_output']!r} (y{k_out}) with sign {sign:+d}"
            f"{'' if 'sign' in spec else ' (the default)'} says {term(k_out, sign)}; make them "
            "agree or give only one of the two")
    if len(combo) == 1 and next(iter(combo.values())) == 1.0 and next(iter(combo)) in \
            gp.measurements:
        return gp, next(iter(combo))
    name = f"{lname}_in"
    return gp.with_measurement(name, combo), name
