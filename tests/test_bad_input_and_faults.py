"""Bad input and faults: clear errors before anything runs, no lost data, no debris, nothing executed."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import jaxarm as ja
from tuning import io
from tuning.config import TuneConfig
from tuning.optimize import main
from tuning.tuner import Interrupted, tune

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = dict(duration=0.2, iterations=2, starts=2, eval_every=1, checkpoint_every=1, grad_mode="forward",
            scenario_set="nominal")


def quiet(_):
    pass


@pytest.mark.parametrize(
    "make, error, needle",
    [
        (lambda: ja.Simulation(ja.classical_pd, dt="0.001"), TypeError, "dt"),
        (lambda: ja.Simulation(ja.classical_pd, dt=None), TypeError, "dt"),
        (lambda: ja.TwoLinkArm(m1="a"), TypeError, "m1"),
        (lambda: ja.TwoLinkArm(m1=[1.0, 2.0]), ValueError, "m1 must be a scalar"),
        (lambda: ja.Gains(kp="abc"), TypeError, "gains.kp"),
        (lambda: ja.Gains(kp=None), TypeError, "gains.kp"),
        (lambda: ja.Simulation(ja.classical_pd, plant="arm"), TypeError, "plant"),
        (lambda: ja.Simulation(ja.classical_pd, trajectory=3), TypeError, "trajectory"),
        (lambda: ja.Simulation("classical_pd"), TypeError, "controller"),
        (lambda: ja.Simulation(ja.classical_pd, cost_window=(5.0, 1.0)), ValueError, "cost_window"),
        (lambda: ja.Simulation(ja.classical_pd, cost_window=(float("nan"), 1.0)), ValueError, "cost_window"),
        (lambda: ja.Simulation(ja.classical_pd, duration=0.2, cost_window=(0.2, np.inf)), ValueError, "cost_window"),
        (lambda: ja.Sinusoid(period="2"), TypeError, "period"),
        (lambda: ja.Sensor(delay="1"), TypeError, "sensor.delay"),
        (lambda: ja.evaluate_batch(ja.Simulation(ja.classical_pd, duration=0.01), ja.Gains(kp=np.zeros(0))),
         ValueError, "empty"),
        (lambda: ja.evaluate(ja.Simulation(ja.classical_pd, duration=0.01), (1.0, 2.0, 0.0)), TypeError, "Gains"),
    ],
)
def test_api_bad_input_is_refused_where_the_object_is_made(make, error, needle):
    with pytest.raises(error, match=needle):
        make()


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--cost-window", "5,6", "--duration", "1"], "window"),
        (["--cost-window", "0.2,inf", "--duration", "0.2"], "window"),
        (["--seed", "-5"], "seed"),
        (["--duration", "inf"], "duration"),
        (["--lr", "inf"], "lr"),
        (["--lr", "1e308"], "lr"),
        (["--spread", "inf"], "spread"),
        (["--law", "classical_pd", "--routh"], "routh"),
        (["--iterations", "1e20"], "--iterations"),
        (["--dt", "1e-9"], "dt"),
        (["--kp", "1e300"], "float32"),
    ],
)
def test_cli_input_that_used_to_escape(argv, needle, tmp_path, capsys):
    rc = main(argv + ["--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize(
    "text, needle",
    [
        ("[gains]\nkp = true\n", "kp"),
        ('[loop]\nlaw = ["classical_pid"]\n', "law"),
        ('[gains]\nkp = "abc"\n', "kp"),
        (b"\x7fELF\x02\x01\x01\x00\xff\xfe", "not UTF-8"),
    ],
)
def test_cli_bad_toml_values(text, needle, tmp_path, capsys):
    f = tmp_path / "c.toml"
    f.write_bytes(text if isinstance(text, bytes) else text.encode())
    assert main(["--config", str(f), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1
    assert main(["--config", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_out_that_cannot_be_a_folder_is_refused_before_running(tmp_path, capsys):
    afile = tmp_path / "file"
    afile.write_text("x")
    for out in (afile, afile / "under"):
        t0 = time.perf_counter()
        assert main(["--out", str(out), "--duration", "0.2"]) == 2
        err = capsys.readouterr().err
        assert "out:" in err and len(err.strip().splitlines()) == 1
        assert time.perf_counter() - t0 < 30  # refused before compiling anything heavy


@pytest.mark.parametrize("content", [b"", b"garbage" * 10, b"PK\x03\x04truncated", "pickle"])
def test_damaged_checkpoint_is_reported_and_never_unpickled(content, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    marker = tmp_path / "executed"
    if content == "pickle":  # a pickle that would run code when loaded
        class Evil:
            def __reduce__(self):
                return (open, (str(marker), "w"))

        content = pickle.dumps(Evil())
    (out / "checkpoint.npz").write_bytes(content)
    with pytest.raises(ValueError, match="damaged.*--fresh"):
        tune(TuneConfig(out=str(out), **TINY), log=quiet)
    assert not marker.exists()
    # --fresh starts over
    r = tune(TuneConfig(out=str(out), **TINY), fresh=True, log=quiet)
    assert r["tuned"]["iteration"] >= 0


def test_old_pickle_checkpoint_is_ignored_not_loaded(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    marker = tmp_path / "executed"

    class Evil:
        def __reduce__(self):
            return (open, (str(marker), "w"))

    (out / "checkpoint.pkl").write_bytes(pickle.dumps(Evil()))
    lines = []
    tune(TuneConfig(out=str(out), **TINY), log=lines.append)
    assert not marker.exists() and any("ignoring checkpoint.pkl" in s for s in lines)


def test_checkpoint_holds_no_pickles_and_resumes(tmp_path):
    cfg = TuneConfig(out=str(tmp_path), **{**TINY, "iterations": 3})
    with pytest.raises(Interrupted):
        tune(cfg, log=quiet, stop_after=1)
    with np.load(tmp_path / "checkpoint.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    meta, _ = io.read_checkpoint(str(tmp_path / "checkpoint.npz"))
    assert meta["format"] == io.CHECKPOINT_FORMAT and len(meta["config_hash"]) == 64
    lines = []
    tune(cfg, log=lines.append)
    assert any("resuming from iteration 1" in s for s in lines)


def test_a_second_run_on_a_folder_in_use_is_refused_and_a_dead_owner_does_not_block(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (out / ".lock").write_text(str(other.pid))
        with pytest.raises(ValueError, match="in use by another run"):
            tune(TuneConfig(out=str(out), **TINY), log=quiet)
    finally:
        other.kill()
        other.wait()
    # the owner is gone (a killed run): its lock is taken over
    tune(TuneConfig(out=str(out), **TINY), log=quiet)
    assert not (out / ".lock").exists()


def test_leftover_temporary_files_are_cleaned_and_fresh_leaves_no_stale_results(tmp_path):
    out = tmp_path / "run"
    assert main(["--out", str(out), "--quiet", "--duration", "0.2", "--iterations", "1", "--starts", "2",
                 "--grad-mode", "forward", "--scenario-set", "nominal"]) == 0
    assert (out / "result.json").exists()
    (out / ".tmp-abc123checkpoint.npz").write_bytes(b"half")
    # a --fresh run killed after its first checkpoint: the old results must be gone, not shown beside it
    with pytest.raises(Interrupted):
        tune(TuneConfig(out=str(out), **{**TINY, "iterations": 3, "lr": 0.05, "min_gain_margin": 0.0}), fresh=True,
             log=quiet, stop_after=1)
    assert not [p for p in os.listdir(out) if p.startswith(".tmp-")]
    assert not (out / "result.json").exists() and not (out / "tracking.png").exists()
    assert (out / "checkpoint.npz").exists()


def test_written_config_records_the_mode_that_ran_and_no_folder(tmp_path):
    out = tmp_path / "run"
    assert main(["--out", str(out), "--quiet", "--duration", "0.2", "--iterations", "1", "--starts", "2",
                 "--scenario-set", "nominal", "--grad-mode", "auto"]) == 0
    cfg = TuneConfig.from_toml(str(out / "config.toml"))
    r = json.loads((out / "result.json").read_text())
    assert cfg.grad_mode in ("forward", "reverse") and cfg.grad_mode == r["grad_mode"]
    assert not [line for line in (out / "config.toml").read_text().splitlines() if line.startswith("out =")]
    assert {"jaxlib", "python"} <= set(r["versions"])


def _spawn(out, *extra):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    # Ctrl-C as a terminal delivers it, whatever this process inherited: a test run started in the background
    # of a shell without job control ignores SIGINT, and its children would too
    return subprocess.Popen([sys.executable, "-m", "tuning.optimize", "--out", str(out), *extra], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def test_ctrl_c_at_start_up_exits_130_and_writes_nothing(tmp_path):
    out = tmp_path / "run"
    p = _spawn(out, "--duration", "0.2")
    time.sleep(1.0)  # inside JAX's start-up
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err
    assert not out.exists() or not [f for f in os.listdir(out) if f != ".lock"]


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the drop is what is tested
def test_a_ctrl_c_that_a_gc_callback_drops_is_raised_again():
    """Python prints and drops an exception raised inside a garbage-collector callback (as JAX's is): the handler
    remembers the Ctrl-C, and the run raises it at its next iteration or write."""
    import gc

    def callback(phase, info):
        if phase == "start":
            gc.callbacks.remove(callback)
            io.interrupt()

    gc.callbacks.append(callback)
    gc.collect()  # the KeyboardInterrupt is dropped here
    with pytest.raises(KeyboardInterrupt):
        io.raise_if_interrupted()
    io.raise_if_interrupted()  # raised once


@pytest.mark.slow
def test_ctrl_c_during_the_run_exits_130_with_a_resume_hint_and_no_debris(tmp_path):
    out = tmp_path / "run"
    p = _spawn(out, "--duration", "0.5", "--iterations", "100000", "--starts", "2", "--scenario-set", "nominal",
               "--checkpoint-every", "1")
    seen = 0
    for line in p.stdout:  # the second progress line: iteration 1's checkpoint is on disk
        seen += line.startswith("iter")
        if seen == 2:
            break
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "Traceback" not in err and "rerun the same command to resume" in err
    assert (out / "checkpoint.npz").exists() and not (out / ".lock").exists()
    assert not [f for f in os.listdir(out) if f.startswith(".tmp-")]


def test_a_report_that_never_returns_is_given_up_and_the_results_are_written(tmp_path, monkeypatch, capsys):
    """A margins computation that blocks for ever (as the LAPACK deadlock did) costs the report its margins,
    never the run: past the deadline the result is written with the margins marked not available."""
    import threading

    from tuning import report
    from tuning.optimize import main

    release = threading.Event()
    monkeypatch.setattr(report.analysis, "loop_margins", lambda *a, **k: release.wait())
    monkeypatch.setenv(report.DEADLINE_ENV, "0.5")
    monkeypatch.setattr(report, "STUCK", [])
    out = tmp_path / "r"
    try:
        code = main(["--duration", "0.2", "--iterations", "1", "--explore", "4", "--starts", "2",
                     "--scenario-set", "nominal", "--out", str(out)])
    finally:
        release.set()
    assert code == 0
    r = json.loads((out / "result.json").read_text())
    assert "not_available" in r["tuned"]["margins"] and "not_available" in r["initial"]["margins"]
    assert r["tuned"]["scenarios"][0]["gain_margin"] is None
    assert len(report.STUCK) == 1  # the later margins reports did not wait again
    assert "margins not reported" in capsys.readouterr().out


@pytest.mark.parametrize("where", ["creating", "writing"])
def test_a_ctrl_c_inside_an_atomic_write_leaves_no_temporary_file(tmp_path, monkeypatch, where):
    """The interrupt is held until the file is in place (or gone), then raised: a Ctrl-C that landed just after
    the temporary file was created once left it behind (.tmp-...checkpoint.npz)."""
    import tempfile

    from tuning import io

    target = tmp_path / "checkpoint.npz"
    real_mkstemp, real_fsync = tempfile.mkstemp, os.fsync

    def mkstemp(*a, **k):  # the file exists, its name not yet returned
        out = real_mkstemp(*a, **k)
        os.kill(os.getpid(), signal.SIGINT)
        return out

    def fsync(fd):
        os.kill(os.getpid(), signal.SIGINT)
        return real_fsync(fd)

    previous = signal.signal(signal.SIGINT, signal.default_int_handler)  # Python's own, whatever was inherited
    if where == "creating":
        monkeypatch.setattr(io.tempfile, "mkstemp", mkstemp)
    else:
        monkeypatch.setattr(io.os, "fsync", fsync)
    try:
        with pytest.raises(KeyboardInterrupt):
            io.write_atomic(str(target), b"whole")
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back
    finally:
        signal.signal(signal.SIGINT, previous)
    assert target.read_bytes() == b"whole"
    assert os.listdir(tmp_path) == ["checkpoint.npz"]
