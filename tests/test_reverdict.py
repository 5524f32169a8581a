"""``hinf-opt bench --reverdict``: the verdicts of stored runs recomputed from their designs.

Two records as the committed full benchmark held them (ch3_siso/thesis, PBIL and DE at seed
0: stable designs stored as infeasible with no exact norm), one IPOPT record whose status
claimed feasibility for a design the verdict finds infeasible (a random ch. 3 design: its
closed loop has a pole at +14.8),
and a failed run.  After the re-verdict: the stable designs are feasible with the exact norm
of python-control's closed loop (tests/independent.py), the status no longer claims
feasibility, everything the optimiser produced is as it was, the old values are kept under
"reverdict", and a second pass changes nothing.
"""

import json

import control
import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt.cli import main
from independent import closed_loop, hinf_reference
from test_verdicts_stiff import _ch3_designs, _gzp_tf


def _records():
    designs = dict(_ch3_designs())
    base = {"problem": "ch3_siso/thesis", "family": "thesis", "seed": 0, "n_params": 16,
            "budget": 400, "evaluations": 400, "trace": [[30, 3.1], [300, 2.5]],
            "wall_time_s": 1.0, "build_time_s": 0.5, "host_pid": 1}
    recs = []
    for solver in ("pbil", "de"):
        recs.append({**base, "solver": solver, "objective": 2.0, "feasible": False,
                     "certified": False, "hinf_exact": None, "min_damping": 0.2,
                     "violation": 0.0, "status": "budget", "theta": designs[solver]})
    unstable = [318.481, 80.936, 12.292, 4.958, 243.981, 273.827, 12.133, 10.942, 10.872,
                14.026, 244.756, 0.822, 257.221, 10.076, 14.593, 2.635]  # a random design
    recs.append({**base, "solver": "ipopt", "objective": 2.0, "feasible": True,
                 "certified": True, "hinf_exact": 2.0, "min_damping": 0.2, "violation": 0.0,
                 "status": "feasible_stalled", "theta": unstable})
    recs.append({**base, "solver": "cmaes", "objective": None, "feasible": False,
                 "certified": False, "hinf_exact": None, "min_damping": None,
                 "violation": None, "status": "error", "error": "boom", "trace": []})
    return recs


def test_reverdict_recomputes_the_stored_verdicts(tmp_path, capsys):
    out = tmp_path / "bench"
    out.mkdir()
    recs = _records()
    (out / "runs.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    assert main(["bench", "--out", str(out), "--budget", "400", "--reverdict",
                 "--no-report"]) == 0
    err = capsys.readouterr().err
    assert "re-verdict: 3 of 4 runs recomputed, 3 changed" in err
    new = [json.loads(ln) for ln in (out / "runs.jsonl").read_text().splitlines()]
    assert len(new) == 4
    prob = ho.cases.load("ch3_siso").problem("thesis")
    t = prob.objective_terms[0]
    gp = prob.plants[prob.model_names[0]]
    for old, r in zip(recs[:2], new[:2]):
        T = closed_loop(gp, prob.loops, [_gzp_tf(old["theta"])], t.inputs, t.outputs)
        ref, _ = hinf_reference(T)
        assert r["feasible"] and r["certified"]
        assert r["hinf_exact"] == pytest.approx(ref, rel=1e-6)
        assert r["reverdict"]["feasible"] is False and r["reverdict"]["hinf_exact"] is None
        for k in ("theta", "trace", "evaluations", "status", "wall_time_s", "seed"):
            assert r[k] == old[k]
    bad = new[2]
    T = closed_loop(gp, prob.loops, [_gzp_tf(recs[2]["theta"])], t.inputs, t.outputs)
    assert np.max(control.poles(T).real) > 0
    assert not bad["feasible"] and bad["hinf_exact"] is None and bad["status"] == "infeasible"
    assert bad["reverdict"]["status"] == "feasible_stalled"
    assert new[3] == recs[3]  # a failed run has no design to judge
    # idempotent
    assert main(["bench", "--out", str(out), "--budget", "400", "--reverdict",
                 "--no-report"]) == 0
    assert "3 of 4 runs recomputed, 0 changed" in capsys.readouterr().err
    assert [json.loads(ln) for ln in (out / "runs.jsonl").read_text().splitlines()] == new


def test_reverdict_refuses_what_is_not_a_runs_file(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / ".hinf_opt_bench").write_text("x\n")
    (out / "runs.jsonl").write_text("my notes\n")
    assert main(["bench", "--out", str(out), "--budget", "400", "--reverdict",
                 "--no-report"]) == 2
    assert "not the marker hinf-opt bench writes" in capsys.readouterr().err
    assert (out / "runs.jsonl").read_text() == "my notes\n"
    from hinf_opt.bench.runner import _MARKER_TEXT

    (out / ".hinf_opt_bench").write_bytes(_MARKER_TEXT)  # our folder, but not our runs file
    assert main(["bench", "--out", str(out), "--budget", "400", "--reverdict",
                 "--no-report"]) == 2
    assert "not written by hinf-opt bench" in capsys.readouterr().err
    assert (out / "runs.jsonl").read_text() == "my notes\n"
