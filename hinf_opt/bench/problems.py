"""Benchmark problems: named, seeded, rebuilt from their name in any worker process.

Names (a family name selects the family's default instances):

- ``<case>/<variant>``: a thesis case (`hinf_opt.cases`), e.g. ``smib/thesis``,
  ``wscc_3m9b/constrained``; ``thesis`` selects `THESIS`, a bare case name its variants in
  `THESIS`.
- ``sof/n<states>m<inputs>p<outputs>/s<seed>``: `hinf_opt.cases.families.random_sof` (open-loop
  unstable static output feedback, minimise the sampled norm of every exogenous -> performance
  channel subject to ``Stable(1e-3)``); ``sof`` selects `SOF`.
- ``power/m<machines>/s<seed>``: `hinf_opt.cases.families.power_system_problem` (one two-stage lead-lag
  PSS per machine, light and heavy loading, ``Damping(0.15, band=(0.6, 16))`` and ``Stable(1e-4)``
  both with ``exclude_fixed=True``); ``power`` selects `POWER`.
- ``compleib:<path>``: a COMPleib-format .mat file (`hinf_opt.io.loaders.load_compleib`), static
  output feedback with gains in [-gain_bound, gain_bound] (default `COMPLEIB_GAIN_BOUND`), the
  sampled norm of w -> z on a grid covering the plant's poles, ``Stable(1e-3)``;
  ``compleib:<directory>`` selects every ``*.mat`` in it.

Gain bounds.  The static-gain problems (``sof/`` and ``compleib:``, `takes_gain_bound`) take a
``gain_bound`` (``hinf-opt bench --gain-bound``): every gain in [-gain_bound, gain_bound].
Without one, a ``sof/`` instance keeps `random_sof`'s own bound, max(10, ceil(5 max |K0|)) for
its known stabilising gain K0, and a COMPleib file gets +-`COMPLEIB_GAIN_BOUND`.  The thesis
cases and the power systems keep their own bounds (the thesis' and `families.PSS_BOUNDS`);
`bounds_summary` says what any problem's are, and the benchmark report shows them.

Every problem has a default evaluation budget (`BenchProblem.budget`), the same for every
solver on it, at the thesis' scale:

- a thesis case: the thesis' own PBIL budget, population x generations of the case's thesis
  PBIL settings (3M9B 30 x 100 = 3000, Eskom 80 x 80 = 6400, ch. 3 60 x 150 = 9000); SMIB,
  whose thesis design is SQP's, gets 3000 (30 x 100, as 3M9B);
- a generated instance and a COMPleib file: ``BUDGET_PER_PARAMETER`` (500) x the number of
  parameters (SOF and COMPleib: inputs x outputs gains; power: 5 per machine, one two-stage
  lead-lag PSS each); a COMPleib file that cannot be read gets `COMPLEIB_UNREADABLE_BUDGET`
  (its runs fail, each a record saying why).

``--budget-scale`` multiplies these, ``--budget`` replaces them.
"""

from __future__ import annotations

import functools
import math
import os
import re
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError

__all__ = ["BenchProblem", "THESIS", "SOF", "POWER", "FAMILIES", "resolve", "get", "build",
           "build_with_digest", "data_digest", "references", "full_order_reference",
           "takes_gain_bound", "bounds_summary", "COMPLEIB_GAIN_BOUND", "BUDGET_PER_PARAMETER"]

#: the gain bound of a COMPleib problem without ``gain_bound``
COMPLEIB_GAIN_BOUND = 10.0


@dataclass(frozen=True)
class BenchProblem:
    """A benchmark problem: ``name`` (unique, rebuilds it), ``family``, default ``budget``
    (objective evaluations per run), ``tier`` (0 cheap .. 2 expensive: the order a sweep runs
    them in and the default run's seeds; 3: not in the default run, only when named), ``pbil`` (the thesis script's PBIL settings, where there are some) and
    ``n_params`` (known from the name for the generated families and COMPleib files; None for
    the thesis cases)."""

    name: str
    family: str
    budget: int
    tier: int = 0
    pbil: dict = field(default_factory=dict, compare=False, hash=False)
    n_params: int | None = field(default=None, compare=False)

    def build(self):
        return build(self.name)


#: evaluations per parameter of the generated families' and COMPleib files' budgets
BUDGET_PER_PARAMETER = 500
#: SMIB's budget (the thesis has no PBIL run on it: 30 x 100, as 3M9B)
THESIS_DEFAULT_BUDGET = 3000

