"""The worked example on a 6-joint arm at a small size (a file of its own: it is the suite's longest test, about 10
minutes, and the test runner's workers take whole files)."""

import json

import pytest

from experiments import worked_example
from tests.test_experiments import run


@pytest.mark.slow
def test_worked_example_on_the_puma(tmp_path):
    """The worked example on the PUMA 560 at a small size: design, MuJoCo logs with Coulomb friction (frictionloss)
    and a payload, identification with the stiction model, tuning on the identified model, export, and the exported
    actuators back on the MuJoCo arm."""
    pytest.importorskip("mujoco")
    files = run(worked_example, tmp_path, "--arm", "puma560")
    assert {"results.json", "table.md", "tracking.png", "excitation_log.csv", "actuators_identified.xml"} <= files
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["delay_found"] == res["delay_true"] == 1
    assert max(res["residual_rms_rad"]) < 3e-5  # the noise is 1e-5 rad, the quantum 6e-6 rad
    within, total = res["combinations_within_3_stderr"]
    assert total >= 20 and within >= 0.8 * total
    held = res["held_out_prediction_rms_rad"]
    assert max(held["identified"]) < 1e-4 and max(held["identified"]) < max(held["nominal"]) / 10
    tuned = res["tuned"]["identified"]
    assert tuned["gap_max"] < 0.1 * tuned["mujoco_rms"] + 1e-4, tuned  # the model predicts what its gains do
