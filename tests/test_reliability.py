"""Nothing a user owns is overwritten, no run is lost, bad settings get a clear error.

Each test is named after the finding it covers (the attack that broke the old code)."""

import json
import os
import select
import signal
import stat
import subprocess
import sys
import time

import numpy as np
import pytest

import hinf_opt as ho
from hinf_opt import interrupts
from hinf_opt.io import files, safeio
from hinf_opt.cli import main
from hinf_opt.verify.result import Result
from hinf_opt.solvers import CMAES, PBIL, DifferentialEvolution, IpoptMultistart
from hinf_opt.solvers.pbil import BinaryEncoding, run_pbil

QUICK = ["--solver", "pbil", "--population", "6", "--generations", "3", "--quiet"]
ENV = {**os.environ, "HINF_OPT_THREADS": "1", "PYTHONUNBUFFERED": "1"}


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def tune_cmd(*argv):
    return [sys.executable, "-m", "hinf_opt.cli", "tune", *[str(a) for a in argv]]


def strip_timing(d):
    """A result without what depends on the clock (wall time, per-start seconds)."""
    d = json.loads(json.dumps(d))
    d.pop("wall_time_s", None)
    for h in d.get("history", []):
        h.pop("seconds", None)
    return d


def wait_for(pred, timeout=60.0, proc=None):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = pred()
        if v:
            return v
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the run ended (rc {proc.returncode}) before it was "
                                 f"interrupted: {proc.stderr.read() if proc.stderr else ''}")
        time.sleep(0.05)
    raise AssertionError("timed out")


def reseal(d):
    """Recompute the checkpoint digest of an edited result dict (what `hinf-opt tune` seals)."""
    from hinf_opt.cli.tune import checkpoint_digest

    if isinstance(d.get("checkpoint"), dict) and isinstance(d.get("settings"), dict):
        d["checkpoint"]["sha256"] = checkpoint_digest(d["checkpoint"], d["settings"])
    return d


def read_status(path):
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return d


@pytest.fixture(scope="module")
def smib_problem():
    return ho.cases.load("smib").problem("thesis")


@pytest.fixture(scope="module")
def wscc():
    return ho.cases.load("wscc_3m9b").problem("constrained")


# ===== 1. safe output ============================================================================

def test_out_naming_the_input_model_file_is_refused_even_with_force(capsys, tmp_path):
    model = tmp_path / "m.json"
    model.write_bytes(ho.cases.model_path("smib").read_bytes())
    before = model.read_bytes()
    for extra in ([], ["--force"]):
        code, out, err = run(capsys, "tune", model, *QUICK, "--out", model, *extra)
        assert code == 2 and "is the input model file" in err and "never overwritten" in err
        assert out == "" and model.read_bytes() == before
    # the shipped model of a case given by name is protected too
    shipped = ho.cases.model_path("smib")
    code, _, err = run(capsys, "tune", "smib", *QUICK, "--out", shipped, "--force")
    assert code == 2 and "input model file" in err