#: thesis problems: {name: tier} (0 cheap .. 2 expensive: one IPOPT evaluation with its
#: Jacobian costs 0.4-0.7 s on ch3_siso and Eskom).  Their budgets: `_thesis_budget`.  The
#: Eskom "thesis" variants are degenerate (every design scores W1(0) ~ 999.8: only feasibility
#: counts); they run with the other expensive problems (tier 2).
_THESIS_TIERS = {
    "smib/thesis": 0, "smib/well_posed": 0,
    "wscc_3m9b/constrained": 0, "wscc_3m9b/well_posed": 0,
    "ch3_siso/thesis": 2,
    "eskom_2pss/well_posed": 2, "eskom_pss_gov/well_posed": 2,
    "eskom_2pss/thesis": 2, "eskom_pss_gov/thesis": 2,
}
THESIS = list(_THESIS_TIERS)

#: the default generated instances: {name: tier}; the tiers follow the cost of one IPOPT
#: evaluation (from 4 ms at 4 states to 0.09 s at 60 states, 0.7 s for 8 machines); tier 3
#: (8 and 16 machines: about an hour per IPOPT run at the 8-machine budget of 20000
#: evaluations) runs only when named
_GENERATED = {
    "sof/n4m2p1/s1": 0, "sof/n8m2p2/s2": 0, "sof/n12m2p3/s3": 1,
    "sof/n20m3p2/s4": 1, "sof/n30m2p2/s5": 1, "sof/n40m3p3/s6": 1,
    "sof/n60m4p4/s7": 2,
    "power/m2/s1": 1, "power/m4/s1": 1, "power/m8/s2": 3,
    "power/m16/s3": 3,
}
SOF = [n for n in _GENERATED if n.startswith("sof/")]
POWER = [n for n in _GENERATED if n.startswith("power/")]
FAMILIES = {"thesis": THESIS, "sof": SOF, "power": POWER}

#: parameters per machine of a ``power/`` instance (LeadLag(stages=2): kG, T1..T4)
POWER_PARAMS_PER_MACHINE = 5

_SOF_RE = re.compile(r"^sof/n(\d+)m(\d+)p(\d+)/s(\d+)$")
_POWER_RE = re.compile(r"^power/m(\d+)/s(\d+)$")


def _sof_tier(n: int) -> int:
    return 0 if n <= 8 else (1 if n <= 40 else 2)


def _thesis_budget(settings: dict) -> int:
    """The thesis' PBIL budget (population x generations) of a variant's thesis settings, else
    `THESIS_DEFAULT_BUDGET`."""
    pop, gens = settings.get("population"), settings.get("generations")
    if pop and gens:
        return int(pop) * int(gens)
    return THESIS_DEFAULT_BUDGET


def _thesis(name: str, case, variant: str, tier: int) -> BenchProblem:
    from ..cases.thesis import thesis_pbil_settings

    pb = thesis_pbil_settings(case, variant)
    return BenchProblem(name, "thesis", _thesis_budget(pb), tier, pb)


#: the budget of a COMPleib file that cannot be read (its runs fail and say why)
COMPLEIB_UNREADABLE_BUDGET = 1000


@functools.lru_cache(maxsize=64)
def _compleib_params(path: str, mtime_ns: int, size: int) -> int | None:
    """The number of gains of a COMPleib file (None when it cannot be read: a bad file is a
    failed run, not a failed plan)."""
    from ..io.loaders import load_compleib

    try:
        gp = load_compleib(path, data=_read_compleib(path))
    except Exception:  # noqa: BLE001 - the run reports it (run_task builds the problem)
        return None
    return len(gp.controls) * len(gp.measurements)


def _generated(name: str, family: str, n_params: int, tier: int) -> BenchProblem:
    return BenchProblem(name, family, BUDGET_PER_PARAMETER * n_params, tier, n_params=n_params)


