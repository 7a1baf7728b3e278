"""The identification experiments end to end at a small size: the planar worked example, the
comparison with mujoco.sysid and the speed benchmark (a file of their own, so that the test runner's workers share
the experiments)."""

import json

import numpy as np
import pytest

from experiments import identify_speed, sysid_compare, worked_example
from tests.test_experiments import run


@pytest.mark.slow
def test_worked_example(tmp_path):
    """Design, MuJoCo logs with and without a payload, identification, tuning on the identified and the nominal model, export, and the
    exported actuators back on the MuJoCo arm, at a small size."""
    pytest.importorskip("mujoco")
    files = run(worked_example, tmp_path)
    assert {"results.json", "table.md", "tracking.png", "excitation_log.csv", "actuators_identified.xml"} <= files
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["delay_found"] == res["delay_true"] == 1
    assert len(res["parameters"]) >= 7 and all(abs(p["error_in_stderr"]) < 4 for p in res["parameters"])
    found = {p["name"] for p in res["parameters"]}  # the payload told from link 2 by the log without it
    assert {"payload.m", "payload.mcx", "payload.Izz"} <= found and "link2.m" not in found
    assert max(res["held_out_prediction_rms_rad"]) < 1e-3
    ident, nom = res["tuned"]["identified"], res["tuned"]["nominal"]
    # the identified model predicts what its gains do on the robot; the nominal one much less well (measured
    # at this size: 1.8e-4 against 2.6e-3 rad at most)
    assert ident["gap_max"] < 5e-4 and ident["gap_max"] < nom["gap_max"] / 3


@pytest.mark.slow
def test_sysid_compare(tmp_path):
    """jaxarm against mujoco.sysid on the same two MuJoCo logs of the PUMA at a small size (2 s logs, two sysid
    iterations): both run, both models predict the held-out log, jaxarm's to the noise and finds the delay."""
    pytest.importorskip("mujoco.sysid")
    pytest.importorskip("absl")
    files = run(sysid_compare, tmp_path)
    assert {"results.json", "table.md", "held_out_log.csv"} <= files
    res = json.loads((tmp_path / "results.json").read_text())
    j, s = res["jaxarm"], res["mujoco.sysid"]
    assert j["delay_samples"] == 1 and max(j["residual_rms_rad"]) < 3e-5
    assert max(res["held_out_rms_rad"]["jaxarm"]) < 1e-4 < max(res["held_out_rms_rad"]["nominal"])
    assert np.isfinite(s["seconds"]) and len(res["held_out_rms_rad"]["mujoco.sysid"]) == 6
    assert "mujoco.sysid" in (tmp_path / "table.md").read_text()


@pytest.mark.slow
def test_identify_speed(tmp_path):
    """The identification benchmark at a small size: a 2.5 s PUMA log from MuJoCo, identified cold and warm by the
    command line, the stages timed, the delay found and the fit checked against the truth."""
    pytest.importorskip("mujoco")
    files = run(identify_speed, tmp_path)
    assert {"results.json", "table.md", "log.csv"} <= files
    res = json.loads((tmp_path / "results.json").read_text())
    assert [r["kind"] for r in res["runs"]] == ["cold", "warm"]
    for r in res["runs"]:
        assert r["delay"] == 1 and max(r["residual_rms_rad"]) < 2e-5
        assert {"read_s", "delay_search_s", "fit_s", "covariance_s", "write_s"} <= set(r["stages_s"])
        assert r["combinations"] >= 30 and r["combinations_within_3_stderr"] >= 0.9
    assert "median cold" in (tmp_path / "table.md").read_text()