def test_out_naming_an_unrelated_text_file_is_refused_without_force(capsys, tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n")
    code, out, err = run(capsys, "tune", "smib", *QUICK, "--out", notes)
    assert code == 2 and out == "" and notes.read_text() == "my notes\n"
    assert "not a hinf-opt result file" in err and "--force" in err
    code, out, _ = run(capsys, "tune", "smib", *QUICK, "--out", notes, "--force")
    assert code == 0 and json.loads(notes.read_text())["format"] == "hinf_opt.result/1"
    # a result of ours is replaced without --force (it is what --out is for)
    code, _, _ = run(capsys, "tune", "smib", *QUICK, "--seed", "3", "--out", notes)
    assert code == 0 and json.loads(notes.read_text())["seed"] == 3


@pytest.mark.parametrize("kind", ["fifo", "char_device", "folder", "symlink"])
def test_out_that_is_not_a_regular_file_is_refused_before_the_run(capsys, tmp_path, kind):
    target = tmp_path / "target"
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "char_device":  # what `--out /dev/full` as root replaced by a regular file
        if os.geteuid() != 0:
            pytest.skip("making a device node needs root")
        os.mknod(target, stat.S_IFCHR | 0o600, os.makedev(1, 7))  # a copy of /dev/full
    elif kind == "folder":
        target.mkdir()
    else:
        (tmp_path / "real.json").write_text("{}")
        target.symlink_to(tmp_path / "real.json")
    mode = os.lstat(target).st_mode
    code, out, err = run(capsys, "tune", "smib", *QUICK, "--out", target, "--force")
    assert code == 2 and out == "" and "hinf-opt: error: output" in err
    assert os.lstat(target).st_mode == mode  # still the fifo / device / folder / link
    if kind == "symlink":
        assert (tmp_path / "real.json").read_text() == "{}"


def test_out_in_a_folder_that_cannot_be_written_fails_before_the_run(capsys, tmp_path,
                                                                   monkeypatch):
    from hinf_opt.solvers import pbil

    started = []  # the run must not start at all (it would take minutes)
    monkeypatch.setattr(pbil.PBIL, "solve", lambda self, *a, **k: started.append(1))
    for bad, needle in (("/proc/r.json", "cannot create a file in /proc"),
                        (tmp_path / "no_such_dir" / "r.json", "does not exist")):
        code, out, err = run(capsys, "tune", "smib", "--solver", "pbil", "--generations",
                             "100000", "--quiet", "--out", bad)
        assert code == 2 and needle in err and out == ""
    assert started == []


def test_temporary_file_is_unique_and_a_planted_symlink_is_never_followed(tmp_path, monkeypatch,
                                                                          smib_problem):
    victim = tmp_path / "victim.txt"
    victim.write_text("victim\n")
    out = tmp_path / "o.json"
    # the old fixed name <out>.tmp: planted link is not used at all
    (tmp_path / "o.json.tmp").symlink_to(victim)
    r = PBIL(population=6, generations=2, seed=0, progress=False).solve(smib_problem)
    r.save(out)
    assert victim.read_text() == "victim\n" and not out.is_symlink()
    assert Result.load(out).theta == r.theta
    # even when an attacker guesses the random name, O_EXCL | O_NOFOLLOW refuses it and a
    # fresh name is drawn
    names = iter(["guessed", "guessed", "fresh"])
    monkeypatch.setattr(files.secrets, "token_hex", lambda n: next(names))
    (tmp_path / ".o.json.guessed.tmp").symlink_to(victim)
    r.save(out)
    assert victim.read_text() == "victim\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".o.json.guessed.tmp", "o.json",
                                                          "o.json.tmp", "victim.txt"]


@pytest.mark.slow  # (quick tier under 2 minutes)
def test_two_concurrent_runs_on_one_out_the_second_is_refused(capsys, tmp_path):
    out = tmp_path / "c.json"
    p = subprocess.Popen(tune_cmd("smib", "--solver", "pbil", "--generations", "100000",
                                  "--quiet", "--out", out, "--checkpoint-every", "0.05"),
                         env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: (read_status(out) or {}).get("status") == "running", proc=p)
        code, _, err = run(capsys, "tune", "smib", *QUICK, "--out", out)
        assert code == 2 and "being written by another hinf-opt run" in err
        code, _, err = run(capsys, "tune", "smib", *QUICK, "--out", out, "--force")
        assert code == 2 and "being written by another hinf-opt run" in err
        with pytest.raises(safeio.OutputError, match="another hinf-opt run"):
            Result.load(out).save(out)
        # nor can the running run be resumed elsewhere (or in place) meanwhile
        code, _, err = run(capsys, "tune", "--resume", out, "--out", tmp_path / "other.json")
        assert code == 2 and "still going on" in err
        code, _, err = run(capsys, "tune", "--resume", out)
        assert code == 2 and "being written by another hinf-opt run" in err
    finally:
        p.send_signal(signal.SIGTERM)
        _communicate(p, 60)
    assert p.returncode == 128 + signal.SIGTERM
    d = json.loads(out.read_text())
    assert d["status"] == "interrupted" and d["solver"] == "pbil"  # the first run's, kept
    assert not (tmp_path / "c.json.lock").exists() and not (tmp_path / "other.json").exists()


def test_result_is_not_lost_when_the_final_write_fails(capsys, tmp_path, monkeypatch):
    out = tmp_path / "r.json"

    def full_disk(*a, **k):
        raise safeio.OutputError(f"output {out}: writing failed (No space left on device)")

    monkeypatch.setattr(safeio, "atomic_write_text", full_disk)
    code, stdout, err = run(capsys, "tune", "smib", *QUICK, "--out", out)
    assert code == 2 and "could not be saved" in err and "No space left" in err
    back = Result.from_dict(json.loads(stdout))
    assert back.solver == "pbil" and back.evaluations == 18 and not out.exists()