def get(name: str) -> BenchProblem:
    """The `BenchProblem` of one problem name (no family names here)."""
    if name in _THESIS_TIERS:
        from .. import cases

        case, variant = name.split("/")
        return _thesis(name, cases.load(case), variant, _THESIS_TIERS[name])
    if "/" in name and not name.startswith(("sof/", "power/", "compleib:")):
        from .. import cases

        case, variant = name.split("/", 1)
        if case in cases.names():
            c = cases.load(case)
            if variant not in c.variants():
                raise ModelError(f"problem '{name}': case '{case}' has no variant "
                                 f"'{variant}'; variants: {', '.join(c.variants())}")
            return _thesis(name, c, variant, 2)
    m = _SOF_RE.match(name)
    if m:
        n, mi, pi, _ = (int(g) for g in m.groups())
        return _generated(name, "sof", mi * pi, _GENERATED.get(name, _sof_tier(n)))
    m = _POWER_RE.match(name)
    if m:
        machines = int(m.group(1))
        return _generated(name, "power", POWER_PARAMS_PER_MACHINE * machines,
                          _GENERATED.get(name, 1 if machines <= 4 else 2))
    if name.startswith("compleib:"):
        path = name[len("compleib:"):]
        if not os.path.isfile(path):
            raise ModelError(f"problem '{name}': " + (
                f"'{path}' is not a regular file" if os.path.exists(path) else
                f"no such file '{path}'"))
        st = os.stat(path)
        n = _compleib_params(path, st.st_mtime_ns, st.st_size)
        if n is None:
            return BenchProblem(name, "compleib", COMPLEIB_UNREADABLE_BUDGET, 1)
        return _generated(name, "compleib", n, 1)
    raise ModelError(f"unknown benchmark problem '{name}': expected a family ({', '.join(FAMILIES)}"
                     f", compleib:<path or dir>), a thesis case/variant ({', '.join(THESIS)}), "
                     "sof/n<states>m<inputs>p<outputs>/s<seed> or power/m<machines>/s<seed>")


def resolve(names) -> list[BenchProblem]:
    """Problem names and family names (a list or a comma-separated string) -> problems, in
    order, each once."""
    if isinstance(names, str):
        names = [s.strip() for s in names.split(",") if s.strip()]
    out: list[str] = []
    for n in names:
        if n in FAMILIES:
            out.extend(FAMILIES[n])
        elif n.startswith("compleib:") and os.path.isdir(n[len("compleib:"):]):
            d = n[len("compleib:"):]
            files = sorted(f for f in os.listdir(d) if f.lower().endswith(".mat"))
            if not files:
                raise ModelError(f"problem '{n}': no .mat files in '{d}'")
            out.extend(f"compleib:{os.path.join(d, f)}" for f in files)
        elif "/" not in n and not n.startswith("compleib:") and \
                any(t.split("/")[0] == n for t in THESIS):
            out.extend(t for t in THESIS if t.split("/")[0] == n)
        else:
            out.append(n)
    seen, probs = set(), []
    for n in out:
        if n not in seen:
            seen.add(n)
            probs.append(get(n))
    return probs


# ------------------------------------------------------------------------------------------------
def _sha256_arrays(*arrays) -> str:
    import hashlib

    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, float))
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _plant_arrays(gp) -> list:
    return [gp.A, gp.B, gp.C, gp.D]


def _read_compleib(path: str) -> bytes:
    from ..io.loaders import MAX_MAT_BYTES
    from ..io.safeio import InputFileError, read_regular

    try:
        return read_regular(path, limit=MAX_MAT_BYTES, what=".mat file")
    except InputFileError as exc:
        raise ModelError(exc.reason, source=path) from None


def data_digest(name: str) -> str:
    """The SHA-256 of the data problem ``name`` is built from: the model file of a thesis
    case, the bytes of a COMPleib file, the generated matrices of a ``sof/`` or ``power/``
    instance.  A sweep records it with every run and runs again what was made on other
    data."""
    import hashlib

    get(name)
    if name.startswith("compleib:"):
        return hashlib.sha256(_read_compleib(name[len("compleib:"):])).hexdigest()
    m = _SOF_RE.match(name)
    if m:
        from ..cases.families import random_sof

        n, mi, pi, seed = (int(g) for g in m.groups())
        sof = random_sof(seed, n, mi, pi)
        return _sha256_arrays(*_plant_arrays(sof.plant), sof.grid)
    m = _POWER_RE.match(name)
    if m:
        return _power_data(int(m.group(1)), int(m.group(2)))[1]
    from .. import cases

    return cases.model_digest(name.split("/", 1)[0])


def _power_data(machines: int, seed: int):
    from ..cases.families import power_system_problem

    d = power_system_problem(seed, machines, operating_points=("light", "heavy"),
                             grid_points=200)
    arrays = [a for k in sorted(d["plants"]) for a in _plant_arrays(d["plants"][k])]
    return d, _sha256_arrays(*arrays, d["grid"])


