"""A batch sharded over two (virtual CPU) devices equals the single-device result."""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = textwrap.dedent(
    """
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    import jaxarm as ja
    assert len(jax.devices()) == 2, jax.devices()
    sim = ja.book_simulation(ja.classical_pid, u_max=35.0, duration=0.3, dtype="float64")
    rng = np.random.default_rng(0)
    g = ja.Gains(rng.uniform(100, 3000, 37), rng.uniform(10, 120, 37), rng.uniform(0, 1000, 37))
    both = ja.evaluate_batch(sim, g, chunk_size=5)
    one = ja.evaluate_batch(sim, g, chunk_size=5, devices=jax.devices()[:1])
    plain = jax.vmap(lambda x: ja.evaluate(sim, x))(ja.batch_gains(g))
    for a, b, c in zip(*map(jax.tree.leaves, (both, one, plain))):
        np.testing.assert_allclose(a, b, rtol=1e-12)
        np.testing.assert_allclose(a, c, rtol=1e-12)
    # under jit, with the batch already sharded in blocks: both devices work on every chunk
    from jaxarm.parallel import batch_sharding
    g40 = ja.batch_gains(ja.Gains(rng.uniform(100, 3000, 40), rng.uniform(10, 120, 40), 0.0))
    g40 = jax.device_put(g40, batch_sharding(40))
    jitted = jax.jit(lambda g: ja.evaluate_batch(sim, g, chunk_size=5))(g40)
    assert len(jitted.ise.sharding.device_set) == 2
    plain40 = jax.vmap(lambda x: ja.evaluate(sim, x))(g40)
    for a, c in zip(*map(jax.tree.leaves, (jitted, plain40))):
        np.testing.assert_allclose(a, c, rtol=1e-12)
    # under jit with inputs as a user has them (one device): the batch is split by a sharding
    # constraint, for the cost and for a forward-mode gradient of it, with the eager results
    kp = rng.uniform(100, 3000, 256)
    cost = lambda kp: ja.evaluate_batch(sim, ja.Gains(kp, 2 * np.sqrt(2500.0), 100.0)).ise[:, 0]
    inside = jax.jit(cost)(kp)
    assert len(inside.sharding.device_set) == 2, inside.sharding
    np.testing.assert_allclose(inside, cost(kp), rtol=1e-12)
    tangent = jax.jit(lambda kp: jax.jvp(cost, (kp,), (jax.numpy.ones_like(kp),))[1])(kp)
    np.testing.assert_allclose(tangent, jax.jvp(cost, (kp,), (np.ones_like(kp),))[1], rtol=1e-10)
    print("SHARDED-OK", both.ise.shape)
    """
)

FLAGS_SCRIPT = textwrap.dedent(
    """
    import os, sys, json
    import jaxarm as ja
    from jaxarm.parallel import CPU_FLAGS, CPU_FLAGS_CHECKED_ON, _jaxlib_minor
    flags = os.environ.get("XLA_FLAGS", "")
    if sys.argv[1] == "tuned" and _jaxlib_minor() in CPU_FLAGS_CHECKED_ON:
        assert all(f in flags for f in CPU_FLAGS), flags
    if sys.argv[1] == "default":
        assert not any(f in flags for f in CPU_FLAGS), flags
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    sim = ja.book_simulation(ja.classical_pid, u_max=35.0, duration=0.3, dtype="float64")
    g = ja.Gains(np.linspace(100, 3000, 24), np.linspace(10, 120, 24), 500.0)
    s = ja.evaluate_batch(sim, g)
    print("RESULT", json.dumps(np.asarray(s.ise).tolist()))
    """
)


def test_the_installed_jaxlib_runs_with_the_cpu_flags():
    """Fails when the installed jaxlib is not one the flags were checked on: the rollouts would run
    several times slower (jaxarm warns at import); measure experiments.bench on it and extend
    CPU_FLAGS_CHECKED_ON and the jax bound in pyproject.toml, or keep the checked release."""
    from jaxarm.parallel import CPU_FLAGS, CPU_FLAGS_CHECKED_ON, _jaxlib_minor

    assert _jaxlib_minor() in CPU_FLAGS_CHECKED_ON, f"jaxlib {_jaxlib_minor()} not in {CPU_FLAGS_CHECKED_ON}"
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAXARM_XLA_FLAGS")}
    code = "import os, warnings; warnings.simplefilter('error'); import jaxarm; print(os.environ.get('XLA_FLAGS', ''))"
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    assert all(f in run.stdout for f in CPU_FLAGS), run.stdout


@pytest.mark.slow
def test_cpu_code_generation_flags_do_not_change_results():
    def run(mode):
        env = dict(os.environ, JAX_PLATFORMS="cpu", JAXARM_XLA_FLAGS="0" if mode == "default" else "1")
        env.pop("XLA_FLAGS", None)
        out = subprocess.run([sys.executable, "-c", FLAGS_SCRIPT, mode], cwd=ROOT, env=env, capture_output=True,
                             text=True, timeout=600)
        assert out.returncode == 0, out.stderr[-3000:]
        line = [ln for ln in out.stdout.splitlines() if ln.startswith("RESULT ")][0]
        return np.asarray(json.loads(line[7:]))

    np.testing.assert_allclose(run("tuned"), run("default"), rtol=1e-12)


@pytest.mark.slow
def test_two_device_sweep_equals_single_device():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED-OK (37, 2)" in out.stdout


def test_use_host_cores_leaves_an_explicit_device_count_alone():
    """One device per core unless the user said otherwise, also when what they said is one device."""
    code = ("import os; from jaxarm.parallel import use_host_cores; use_host_cores(3); import jax; "
            "print('DEVICES', len(jax.devices()))")
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
    env["JAX_PLATFORMS"] = "cpu"
    for extra, expected in (({}, 3), ({"JAX_NUM_CPU_DEVICES": "1"}, 1), ({"JAX_NUM_CPU_DEVICES": "2"}, 2),
                            ({"XLA_FLAGS": "--xla_force_host_platform_device_count=1"}, 1)):
        run = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**env, **extra}, capture_output=True,
                             text=True, timeout=120)
        assert run.returncode == 0, run.stderr[-3000:]
        assert f"DEVICES {expected}" in run.stdout, (extra, run.stdout)
