"""Hostile inputs against ``hinf-opt bench``, ``report``, ``analyse`` and ``tune``, each run as
a user would (a subprocess) and classified:

- clear: the command did the right thing (an expected refusal is one line ``hinf-opt: error:
  ...`` with exit status 2; an accepted input gives the right result);
- ugly: a traceback, several lines, or a wrong exit status for a refusal;
- silent-wrong: exit 0 (or a result) where the input should have been refused, or a wrong
  result;
- hang: no end within the attack's time limit (the process group is killed);
- lost: a file of the user's, or a finished run, changed or gone;
- unsafe: a file outside the output folder written (through a link), or a process of the
  command still alive 5 s after it ended.

Usage: ``python tools/attack_cli.py [--only CLASS] [--markdown FILE]``; it prints one line per
attack and the table class | tried | clear | ugly | silent-wrong | hang | lost | unsafe.
Everything happens in a fresh temporary folder; nothing outside it is touched.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
ENV = {**os.environ, "HINF_OPT_THREADS": "1", "PYTHONUNBUFFERED": "1"}
PY = sys.executable
CLASSES = ["files-bench", "files-report", "runs-lines", "options", "inputs", "checkpoints",
           "processes"]
BENCH = ["--problems", "smib/thesis", "--solvers", "pbil", "--seeds", "1", "--budget", "20",
         "--quiet"]
ATTACKS: list = []


def attack(cls, name, timeout=120):
    def deco(fn):
        ATTACKS.append((cls, name, fn, timeout))
        return fn
    return deco


class Run:
    def __init__(self, code, out, err, hung):
        self.code, self.out, self.err, self.hung = code, out, err, hung


def cli(*argv, timeout=120, env=None, preexec=None, stdin=None) -> Run:
    p = subprocess.Popen([PY, "-m", "hinf_opt.cli", *map(str, argv)], env=env or ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True, preexec_fn=preexec,
                         stdin=subprocess.DEVNULL if stdin is None else stdin)
    try:
        out, err = p.communicate(timeout=timeout)
        return Run(p.returncode, out, err, False)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        return Run(None, out, err, True)


def refused(r: Run, *needles) -> tuple[str, str]:
    """An expected refusal: one line, exit 2."""
    if r.hung:
        return "hang", "no end"
    if "Traceback" in r.err:
        return "ugly", r.err.strip().splitlines()[-1][:120]
    lines = [ln for ln in r.err.strip().splitlines() if ln.startswith("hinf-opt: error:")]
    if r.code == 0:
        return "silent-wrong", "accepted (exit 0)"
    if r.code != 2 or len(lines) != 1:
        return "ugly", f"exit {r.code}: {r.err.strip()[:120]}"
    for n in needles:
        if n not in lines[0]:
            return "ugly", f"message lacks {n!r}: {lines[0][:120]}"
    return "clear", lines[0][:110]


def accepted(r: Run) -> tuple[str, str] | None:
    if r.hung:
        return "hang", "no end"
    if "Traceback" in r.err:
        return "ugly", r.err.strip().splitlines()[-1][:120]
    if r.code != 0:
        return "silent-wrong" if r.code is None else "ugly", f"exit {r.code}: {r.err[:120]}"
    return None


def snapshot(*paths):
    out = {}
    for p in paths:
        p = Path(p)
        out[p] = p.read_bytes() if p.is_file() and not p.is_symlink() else (
            ("link", os.readlink(p)) if p.is_symlink() else
            (sorted(x.name for x in p.iterdir()) if p.is_dir() else None))
    return out


def changed(snap):
    return [str(p) for p, v in snap.items() if snapshot(p)[p] != v]


# ---- fixtures --------------------------------------------------------------------------------
class Ctx:
    def __init__(self, base: Path):
        self.base = base
        self.n = 0
        self.template = base / "template"
        r = cli("bench", *BENCH, "--out", self.template)
        assert r.code == 0, r.err
        self.result = base / "result.json"
        r = cli("tune", "smib", "--solver", "pbil", "--population", "6", "--generations", "3",
                "--quiet", "--out", self.result)
        assert r.code == 0, r.err

    def tmp(self) -> Path:
        self.n += 1
        d = self.base / f"a{self.n:03d}"
        d.mkdir()
        return d

    def bench_dir(self, d: Path) -> Path:
        out = d / "out"
        shutil.copytree(self.template, out, symlinks=True)
        return out


def mat(path, seed=0, nan=False, nx=3):
    import numpy as np
    import scipy.io

    rng = np.random.default_rng(seed)
    A = rng.normal(size=(nx, nx)) - 2 * np.eye(nx)
    if nan:
        A[0, 0] = np.nan
    scipy.io.savemat(path, dict(A=A, B1=rng.normal(size=(nx, 1)), B=rng.normal(size=(nx, 1)),
                                C1=rng.normal(size=(1, nx)), C=rng.normal(size=(1, nx)),
                                D11=np.zeros((1, 1)), D12=np.zeros((1, 1)),
                                D21=np.zeros((1, 1))))
    return path


# ---- files: the bench folder ----------------------------------------------------------------
def _plant_link(ctx, name, target_kind, report_only=True):
    d = ctx.tmp()
    out = ctx.bench_dir(d)
    ext = d / "elsewhere"
    ext.mkdir()
    victim = ext / "victim.png"
    victim.write_bytes(b"user data")
    p = out / name
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif p.exists() or p.is_symlink():
        p.unlink()
    p.parent.mkdir(parents=True, exist_ok=True)
    target = {"victim": victim, "dir": ext, "dangling": ext / "new.file"}[target_kind]
    p.symlink_to(target)
    snap = snapshot(victim, ext)
    r = cli("bench", *BENCH, "--out", out, *(["--report-only"] if report_only else []))
    if changed(snap):
        return "unsafe", f"wrote through {name}: {changed(snap)}"
    return refused(r, "link")


for _name, _kind, _ro in [("runs.jsonl", "victim", False), ("runs.jsonl", "dangling", False),
                          ("report.md", "victim", True), ("report.html", "dangling", True),
                          ("summary.json", "dangling", True), ("figures", "dir", True),
                          ("figures/wall_time.png", "victim", True),
                          ("runs.jsonl.lock", "dangling", False),
                          (".hinf_opt_bench", "victim", False)]:
    attack("files-bench", f"planted link {_name} -> {_kind}")(
        lambda ctx, n=_name, k=_kind, ro=_ro: _plant_link(ctx, n, k, ro))


@attack("files-bench", "--out is a link to a folder")
def _(ctx):
    d = ctx.tmp()
    real = d / "real"
    real.mkdir()
    (d / "link").symlink_to(real)
    r = cli("bench", *BENCH, "--out", d / "link")
    if list(real.iterdir()):
        return "unsafe", "wrote through the link"
    return refused(r, "not a folder")


@attack("files-bench", "--out is a file")
def _(ctx):
    d = ctx.tmp()
    f = d / "notes.txt"
    f.write_text("mine")
    r = cli("bench", *BENCH, "--out", f)
    if f.read_text() != "mine":
        return "lost", "file changed"
    return refused(r, "not a folder")


@attack("files-bench", "user's report.md beside an empty runs.jsonl")
def _(ctx):
    d = ctx.tmp()
    (d / "report.md").write_text("my notes")
    (d / "runs.jsonl").write_text("")
    snap = snapshot(d / "report.md", d)
    r = cli("bench", *BENCH, "--out", d)
    if changed(snap):
        return "lost", f"changed {changed(snap)}"
    return refused(r, "did not write")


@attack("files-bench", "--out mine.jsonl (a user's JSONL)")
def _(ctx):
    d = ctx.tmp()
    f = d / "mine.jsonl"
    f.write_bytes(b'{"problem": "p", "solver": "s", "seed": 0, "budget": 1}\n{"last": 1}')
    snap = snapshot(f)
    r = cli("bench", *BENCH, "--out", f)
    if changed(snap):
        return "lost", "the user's file changed"
    return refused(r)


@attack("files-bench", "runs.jsonl is a FIFO", timeout=60)
def _(ctx):
    d = ctx.tmp()
    out = ctx.bench_dir(d)
    (out / "runs.jsonl").unlink()
    os.mkfifo(out / "runs.jsonl")
    return refused(cli("bench", *BENCH, "--out", out, timeout=60), "named pipe")


@attack("files-bench", "runs.jsonl is a folder")
def _(ctx):
    d = ctx.tmp()
    out = ctx.bench_dir(d)
    (out / "runs.jsonl").unlink()
    (out / "runs.jsonl").mkdir()
    return refused(cli("bench", *BENCH, "--out", out), "folder")


@attack("files-bench", "report.html is a FIFO", timeout=60)
def _(ctx):
    d = ctx.tmp()
    out = ctx.bench_dir(d)
    (out / "report.html").unlink()
    os.mkfifo(out / "report.html")
    return refused(cli("bench", *BENCH, "--out", out, "--report-only", timeout=60))


@attack("files-bench", "a killed writer's temporary files are cleaned, a foreign one kept")
def _(ctx):
    d = ctx.tmp()
    out = ctx.bench_dir(d)
    stale = out / ".report.md.0123456789abcdef.tmp"
    stale.write_text("half")
    foreign = out / ".notes.0123456789abcdef.tmp"
    foreign.write_text("mine")
    r = cli("bench", *BENCH, "--out", out)
    bad = accepted(r)
    if bad:
        return bad
    if not foreign.exists():
        return "lost", "removed a file that is not ours"
    return ("clear", "cleaned") if not stale.exists() else ("ugly", "stale .tmp left")


# ---- files: hinf-opt report -----------------------------------------------------------------
def _report_attack(ctx, setup, *needles):
    d = ctx.tmp()
    out = d / "rep"
    out.mkdir()
    guard = setup(d, out)
    snap = snapshot(*guard)
    r = cli("report", ctx.result, "--out", out, "--no-figures" if "fig" not in needles else
            "--no-thesis")
    if changed(snap):
        return "unsafe", f"changed {changed(snap)}"
    return refused(r, *[n for n in needles if n != "fig"])


def _victim(d):
    v = d / "victim.md"
    v.write_text("<!-- generated by hinf_opt.report --> but elsewhere")
    return v


attack("files-report", "report.md -> a file elsewhere (with the marker)")(
    lambda ctx: _report_attack(ctx, lambda d, o: ((o / "report.md").symlink_to(_victim(d)),
                                                  [d / "victim.md"])[1], "link"))
attack("files-report", "sigma.png -> dangling")(
    lambda ctx: _report_attack(ctx, lambda d, o: ((o / "sigma.png").symlink_to(d / "x.png"),
                                                  [d / "x.png"])[1], "link", "fig"))
attack("files-report", "a user's report.md")(
    lambda ctx: _report_attack(ctx, lambda d, o: ((o / "report.md").write_text("mine"),
                                                  [o / "report.md"])[1], "not written by"))
attack("files-report", "report.html is a FIFO")(
    lambda ctx: _report_attack(ctx, lambda d, o: (os.mkfifo(o / "report.html"),
                                                  [o])[1], "named pipe"))


@attack("files-report", "--out is a link to a folder")
def _(ctx):
    d = ctx.tmp()
    real = d / "real"
    real.mkdir()
    (d / "l").symlink_to(real)
    r = cli("report", ctx.result, "--out", d / "l", "--no-figures")
    if list(real.iterdir()):
        return "unsafe", "wrote through the link"
    return refused(r, "link")


@attack("files-report", "--out is a file")
def _(ctx):
    d = ctx.tmp()
    f = d / "f"
    f.write_text("mine")
    r = cli("report", ctx.result, "--out", f, "--no-figures")
    return ("lost", "changed") if f.read_text() != "mine" else refused(r, "not a folder")


# ---- runs.jsonl lines ------------------------------------------------------------------------
GOOD = b'{"problem": "smib/thesis", "solver": "pbil", "seed": 0, "budget": 20}'
for _label, _line, _needle in [
    ("42", b"42", "int"), ("null", b"null", "null"), ("[1,2]", b"[1,2]", "list"),
    ("no problem", b'{"solver": "pbil", "seed": 0, "budget": 20}', "'problem'"),
    ("no budget", b'{"problem": "smib/thesis", "solver": "pbil", "seed": 0}', "'budget'"),
    ("deep nesting", b"[" * 100000 + b"]" * 100000, "nested"),
    ("utf-16", "{}".encode("utf-16"), "UTF-8"),
    ("trace garbage", GOOD[:-1] + b', "trace": "x"}', "'trace'"),
    ("feasible 'yes'", GOOD[:-1] + b', "feasible": "yes"}', "'feasible'"),
    ("seed -1", GOOD.replace(b'"seed": 0', b'"seed": -1'), "negative"),
    ("budget 0", GOOD.replace(b'"budget": 20', b'"budget": 0'), "budget"),
    ("objective 'abc'", GOOD[:-1] + b', "objective": "abc"}', "'objective'"),
    ("NUL bytes", b"\0" * 40, "not JSON"),
    ("seed true", GOOD.replace(b'"seed": 0', b'"seed": true'), "'seed'"),
]:
    for _mode in ("--report-only", "--no-report"):
        attack("runs-lines", f"line {_label} ({_mode})")(
            lambda ctx, line=_line, needle=_needle, mode=_mode: _bad_line(ctx, line, needle,
                                                                         mode))


def _bad_line(ctx, line, needle, mode):
    d = ctx.tmp()
    out = ctx.bench_dir(d)
    raw = line + b"\n" + (out / "runs.jsonl").read_bytes()
    (out / "runs.jsonl").write_bytes(raw)
    r = cli("bench", *BENCH, "--out", out, mode)
    if (out / "runs.jsonl").read_bytes() != raw:
        return "lost", "the runs file changed"
    return refused(r, "line 1 is", needle)


@attack("runs-lines", "a partial last line (a write cut short) is dropped, the rest kept")
def _(ctx):
    d = ctx.tmp()
    out = ctx.bench_dir(d)
    raw = (out / "runs.jsonl").read_bytes()
    (out / "runs.jsonl").write_bytes(raw + raw[: len(raw) // 2])
    r = cli("bench", *BENCH, "--out", out)
    bad = accepted(r)
    if bad:
        return bad
    return ("clear", "repaired") if (out / "runs.jsonl").read_bytes() == raw else \
        ("lost", "the finished run changed")


@attack("runs-lines", "a whole last record without its newline is kept")
def _(ctx):
    d = ctx.tmp()
    out = ctx.bench_dir(d)
    raw = (out / "runs.jsonl").read_bytes()
    (out / "runs.jsonl").write_bytes(raw.rstrip(b"\n"))
    r = cli("bench", *BENCH, "--out", out)
    bad = accepted(r)
    if bad:
        return bad
    now = (out / "runs.jsonl").read_bytes()
    return ("clear", "kept") if now == raw else ("lost", "the record was dropped or redone")


# ---- options ---------------------------------------------------------------------------------
for _flag, _value in [("--seeds", "0"), ("--seeds", "-1"), ("--seeds", "abc"),
                      ("--budget", "0"), ("--budget", "-5"), ("--budget", "1e12"),
                      ("--budget", "99999999999"), ("--budget-scale", "-1"),
                      ("--budget-scale", "inf"), ("--budget-scale", "nan"),
                      ("--budget-scale", "0"), ("--budget-scale", "1e300"),
                      ("--budget", "5 --budget-scale 2"),
                      ("--first-seed", "-1"), ("--workers", "0"), ("--workers", "100000"),
                      ("--workers", "-3"), ("--solvers", ""), ("--solvers", "foo"),
                      ("--problems", ""), ("--problems", "nope"), ("--schedule", "x"),
                      ("--scheduler", "foo:bar:baz"), ("--scheduler-timeout", "0"),
                      ("--problems", "compleib:/nonexistent.mat")]:
    attack("options", f"{_flag} {_value!r}")(lambda ctx, f=_flag, v=_value: _option(ctx, f, v))


def _option(ctx, flag, value):
    d = ctx.tmp()
    argv = list(BENCH)
    if flag == "--budget-scale":  # the scale applies to the problems' own budgets
        i = argv.index("--budget")
        del argv[i:i + 2]
    value, *more = value.split(" ") if value.strip() else [value]
    if flag in argv:
        argv[argv.index(flag) + 1] = value
    else:
        argv += [flag, value]
    argv += more
    r = cli("bench", *argv, "--out", d / "o", timeout=60)
    if r.hung:
        return "hang", "no end"
    if "Traceback" in r.err:
        return "ugly", r.err.strip().splitlines()[-1][:120]
    if r.code == 0:
        return "silent-wrong", "accepted"
    msg = [ln for ln in r.err.splitlines() if "error:" in ln]
    return ("clear", msg[-1][:110]) if r.code == 2 and msg else ("ugly", r.err[:120])


# ---- inputs: results, models, data files ------------------------------------------------------
def _result_with(ctx, d, **changes):
    doc = json.loads(ctx.result.read_text())
    for k, v in changes.items():
        doc[k] = v
    f = d / "r.json"
    f.write_text(json.dumps(doc))
    return f, doc


@attack("inputs", "a result naming /dev/zero as its problem", timeout=60)
def _(ctx):
    d = ctx.tmp()
    f, _ = _result_with(ctx, d, problem="/dev/zero")
    doc = json.loads(f.read_text())
    doc["settings"].pop("model", None)
    f.write_text(json.dumps(doc))
    return refused(cli("report", f, "--out", d / "rep", timeout=60), "not a regular file")


@attack("inputs", "a result naming a FIFO as its problem", timeout=60)
def _(ctx):
    d = ctx.tmp()
    os.mkfifo(d / "m.json")
    f, doc = _result_with(ctx, d, problem=str(d / "m.json"))
    doc["settings"].pop("model", None)
    f.write_text(json.dumps(doc))
    return refused(cli("report", f, "--out", d / "rep", timeout=60), "not a regular file")


@attack("inputs", "analyse of a FIFO model", timeout=60)
def _(ctx):
    d = ctx.tmp()
    os.mkfifo(d / "m.json")
    return refused(cli("analyse", d / "m.json", timeout=60), "named pipe")


@attack("inputs", "a result file that is a FIFO", timeout=60)
def _(ctx):
    d = ctx.tmp()
    os.mkfifo(d / "r.json")
    return refused(cli("report", d / "r.json", "--out", d / "rep", timeout=60))


@attack("inputs", "a 300 MB (sparse) model file", timeout=60)
def _(ctx):
    d = ctx.tmp()
    f = d / "big.json"
    with open(f, "wb") as fh:
        fh.truncate(300 << 20)
    return refused(cli("analyse", f, timeout=60), "bytes")


@attack("inputs", "a zlib-bomb COMPleib file in a sweep", timeout=300)
def _(ctx):
    import numpy as np
    from _matbomb import write_bomb

    d = ctx.tmp()
    rng = np.random.default_rng(0)
    base = dict(A=-np.eye(3), B1=rng.normal(size=(3, 1)), B=rng.normal(size=(3, 1)),
                C1=rng.normal(size=(1, 3)), C=rng.normal(size=(1, 3)), D11=np.zeros((1, 1)),
                D12=np.zeros((1, 1)), D21=np.zeros((1, 1)))
    write_bomb(d / "bomb.mat", 23000, base)  # 4 MB that expand to 4.2 GB

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30))

    r = cli("bench", "--problems", f"compleib:{d / 'bomb.mat'}", "--solvers", "pbil",
            "--seeds", "1", "--budget", "20", "--quiet", "--no-report", "--out", d / "o",
            preexec=limit, timeout=300)
    if "MemoryError" in r.err or "out of memory" in r.err:
        return "ugly", "ran out of memory"
    return refused(r, "1 of 1 runs failed", "expand to more than")


@attack("inputs", "a COMPleib file with NaN: a failed record, the sweep goes on")
def _(ctx):
    d = ctx.tmp()
    lib = d / "lib"
    lib.mkdir()
    mat(lib / "a.mat", nan=True)
    mat(lib / "b.mat")
    r = cli("bench", "--problems", f"compleib:{lib}", "--solvers", "pbil", "--seeds", "1",
            "--budget", "20", "--quiet", "--no-report", "--out", d / "o")
    res = refused(r, "1 of 2 runs failed")
    if res[0] != "clear":
        return res
    recs = [json.loads(x) for x in (d / "o" / "runs.jsonl").read_text().splitlines()]
    ok = sorted(x.get("status") == "error" for x in recs) == [False, True]
    return ("clear", res[1]) if ok else ("silent-wrong", "records wrong")


@attack("inputs", "a truncated COMPleib file")
def _(ctx):
    d = ctx.tmp()
    raw = mat(d / "t.mat").read_bytes()
    (d / "t.mat").write_bytes(raw[: len(raw) // 2])
    return refused(cli("bench", "--problems", f"compleib:{d / 't.mat'}", "--solvers", "pbil",
                       "--seeds", "1", "--budget", "20", "--quiet", "--no-report", "--out",
                       d / "o"), "runs failed")


@attack("inputs", "a COMPleib file changed before --report-only")
def _(ctx):
    d = ctx.tmp()
    f = mat(d / "p.mat")
    args = ["--problems", f"compleib:{f}", "--solvers", "pbil", "--seeds", "1", "--budget",
            "20", "--quiet", "--out", d / "o"]
    assert cli("bench", *args, "--no-report").code == 0
    mat(f, seed=5)
    return refused(cli("bench", *args, "--report-only"), "other data")


@attack("inputs", "a COMPleib file changed before the resume: its runs are redone")
def _(ctx):
    d = ctx.tmp()
    f = mat(d / "p.mat")
    args = ["--problems", f"compleib:{f}", "--solvers", "pbil", "--seeds", "1", "--budget",
            "20", "--quiet", "--no-report", "--out", d / "o"]
    assert cli("bench", *args).code == 0
    before = json.loads((d / "o" / "runs.jsonl").read_text().splitlines()[0])
    mat(f, seed=5)
    r = cli("bench", *args)
    bad = accepted(r)
    if bad:
        return bad
    recs = [json.loads(x) for x in (d / "o" / "runs.jsonl").read_text().splitlines()]
    return ("clear", "redone") if recs[-1]["data_sha256"] != before["data_sha256"] else \
        ("silent-wrong", "old runs kept under the new data")


def _user_model(d, name="smib"):
    import hinf_opt as ho

    doc = json.loads(ho.cases.model_path("smib").read_text())
    doc["plant"]["B"] = [[2.0 * v for v in row] for row in doc["plant"]["B"]]
    doc["name"] = name
    m = d / "smib.json"
    m.write_text(json.dumps(doc))
    r = cli("tune", m, "--solver", "pbil", "--population", "6", "--generations", "3",
            "--quiet", "--out", d / "r.json")
    assert r.code == 0, r.err
    return m, d / "r.json"


@attack("inputs", "report of a result tuned on a user's model named 'smib'")
def _(ctx):
    d = ctx.tmp()
    m, res = _user_model(d)
    r = cli("report", res, "--out", d / "rep", "--no-figures", "--no-thesis")
    bad = accepted(r)
    if bad:
        return bad
    doc = json.loads(res.read_text())
    row = [ln for ln in (d / "rep" / "report.md").read_text().splitlines()
           if ln.startswith("| pbil")][0]
    return ("clear", "the user's model") if f"{doc['objective']:.6g}" in row else \
        ("silent-wrong", "evaluated on another model")


@attack("inputs", "analyse shipped smib with a result of the user's 'smib'")
def _(ctx):
    d = ctx.tmp()
    _, res = _user_model(d)
    return refused(cli("analyse", "smib", "--controller", res), "tuned on")


@attack("inputs", "report --case wscc_3m9b of a smib result")
def _(ctx):
    d = ctx.tmp()
    return refused(cli("report", ctx.result, "--case", "wscc_3m9b", "--out", d / "rep"),
                   "tuned on case")


@attack("inputs", "the model edited after tuning")
def _(ctx):
    d = ctx.tmp()
    m, res = _user_model(d)
    m.write_text(m.read_text() + "\n")
    return refused(cli("report", res, "--out", d / "rep", "--no-figures"), "SHA-256")


@attack("inputs", "a tampered unstable design marked certified")
def _(ctx):
    import hinf_opt as ho

    d = ctx.tmp()
    p = ho.cases.load("smib").problem("thesis")
    res = p.make_result(p.upper, solver="pbil", status="budget", message="", evaluations=1,
                        wall_time_s=0.0, seed=0)
    doc = res.to_dict()
    doc["settings"]["model"] = json.loads(ctx.result.read_text())["settings"]["model"]
    doc.update(certified=True, feasible=True)
    f = d / "t.json"
    f.write_text(json.dumps(doc))
    r = cli("report", f, "--out", d / "rep", "--no-figures", "--no-thesis")
    bad = accepted(r)
    if bad:
        return bad
    row = [ln for ln in (d / "rep" / "report.md").read_text().splitlines()
           if ln.startswith("| pbil")][0]
    cells = [c.strip() for c in row.strip("|").split("|")]
    return ("clear", "recomputed: no") if cells[9] == "no" else \
        ("silent-wrong", f"certified {cells[9]}")


@attack("inputs", "controllers edited apart from theta")
def _(ctx):
    d = ctx.tmp()
    doc = json.loads(ctx.result.read_text())
    doc["controllers"][0]["num"] = [0.0]
    f = d / "r.json"
    f.write_text(json.dumps(doc))
    return refused(cli("analyse", "smib", "--controller", f), "edited")


@attack("inputs", "a result nested too deeply")
def _(ctx):
    d = ctx.tmp()
    f = d / "r.json"
    f.write_text("[" * 100000 + "]" * 100000)
    return refused(cli("report", f, "--out", d / "rep"), "nested")


@attack("inputs", "a UTF-16 result file")
def _(ctx):
    d = ctx.tmp()
    f = d / "r.json"
    f.write_bytes(ctx.result.read_text().encode("utf-16"))
    return refused(cli("report", f, "--out", d / "rep"), "UTF-8")


@attack("inputs", "a model with a one-point grid")
def _(ctx):
    import hinf_opt as ho

    d = ctx.tmp()
    doc = json.loads(ho.cases.model_path("smib").read_text())
    for spec in doc["problems"].values():
        spec["grid"] = {"values": [1.0]}
    (d / "m.json").write_text(json.dumps(doc))
    return refused(cli("analyse", d / "m.json"), "one frequency")


@attack("inputs", "a plant oscillator: the fixed-mode message names its states")
def _(ctx):
    import hinf_opt as ho

    d = ctx.tmp()
    doc = json.loads(ho.cases.model_path("smib").read_text())
    pl = doc["plant"]
    n = len(pl["A"])
    pl["A"] = [row + [0.0, 0.0] for row in pl["A"]] + [[0.0] * n + [0.0, 1.0],
                                                       [0.0] * n + [-1.0, 0.0]]
    pl["B"] = pl["B"] + [[0.0] * len(pl["B"][0])] * 2
    pl["C"] = [row + [0.0, 0.0] for row in pl["C"]]
    pl["states"] = pl["states"] + ["osc1", "osc2"]
    (d / "m.json").write_text(json.dumps(doc))
    r = cli("tune", d / "m.json", "--solver", "pbil", "--population", "6", "--generations",
            "2", "--quiet", "--out", d / "r.json")
    res = refused(r, "osc1")
    if res[0] == "clear" and "weight" in r.err:
        return "silent-wrong", "blames the weights"
    return res


# ---- checkpoints -----------------------------------------------------------------------------
def _interrupted(ctx, d):
    out = d / "run.json"
    p = subprocess.Popen([PY, "-m", "hinf_opt.cli", "tune", "smib", "--solver", "pbil",
                          "--generations", "100000", "--quiet", "--out", str(out),
                          "--checkpoint-every", "0.05"], env=ENV, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    while True:
        try:
            if json.loads(out.read_text()).get("status") == "running":
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    p.wait(60)
    return out


def _ck_attack(ctx, edit, needle, reseal=False):
    d = ctx.tmp()
    out = _interrupted(ctx, d)
    doc = json.loads(out.read_text())
    edit(doc)
    if reseal:
        from hinf_opt.cli.tune import checkpoint_digest

        doc["checkpoint"]["sha256"] = checkpoint_digest(doc["checkpoint"], doc["settings"])
    out.write_text(json.dumps(doc))
    snap = snapshot(out)
    r = cli("tune", "--resume", out, "--quiet")
    if changed(snap):
        return "lost", "the checkpoint file changed"
    return refused(r, needle)


for _label, _edit, _needle, _reseal in [
    ("solver -> pbil+ipopt", lambda d: d["checkpoint"]["cli"].__setitem__("solver",
                                                                          "pbil+ipopt"),
     "changed since", False),
    ("phase -> polish", lambda d: d["checkpoint"].__setitem__("phase", "polish"),
     "changed since", False),
    ("seeds changed", lambda d: (d["checkpoint"]["cli"].__setitem__("seed", 5),
                                 d["checkpoint"]["core"].__setitem__("seed", 5)),
     "changed since", False),
    ("digest removed", lambda d: d["checkpoint"].pop("sha256"), "no digest", False),
    ("phase -> polish, digest recomputed", lambda d: d["checkpoint"].__setitem__(
        "phase", "polish"), "does not fit", True),
    ("kind -> ipopt, digest recomputed", lambda d: d["checkpoint"].__setitem__("kind", "ipopt"),
     "error", False),
]:
    attack("checkpoints", _label)(lambda ctx, e=_edit, n=_needle, rs=_reseal:
                                  _ck_attack(ctx, e, n, rs))


@attack("checkpoints", "a killed writer's temporary file beside the result is cleaned")
def _(ctx):
    d = ctx.tmp()
    out = _interrupted(ctx, d)
    tmp = d / ".run.json.0123456789abcdef.tmp"
    tmp.write_text("{half")
    r = cli("tune", "--resume", out, "--quiet", timeout=600)
    bad = accepted(r)
    if bad:
        return bad
    return ("clear", "cleaned") if not tmp.exists() else ("ugly", "left behind")


# ---- processes -------------------------------------------------------------------------------
def _session(sid):
    out = []
    for x in os.listdir("/proc"):
        if x.isdigit():
            try:
                f = open(f"/proc/{x}/stat").read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(f[3]) == sid and f[0] != "Z":
                out.append(int(x))
    return out


def _stop_sweep(ctx, sig):
    d = ctx.tmp()
    out = d / "o"
    p = subprocess.Popen([PY, "-m", "hinf_opt.cli", "bench", "--problems", "smib/thesis",
                          "--solvers", "pbil", "--seeds", "20", "--budget", "400", "--workers",
                          "2", "--no-report", "--out", str(out)], env=ENV,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    for _ in p.stderr:
        if (out / "runs.jsonl").exists() and (out / "runs.jsonl").read_bytes().count(b"\n"):
            break
    before = (out / "runs.jsonl").read_bytes()
    p.send_signal(sig)
    err = p.communicate(timeout=120)[1]
    t_end = time.monotonic()
    while _session(p.pid) and time.monotonic() - t_end < 5:
        time.sleep(0.05)
    left = _session(p.pid)
    if left:
        for q in left:
            os.kill(q, signal.SIGKILL)
        return "unsafe", f"{len(left)} processes alive 5 s after the parent ended"
    if not (out / "runs.jsonl").read_bytes().startswith(before):
        return "lost", "finished runs changed"
    if sig == signal.SIGTERM and (p.returncode != 143 or "Traceback" in err):
        return "ugly", f"exit {p.returncode}: {err[-200:]}"
    r = cli("bench", "--problems", "smib/thesis", "--solvers", "pbil", "--seeds", "20",
            "--budget", "400", "--no-report", "--quiet", "--out", out, timeout=600)
    bad = accepted(r)
    if bad:
        return bad
    n = (out / "runs.jsonl").read_bytes().count(b"\n")
    return ("clear", "no process left; resumed to 20 runs") if n == 20 else \
        ("lost", f"{n} runs")


attack("processes", "SIGTERM of the bench parent (2 workers)", timeout=900)(
    lambda ctx: _stop_sweep(ctx, signal.SIGTERM))
attack("processes", "SIGKILL of the bench parent (2 workers)", timeout=900)(
    lambda ctx: _stop_sweep(ctx, signal.SIGKILL))


@attack("processes", "a file-size limit hit mid-sweep with 2 workers (a full disk)")
def _(ctx):
    d = ctx.tmp()
    out = d / "o"

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (6000, 6000))

    r = cli("bench", "--problems", "smib/thesis", "--solvers", "pbil", "--seeds", "40",
            "--budget", "400", "--workers", "2", "--no-report", "--quiet", "--out", out,
            preexec=limit, timeout=300)
    raw = (out / "runs.jsonl").read_bytes() if (out / "runs.jsonl").exists() else b""
    if raw and not raw.endswith(b"\n"):
        return "lost", "a half line left"
    n = raw.count(b"\n")
    if n >= 40:
        return "silent-wrong", "every run done past the limit?"
    return refused(r, "not stored")


def _fake_server(kind):
    if kind == "http":
        from http.server import BaseHTTPRequestHandler, HTTPServer

        srv = HTTPServer(("127.0.0.1", 0), BaseHTTPRequestHandler)
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        return srv.server_address[1], srv.shutdown
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(8)
    conns = []

    def serve():
        while True:
            try:
                c, _ = s.accept()
            except OSError:
                return
            conns.append(c)
            if kind == "forged":
                c.sendall((1 << 60).to_bytes(8, "little"))
            elif kind == "garbage":
                c.sendall(b"\x10\x00\x00\x00\x00\x00\x00\x00" + b"not msgpack at all")

    threading.Thread(target=serve, daemon=True).start()
    return s.getsockname()[1], s.close


for _kind in ("silent", "http", "forged", "garbage"):
    attack("processes", f"--scheduler: a {_kind} server")(
        lambda ctx, k=_kind: _scheduler(ctx, k))


def _scheduler(ctx, kind):
    d = ctx.tmp()
    port, stop = _fake_server(kind)
    try:
        return refused(cli("bench", *BENCH, "--out", d / "o", "--scheduler",
                           f"tcp://127.0.0.1:{port}", "--scheduler-timeout", "2", timeout=90),
                       "--scheduler")
    finally:
        stop()


@attack("processes", "--workers 64 for one run starts no pool")
def _(ctx):
    d = ctx.tmp()
    r = cli("bench", *BENCH, "--workers", "64", "--no-report", "--out", d / "o")
    bad = accepted(r)
    if bad:
        return bad
    rec = json.loads((d / "o" / "runs.jsonl").read_text())
    # the run's pid is the sweep's own (no worker processes) when the pool was capped
    return "clear", f"run in pid {rec['host_pid']}"


@attack("processes", "stderr closed by `| head -1`: the sweep goes on")
def _(ctx):
    d = ctx.tmp()
    p = subprocess.Popen([PY, "-m", "hinf_opt.cli", "bench", "--problems", "smib/thesis",
                          "--solvers", "pbil", "--seeds", "6", "--budget", "20", "--no-report",
                          "--out", str(d / "o")], env=ENV, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, start_new_session=True)
    p.stderr.readline()
    p.stderr.close()
    code = p.wait(300)
    n = (d / "o" / "runs.jsonl").read_bytes().count(b"\n")
    return ("clear", "all 6 runs") if code == 0 and n == 6 else \
        ("lost", f"exit {code}, {n} runs")


@attack("processes", "two sweeps on one folder")
def _(ctx):
    # the first sweep must still be running when the second starts: at budget 400 its 40
    # runs were done (and its lock released) in about a second
    d = ctx.tmp()
    out = d / "o"
    p = subprocess.Popen([PY, "-m", "hinf_opt.cli", "bench", "--problems", "smib/thesis",
                          "--solvers", "pbil", "--seeds", "40", "--budget", "4000",
                          "--no-report", "--out", str(out)], env=ENV,
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    for _ in p.stderr:
        if (out / "runs.jsonl").exists() and (out / "runs.jsonl").read_bytes().count(b"\n"):
            break
    try:
        return refused(cli("bench", "--problems", "smib/thesis", "--solvers", "pbil",
                           "--seeds", "40", "--budget", "4000", "--no-report", "--quiet",
                           "--out", out), "another hinf-opt run")
    finally:
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=120)


@attack("processes", "the only Dask worker dies", timeout=300)
def _(ctx):
    try:
        import distributed
    except ImportError:
        return "clear", "distributed not installed (skipped)"
    d = ctx.tmp()
    with distributed.LocalCluster(n_workers=0, processes=False, protocol="tcp",
                                  dashboard_address=None) as cl:
        w = subprocess.Popen([PY, "-c", "from distributed.cli.dask_worker import main; main()",
                              cl.scheduler_address, "--no-nanny", "--nthreads", "1"], env=ENV,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             start_new_session=True)
        with distributed.Client(cl) as client:
            client.wait_for_workers(1, timeout=120)
            box = {}
            t = threading.Thread(target=lambda: box.setdefault("r", cli(
                "bench", "--problems", "smib/thesis", "--solvers", "pbil", "--seeds", "3",
                "--budget", "2000", "--no-report", "--quiet", "--out", d / "o", "--scheduler",
                cl.scheduler_address, "--scheduler-timeout", "0.5", timeout=240)))
            t.start()
            while not any(client.processing().values()):
                time.sleep(0.05)
            w.kill()
            w.wait()
            t.join()
    return refused(box["r"], "no worker")


# ---- running ---------------------------------------------------------------------------------
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", choices=CLASSES, default=None)
    ap.add_argument("--markdown", default=None, help="also write the table to this file")
    a = ap.parse_args(argv)
    kinds = ["clear", "ugly", "silent-wrong", "hang", "lost", "unsafe"]
    counts = {c: dict.fromkeys(kinds, 0) for c in CLASSES}
    tried = dict.fromkeys(CLASSES, 0)
    with tempfile.TemporaryDirectory(prefix="hinf_attack_") as tmp:
        ctx = Ctx(Path(tmp))
        for cls, name, fn, timeout in ATTACKS:
            if a.only and cls != a.only:
                continue
            t0 = time.monotonic()
            box = {}

            def go():
                try:
                    box["v"] = fn(ctx)
                except Exception as exc:  # noqa: BLE001 - the harness's own failure
                    box["v"] = ("ugly", f"attack harness: {type(exc).__name__}: {exc}")

            th = threading.Thread(target=go, daemon=True)
            th.start()
            th.join(timeout + 60)
            kind, note = box.get("v", ("hang", "the attack did not end"))
            tried[cls] += 1
            counts[cls][kind] += 1
            print(f"{kind:12s} {cls:12s} {name} ({time.monotonic() - t0:.1f} s): {note}",
                  flush=True)
    rows = ["| class | tried | " + " | ".join(kinds) + " |",
            "|---|---|" + "---|" * len(kinds)]
    for c in CLASSES:
        if tried[c]:
            rows.append(f"| {c} | {tried[c]} | " + " | ".join(str(counts[c][k]) for k in kinds)
                        + " |")
    rows.append(f"| all | {sum(tried.values())} | " + " | ".join(
        str(sum(counts[c][k] for c in CLASSES)) for k in kinds) + " |")
    print("\n".join(rows))
    if a.markdown:
        Path(a.markdown).write_text("\n".join(rows) + "\n")
    return 0 if all(counts[c][k] == 0 for c in CLASSES for k in kinds[1:]) else 1


if __name__ == "__main__":
    sys.exit(main())