def test_result_file_carries_the_format_marker_and_the_schema_accepts_new_fields(tmp_path,
                                                                              smib_problem):
    r = PBIL(population=6, generations=2, seed=0, progress=False).solve(smib_problem)
    d = r.to_dict()
    assert d["format"] == "hinf_opt.result/1" and d["checkpoint"] is None
    d["certified"] = True  # a field the lead adds later: accepted
    d["models"] = ["light", "heavy"]
    assert Result.from_dict(d).theta == r.theta
    assert safeio.read_our_result(r.save(tmp_path / "r.json"))["format"] == "hinf_opt.result/1"


# ===== 2. interruption and resume ==================================================================

def _communicate(proc, timeout):
    """``proc.communicate(timeout)``; on a timeout the process is killed (no run is left
    behind by a failed test) and the timeout raised."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        raise


def _interrupt_when(path, pred, proc, sig):
    try:
        wait_for(lambda: pred(read_status(path) or {}), proc=proc)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:  # a failed test leaves no run behind
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    return out, err


@pytest.mark.slow  # quick tier under 2 minutes: moved to the slow tier
def test_sigterm_mid_run_then_resume_gives_the_identical_result(tmp_path, capsys):
    """SIGTERM to a `hinf-opt tune` subprocess mid-run: a valid result file marked interrupted
    with the best so far and the history; --resume continues it to the result of an
    uninterrupted run with the same seed, bit for bit (wall time aside)."""
    args = ["smib", "--solver", "pbil", "--population", "20", "--generations", "600",
            "--seed", "7", "--quiet"]
    out = tmp_path / "run.json"
    p = subprocess.Popen(tune_cmd(*args, "--out", out, "--checkpoint-every", "0.05"), env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = _interrupt_when(out, lambda d: d.get("status") == "running" and
                             d["checkpoint"]["core"]["generation"] >= 20, p, signal.SIGTERM)
    assert p.returncode == 128 + signal.SIGTERM, err
    assert "Traceback" not in err
    part = Result.load(out)
    n = part.checkpoint["core"]["generation"]
    assert part.status == "interrupted" and 20 <= n < 600
    assert len(part.history) == n and part.evaluations == 20 * n
    assert part.objective == min(h["best_ever_objective"] for h in part.history
                                 if h["best_ever_violation"] <= 0)
    resumed = subprocess.run(tune_cmd("--resume", out, "--quiet"), env=ENV,
                             capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    ref = tmp_path / "ref.json"
    code, _, _ = run(capsys, "tune", *args, "--out", ref)
    assert code == 0
    a, b = json.loads(out.read_text()), json.loads(ref.read_text())
    assert a["status"] == "budget" and a["checkpoint"] is None
    assert strip_timing(a) == strip_timing(b)


@pytest.mark.parametrize("sig", [signal.SIGINT,
                                 pytest.param(signal.SIGHUP, marks=pytest.mark.slow)],
                         ids=["SIGINT", "SIGHUP"])
def test_sigint_mid_run_gives_an_interrupted_result_with_the_best_so_far(tmp_path, sig):
    """The run's process starts with the signal at its default action, whatever pytest
    inherited: under ``nohup`` SIGHUP is ignored, and a run rightly leaves it so (it then
    goes on; `interrupts.handling` installs no handler for an ignored signal)."""
    out = tmp_path / "run.json"
    p = subprocess.Popen(tune_cmd("smib", "--solver", "pbil", "--generations", "100000",
                                  "--quiet", "--out", out, "--checkpoint-every", "0.05"),
                         env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=lambda: signal.signal(sig, signal.SIG_DFL))
    _, err = _interrupt_when(out, lambda d: d.get("status") == "running", p, sig)
    assert p.returncode == 128 + sig and "Traceback" not in err
    r = Result.load(out)
    assert r.status == "interrupted" and np.isfinite(r.objective) and r.feasible
    assert r.checkpoint["kind"] == "pbil" and len(r.history) == r.evaluations // 30


def test_resume_refuses_a_finished_run_a_changed_model_and_conflicting_settings(
        capsys, tmp_path, interrupted_run):
    out = tmp_path / "r.json"
    assert run(capsys, "tune", "smib", *QUICK, "--out", out)[0] == 0
    code, _, err = run(capsys, "tune", "--resume", out)
    assert code == 2 and "holds no resumable run (status 'budget'" in err
    f = tmp_path / "unfinished.json"
    f.write_text(json.dumps(interrupted_run))
    code, _, err = run(capsys, "tune", "--resume", f, "--seed", "5")
    assert code == 2 and "argument --seed: 5 differs from the run" in err
    code, _, err = run(capsys, "tune", "--resume", f, "--solver", "de")
    assert code == 2 and "argument --solver: de differs from the run" in err
    # a fresh run does not silently replace an unfinished one
    code, _, err = run(capsys, "tune", "smib", *QUICK, "--out", f)
    assert code == 2 and "holds an unfinished run" in err and "--resume" in err
    # the model file changed since the run started
    model = tmp_path / "m.json"
    model.write_text(ho.cases.model_path("smib").read_text() + "\n")
    d = json.loads(json.dumps(interrupted_run))
    d["checkpoint"]["cli"]["case"] = str(model)
    reseal(d)  # as if the checkpoint had been written so: the model check itself is tested
    f.write_text(json.dumps(d))
    code, _, err = run(capsys, "tune", "--resume", f)
    assert code == 2 and "changed since the run started" in err
    assert json.loads(f.read_text()) == d


def test_ctrl_c_during_a_serial_multistart_ends_it_and_is_not_reported_as_a_failed_start(
        wscc, monkeypatch):
    """Before: the KeyboardInterrupt raised inside a CasADi callback became IPOPT's
    NonIpopt_Exception_Thrown, the start was reported as failed and the run went on.

    Driven by events, not a clock: after start 2 has finished (the multistart's checkpoint
    callback), a real SIGINT (as Ctrl+C sends it) is delivered from inside the third call of
    the NLP's mode-constraint callback, i.e. inside IPOPT, during start 3."""
    from hinf_opt.compile.modes import ModeRows

    k = 2
    state = {"finished": 0, "calls": 0, "sent": False}
    eval_rows = ModeRows.eval

    def eval_then_interrupt(self, arg):
        if state["finished"] == k and not state["sent"]:
            state["calls"] += 1
            if state["calls"] == 3:
                state["sent"] = True
                os.kill(os.getpid(), signal.SIGINT)
        return eval_rows(self, arg)

    def finished(build):
        state["finished"] += 1

    monkeypatch.setattr(ModeRows, "eval", eval_then_interrupt)
    ms = IpoptMultistart(starts=30, seed=0, processes=1)
    with interrupts.handling():
        r = ms.solve(wscc, checkpoint=finished)
    assert state["sent"] and state["finished"] == k  # the signal came during start k + 1
    assert r.status == "interrupted" and r.extra["stop_reason"] == "interrupted"
    assert len(r.history) == k and [h["start"] for h in r.history] == list(range(k))
    assert not any(h["ipopt_status"] == "NonIpopt_Exception_Thrown" for h in r.history)
    assert r.checkpoint["kind"] == "ipopt" and len(r.checkpoint["outcomes"]) == k


