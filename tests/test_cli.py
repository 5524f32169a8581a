"""The hinf-opt command line."""

import json
import shutil
import subprocess
import sys

import pytest

import hinf_opt as ho
from hinf_opt.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cases_prints_one_name_per_line(capsys):
    code, out, _ = run(capsys, "cases")
    assert code == 0
    names = [line.split()[0] for line in out.strip().splitlines()]
    assert names == ho.cases.names() == ["smib", "ch3_siso", "wscc_3m9b", "eskom_2pss",
                                         "eskom_pss_gov"]


def test_analyse_json(capsys, all_cases):
    code, out, _ = run(capsys, "analyse", "smib", "--controller", "conventional", "--json")
    assert code == 0
    d = json.loads(out)
    t = all_cases["smib"].targets["conventional"]
    assert d["objective"] == pytest.approx(t["objective"]["D"], rel=1e-6)
    assert d["hinf_exact"] == pytest.approx(t["hinf_exact"], rel=1e-6)
    assert d["peak_frequency"] == pytest.approx(t["peak_frequency"], rel=1e-4)
    assert d["min_damping"] == pytest.approx(t["min_damping"], rel=1e-6)
    assert len(d["eigenvalues"]) == 10


def test_analyse_two_controller_set(capsys, all_cases):
    code, out, _ = run(capsys, "analyse", "eskom_2pss", "--controller", "thesis", "--json")
    d = json.loads(out)
    assert d["objective"] == pytest.approx(1017.4505, rel=1e-6)
    assert d["min_damping"] == pytest.approx(0.23417, rel=1e-4)


def test_analyse_text_table(capsys):
    code, out, _ = run(capsys, "analyse", "smib", "--controller", "sqp")
    assert code == 0
    assert "minimum damping" in out and "0.2717" in out and "3.21391" in out


def test_analyse_a_model_file_path(capsys, tmp_path):
    p = tmp_path / "my_system.json"
    shutil.copy(ho.cases.model_path("wscc_3m9b"), p)
    code, out, _ = run(capsys, "analyse", str(p), "--controller", "conventional", "--json")
    assert code == 0 and json.loads(out)["objective"] == pytest.approx(4.3898, rel=1e-4)


def test_analyse_unknown_controller_is_a_clean_error(capsys):
    code, _, err = run(capsys, "analyse", "smib", "--controller", "pbil")
    assert code == 2 and "has no controller 'pbil'" in err and "conventional, sqp" in err


def test_console_script_is_installed():
    exe = shutil.which("hinf-opt")
    if exe is None:
        pytest.skip("console script not on PATH (package not installed)")
    r = subprocess.run([exe, "cases"], capture_output=True, text=True, check=True)
    assert r.stdout.split()[0] == "smib"
    r = subprocess.run([sys.executable, "-m", "hinf_opt.cli", "cases"], capture_output=True,
                       text=True, check=True)
    assert r.stdout.split()[0] == "smib"


def test_help_says_what_a_case_name_and_a_path_are(capsys):
    for cmd in ("analyse", "tune"):
        with pytest.raises(SystemExit):
            main([cmd, "--help"])
        out = " ".join(capsys.readouterr().out.split())
        assert "ends in .json or contains a '/'" in out
        assert "never looked up in the working directory" in out
    with pytest.raises(SystemExit):
        main(["tune", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    for flag in ("--force", "--resume FILE", "--checkpoint-every SECONDS"):
        assert flag in out


def test_a_result_file_given_as_a_case_and_a_model_given_to_resume(capsys, tmp_path):
    r = tmp_path / "r.json"
    assert main(["tune", "smib", "--solver", "pbil", "--population", "6", "--generations", "2",
                 "--quiet", "--out", str(r)]) == 0
    capsys.readouterr()
    code, _, err = run(capsys, "analyse", str(r))
    assert code == 2 and "r.json: is a result file (format hinf_opt.result/1), not a model" in err
    m = ho.cases.model_path("smib")
    code, _, err = run(capsys, "tune", "--resume", str(m))
    assert code == 2 and "is a model file (format hinf_opt.model/1), not a result file" in err


def test_analyse_and_report_a_result_file(tmp_path, capsys):
    """`hinf-opt tune` -> `analyse CASE --controller RESULT.json` (the tuned controllers through
    the analysis path give the result's own objective) -> `report RESULT.json --out DIR`."""
    out = tmp_path / "r.json"
    assert main(["tune", "smib", "--solver", "ipopt", "--starts", "1", "--seed", "3",
                 "--processes", "1", "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    r = ho.Result.load(out)
    assert main(["analyse", "smib", "--controller", str(out), "--json"]) == 0
    a = json.loads(capsys.readouterr().out)
    assert a["objective"] == pytest.approx(r.objective, rel=1e-9)
    assert a["result"]["certified"] == r.certified
    assert main(["analyse", "wscc_3m9b", "--controller", str(out)]) == 2
    assert "tuned on case 'smib', not 'wscc_3m9b'" in capsys.readouterr().err
    rep = tmp_path / "rep"
    assert main(["report", str(out), "--out", str(rep), "--no-figures"]) == 0
    md = (rep / "report.md").read_text()
    assert "ipopt" in md and "thesis sqp" in md
    assert (rep / "report.html").exists()


def test_bench_is_a_sub_command(tmp_path, capsys):
    """`hinf-opt bench` is wired into the main parser, and bad solver names are one-line
    errors."""
    from hinf_opt.bench import cli as bench_cli
    from hinf_opt.cli import build_parser

    args = build_parser().parse_args(["bench", "--quick", "--out", str(tmp_path)])
    assert args.func is bench_cli.run and args.quick
    code, _, err = run(capsys, "bench", "--problems", "smib/thesis", "--solvers", "sqp",
                       "--out", str(tmp_path / "x"))
    assert code == 2 and "unknown solver" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_bench_report_only_of_a_plan_with_no_runs_is_a_clear_error(tmp_path, capsys):
    """`--report-only` on a runs file that holds none of the plan's runs (a quick run's
    folder reported without --quick) says so in one line and writes nothing; with the run's
    own options it reports."""
    from hinf_opt.bench.runner import plan, sweep

    out = tmp_path / "b"
    sweep(plan(["smib/thesis"], "pbil", 1, budget=40), out, progress=False)
    before = sorted(p.name for p in out.iterdir())
    code, _, err = run(capsys, "bench", "--out", str(out), "--report-only")
    assert code == 2 and "holds no run of this plan (1 runs of other plans)" in err
    assert "Traceback" not in err and sorted(p.name for p in out.iterdir()) == before
    code, _, err = run(capsys, "bench", "--problems", "smib/thesis", "--solvers", "pbil",
                       "--seeds", "1", "--budget", "40", "--out", str(out), "--report-only")
    assert code == 0 and (out / "report.md").exists()
