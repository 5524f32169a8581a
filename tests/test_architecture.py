"""The package's import graph, read from its source (ast): what the layout promises.

- no import cycle among ``hinf_opt`` modules, counting the imports inside functions too (a cycle
  hidden in a function still ties the two modules together);
- no private name (``_x``) imported from another ``hinf_opt`` module;
- the model layer imports no solver: only the solvers, the CLI's tune command, the bench and the
  package's lazy top level may import ``hinf_opt.solvers``; loading every shipped case and
  building a problem leaves ``hinf_opt.solvers`` unloaded (checked in a fresh interpreter);
- the folders are layers and imports go down only: model < io < compile < verify < solvers <
  cases < report < cli, bench (the package's top-level modules, errors, config, blas, ..., are
  below all of them; the package itself, which wires the layers, above);
- the solvers use of a problem only the members of the typed protocol
  (`hinf_opt.compile.protocol.SolverProblem`), and a `Problem` has them all.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import hinf_opt

ROOT = Path(hinf_opt.__file__).resolve().parent  # the package under test (installed or not)
REPO = Path(__file__).resolve().parents[1]  # the source tree (pyproject.toml, tests, ...)
# modules that may import hinf_opt.solvers (the solvers themselves, and what runs them)
MAY_IMPORT_SOLVERS = ("hinf_opt.solvers", "hinf_opt.cli.tune", "hinf_opt.bench")


# folder -> layer; a module may import from its own layer and the ones below
LAYERS = {"model": 1, "io": 2, "compile": 3, "verify": 4, "solvers": 5, "cases": 6, "report": 7,
          "cli": 8, "bench": 8}
# (importer, imported module): upward imports allowed (none: a Problem reaches the compile and
# verify layers through what the package's top level provides, `model.problem.provide`)
KNOWN_UPWARD: set = set()


def _layer(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:  # the package itself (its lazy top level reaches everything)
        return 99
    return LAYERS.get(parts[1], 0)  # top-level modules (errors, config, ...): below every layer


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(ROOT.rglob("*.py")):
        parts = list(p.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, mods) -> list[tuple[str, str, int]]:
    """(imported hinf_opt module, imported name or '', line) for every import in the file."""
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[:len(pkg.split(".")) - (node.level - 1)]
                mod = ".".join(base) + (f".{node.module}" if node.module else "")
            else:
                mod = node.module or ""
            if not mod.startswith("hinf_opt"):
                continue
            for a in node.names:
                sub = f"{mod}.{a.name}"
                if sub in mods:  # `from . import x` imports the module x
                    out.append((sub, "", node.lineno))
                else:
                    out.append((mod, a.name, node.lineno))
        elif isinstance(node, ast.Import):
            out += [(a.name, "", node.lineno) for a in node.names if a.name.startswith("hinf_opt")]
    return out


def _graph():
    mods = _modules()
    return mods, {m: [(t, n, ln) for t, n, ln in _imports(m, p, mods) if t in mods and t != m]
                  for m, p in mods.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter[0]
        counter[0] += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def test_every_import_of_the_package_names_a_module_that_exists() -> None:
    """Relative imports inside functions too (a moved file's ``from .x import y`` that no test
    runs would otherwise fail only when a user reaches it); and the tests', benchmarks' and
    examples' absolute ones."""
    mods = _modules()
    bad = []
    for m, path in mods.items():
        pkg = m if path.name == "__init__.py" else m.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = pkg.split(".")[:len(pkg.split(".")) - (node.level - 1)]
                mod = ".".join(base) + (f".{node.module}" if node.module else "")
                if mod not in mods:
                    bad.append(f"{m} line {node.lineno}: {mod}")
    for folder in ("tests", "benchmarks", "examples"):
        for path in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                names = ([node.module] if isinstance(node, ast.ImportFrom) and not node.level
                         else [a.name for a in node.names] if isinstance(node, ast.Import)
                         else [])
                bad += [f"{path.name} line {node.lineno}: {n}" for n in names
                        if n and n.startswith("hinf_opt") and n not in mods]
    assert not bad, bad


