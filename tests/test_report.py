"""The design report: files, a self-contained HTML, table numbers equal to the closed-loop
analysis, certification fields read when present, and no overwriting of foreign files."""

import base64
import re
import shutil

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.report import GENERATOR, ReportOverwriteError, write_report
from hinf_opt.solvers import PBIL
from independent import channel_norms, loop_min_damping

FILES = ["report.md", "report.html", "sigma.png", "eigenvalues.png", "loops.png", "step.png",
         "convergence.png", "tradeoff.png"]


@pytest.fixture(scope="module")
def smib():
    return ho.cases.load("smib")


@pytest.fixture(scope="module")
def run(smib):
    return PBIL(population=10, generations=6, seed=3).solve(smib.problem())


@pytest.fixture(scope="module")
def report(smib, run, tmp_path_factory):
    out = tmp_path_factory.mktemp("rep") / "nested" / "report"  # created by write_report
    info = write_report(smib, [run], out, thesis=True)
    return out, info


def _table(md: str) -> dict:
    """The Designs table of report.md as {design: {column: cell}}."""
    lines = md.split("## Designs", 1)[1].strip().splitlines()
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    rows = {}
    for ln in lines[2:]:
        if not ln.startswith("|"):
            break
        cells = [c.strip() for c in ln.strip().strip("|").split("|")]
        rows[cells[0]] = dict(zip(head, cells))
    return rows


def test_files_and_self_contained_html(report):
    out, info = report
    for f in FILES:
        assert (out / f).is_file(), f
    h = (out / "report.html").read_text()
    assert GENERATOR in h
    assert not re.search(r"https?://", h)
    assert "<link" not in h and "<script" not in h and "url(" not in h
    srcs = re.findall(r'src="([^"]*)"', h)
    assert len(srcs) == 6
    pngs = {(out / f).read_bytes() for f in FILES if f.endswith(".png")}
    for s in srcs:
        assert s.startswith("data:image/png;base64,")
        data = base64.b64decode(s.split(",", 1)[1])
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and data in pngs
    md = (out / "report.md").read_text()
    for f in FILES[2:]:
        assert f"]({f})" in md
    assert set(info["figures"]) == {f[:-4] for f in FILES[2:]}


def test_table_numbers_equal_independent_references(smib, run, report):
    """Every number of the Designs table against python-control's closed loop of the case's
    matrices with norms of our own (tests/independent.py), not against hinf_opt's analysis,
    which the report itself uses; table cells carry 5-6 digits."""
    out, info = report
    rows = _table((out / "report.md").read_text())
    assert list(rows) == ["pbil", "thesis conventional", "thesis sqp"]
    gp, loops, chs, w = smib.generalized, smib.loops, smib.channels(), smib.grid()
    designs = {"thesis conventional": smib.reference("conventional"),
               "thesis sqp": smib.reference("sqp"), "pbil": run.transfer_functions()}
    for lab, ctrls in designs.items():
        ref = channel_norms(gp, loops, ctrls, chs, w)
        r = rows[lab]
        np.testing.assert_allclose(float(r["objective (grid)"]), ref["sampled"], rtol=1e-5)
        np.testing.assert_allclose(float(r["H-inf exact"]), ref["exact"], rtol=1e-5)
        np.testing.assert_allclose(float(r["peak (rad/s)"]), ref["peak"], rtol=5e-4)
        np.testing.assert_allclose(float(r["H-inf band"]), ref["band"], rtol=1e-5)
        np.testing.assert_allclose(float(r["min damping"]), loop_min_damping(gp, loops, ctrls),
                                   rtol=5e-5)
        np.testing.assert_allclose(info["rows"][lab]["hinf_exact"], ref["exact"], rtol=1e-6)
    for lab in ("thesis conventional", "thesis sqp"):
        assert rows[lab]["feasible"] == "no"  # both miss the 0.274 floor (CASES.md: 0.2712, 0.2717)
        assert rows[lab]["certified"] == "n/a" and rows[lab]["certification"] == "n/a"
    # CASES.md: sqp 3.2139 on the grid, 3.2141 exact at 2.28 rad/s, zeta 0.2717
    assert rows["thesis sqp"]["objective (grid)"].startswith("3.2139")
    assert rows["thesis sqp"]["H-inf exact"].startswith("3.214")
    r = rows["pbil"]
    np.testing.assert_allclose(float(r["objective (grid)"]), run.objective, rtol=1e-5)
    assert r["evaluations"] == str(run.evaluations)