def takes_gain_bound(name: str) -> bool:
    """Whether problem ``name`` is a static-gain problem that takes a ``gain_bound``."""
    return name.startswith("compleib:") or bool(_SOF_RE.match(name))


def _check_gain_bound(name: str, gain_bound):
    if gain_bound is None:
        return None
    if not takes_gain_bound(name):
        raise ModelError(f"problem '{name}': no static gains, so no gain bound (its bounds "
                         "are its own: see the report's budget table)")
    try:
        g = float(gain_bound)
    except (TypeError, ValueError):
        g = math.nan
    if isinstance(gain_bound, bool) or not (g > 0 and math.isfinite(g)):
        raise ModelError(f"gain bound must be a finite number > 0, got {gain_bound!r}")
    return g


def bounds_summary(problem) -> dict:
    """``{"n_params", "lower": [min, max], "upper": [min, max]}`` of a `hinf_opt.Problem`'s
    parameter bounds."""
    lo, hi = np.asarray(problem.lower, float), np.asarray(problem.upper, float)
    return {"n_params": int(lo.size), "lower": [float(lo.min()), float(lo.max())],
            "upper": [float(hi.min()), float(hi.max())]}


def build_with_digest(name: str, gain_bound: float | None = None):
    """(the `hinf_opt.Problem` of a benchmark problem name, `data_digest` of the very data it
    was built from); cached per process.  ``gain_bound``: every static gain in
    [-gain_bound, gain_bound] (``sof/`` and ``compleib:`` problems only; None: the problem's
    own bound, see the module docstring)."""
    return _build_with_digest(name, _check_gain_bound(name, gain_bound))


@functools.lru_cache(maxsize=8)
def _build_with_digest(name: str, gain_bound: float | None):
    import hashlib

    import hinf_opt as ho

    get(name)  # validates
    m = _SOF_RE.match(name)
    if m:
        from ..cases.families import random_sof
        from ..model.structures import StaticGain

        n, mi, pi, seed = (int(g) for g in m.groups())
        sof = random_sof(seed, n, mi, pi)
        gp = sof.plant
        loop = sof.loop if gain_bound is None else sof.loop.with_structure(
            StaticGain(mi, pi, D=(-gain_bound, gain_bound)))
        return ho.Problem(gp, [loop], objective=ho.Hinf(gp.exogenous, gp.performance,
                                                        grid=sof.grid),
                          constraints=[ho.Stable(1e-3)], name=name), \
            _sha256_arrays(*_plant_arrays(gp), sof.grid)
    m = _POWER_RE.match(name)
    if m:
        d, digest = _power_data(int(m.group(1)), int(m.group(2)))
        ch, dm = d["channel"], d["damping"]
        return ho.Problem(d["plants"], d["loops"],
                          objective=ho.Hinf(ch["inputs"], ch["outputs"], grid=d["grid"]),
                          constraints=[ho.Damping(dm["zeta_min"], band=dm["band"],
                                                  exclude_fixed=True),
                                       ho.Stable(1e-4, exclude_fixed=True)], name=name), digest
    if name.startswith("compleib:"):
        path = name[len("compleib:"):]
        data = _read_compleib(path)
        return compleib_problem(path, name=name, data=data,
                                gain_bound=COMPLEIB_GAIN_BOUND if gain_bound is None
                                else gain_bound), hashlib.sha256(data).hexdigest()
    case, variant = name.split("/", 1)
    c, digest = ho.cases.load_with_digest(case)
    return c.problem(variant), digest


def build(name: str, gain_bound: float | None = None):
    """The `hinf_opt.Problem` of a benchmark problem name (cached per process); ``gain_bound``:
    see `build_with_digest`."""
    return build_with_digest(name, gain_bound)[0]


