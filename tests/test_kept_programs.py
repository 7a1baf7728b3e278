"""Programs kept across runs (jaxarm.programs): a second process loads them instead of tracing, bit for bit;
the key is exact (a static structure lowers anew, a traced value does not, a changed jaxarm misses)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxarm import programs


# A script run in processes of its own: a persistent function of a SerialArm (a pytree with static fields) and
# a static option; each trace appends to TRACES, so the count is the number of times the body was traced.
SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    from jaxarm import models, programs
    TRACES = []

    @programs.persistent(static_argnames=("gravity",))
    def bias(arm, q, qd, gravity=9.81):
        TRACES.append(1)
        return {"M": arm.mass_matrix(q), "h": arm.nonlinear(q, qd) + gravity}

    arm = models.bundled(sys.argv[2])
    n = arm.n_joints
    q = jnp.linspace(0.1, 0.7, n) * float(sys.argv[3])
    out = bias(arm, q, 0.5 * q, gravity=float(sys.argv[4]))
    np.savez(sys.argv[5], **{k: np.asarray(v) for k, v in out.items()})
    print(json.dumps({"traces": len(TRACES), **programs.Counter.counts()}))
""")


def _run(tmp_path, *args):
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    out = tmp_path / f"out{len(list(tmp_path.glob('out*.npz')))}.npz"
    done = subprocess.run([sys.executable, str(script), str(tmp_path / "cache"), *map(str, args), str(out)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1]), dict(np.load(out))


def test_a_second_process_loads_the_program_without_tracing_and_gets_the_same_bits(tmp_path):
    first, a = _run(tmp_path, "puma560", 1.0, 9.81)
    assert first == {"traces": 1, "lowered": 1, "loaded": 0}
    second, b = _run(tmp_path, "puma560", 1.0, 9.81)
    assert second == {"traces": 0, "lowered": 0, "loaded": 1}
    assert all(np.array_equal(a[k], b[k]) for k in a)  # bit for bit
    other, c = _run(tmp_path, "puma560", 0.5, 9.81)  # a traced value changed: still no trace
    assert other == {"traces": 0, "lowered": 0, "loaded": 1} and not np.array_equal(a["M"], c["M"])
    static, _ = _run(tmp_path, "puma560", 1.0, 9.8)  # a static value changed: lowered anew
    assert static == {"traces": 1, "lowered": 1, "loaded": 0}
    arm7, d = _run(tmp_path, "panda", 1.0, 9.81)  # another structure (7 joints, other static fields)
    assert arm7 == {"traces": 1, "lowered": 1, "loaded": 0} and d["M"].shape == (7, 7)
    assert len(list((tmp_path / "cache" / "programs").glob("*" + programs.SUFFIX))) == 3


@pytest.fixture
def kept(tmp_path, monkeypatch):
    """Programs kept in a folder of this test's own, the process's counts restored after."""
    before = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(tmp_path))
    monkeypatch.setattr(programs.Counter, "lowered", 0)
    monkeypatch.setattr(programs.Counter, "loaded", 0)
    yield tmp_path / "programs"
    jax.config.update("jax_compilation_cache_dir", before)


def _fresh():
    """A new persistent function each call (its own memory), as a new process has."""

    def scaled(x, y, k=2):
        return x * k + jnp.sin(y)

    return programs.persistent(scaled, static_argnames=("k",))


def test_the_key_holds_shapes_dtypes_and_static_values_but_not_traced_values(kept):
    f = _fresh()
    x = jnp.arange(3.0)
    f(x, 1.0)
    f(x + 1, 2.0)  # values
    assert programs.Counter.counts() == {"lowered": 1, "loaded": 0}
    f(x, 1.0, k=3)  # a static value
    f(jnp.arange(4.0), 1.0)  # a shape
    f(x.astype(jnp.float32), 1.0)  # a dtype
    f(x, jnp.float32(1.0))  # a weak float against a strong one
    assert programs.Counter.counts() == {"lowered": 5, "loaded": 0}
    g = _fresh()
    assert np.array_equal(g(x, 1.0, k=3), f.jitted(x, 1.0, k=3))
    assert programs.Counter.counts() == {"lowered": 5, "loaded": 1}


