"""The worked example on a 6-joint arm at a small size (a file of its own: it is one of the suite's longest tests, and
the test runner's workers take whole files).  It is also the suite's identification of the PUMA 560 from MuJoCo logs
with Coulomb friction and a payload (tests/test_identify_arms.py fits the Panda's)."""

import json

import pytest

from experiments import worked_example
from tests.test_experiments import run


@pytest.mark.slow
def test_worked_example_on_the_puma(tmp_path):
    """The worked example on the PUMA 560 at a small size: design, MuJoCo logs with Coulomb friction (frictionloss)
    and a 1.4 kg payload, identification with the stiction model, tuning on the identified model, export, and the
    exported actuators back on the MuJoCo arm.  The identification: the delay found among 0, 1 and 2, the
    residual at the noise, the non-physical nominal links projected and named, no standard error for a parameter
    the data do not determine, at least 90 % of the combinations they determine within 3 standard errors of the
    truth, and so every identifiable Coulomb friction and the payload's mass; the full fit started from the lowest-cost
    candidate."""
    pytest.importorskip("mujoco")
    files = run(worked_example, tmp_path, "--arm", "puma560")
    assert {"results.json", "table.md", "tracking.png", "excitation_log.csv", "actuators_identified.xml"} <= files
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["delay_found"] == res["delay_true"] == 1
    search = json.loads((tmp_path / "identified" / "identified.json").read_text())["delay_search"]
    # the prefix tells the delays apart by chi-square (measured: 1.204e4 at the truth, 1.395e4 and 1.410e4 either
    # side, the noise's share 1.2e4): none is fitted again on the whole logs
    assert min(search["prefix"], key=search["prefix"].get) == "1" and search["whole_logs"] == {}, search
    assert max(res["residual_rms_rad"]) < 3e-5  # the noise is 1e-5 rad, the quantum 6e-6 rad
    within, total = res["combinations_within_3_stderr"]
    assert total >= 30 and within >= 0.9 * total, (within, total)
    fc = [p["error_in_stderr"] for p in res["parameters"] if p["name"].endswith(".fc")]
    assert len(fc) >= 4 and all(abs(z) < 3 for z in fc), fc  # at this size 4 of the 6 are identifiable on their own
    payload = res["payload_found"]
    assert abs(payload["mass"] - res["payload_true"]["mass"]) < 3 * payload["mass_stderr"] + 1e-3, payload
    fit = json.loads((tmp_path / "identified" / "identified.json").read_text())
    assert [s.split(":")[0] for s in fit["nominal_projected"]] == ["link 1", "link 1", "link 3"]
    assert all((p["stderr"] is None) == (not p["identifiable"]) for p in fit["parameters"])
    assert all(p["stderr_why"] for p in fit["parameters"] if not p["identifiable"])
    # the full fit starts from the lowest-cost of the short fit's estimate, the inverse-dynamics guess on the
    # whole logs and the nominal model (a short fit sees 1 s of each log and may extrapolate worse than the guess)
    costs = {k[5:]: v for k, v in fit["initial"].items() if k.startswith("cost_")}
    assert set(costs) == {"nominal", "delay_search", "inverse_dynamics"}, fit["initial"]
    assert costs[fit["initial"]["method"]] == min(costs.values()), fit["initial"]
    held = res["held_out_prediction_rms_rad"]
    assert max(held["identified"]) < 1e-4 and max(held["identified"]) < max(held["nominal"]) / 10
    tuned = res["tuned"]["identified"]
    assert tuned["gap_max"] < 0.1 * tuned["mujoco_rms"] + 1e-4, tuned  # the model predicts what its gains do
    assert tuned["mujoco_rms"] < 2e-2, tuned  # and every joint follows (the wrist, held by friction, used not to)