def compleib_problem(path, *, name=None, gain_bound: float = COMPLEIB_GAIN_BOUND,
                     margin: float = 1e-3,
                     data: bytes | None = None):
    """Static output feedback on a COMPleib-format file: gains in [-gain_bound, gain_bound],
    minimise the sampled norm of w -> z on 300 log-spaced frequencies from a tenth of the
    slowest plant pole (at least 1e-3 rad/s) to ten times the fastest (at least 10 rad/s),
    subject to ``Stable(margin)``.  ``data``: the file's bytes, when read already."""
    import hinf_opt as ho
    from ..io.loaders import load_compleib
    from ..model.structures import StaticGain

    gp = load_compleib(path, data=data)
    lam = np.abs(np.linalg.eigvals(gp.A))
    lam = lam[lam > 1e-9]
    lo = max(1e-3, 0.1 * float(lam.min())) if lam.size else 1e-2
    hi = max(10.0, 10.0 * float(lam.max())) if lam.size else 1e2
    grid = np.logspace(math.log10(lo), math.log10(hi), 300)
    loop = ho.Loop(tuple(gp.measurements), tuple(gp.controls), name="K",
                   structure=StaticGain(len(gp.controls), len(gp.measurements),
                                        D=(-gain_bound, gain_bound)))
    return ho.Problem(gp, [loop], objective=ho.Hinf(gp.exogenous, gp.performance, grid=grid),
                      constraints=[ho.Stable(margin)], name=name or str(path))


# ------------------------------------------------------------------------------------------------
def references(name: str) -> list[dict]:
    """Reference values to draw beside the benchmark's results: for a thesis case, each of the
    case's thesis controllers (``case.analyse(controller, variant)["objective"]`` on the
    variant's grid, with its minimum damping and whether it meets the variant's damping floor),
    the level a full-order hinfsyn controller reaches where `full_order_reference` has one
    (kind "full_order": a reference design, not a bound), and the verified lower bound of
    `hinf_opt.cases.bounds.lower_bound` where it is positive (kind "lower_bound").  ``meets_floor``
    allows 5e-4 below the floor: the thesis prints its floors and dampings to 3-4 digits."""
    out = []
    if get(name).family == "thesis":
        from .. import cases

        case_name, variant = name.split("/", 1)
        case = cases.load(case_name)
        floor = case.problem_spec(variant).get("min_damping")
        for ctrl in case.controllers:
            try:
                a = case.analyse(ctrl, variant)
            except Exception as exc:  # a thesis design the variant cannot analyse
                out.append({"kind": "thesis", "name": ctrl, "error": str(exc)})
                continue
            md = float(a["min_damping"])
            out.append({"kind": "thesis", "name": ctrl, "objective": float(a["objective"]),
                        "hinf_exact": float(a.get("hinf_exact", math.inf)),
                        "min_damping": md,
                        "meets_floor": None if floor is None else bool(md >= floor - 5e-4)})
    bound = full_order_reference(name)
    if bound is not None:
        out.append({"kind": "full_order", "name": "full-order hinfsyn controller (one "
                    "centralised controller, no damping floor; not a bound)", "objective": bound})
    try:
        from ..cases.bounds import lower_bound

        lb = lower_bound(build(name))["value"]
    except Exception:  # noqa: BLE001 - the bound is optional
        lb = 0.0
    if lb > 0:
        out.append({"kind": "lower_bound", "name": "lower bound (any controller, verified)",
                    "objective": lb})
    return out


def full_order_reference(name: str) -> float | None:
    """The level a full-order H-infinity controller reaches on the objective channel, from
    `hinf_opt.cases.bounds.full_order_bound` (the norm its controller demonstrably reaches: an
    estimate from above of the full-order optimum, so no bound on what a fixed-structure
    design reaches; damping floors are not part of it); None where there is none (several
    operating points, a failed synthesis)."""
    try:
        from ..cases.bounds import full_order_bound
    except ImportError:
        return None
    bp = get(name)
    try:
        if bp.family == "thesis":
            from .. import cases

            case_name, variant = name.split("/", 1)
            case = cases.load(case_name)
            r = full_order_bound(case, channels=case.channels(variant))
        elif bp.family in ("sof", "compleib"):
            from ..model.channels import Channel

            if bp.family == "sof":
                from ..cases.families import random_sof

                n, mi, pi, seed = (int(g) for g in _SOF_RE.match(name).groups())
                gp = random_sof(seed, n, mi, pi).plant
            else:
                from ..io.loaders import load_compleib

                gp = load_compleib(name[len("compleib:"):])
            r = full_order_bound(gp, channels=[Channel(tuple(gp.exogenous),
                                                       tuple(gp.performance))],
                                 loops=list(build(name).loops))
        else:
            return None
        v = float(r["verified"])
        return v if math.isfinite(v) else None
    except Exception:  # the bound is optional: any failure means "no bound"
        return None