def test_a_changed_jaxarm_misses_the_kept_program(kept, monkeypatch):
    _fresh()(jnp.arange(3.0), 1.0)
    monkeypatch.setattr(programs, "_version", lambda: "0.0.0-other")
    _fresh()(jnp.arange(3.0), 1.0)
    monkeypatch.setattr(programs, "source_digest", lambda: "an edited checkout")
    _fresh()(jnp.arange(3.0), 1.0)
    assert programs.Counter.counts() == {"lowered": 3, "loaded": 0}
    assert len(list(kept.glob("*" + programs.SUFFIX))) == 3


def test_a_damaged_file_is_set_aside_and_the_program_lowered_again(kept):
    want = _fresh()(jnp.arange(3.0), 1.0)
    (path,) = kept.glob("*" + programs.SUFFIX)
    path.write_bytes(path.read_bytes()[:100])
    with pytest.warns(UserWarning, match="unreadable program"):
        got = _fresh()(jnp.arange(3.0), 1.0)
    assert np.array_equal(got, want) and programs.Counter.counts() == {"lowered": 2, "loaded": 0}
    assert path.exists() and path.with_suffix(".bad").exists()
    assert not list(kept.glob(".part-*"))  # nothing half-written


def test_transformed_calls_and_a_cache_that_is_off_use_the_plain_jit(kept, monkeypatch):
    f = _fresh()
    ys = jax.vmap(lambda y: f(jnp.arange(3.0), y))(jnp.arange(2.0))
    assert ys.shape == (2, 3) and jax.jit(lambda x: f(x, 1.0))(jnp.arange(3.0)).shape == (3,)
    assert jax.grad(lambda y: f(jnp.arange(3.0), y).sum())(1.0) == pytest.approx(3 * np.cos(1.0))
    monkeypatch.setattr(programs, "folder", lambda: None)  # as while the compilation cache is off, or without
    f(jnp.arange(3.0), 1.0)  # flatbuffers
    assert np.array_equal(f.lower(jnp.arange(3.0), 1.0, k=3).compile()(jnp.arange(3.0), 1.0), 3 * np.arange(3.0)
                          + np.sin(1.0))
    step = programs.kept(lambda x: 2 * x, "a closure", "closure")
    assert np.array_equal(step.lower(jnp.ones(2)).compile()(jnp.ones(2)), [2.0, 2.0])
    assert programs.Counter.counts() == {"lowered": 0, "loaded": 0} and not kept.exists()


def test_fingerprints_are_exact_and_refuse_what_they_cannot_read():
    fp = programs.fingerprint
    assert fp(0.1) != fp(float(np.nextafter(0.1, 1.0))) and fp(1) != fp(1.0) != fp(True)
    assert fp(np.arange(3.0)) == fp(np.arange(3.0)) != fp(np.arange(3.0).astype(np.float32))
    assert fp(np.zeros((2, 3))) != fp(np.zeros((3, 2))) and fp((1, 2)) != fp([1, 2])
    assert fp({"a": 1, "b": 2}) == fp({"b": 2, "a": 1})
    big = np.zeros(10_000)
    big2 = big.copy()
    big2[5_000] = 1e-300  # beyond what repr would show
    assert fp(big) != fp(big2)
    with pytest.raises(TypeError, match="no exact fingerprint"):
        fp(object())


