"""Two local processes on loopback (JAX's multi-controller runtime) give exactly one process's result."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxarm import distributed

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WORKER = os.path.join(ROOT, "tests", "distributed_worker.py")


def _env(devices=None):
    env = {k: v for k, v in os.environ.items() if k not in distributed.ENV}
    env["JAX_PLATFORMS"] = "cpu"
    if devices:
        env["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={devices}"
    return env


def _run(args, env, timeout=300):
    r = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    return r


@pytest.mark.slow
def test_two_processes_give_exactly_the_result_of_one(tmp_path):
    two, one, alone = tmp_path / "two.npz", tmp_path / "one.npz", tmp_path / "alone.npz"
    _run([sys.executable, "-m", "jaxarm.distributed", "--processes", "2", "--cores", "2", "--",
          sys.executable, WORKER, str(two)], _env())
    _run([sys.executable, WORKER, str(one)], _env(devices=2))  # one process, the same two devices' split
    _run([sys.executable, WORKER, str(alone)], _env(devices=1))  # one process, one device
    a, b, c = np.load(two), np.load(one), np.load(alone)
    assert list(a["meta"]) == [1, 2, 2, 1]  # joined: two processes, two devices, one each
    assert list(b["meta"]) == [0, 1, 2, 2]
    for k in a.files:
        if k != "meta":
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)  # bit for bit
            np.testing.assert_allclose(a[k], c[k], rtol=1e-12, atol=1e-300, err_msg=k)


@pytest.mark.slow
def test_a_sweep_runs_over_two_processes_and_process_0_writes_it(tmp_path):
    """experiments.gain_grids --quick launched as two processes: the same grids as one process."""
    out2, out1 = tmp_path / "two", tmp_path / "one"
    cmd = [sys.executable, "-m", "experiments.gain_grids", "--quick"]
    _run([sys.executable, "-m", "jaxarm.distributed", "--processes", "2", "--cores", "2", "--",
          *cmd, "--out", str(out2)], _env(), timeout=600)
    _run([*cmd, "--out", str(out1)], _env(devices=2), timeout=600)
    assert sorted(os.listdir(out2)) == sorted(os.listdir(out1))

    def strip(x):  # timings differ; everything else is the same computation
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in ("seconds", "rate")}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x
    r2, r1 = (json.load(open(o / "results.json")) for o in (out2, out1))
    assert strip(r2) == strip(r1)


@pytest.mark.parametrize("kw, match", [
    (dict(coordinator_address="localhost"), "host:port"),
    (dict(coordinator_address="127.0.0.1:1", num_processes=0, process_id=0), "num_processes"),
    (dict(coordinator_address="127.0.0.1:1", num_processes=2, process_id=2), r"process_id must be .* \[0, 1\]"),
    (dict(coordinator_address="127.0.0.1:1", num_processes=2), "missing: JAX_PROCESS_ID"),
])
def test_bad_settings_are_named(kw, match, monkeypatch):
    for k in distributed.ENV:
        monkeypatch.delenv(k, raising=False)
    with pytest.raises(ValueError, match=match):
        distributed.initialize(**kw)


def test_without_settings_it_stays_one_process(monkeypatch):
    for k in distributed.ENV:
        monkeypatch.delenv(k, raising=False)
    assert distributed.initialize() is False
    assert distributed.initialize(num_processes=1, coordinator_address="127.0.0.1:1", process_id=0) is False
    monkeypatch.setenv("JAX_NUM_PROCESSES", "two")
    with pytest.raises(ValueError, match="JAX_NUM_PROCESSES must be an integer"):
        distributed.initialize()


def test_launcher_reports_a_failing_process():
    code = distributed.launch([sys.executable, "-c", "import os, sys; sys.exit(3 if os.environ['JAX_PROCESS_ID'] == '1' else 0)"],
                              processes=2)
    assert code == 3
    with pytest.raises(ValueError, match="processes"):
        distributed.launch(["true"], processes=0)


@pytest.mark.slow
def test_the_tuner_over_two_processes_is_the_tuner_on_one(tmp_path):
    """python -m tuning.optimize launched as two processes: the same search, step for step, as one process
    with the same two devices; process 0 alone writes the folder."""
    args = ["-m", "tuning.optimize", "--quiet", "--duration", "0.3", "--iterations", "4", "--starts", "2",
            "--explore", "8", "--polish", "32", "--eval-every", "2"]  # the robust default: 4 scenarios, margins
    out2, out1 = tmp_path / "two", tmp_path / "one"
    _run([sys.executable, "-m", "jaxarm.distributed", "--processes", "2", "--cores", "2", "--",
          sys.executable, *args, "--out", str(out2)], _env(), timeout=600)
    _run([sys.executable, *args, "--out", str(out1)], _env(devices=2), timeout=600)
    assert sorted(os.listdir(out2)) == sorted(os.listdir(out1))
    r2, r1 = (json.load(open(o / "result.json")) for o in (out2, out1))
    assert r2["tuned"]["gains"] == r1["tuned"]["gains"]
    for k in ("train_cost", "eval_cost", "rollouts", "polish"):
        assert r2["history"][k] == r1["history"][k], k
    assert r2["tuned"]["scenarios"] == r1["tuned"]["scenarios"]