def test_eigenvalue_tables(smib, report):
    out, _ = report
    md = (out / "report.md").read_text()
    tables = md.split("## Eigenvalues and damping", 1)[1]
    for lab, ctrl in [("no controller", "none"), ("thesis sqp", "sqp")]:
        part = tables.split(f"### {lab}\n", 1)[1].split("###", 1)[0]
        body = [ln for ln in part.strip().splitlines()[2:] if ln.startswith("|")]
        ref = smib.closed_loop(ctrl).damp_table()
        assert len(body) == len(ref)
        z = sorted(float(ln.split("|")[2]) for ln in body)
        np.testing.assert_allclose(z, sorted(r["damping"] for r in ref), atol=5e-5)
    assert "below floor" in tables.split("### thesis sqp", 1)[1]


def test_certification_is_recomputed_not_copied(smib, run, tmp_path):
    r = ho.Result.from_dict(run.to_dict())
    assert r.certified is True  # the run's own verdict (sampled = exact within 1e-3)
    r2 = ho.Result.from_dict(run.to_dict())
    r2.certified = False
    r2.certification = {**r2.certification, "certified": False,
                        "reason": "the peak lies between grid points"}
    r3 = ho.Result.from_dict(run.to_dict())
    r3.certified, r3.certification = None, {}  # an older result file: no verdict
    info = write_report(smib, {"a": r, "b": r2, "c": r3}, tmp_path / "c", figures=False)
    assert info["figures"] == {} and sorted(p.name for p in (tmp_path / "c").iterdir()) == \
        ["report.html", "report.md"]
    rows = _table((tmp_path / "c" / "report.md").read_text())
    # the verdict is recomputed on the case's problem, never copied from the Result: a file
    # that says otherwise is flagged, an older file without a verdict gets one
    assert rows["a"]["certified"] == "yes"
    assert rows["a"]["certification"] == "sampled = exact within 0.001"
    assert rows["b"]["certified"] == "yes"
    assert rows["b"]["certification"] == \
        "sampled = exact within 0.001 (the result file says: no)"
    assert rows["c"]["certified"] == "yes"
    assert rows["c"]["certification"] == "sampled = exact within 0.001"


def test_never_overwrites_foreign_files(smib, report, tmp_path):
    out, _ = report
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "report.md").write_text("my own notes\n")
    designs = {"sqp": smib.reference("sqp")}
    with pytest.raises(ReportOverwriteError, match="report.md"):
        write_report(smib, designs, foreign)
    assert (foreign / "report.md").read_text() == "my own notes\n"
    assert sorted(p.name for p in foreign.iterdir()) == ["report.md"]  # nothing written
    (foreign / "report.md").unlink()
    (foreign / "sigma.png").write_bytes(b"\x89PNG not ours")
    with pytest.raises(ReportOverwriteError, match="sigma.png"):
        write_report(smib, designs, foreign)
    # its own earlier files are overwritten, its figures that the new report lacks removed
    again = tmp_path / "again"
    shutil.copytree(out, again)
    (again / "notes.txt").write_text("kept")
    write_report(smib, designs, again, figures=["sigma"])
    rows = _table((again / "report.md").read_text())
    assert list(rows) == ["sqp"]
    assert sorted(p.name for p in again.iterdir()) == ["notes.txt", "report.html", "report.md",
                                                        "sigma.png"]