@pytest.mark.slow
def test_a_warm_identification_loads_its_programs_and_gives_the_same_model(tmp_path):
    """Two processes identify the planar arm from one log with one cache: the second lowers nothing of the
    fit's segment programs and writes the same estimates."""
    from tests.test_identify import PLANAR, _excitation, _write

    t, q, tau = _excitation(duration=0.6, delay=0)
    log = _write(tmp_path / "run.npz", t, q + 1e-4 * np.random.default_rng(0).normal(size=q.shape), tau)
    env = dict(os.environ, JAXARM_CACHE=str(tmp_path / "cache"))
    runs = []
    for k in range(2):
        out = tmp_path / f"id{k}"
        done = subprocess.run([sys.executable, "-m", "tuning.identify", log, "--arm", PLANAR, "--out", str(out),
                               "--delays", "0", "--noise", "1e-4", "--quiet"], env=env, capture_output=True,
                              text=True, timeout=900)
        assert done.returncode == 0, done.stderr
        runs.append(json.load(open(out / "identified.json")))
    cold, warm = runs
    assert cold["programs"]["lowered"] >= 2 and cold["programs"]["loaded"] == 0
    assert warm["programs"] == {"lowered": 0, "loaded": cold["programs"]["lowered"]}
    assert [p["estimate"] for p in warm["parameters"]] == [p["estimate"] for p in cold["parameters"]]
    assert warm["residual_rms_rad"] == cold["residual_rms_rad"]


def test_a_closure_is_keyed_by_its_code_and_what_it_closes_over(kept):
    def make(a, k):
        return lambda x: x * a + k

    a = np.arange(3.0)
    programs.kept(make(a, 1.0), make(a, 1.0), "closure")(jnp.ones(3))
    programs.kept(make(a.copy(), 1.0), make(a.copy(), 1.0), "closure")(jnp.ones(3))  # equal values: loaded
    assert programs.Counter.counts() == {"lowered": 1, "loaded": 1}
    b = a.copy()
    b[2] = np.nextafter(2.0, 3.0)
    got = programs.kept(make(b, 1.0), make(b, 1.0), "closure")(jnp.ones(3))  # one value one bit away: lowered
    assert programs.Counter.counts() == {"lowered": 2, "loaded": 1} and got[2] == b[2] + 1.0
    with pytest.warns(UserWarning, match="not kept"):  # a key it cannot read exactly: the plain jit
        f = programs.kept(make(a, 1.0), object(), "closure")
    assert np.array_equal(f(jnp.ones(3)), a + 1.0) and programs.Counter.counts() == {"lowered": 2, "loaded": 1}


@pytest.mark.slow
def test_a_warm_tuning_run_loads_its_judge_and_step_and_gives_the_same_gains(tmp_path):
    """Two processes run one short tuning on one cache: the second traces neither the judge nor the optimiser
    step, and ends at the same gains and cost history bit for bit (another structure lowering anew is shown
    above, in process)."""
    env = dict(os.environ, JAXARM_CACHE=str(tmp_path / "cache"))
    base = ["--duration", "0.3", "--iterations", "3", "--starts", "2", "--explore", "off", "--polish", "off",
            "--scenario-set", "nominal", "--quiet"]
    runs = []
    for k, extra in enumerate([[], []]):
        out = tmp_path / f"run{k}"
        done = subprocess.run([sys.executable, "-m", "tuning.optimize", *base, *extra, "--out", str(out)], env=env,
                              capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stderr
        runs.append(json.load(open(out / "result.json")))
    cold, warm = (r["compilations"] for r in runs)
    assert cold["kept_lowered"] >= 2 and cold["kept_loaded"] == 0, cold
    assert warm["kept_lowered"] == 0 and warm["kept_loaded"] == cold["kept_lowered"], warm
    assert runs[1]["tuned"]["gains"] == runs[0]["tuned"]["gains"]
    assert runs[1]["history"]["train_cost"] == runs[0]["history"]["train_cost"]


GAIN = 2.0


def _law(x):  # a function outside jaxarm that reads a module-level value
    return GAIN * x


def test_a_function_outside_jaxarm_is_keyed_by_the_globals_it_reads_and_recursion_ends(monkeypatch):
    before = programs.fingerprint(_law)
    monkeypatch.setattr(sys.modules[__name__], "GAIN", 3.0)
    assert programs.fingerprint(_law) != before

    def countdown(k):  # a closure that names itself
        return 0 if k == 0 else countdown(k - 1)

    assert programs.fingerprint(countdown) == programs.fingerprint(countdown)
