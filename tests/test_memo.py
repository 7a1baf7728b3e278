"""The host analyses' results kept by their inputs' values (jaxarm.analysis.memo): a repeat is served from
what was kept, any change of a value, dtype or option computes again, and no caller can change what the next
one gets."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxarm.analysis import classical, disk, response
from jaxarm.analysis.memo import memoised


def test_a_repeat_is_kept_and_any_change_of_value_dtype_or_option_computes_again():
    calls = []

    @memoised(3)
    def f(a, k=1):
        calls.append(1)
        return {"twice": 2 * np.asarray(a), "list": [np.asarray(a).sum()]}

    a = np.arange(6.0).reshape(2, 3)
    first = f(a, k=2)
    again = f(a.copy(), k=2)  # another array of the same values
    assert len(calls) == 1 and f.hits == 1
    np.testing.assert_array_equal(first["twice"], again["twice"])
    f(jnp.asarray(a), k=2)  # a JAX array of the same values and dtype
    f(a, 2)  # the option by position, and by default
    f(np.ones(2))
    f(np.ones(2), k=1)
    assert len(calls) == 2
    b = a.copy()
    b[1, 2] += 1e-12  # one value, by one part in 1e13
    f(b, k=2)
    f(a.astype(np.float32), k=2)  # the dtype
    f(a.reshape(3, 2), k=2)  # the shape
    f(a, k=3)  # an option
    assert len(calls) == 6
    f(a, k=2)  # evicted: only the last 3 are kept
    assert len(calls) == 7
    # the results are fresh containers around read-only arrays
    out = f(a, k=2)
    with pytest.raises(ValueError):
        out["twice"][0, 0] = 99.0
    out["list"].append("x")
    out["twice"] = None
    assert f(a, k=2)["list"] == [15.0] and f(a, k=2)["twice"][1, 2] == 10.0


def test_the_loop_picture_after_the_reports_computes_no_margin_or_response_again():
    """The reports' margins (each joint's loop, the disk margins) and responses, then the loop picture of the
    same loop: the picture's come from what the reports computed, and equal a fresh computation."""
    from jaxarm.analysis import loop_margins, loop_responses
    from jaxarm.analysis.pictures import loop_picture
    from tuning.build import build_simulation
    from tuning.config import TuneConfig
    import jaxarm as ja

    sim = build_simulation(TuneConfig(duration=0.3).validate())
    gains = ja.Gains(kp=np.array([2400.0, 2600.0]), kv=np.array([95.0, 105.0]), ki=np.array([900.0, 1100.0]))
    m, r = loop_margins(sim, gains), loop_responses(sim, gains)
    hits = [f.hits for f in (classical.joint_margins, disk.broken_loop_margins, response.step_responses)]
    p = loop_picture(sim, gains)
    more = [f.hits - h for f, h in zip((classical.joint_margins, disk.broken_loop_margins, response.step_responses),
                                       hits)]
    # every configuration's joint margins (32, and again for each joint's Bode configuration), the disk margins
    # and the step responses, all from what was kept
    assert more[0] >= 32 + 2 and more[1] == 1 and more[2] == 2, more
    np.testing.assert_array_equal(p["worst"]["loop_phase_margin_deg"], m["loop_phase_margin_deg"])
    np.testing.assert_array_equal(p["worst"]["overshoot"], r["overshoot"])
    for f in (classical.joint_margins, disk.broken_loop_margins, response.step_responses):
        f.cache_clear()
    fresh = loop_picture(sim, gains)
    for k in ("loop_gain_margin", "loop_phase_margin_deg", "disk_margin", "overshoot", "disturbance_peak"):
        np.testing.assert_array_equal(fresh["worst"][k], p["worst"][k])