def test_ipopt_resume_skips_the_finished_starts_and_gives_the_same_result(smib_problem):
    ms = IpoptMultistart(starts=3, seed=2, processes=1, max_iter=40)
    full = ms.solve(smib_problem)
    U0 = ms.start_points(smib_problem)
    ck = {"kind": "ipopt", "phase": "starts", "U0": U0.tolist(),
          "outcomes": json.loads(json.dumps(full.history[:2]))}
    ran = []
    resumed = ms.solve(smib_problem, resume=ck, checkpoint=lambda build: ran.append(1))
    assert len(ran) == 2  # only starts 2 and 3 ran again
    assert strip_timing(resumed.to_dict()) == strip_timing(full.to_dict())
    with pytest.raises(ho.ModelError, match="start points are not this run's"):
        IpoptMultistart(starts=3, seed=3, processes=1).solve(smib_problem, resume=ck)


@pytest.mark.parametrize("cfg", [
    dict(population=12, generations=25, seed=3),
    dict(population=12, generations=30, seed=4, restarts=2),
    dict(population=10, generations=30, seed=5, restarts=3, restart_patience=4,
         restart_keep_elite=True, elitism=True, n_best=2, negative_learning_rate=0.05),
    dict(population=10, generations=20, seed=6, restarts=1, restart_entropy=0.6, gray=True),
], ids=["plain", "fixed_restarts", "patience_elitism", "entropy_gray"])
def test_pbil_interrupted_at_any_generation_resumes_bit_for_bit(wscc, cfg):
    full = PBIL(progress=False, **cfg).solve(wscc)
    for stop_at in (1, cfg["generations"] // 2, cfg["generations"] - 1):
        def cb(info, k=stop_at):
            if info.generation == k:
                raise KeyboardInterrupt

        part = PBIL(progress=False, callback=cb, **cfg).solve(wscc)
        assert part.status == "interrupted" and len(part.history) == stop_at
        ck = Result.from_dict(json.loads(part.to_json())).checkpoint  # through JSON
        resumed = PBIL(progress=False, **cfg).solve(wscc, resume=ck)
        assert strip_timing(resumed.to_dict()) == strip_timing(full.to_dict())


def test_pbil_generation_loop_is_run_pbil_exactly(wscc):
    """PBIL.solve and run_pbil drive their core with the one loop (pbil.drive;
    the solver adds checkpoints between generations and the problem's batch evaluation): the
    same run, restarts included."""
    cfg = dict(population=10, generations=30, seed=9, restarts=2, elitism=True)
    r = PBIL(progress=False, **cfg).solve(wscc)
    p = wscc.n_params

    def evaluate(U):
        e = wscc.evaluate_unit_batch(U)
        return e["objective"], e["violation"], {"damping": e["min_damping"]}

    ref = run_pbil(evaluate, BinaryEncoding(np.zeros(p), np.ones(p), 22), 30, 10, seed=9,
                   restarts=2, elitism=True, learning_rate=0.1, mutation_prob=0.02,
                   mutation_shift=0.05)
    assert r.theta == wscc.from_unit(ref.x).tolist()
    assert [h["best_ever_objective"] for h in r.history] == ref.history["best_ever_objective"]
    assert r.extra["restarts"] == ref.restarts == 2


@pytest.mark.slow
def test_pbil_ipopt_interrupted_during_the_polish_keeps_the_search_and_resumes(tmp_path, capsys):
    args = ["wscc_3m9b", "--solver", "pbil+ipopt", "--population", "20", "--generations", "20",
            "--polish", "4", "--polish-starts", "2", "--processes", "1", "--quiet"]
    out = tmp_path / "run.json"
    p = subprocess.Popen(tune_cmd(*args, "--out", out, "--checkpoint-every", "0.01"), env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = _interrupt_when(out, lambda d: d.get("status") == "running" and
                             d["checkpoint"]["phase"] == "polish", p, signal.SIGTERM)
    part = Result.load(out)
    if part.status != "interrupted":
        pytest.skip("the polish ended before the signal arrived")  # (not seen in practice)
    assert part.checkpoint["phase"] == "polish" and len(part.history) == 20
    # the polish's two groups: x0 + 2 starts on the problem, then the 4 candidates
    pol = part.checkpoint["polish"]
    assert pol["kind"] == "pbil_polish" and pol["group"] == len(pol["done"]) in (0, 1)
    running = len((pol["running"] or {}).get("outcomes", []))
    assert 1 <= 3 * pol["group"] + running < 7
    resumed = subprocess.run(tune_cmd("--resume", out, "--quiet"), env=ENV,
                             capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    ref = tmp_path / "ref.json"
    assert run(capsys, "tune", *args, "--out", ref)[0] == 0
    assert strip_timing(json.loads(out.read_text())) == strip_timing(json.loads(ref.read_text()))


@pytest.mark.slow
def test_multistart_sigterm_with_worker_processes_then_resume_is_identical(tmp_path, capsys):
    args = ["wscc_3m9b", "--starts", "7", "--processes", "2", "--quiet"]
    out = tmp_path / "run.json"
    p = subprocess.Popen(tune_cmd(*args, "--out", out, "--checkpoint-every", "0.01"), env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _, err = _interrupt_when(out, lambda d: d.get("status") == "running", p, signal.SIGTERM)
    assert p.returncode == 128 + signal.SIGTERM
    assert "Traceback" not in err and "BrokenPipeError" not in err
    part = Result.load(out)
    assert part.status == "interrupted" and 1 <= len(part.history) < 8
    resumed = subprocess.run(tune_cmd("--resume", out, "--quiet"), env=ENV,
                             capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    ref = tmp_path / "ref.json"
    assert run(capsys, "tune", *args, "--out", ref)[0] == 0
    assert strip_timing(json.loads(out.read_text())) == strip_timing(json.loads(ref.read_text()))


def _wait_ended(fds, timeout):
    """Those of the pidfds ``fds`` whose process ended within ``timeout`` seconds: `select`
    wakes at each end (an event, not a pause; the timeout is only a deadline)."""
    ended, left = set(), set(fds)
    deadline = time.monotonic() + timeout
    while left:
        rest = deadline - time.monotonic()
        if rest <= 0:
            break
        ready, _, _ = select.select(list(left), [], [], rest)
        ended |= set(ready)
        left -= set(ready)
    return ended


def _children(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except OSError:
        return []


@pytest.mark.slow
def test_a_killed_worker_ends_the_multistart_with_a_clear_error_instead_of_a_hang(tmp_path):
    out = tmp_path / "run.json"
    p = subprocess.Popen(tune_cmd("wscc_3m9b", "--starts", "9", "--processes", "2", "--quiet",
                                  "--out", out, "--checkpoint-every", "0.01"), env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: (read_status(out) or {}).get("status") == "running", proc=p)
    workers = wait_for(lambda: _children(p.pid), proc=p)
    os.kill(workers[0], signal.SIGKILL)
    _, err = _communicate(p, 120)  # the old Pool.imap_unordered waited forever here
    assert p.returncode == 2 and "a worker process died" in err and "--resume" in err
    r = Result.load(out)
    assert r.status == "interrupted" and r.extra["stop_reason"] == "worker_died"
    assert len(r.checkpoint["outcomes"]) >= 1


@pytest.mark.slow
def test_killing_the_parent_leaves_no_workers_and_no_broken_pipe_tracebacks(tmp_path):
    out = tmp_path / "run.json"
    p = subprocess.Popen(tune_cmd("wscc_3m9b", "--starts", "9", "--processes", "2", "--quiet",
                                  "--out", out, "--checkpoint-every", "0.01"), env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: (read_status(out) or {}).get("status") == "running", proc=p)
    workers = wait_for(lambda: _children(p.pid), proc=p)
    fds = [os.pidfd_open(w) for w in workers]  # readable once the process has ended
    try:
        p.kill()
        _, err = _communicate(p, 60)
        ended = _wait_ended(fds, 60)
        alive = [w for w, fd in zip(workers, fds) if fd not in ended]
    finally:
        for fd in fds:
            os.close(fd)
    assert alive == [] and "BrokenPipeError" not in err and "Traceback" not in err
    # the periodic checkpoint survives the crash and the run resumes from it
    assert Result.load(out).status == "running"
    r = subprocess.run(tune_cmd("--resume", out, "--quiet"), env=ENV, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0 and Result.load(out).status.startswith(("feasible", "success"))


# ===== 3. budgets ===================================================================================

@pytest.mark.parametrize("flag,value,expected", [
    ("--population", "0", "an integer >= 2"), ("--population", "1", "an integer >= 2"),
    ("--generations", "0", "an integer >= 1"), ("--evaluations", "0", "an integer >= 1"),
    ("--evaluations", "-5", "an integer >= 1"), ("--starts", "-1", "an integer >= 0"),
    ("--polish", "-1", "an integer >= 0"), ("--processes", "0", "an integer >= 1"),
    ("--seed", "-1", "an integer >= 0"), ("--generations", "2.5", "an integer >= 1"),
    ("--min-damping", "nan", "a damping ratio in [0, 1)"),
    ("--min-damping", "1.5", "a damping ratio in [0, 1)"),
    ("--checkpoint-every", "0", "a number of seconds > 0"),
])
def test_cli_budgets_must_be_positive(capsys, tmp_path, flag, value, expected):
    with pytest.raises(SystemExit) as exc:
        main(["tune", "smib", flag, value, "--out", str(tmp_path / "r.json")])
    err = capsys.readouterr().err
    assert exc.value.code == 2
    assert f"argument {flag}: expected {expected}, got '{value}'" in err
    assert not (tmp_path / "r.json").exists()


def test_cli_settings_record_what_ran_and_foreign_options_are_refused(capsys, tmp_path):
    out = tmp_path / "r.json"
    code, _, _ = run(capsys, "tune", "smib", "--solver", "de", "--evaluations", "160",
                     "--quiet", "--out", out)
    r = Result.load(out)
    assert code == 0 and r.settings["solver"]["evaluations"] == 160 and r.evaluations <= 160
    # a budget below one generation is refused, not silently exceeded (DE) or skipped (CMA-ES)
    code, _, err = run(capsys, "tune", "smib", "--solver", "de", "--evaluations", "40",
                       "--quiet", "--out", out)
    assert code == 2 and "evaluations: expected an integer >= 2 x popsize" in err
    code, _, err = run(capsys, "tune", "smib", "--solver", "cmaes", "--evaluations", "5",
                       "--quiet", "--out", out)
    assert code == 2 and "evaluations: expected an integer >= the population" in err
    code, _, err = run(capsys, "tune", "smib", "--solver", "pbil", "--starts", "5", "--out", out)
    assert code == 2 and "argument --starts: not used by --solver pbil" in err
    code, _, err = run(capsys, "tune", "smib", "--generations", "5", "--out", out)
    assert code == 2 and "argument --generations: not used by --solver ipopt" in err


@pytest.mark.parametrize("make,name,expected,got", [
    (lambda: PBIL(population=0), "population", "an integer >= 2", "0"),
    (lambda: PBIL(generations=0), "generations", "an integer >= 1", "0"),
    (lambda: PBIL(generations=2.5), "generations", "an integer >= 1", "2.5"),
    (lambda: PBIL(polish=-1), "polish", "an integer >= 0", "-1"),
    (lambda: PBIL(learning_rate=0), "learning_rate", "a number in (0, 1]", "0"),
    (lambda: PBIL(n_best=40), "n_best", "an integer <= population (30)", "40"),
    (lambda: PBIL(policy="best"), "policy", "one of", "'best'"),
    (lambda: IpoptMultistart(starts=-1), "starts", "an integer >= 0", "-1"),
    (lambda: IpoptMultistart(processes=0), "processes", "an integer >= 1 or None", "0"),
    (lambda: IpoptMultistart(polish=-1), "polish", "an integer >= 0", "-1"),
    (lambda: IpoptMultistart(max_iter=0), "max_iter", "an integer >= 1", "0"),
    (lambda: IpoptMultistart(sampler="grid"), "sampler", "one of 'sobol', 'lhs'", "'grid'"),
    (lambda: IpoptMultistart(starts=True), "starts", "an integer >= 0", "True"),
    (lambda: CMAES(evaluations=0), "evaluations", "an integer >= 1", "0"),
    (lambda: CMAES(sigma0=-1), "sigma0", "a number > 0", "-1"),
    (lambda: CMAES(population=1), "population", "an integer >= 2 or None", "1"),
    (lambda: DifferentialEvolution(evaluations=-5), "evaluations", "an integer >= 1", "-5"),
    (lambda: DifferentialEvolution(popsize=0), "popsize", "an integer >= 1", "0"),
])
def test_solver_constructors_reject_bad_budgets(make, name, expected, got):
    with pytest.raises(ho.ModelError) as exc:
        make()
    msg = str(exc.value)
    assert msg.startswith(f"{name}: expected {expected}") and msg.endswith(f"got {got}"), msg


# ===== 5. the command line ===========================================================================

def test_analyse_controller_naming_a_missing_result_file_is_a_clear_error(capsys, tmp_path):
    code, out, err = run(capsys, "analyse", "smib", "--controller", tmp_path / "r.json")
    assert code == 2 and out == ""
    assert "r.json: no such result file" in err and err.count("\n") == 1


@pytest.mark.parametrize("exc", [ho.ModelError("bad model", field="plant"),
                                 OSError(5, "Input/output error"),
                                 json.JSONDecodeError("Expecting value", "x", 0),
                                 ValueError("a bad value\nover two lines")])
def test_input_errors_reaching_main_print_one_line_and_exit_2(capsys, monkeypatch, exc):
    def boom(name):
        raise exc

    monkeypatch.setattr(ho.cases, "load_with_digest", boom)  # what `analyse` reads the case with
    code, out, err = run(capsys, "analyse", "smib")
    assert code == 2 and out == "" and err.startswith("hinf-opt: error: ")
    assert err.count("\n") == 1 and "Traceback" not in err


def test_a_genuine_bug_still_shows_its_traceback(monkeypatch):
    def bug(name):
        return None.plant  # AttributeError: a bug, not bad input

    monkeypatch.setattr(ho.cases, "load_with_digest", bug)
    with pytest.raises(AttributeError):
        main(["analyse", "smib"])


def test_a_closed_stdout_pipe_is_quiet():
    p = subprocess.Popen([sys.executable, "-m", "hinf_opt.cli", "cases"], env=ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()  # the reader is gone before anything is written (`| head -0`)
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipeError" not in err


# ===== attacks beyond the tester's findings ========================================================

def test_out_ending_in_a_separator_or_naming_a_folder_is_refused(capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for bad in ("newdir/", ".", "..", "sub/.."):
        code, _, err = run(capsys, "tune", "smib", *QUICK, "--out", bad)
        assert code == 2 and "names a folder" in err, err
    assert sorted(os.listdir(tmp_path)) == []  # before: `--out newdir/` wrote a file "newdir"


def test_an_empty_variant_is_refused_instead_of_silently_using_the_default(capsys, tmp_path):
    with pytest.raises(SystemExit):
        main(["tune", "smib", "--variant", "", "--out", str(tmp_path / "r.json")])
    assert "argument --variant: expected a variant name, got ''" in capsys.readouterr().err


def test_a_budget_too_large_for_memory_is_one_line(capsys, tmp_path):
    code, _, err = run(capsys, "tune", "smib", "--solver", "pbil", "--population", "10**9"
                       .replace("10**9", "1000000000"), "--generations", "1", "--quiet",
                       "--out", tmp_path / "r.json")
    assert code == 2 and err.startswith("hinf-opt: error: out of memory") and \
        err.count("\n") == 1


@pytest.fixture(scope="module")
def interrupted_run(tmp_path_factory):
    """A real interrupted `hinf-opt tune` file (SIGTERM), to tamper with."""
    out = tmp_path_factory.mktemp("interrupted") / "run.json"
    p = subprocess.Popen(tune_cmd("smib", "--solver", "pbil", "--generations", "100000",
                                  "--quiet", "--out", out, "--checkpoint-every", "0.05"),
                         env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _interrupt_when(out, lambda d: d.get("status") == "running", p, signal.SIGTERM)
    return json.loads(out.read_text())


@pytest.mark.parametrize("edit,needle", [
    (lambda c: c["core"].__setitem__("probability", [0.5] * 3),
     "field 'checkpoint': damaged checkpoint"),
    (lambda c: c["core"]["rng"].__setitem__("bit_generator", "os.system"),
     "field 'checkpoint.core.rng.bit_generator': expected"),
    (lambda c: c.pop("core"), "field 'checkpoint.core': missing"),
    (lambda c: c.__setitem__("pool", [[1, 2]]), "field 'checkpoint.pool[0][0]': expected a list"),
    (lambda c: c.__setitem__("kind", "ipopt"), "field 'checkpoint.U0': missing"),
    (lambda c: c["cli"].__setitem__("solver", "magic"), "field 'checkpoint.cli.solver'"),
    (lambda c: c["cli"].__setitem__("generations", -4),
     "field 'checkpoint.cli.generations': expected a value >= 1, got -4"),
    (lambda c: c.__setitem__("best_damping", [0.1]), "damaged checkpoint"),
    (lambda c: c["cli"].__setitem__("case", "wscc_3m9b"), "changed since the run started"),
])
def test_a_tampered_checkpoint_is_a_clear_error(capsys, tmp_path, interrupted_run, edit, needle):
    """Edits whose digest was recomputed (so that the solvers' own checks are what refuses
    them; an edit without a new digest is refused before: test_files_processes)."""
    d = json.loads(json.dumps(interrupted_run))
    edit(d["checkpoint"])
    reseal(d)
    f = tmp_path / "run.json"
    f.write_text(json.dumps(d))
    code, _, err = run(capsys, "tune", "--resume", f, "--quiet")
    assert code == 2 and needle in err and err.count("\n") == 1, err
    assert json.loads(f.read_text()) == d  # left as it was


def test_a_checkpoint_that_cannot_be_written_is_a_warning_not_the_end_of_the_run(capsys,
                                                                              smib_problem):
    from hinf_opt.cli.tune import _Checkpointer

    ck = _Checkpointer("/proc/no/r.json", 0.0, {"case": "smib"}, [], False, False)
    r = PBIL(population=6, generations=4, seed=0, progress=False).solve(smib_problem,
                                                                       checkpoint=ck)
    assert r.status == "budget" and ck.written == 0
    err = capsys.readouterr().err
    assert err.count("hinf-opt: warning: checkpoint not written") == 1