def test_the_cycle_finder_finds_cycles() -> None:
    """The check below can fail: a 3-cycle and a 2-cycle beside an acyclic part are found."""
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"e"}, "e": {"d"}, "f": {"a"}, "g": set()}
    assert sorted(_cycles(g)) == [["a", "b", "c"], ["d", "e"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle_among_the_package_modules() -> None:
    mods, graph = _graph()
    assert len(mods) > 40  # the walk saw the package
    cycles = _cycles({m: {t for t, _, _ in deps} for m, deps in graph.items()})
    detail = [[f"{a} -> {t} (line {ln})" for a in c for t, _, ln in graph[a] if t in c]
              for c in cycles]
    assert not cycles, f"import cycles: {detail}"


def test_no_private_name_is_imported_from_another_module() -> None:
    _, graph = _graph()
    bad = [f"{m} line {ln}: {t}.{n}" for m, deps in graph.items() for t, n, ln in deps
           if n.startswith("_") and not n.startswith("__")]
    assert not bad, bad


def test_only_the_solvers_their_runners_and_the_lazy_top_level_import_a_solver() -> None:
    _, graph = _graph()
    bad = [f"{m} line {ln}: {t}" for m, deps in graph.items() for t, _, ln in deps
           if t.startswith("hinf_opt.solvers") and m != "hinf_opt"
           and not any(m == a or m.startswith(a + ".") for a in MAY_IMPORT_SOLVERS)]
    assert not bad, bad


def test_the_folders_are_layers_and_imports_go_down() -> None:
    mods, graph = _graph()
    assert {m.split(".")[1] for m in mods if m.count(".") >= 2} >= set(LAYERS)  # they exist
    up = {(m, t) for m, deps in graph.items() for t, _, _ in deps
          if m != "hinf_opt" and t != "hinf_opt" and _layer(t) > _layer(m)}
    assert up - KNOWN_UPWARD == set(), sorted(up - KNOWN_UPWARD)
    assert KNOWN_UPWARD - up == set(), f"no longer imported, remove from KNOWN_UPWARD: {KNOWN_UPWARD - up}"


def test_the_layer_check_can_fail() -> None:
    assert _layer("hinf_opt.model.systems") < _layer("hinf_opt.compile.exact")
    assert _layer("hinf_opt.verify.result") < _layer("hinf_opt.solvers.bfgs")
    assert _layer("hinf_opt.errors") < _layer("hinf_opt.model.terms")
    assert _layer("hinf_opt") > _layer("hinf_opt.cli")


def test_loading_every_case_and_building_a_problem_imports_no_solver() -> None:
    code = ("import json, sys, hinf_opt as ho\n"
            "for name in ho.cases.names():\n"
            "    ho.cases.load(name)\n"
            "ho.cases.load('smib').problem('thesis')\n"
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith('hinf_opt'))))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    loaded = json.loads(r.stdout.strip().splitlines()[-1])
    assert "hinf_opt.cases" in loaded and "hinf_opt.model.problem" in loaded
    assert not [m for m in loaded if m.startswith("hinf_opt.solvers")], loaded


def test_every_package_folder_ships_in_the_wheel() -> None:
    """pyproject.toml lists the packages by hand: a new folder left out would be missing from
    an installed wheel (the editable install of the tests would not notice)."""
    import tomllib

    pp = tomllib.loads((REPO / "pyproject.toml").read_text())
    listed = set(pp["tool"]["setuptools"]["packages"])
    src = REPO / "hinf_opt"
    found = {".".join(p.parent.relative_to(REPO).parts) for p in src.rglob("__init__.py")}
    assert found <= listed, sorted(found - listed)


def _problem_members_used_by_solvers() -> dict[str, set]:
    """``problem.<member>`` (and ``prob``, ``pprob``, ``self.problem``) in hinf_opt/solvers."""
    names = {"problem", "prob", "pprob"}
    seen: dict[str, set] = {}
    for f in sorted((ROOT / "solvers").rglob("*.py")):
        for n in ast.walk(ast.parse(f.read_text(), str(f))):
            if not isinstance(n, ast.Attribute):
                continue
            v = n.value
            if (isinstance(v, ast.Name) and v.id in names) or (
                    isinstance(v, ast.Attribute) and v.attr == "problem"
                    and isinstance(v.value, ast.Name) and v.value.id == "self"):
                seen.setdefault(n.attr, set()).add(f"{f.relative_to(ROOT)}:{n.lineno}")
    return seen


def test_the_solvers_see_a_problem_only_through_its_protocol() -> None:
    from hinf_opt.compile.protocol import MEMBERS, SolverProblem

    used = _problem_members_used_by_solvers()
    assert {"n_params", "to_unit", "make_result", "evaluate_unit_batch"} <= set(used)  # it reads
    outside = {k: sorted(v) for k, v in used.items() if k not in MEMBERS}
    assert not outside, f"solvers use problem members outside SolverProblem: {outside}"
    # a Problem (and the single-model shorthand) is one, every member there
    p = hinf_opt.cases.load("smib").problem("thesis")
    assert isinstance(p, SolverProblem)
    for m in MEMBERS:
        assert hasattr(p, m), m
    assert not isinstance(object(), SolverProblem)  # (the check can fail)
